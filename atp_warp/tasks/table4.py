r"""The paper's Table IV (tab:performance): one policy trained jointly on the whole library against policies
trained separately per clip family; RMSE per joint per family and their ratio.

    python -m atp_warp.tasks.table4 --out runs/table4                      # small CPU scale (minutes)
    python -m atp_warp.tasks.table4 --device cuda --num-envs 8192 --iterations 100000 --minutes-per-policy 2 \
        --set algorithm.num_learning_epochs=1 --eval-seconds 60 --out DIR

Each family is evaluated on its own clips (deterministic policy, first ``--eval-seconds`` of every clip); the
table shows mean(std over clips) per joint; Ratio = mean RMSE of the joint policy / mean RMSE of the separate
policies (lower is better, as in the paper), with the retention 1/ratio in percent. ``--joint POLICY_PT`` takes an
exported policy (e.g. the shipped ``assets/policy/policy.pt``, trained on synthetic:train, so some of each
family's clips are unseen by it) as the jointly trained one instead of training it here.

Resumable: every finished policy (``DIR/<name>/table4_done.json``) and every finished family row is kept, and a
second run with the same settings continues where the first stopped (e.g. after a GPU call's time limit);
changed settings retrain.
"""

from __future__ import annotations

import argparse
import json
import sys
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from atp_warp.cli import Parser, guarded, parse_key_values, torch_device
from atp_warp.config import BadInput, atomic_write, file_sha256, repo_relative
from atp_warp.sim import myoarm
from atp_warp.tasks.motions import FAMILIES, resolve_motions
from atp_warp.tasks.playback import track
from atp_warp.tasks.policy_io import load_policy
from atp_warp.tasks.training import TrainArgs, ppo_config, train


def _rmse(job: tuple) -> list[float]:
    """RMSE [4] of one exported policy on one clip: (policy path, clip, seconds); a worker process's job."""
    path, clip, seconds = job
    torch.set_num_threads(1)
    policy = load_policy(path)
    return [track(clip, policy, "cpu", seconds=seconds)["rmse_rad"][n] for n in myoarm.INDEPENDENT]


def evaluate_iter(jobs: list[tuple], workers: int):
    """The RMSE [4] of every (policy path, clip, seconds) job, yielded in job order as they finish: the
    deterministic policy from the clip's first frame on the single-core CPU path, in ``workers`` processes
    (spawned: the parent may hold a CUDA context)."""
    if workers <= 1:
        for j in jobs:
            yield np.array(_rmse(j))
        return
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        for r in pool.map(_rmse, jobs):
            yield np.array(r)


DONE = "table4_done.json"  # in a policy's folder: its settings, the training summary and (separate) its row


def _done(folder: Path, settings: dict) -> dict | None:
    """The record of a policy finished with these settings, else None."""
    try:
        rec = json.loads((folder / DONE).read_text())
    except (OSError, ValueError):
        return None
    return rec if rec.get("settings") == settings and (folder / "exported" / "policy.pt").is_file() else None


def _trained(folder: Path, clips, settings: dict, common: dict, log) -> dict:
    """The policy of ``folder``: kept from an earlier run with the same settings, else trained now (its record
    is written after the export, so an interrupted training is redone)."""
    rec = _done(folder, settings)
    if rec is None:
        t0 = time.perf_counter()
        res = train(TrainArgs(motions=clips, log_dir=str(folder), **common))
        n = len(res["history"])
        rec = {"settings": settings, "iterations": n, "train_s": time.perf_counter() - t0,
               "dataset_rmse_rad": res["history"][-1]["rmse_mean_rad"],
               "samples": n * ppo_config(common["ppo_overrides"])["num_steps_per_env"] * common["num_envs"]}
        atomic_write(folder / DONE, json.dumps(rec, indent=2) + "\n")
        log(f"  trained: {rec['iterations']} iterations, {rec['train_s']:.0f} s, dataset RMSE "
            f"{rec['dataset_rmse_rad']:.3f} rad")
    else:
        log(f"  kept from an earlier run ({rec['iterations']} iterations)")
    return rec


def run(families, iterations: int, num_envs: int, device: str, eval_seconds: float, out: Path, seed: int,
        ppo_overrides: dict | None = None, minutes_per_policy: float | None = None, workers: int = 1,
        joint: Path | None = None, log=print) -> dict:
    """Train (or keep) the policies and evaluate the rows; ``joint``: an exported policy (e.g. the shipped one)
    taken as the jointly trained policy instead of training one here."""
    fam_clips = {f: resolve_motions(f"synthetic/{f}") for f in families}
    all_clips = [c for cs in fam_clips.values() for c in cs]
    common = dict(num_envs=num_envs, device=device, max_iterations=iterations, seed=seed, quiet=True,
                  ppo_overrides=dict(ppo_overrides or {}), max_minutes=minutes_per_policy)
    settings = {k: common[k] for k in ("max_iterations", "num_envs", "seed", "ppo_overrides", "max_minutes")}
    if joint is None:
        log(f"joint policy on {len(all_clips)} clips ...")
        joint_rec = _trained(out / "joint", all_clips, {**settings, "families": list(families)}, common, log)
        joint_pt = out / "joint" / "exported" / "policy.pt"
    else:
        joint_pt, joint_rec = Path(joint), {"policy": repo_relative(joint)}
        log(f"joint policy: {joint}")
    recs = {}
    for f, clips in fam_clips.items():  # every training first (GPU), then every evaluation at once (CPU cores)
        log(f"separate policy on {f} ({len(clips)} clips) ...")
        recs[f] = _trained(out / f"sep_{f}", clips, settings, common, log)
    joint_sha, todo = file_sha256(joint_pt), []  # a row is re-evaluated when either of its policies changed
    if joint is not None:
        joint_rec["sha256"] = joint_sha
    for f, rec in recs.items():
        sep_pt = out / f"sep_{f}" / "exported" / "policy.pt"
        # what the row depends on: both policies' weights (any retraining changes them) and the evaluation
        row_settings = {"eval_seconds": eval_seconds, "weights": [joint_sha, file_sha256(sep_pt)]}
        if rec.get("row_settings") != row_settings:
            todo.append((f, row_settings, [(pt, c, eval_seconds) for pt in (joint_pt, sep_pt) for c in fam_clips[f]]))
    if todo:
        log(f"evaluating {sum(len(j) for *_, j in todo)} policy-clip pairs in {workers} process(es) ...")
    # every job at once over the workers; each family's row is written as soon as its jobs are in (a run stopped
    # during the evaluations keeps the finished rows)
    results = evaluate_iter([job for *_, jobs in todo for job in jobs], workers)
    for f, row_settings, jobs in todo:
        r = np.array([next(results) for _ in jobs])
        rj, rs = r[: len(jobs) // 2], r[len(jobs) // 2 :]
        rec = recs[f]
        rec["row"] = {"minutes": sum(c.duration for c in fam_clips[f]) / 60, "joint_mean": rj.mean(0).tolist(),
                      "joint_std": rj.std(0).tolist(), "separate_mean": rs.mean(0).tolist(),
                      "separate_std": rs.std(0).tolist(), "ratio": float(rj.mean() / rs.mean())}
        rec["row_settings"] = row_settings
        atomic_write(out / f"sep_{f}" / DONE, json.dumps(rec, indent=2) + "\n")
    rows = {f: rec["row"] for f, rec in recs.items()}
    policies = {"joint": joint_rec, **{f"sep_{f}": {k: v for k, v in rec.items() if k not in ("row", "row_settings")}
                                       for f, rec in recs.items()}}
    return {"iterations": iterations, "num_envs": num_envs, "device": device, "eval_seconds": eval_seconds,
            "ppo_overrides": common["ppo_overrides"], "minutes_per_policy": minutes_per_policy,
            "policies": policies, "families": rows}


def format_table(res: dict) -> str:
    L = myoarm.PAPER_LABELS
    head = (f"{'Dataset':16s} {'min':>5s} | " + " ".join(f"{l:>11s}" for l in L) + " | "
            + " ".join(f"{l:>11s}" for l in L) + " | Ratio")
    lines = [f"{'':22s} | {'Jointly trained policy':^47s} | {'Separately trained policy':^47s} |", head, "-" * len(head)]
    for f, r in res["families"].items():
        cell = lambda m, s: " ".join(f"{a:.3f}({int(round(b * 1000)):d})".rjust(11) for a, b in zip(m, s))  # noqa: E731
        lines.append(f"{f[:16]:16s} {r['minutes']:5.1f} | {cell(r['joint_mean'], r['joint_std'])} | "
                     f"{cell(r['separate_mean'], r['separate_std'])} | {r['ratio']:.2f}({100 / r['ratio']:.1f}%)")
    lines.append("RMSE in rad, mean(std in thousandths) over the family's clips; Ratio = joint / separate.")
    return "\n".join(lines)


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), help="clip families (default: all)")
    ap.add_argument("--iterations", type=int, default=3, help="PPO iterations per policy")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--device", type=torch_device, default="cpu", help="cpu, cuda or cuda:N")
    ap.add_argument("--eval-seconds", type=float, default=2.0, help="evaluate the first seconds of every clip")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--minutes-per-policy", type=float, default=None,
                    help="stop each training after this wall time (checkpoint + export), iterations permitting")
    ap.add_argument("--joint", metavar="POLICY_PT", help="a policy file as play.py --checkpoint takes it (e.g. "
                    "assets/policy/policy.pt) as the jointly trained one, instead of training one on all the families' clips")
    ap.add_argument("--workers", type=int, default=1, help="CPU processes for the evaluations (one clip each)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override configs/ppo.yaml for every policy, e.g. --set algorithm.num_learning_epochs=1")
    ap.add_argument("--out", required=True, help="folder for the policies, table4.json and table4.txt")
    args = ap.parse_args(argv)
    unknown = [f for f in args.families if f not in FAMILIES]
    if unknown:
        raise BadInput(f"unknown family {unknown[0]!r} (known: {', '.join(FAMILIES)})")
    if (args.iterations < 1 or args.num_envs < 1 or args.eval_seconds <= 0
            or args.workers < 1 or (args.minutes_per_policy is not None and args.minutes_per_policy <= 0)):
        raise BadInput("--iterations, --num-envs, --eval-seconds, --workers and --minutes-per-policy must be positive")
    if args.joint is not None:
        load_policy(args.joint)  # play.py's check of a policy file (BadInput), before any training
    overrides = parse_key_values(args.set, "--set")
    ppo_config(overrides)  # a wrong key is bad input before any training
    torch.set_num_threads(1)
    out = Path(args.out)
    res = run(args.families, args.iterations, args.num_envs, args.device, args.eval_seconds, out, args.seed,
              overrides, args.minutes_per_policy, args.workers, args.joint)
    table = format_table(res)
    print(table)
    atomic_write(out / "table4.json", json.dumps(res, indent=2) + "\n")
    atomic_write(out / "table4.txt", table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
