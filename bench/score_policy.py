"""Score a candidate muscle-controller policy the way issue 10.3 decides what ships, against a baseline scored in
the same run (default: the shipped policy).

Per policy, every clip of ``--motions`` is played by ``play.py``'s CPU rollout (``playback.track``: mujoco C, one
core, deterministic, the clip's first frame, no resets), the clips spread over ``--workers`` processes:
per-clip RMSE, their mean (``heldout_mean_rad``), and on ``--long`` (the 5-minute free-motion clip) its RMSE, the
worst ``--window`` s window (largest per-coordinate RMSE over consecutive windows, ``worst_window_rad``), the peak
|τ_h| and its 99.9th percentile (of the largest coordinate's |τ_h| per step). With ``--recovery``, the elbow offsets
of ``bench/recovery.py`` (its defaults) too, one clip per process.

``ship`` is true when the candidate beats the baseline on the held-out mean, is no worse on the long clip's RMSE
and its worst window (a lost episode inside the long clip shows there, not in the mean), and its torque reference
on the long clip stays within TAU_BOUNDS of the baseline's: peak |τ_h| at most 2 ×, the 99.9th percentile at most
1.5 × (a torque reference that much larger on the same motion is a different distribution from the one the
anomaly model and the intention predictor were calibrated on; the refiner's τ bounds would clip it, not follow
it), and the EMG study's result stands with it (``emg_atp``: ``atp_warp.studies.emg.primary_changes``, the
study's ATP condition against no exo on every task, one task per process; ``drops_kept``: every primary muscle
the baseline's ATP lowers by more than 2 %, the candidate's lowers by more than 2 % too; a partial study, e.g.
``--emg-tasks task1``, decides nothing, so ``ship`` is false), and the anomaly score's guidance still lowers the
refined torque in the collision scenario (fig:anom_coli, ``collision``: ``scenario_collision`` with the candidate
as the τ_h source and the shipped anomaly model; guided / unguided ‖τ_d‖ on the same motion below
GUIDANCE_MAX_RATIO, the bound of tests/test_scenarios_anomaly.py; student H passed everything else and failed
this once swapped in, docs/design.md; a candidate that fails it with the shipped model may pass with a model
retrained on its own loop, which this does not try; the per-joint |τ_d| and the obstacle joint's ratio are
recorded, not rated, docs/anomaly.md "Collision"), and that it still biases τ_d away from the singularity
(fig:anom_sing, ``singularity``: mean guided − unguided τ_d along the conditioning gradient above
SINGULARITY_MIN_BIAS, as the test asks). The study's wearer is its fixed human model
(configs/emg.yaml ``wearer_policy``), so the study rates each policy as the pipeline's torque source only; the
ideal-support premise is a property of that wearer (tests/test_emg.py), not of the candidate, and is not scored.
JSON to stdout / --out; a one-line summary per policy on stderr.

    python bench/score_policy.py --policy runs/muscle/model_latest.pt --workers 16 --recovery --out F
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from _common import cpu_name, emit, worst_window
from atp_warp.cli import Parser, guarded

RECOVERY_OFFSETS = (-1.0, -0.45, 0.45, 1.0)  # bench/recovery.py's defaults, on the elbow
RECOVERY = dict(joint="elbow_flexion", starts=6, horizon=4.0, tol=0.2)
TAU_BOUNDS = {"peak_tau_h_nm": 2.0, "p999_tau_h_nm": 1.5}  # the long clip's candidate / baseline torque ratios for `ship`


def _play(job: tuple) -> dict:
    """One clip with one policy: (policy path or None, clip, window steps, seconds or None) -> its numbers."""
    policy_path, clip, n_window, seconds = job
    import torch

    torch.set_num_threads(1)
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.tasks.playback import track
    from atp_warp.tasks.policy_io import load_policy

    r = track(clip, NumpyPolicy(load_policy(policy_path)), seconds=seconds)
    s = r["_series"]
    tau = np.abs(s["tau_h"]).max(axis=1)  # the largest coordinate's |τ_h| per step
    return {"motion": r["motion"], "rmse_rad": r["rmse_rad"], "rmse_mean_rad": r["rmse_mean_rad"],
            "worst_window_rad": worst_window(s["q_h"] - s["q_ref"], n_window),
            "peak_tau_h_nm": float(tau.max()), "p999_tau_h_nm": float(np.percentile(tau, 99.9))}


def _study(job: tuple) -> dict:
    """The EMG study's ATP result on one task with one policy: (policy path or None, task key) -> {task: {group: Δ%}}."""
    policy_path, task = job
    from atp_warp.studies.emg import primary_changes

    return primary_changes(policy_path, [task])


ANOMALY_KEYS = {"collision": ("drop_ratio_same_motion", "mean_tau_d_norm_guided_nm",
                               "mean_tau_d_norm_unguided_same_motion_nm", "peak_s",
                               "drop_ratio_obstacle_joint_same_motion", "mean_abs_tau_d_guided_nm",
                               "mean_abs_tau_d_unguided_same_motion_nm"),
                "singularity": ("mean_bias_along_conditioning_gradient_same_motion", "time_in_region_s",
                                "mean_s_in_region", "mean_s_outside")}


def _anomaly(job: tuple) -> dict:
    """fig:anom_coli or fig:anom_sing with one policy as the pipeline's τ_h source and the shipped anomaly model
    (``atp_warp.control.scenarios``): (scenario, policy path) -> its guidance numbers (ANOMALY_KEYS)."""
    name, policy_path = job
    import torch

    torch.set_num_threads(1)
    from atp_warp.config import load_config
    from atp_warp.control import scenarios as S

    cfg = {**load_config("pipeline"), "source": "policy"}  # the candidate is the τ_h source whatever the config says
    run, seconds = ((S.scenario_collision, S.COLLISION_SECONDS) if name == "collision"
                    else (S.scenario_singularity, S.SINGULARITY_SECONDS))
    res, _ = run(cfg, seconds, policy_path=policy_path)
    return {k: res[k] for k in ANOMALY_KEYS[name]}


def _recover(job: tuple) -> dict:
    """The recovery bench's trials of one clip with one policy: (policy path or None, clip, offsets, settings)."""
    policy_path, clip, offsets, rs = job
    import torch

    torch.set_num_threads(1)
    import recovery
    from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
    from atp_warp.tasks.policy_io import load_policy

    tr = TorqueReference(NumpyPolicy(load_policy(policy_path)))
    j = recovery.check(rs["joint"], rs["starts"], rs["horizon"], rs["tol"])
    return recovery.clip_trials(tr, clip, [0.0, *offsets], j, rs["starts"], rs["horizon"])


def score(policies: dict, clips: list, long_name: str, window_s: float, with_recovery: bool, workers: int,
          seconds: float | None = None, offsets=RECOVERY_OFFSETS, rs: dict | None = None,
          emg_tasks: list[str] | None = None) -> dict:
    """{label: numbers} for every policy of ``policies`` ({label: path or None}) on ``clips``; ``offsets`` and
    ``rs`` (joint, starts, horizon, tol) are the recovery trials' settings; ``emg_tasks`` the EMG study's tasks
    (default: all of configs/emg.yaml)."""
    import recovery
    from atp_warp.config import file_sha256, load_config, policy_label
    from atp_warp.sim import myoarm
    from atp_warp.studies.emg import task_keys
    from atp_warp.tasks.policy_io import SHIPPED_POLICY
    from atp_warp.tasks.imitation import TaskConfig

    rs = rs or RECOVERY
    dt = TaskConfig.from_yaml().control_dt
    keys = emg_tasks or task_keys(load_config("emg"))
    study = [(lab, (path, k)) for lab, path in policies.items() for k in keys]
    n_window = max(1, int(round(window_s / dt)))
    plays = [(lab, (path, c, n_window, seconds)) for lab, path in policies.items() for c in clips]
    recs = ([(lab, (path, c, tuple(offsets), rs)) for lab, path in policies.items() for c in clips]
            if with_recovery else [])
    with ProcessPoolExecutor(workers) as pool:
        # the longest jobs first, so that the long clip does not start last
        play_f = [(lab, pool.submit(_play, job)) for lab, job in sorted(plays, key=lambda x: -len(x[1][1].qpos))]
        study_f = [(lab, pool.submit(_study, job)) for lab, job in study]  # ~1 min each: before the short jobs
        rec_f = [(lab, pool.submit(_recover, job)) for lab, job in recs]
        anom_f = [(lab, name, pool.submit(_anomaly, (name, path))) for lab, path in policies.items()
                  for name in ANOMALY_KEYS]
        played = [(lab, f.result()) for lab, f in play_f]
        recovered = [(lab, f.result()) for lab, f in rec_f]
        studied = [(lab, f.result()) for lab, f in study_f]
        anomaly = [(lab, name, f.result()) for lab, name, f in anom_f]
    out = {}
    order = [c.name for c in clips]
    for lab, path in policies.items():
        rows = sorted((r for l, r in played if l == lab), key=lambda r: order.index(r["motion"]))
        long_row = next((r for r in rows if r["motion"] == long_name), None)
        res = {"policy": policy_label(path), "policy_sha256": file_sha256(path or SHIPPED_POLICY),
               "clips": rows,
               "heldout_mean_rad": float(np.mean([r["rmse_mean_rad"] for r in rows])),
               "short_mean_rad": (float(np.mean(short)) if (short := [r["rmse_mean_rad"] for r in rows
                                                                      if r["motion"] != long_name]) else None),
               "long": long_row, **{name: r for l, name, r in anomaly if l == lab},
               "emg_atp": {t: v for l, r in studied if l == lab for t, v in r.items()}}
        if with_recovery:
            per_clip = [r for l, r in recovered if l == lab]
            j = myoarm.INDEPENDENT.index(rs["joint"])
            by = recovery.merge(per_clip, [0.0, *offsets], j, rs["tol"], dt)
            res["recovered"] = {k: v["recovered"] for k, v in by.items()}
        out[lab] = res
    return out


def verdict(cand: dict, base: dict) -> dict:
    """``ship`` and the comparisons it is made of (module docstring). A comparison whose numbers are missing (e.g.
    a row written before that number existed) is None, and ``ship`` is true only where every one is true."""
    from atp_warp.config import load_config
    from atp_warp.control.scenarios import GUIDANCE_MAX_RATIO, SINGULARITY_MIN_BIAS
    from atp_warp.studies.emg import drops_kept, task_keys

    hc, hb = cand.get("heldout_mean_rad"), base.get("heldout_mean_rad")
    checks = {"heldout_mean_better": None if hc is None or hb is None else bool(hc < hb)}
    c, b = cand.get("long") or {}, base.get("long") or {}

    def compare(key: str, ratio: float = 1.0):
        return None if c.get(key) is None or b.get(key) is None else bool(c[key] <= ratio * b[key])

    checks["long_rmse_no_worse"] = compare("rmse_mean_rad")
    checks["long_worst_window_no_worse"] = compare("worst_window_rad")
    for key, ratio in TAU_BOUNDS.items():
        checks[f"long_{key.removesuffix('_nm')}_within_{ratio:g}x"] = compare(key, ratio)
    checks["emg_atp_drops_kept"] = (drops_kept(cand["emg_atp"], base["emg_atp"], task_keys(load_config("emg")))
                                    if cand.get("emg_atp") and base.get("emg_atp") else None)
    r = (cand.get("collision") or {}).get("drop_ratio_same_motion")
    checks["collision_guidance_lowers_tau_d"] = None if r is None else bool(r < GUIDANCE_MAX_RATIO)
    b = (cand.get("singularity") or {}).get("mean_bias_along_conditioning_gradient_same_motion")
    checks["singularity_guidance_biases_away"] = None if b is None else bool(b > SINGULARITY_MIN_BIAS)
    return {"ship": all(v is True for v in checks.values()), **checks}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, help="candidate: policy.pt (TorchScript) or a train.py model_*.pt")
    ap.add_argument("--baseline", default="shipped", help="policy to compare with ('shipped', a file, or 'none')")
    ap.add_argument("--motions", default="synthetic:heldout")
    ap.add_argument("--long", default="free_motion_00", help="the long clip whose worst window is scored")
    ap.add_argument("--window", type=float, default=10.0, help="window of the worst-window score, s")
    ap.add_argument("--recovery", action="store_true", help="also the elbow recovery rows of bench/recovery.py")
    ap.add_argument("--seconds", type=float, default=None, help="play only the first S seconds of each clip (not the recovery trials)")
    ap.add_argument("--workers", type=int, default=2, help="processes (one clip at a time each)")
    ap.add_argument("--emg-tasks", default=None, help="comma-separated EMG study tasks (default: all; with a "
                                                      "subset the study decides nothing and ship is false)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from atp_warp.config import BadInput
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.policy_io import load_policy

    if (args.workers < 1 or not (np.isfinite(args.window) and args.window > 0)
            or (args.seconds is not None and not (np.isfinite(args.seconds) and args.seconds > 0))):
        raise BadInput("need --workers >= 1, a finite --window > 0 and --seconds > 0")
    policies = {"candidate": args.policy}
    if args.baseline != "none":
        policies["baseline"] = None if args.baseline == "shipped" else args.baseline
    for p in policies.values():
        load_policy(p)  # a bad file is one line and exit 2 here, before any process starts
    clips = resolve_motions(args.motions)
    if args.long not in [c.name for c in clips]:
        raise BadInput(f"--long {args.long!r}: not a clip of --motions {args.motions!r} (its worst window decides 'ship')")
    if args.recovery:
        import recovery
        from atp_warp.tasks.imitation import TaskConfig

        recovery.check(**RECOVERY)
        dt = TaskConfig.from_yaml().control_dt
        short = [c.name for c in clips if recovery.too_short(c, RECOVERY["horizon"], dt)]
        if short:
            raise BadInput(f"--recovery: {', '.join(short)} shorter than the recovery horizon {RECOVERY['horizon']} s")
    from atp_warp.config import file_sha256, load_config, repo_relative
    from atp_warp.studies.emg import select_tasks, wearer_policy

    emg_tasks = select_tasks(load_config("emg"), args.emg_tasks, "--emg-tasks")
    wearer = wearer_policy(load_config("emg"))
    load_policy(wearer)  # the study's wearer: checked before any process starts, like the policies
    res = score(policies, clips, args.long, args.window, args.recovery, args.workers, args.seconds,
                emg_tasks=emg_tasks)
    for lab, r in res.items():
        lr = r["long"] or {}
        short = "—" if r["short_mean_rad"] is None else f"{r['short_mean_rad']:.4f}"
        print(f"{lab:10s} held-out mean {r['heldout_mean_rad']:.4f} (short {short}) "
              f"{args.long} {lr.get('rmse_mean_rad', float('nan')):.4f} worst {args.window:g}-s window "
              f"{lr.get('worst_window_rad', float('nan')):.3f} peak τ_h {lr.get('peak_tau_h_nm', float('nan')):.1f} N m "
              f"(99.9 % {lr.get('p999_tau_h_nm', float('nan')):.1f})"
              + f" collision guided/unguided ‖τ_d‖ {r['collision']['drop_ratio_same_motion'] or float('nan'):.3f}"
              + " singularity bias "
              + f"{r['singularity']['mean_bias_along_conditioning_gradient_same_motion'] or float('nan'):.2f} N m"
              + " ATP Δ% " + ", ".join(f"{t} {g} {'n/a' if v is None else f'{v:+.0f}'}"
                                      for t, gs in r["emg_atp"].items() for g, v in gs.items())
              + (f" recovered {r['recovered']}" if "recovered" in r else ""), file=sys.stderr, flush=True)
    result = {"bench": "score_policy", "motions": args.motions, "seconds": args.seconds, "long": args.long,
              "window_s": args.window, "emg_tasks": emg_tasks,
              "emg_wearer_policy": repo_relative(wearer), "emg_wearer_policy_sha256": file_sha256(wearer),
              "cpu": cpu_name(), "workers": args.workers, **res}
    if "baseline" in res:
        result["verdict"] = verdict(res["candidate"], res["baseline"])
        print(f"ship: {result['verdict']['ship']}", file=sys.stderr)
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
