"""Imitation-env throughput against raw mujoco-warp on the same model, in the same run (issue 10.1).

For each world count N: raw ``mujoco_warp.step`` (the backend's captured substeps, no observation or reward),
and the full env step (substeps + observation + reward + resets; the shipped policy's actions by default), both
as physics steps/s; plus the training throughput (policy inference + PPO update) when --train-iters > 0. JSON to
stdout / --out (written after every finished row).

    python bench/env_step.py --device cuda:0 --nworld 1024 8192 32768
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import emit, save
from atp_warp.cli import Parser, guarded


def _sync(device):
    import torch

    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def bench_env(nworld: int, steps: int, device: str, clips, actions: str) -> dict:
    """``actions``: ``random`` excitations (every world leaves its reference within a few steps and resets), or
    the shipped ``policy`` (the reset rate of a trained policy; its inference is outside the timed env step)."""
    import torch

    from atp_warp.sim.backends import BackendConfig, BatchedBackend
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig

    cfg = TaskConfig.from_yaml()
    be = BatchedBackend(BackendConfig(nworld=nworld, nsubsteps=cfg.nsubsteps, device=device))
    task = ImitationTask(be, clips, cfg)
    tdev = be.torch_device
    be.ctrl.copy_(torch.rand(nworld, 24, device=tdev))
    be.step()
    _sync(tdev)
    t = time.perf_counter()
    for _ in range(steps):
        be.step()
    _sync(tdev)
    raw = nworld * cfg.nsubsteps * steps / (time.perf_counter() - t)
    if actions == "policy":
        from atp_warp.tasks.policy_io import load_policy

        act = load_policy(device=str(tdev))  # obs -> raw actions (the task squashes them)
    else:
        acts, counter = torch.rand(steps, nworld, 24, device=tdev), iter(range(10**9))
        act = lambda obs: acts[next(counter) % steps]
    resets = 0
    with torch.inference_mode():
        obs = task.observations()
        for _ in range(3):  # warm-up
            obs = task.step(act(obs))[0]
        _sync(tdev)
        elapsed = 0.0
        for _ in range(steps):
            a = act(obs)
            _sync(tdev)
            t = time.perf_counter()
            obs, _, term, tout, _ = task.step(a)
            _sync(tdev)
            elapsed += time.perf_counter() - t
            resets += int((term | tout).sum())
        bd = breakdown(task, act, obs, tdev)
    env = nworld * cfg.nsubsteps * steps / elapsed
    return {"nworld": nworld, "actions": actions, "raw_physics_steps_per_s": raw, "env_physics_steps_per_s": env,
            "env_control_steps_per_s": env / cfg.nsubsteps, "env_over_raw": env / raw,
            "resets_per_step": resets / steps, "reset_batch": be.reset_batch,
            "graph": be._graph is not None, "reset_captured": be._graph_reset is not None,
            "nan_resets": int(task.nan_resets), "breakdown_ms": bd}


def _ms_per_call(fn, reps: int, device) -> float:
    fn()
    _sync(device)
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    _sync(device)
    return 1e3 * (time.perf_counter() - t) / reps


def breakdown(task, act, obs, device) -> dict:
    """Where an env step's time goes, each piece timed alone in a loop (ms per control step): the captured
    substeps, a whole masked reset of N/64 worlds (``reset_worlds``: the task's ``reset_done``, i.e. the mask copy,
    the RSI kernel and the backend's reset graph; before session 7 the torch staging and RSI draws), that graph
    alone (same mask: its compact branch), the observation, and one
    full ``task.step``; ``reset_step_fraction``: the share of control steps that had any reset."""
    import torch

    be, reps = task.backend, 15
    done = torch.zeros(task.N, dtype=torch.bool, device=device)
    done[: max(1, task.N // 64)] = True  # ~1.5 % of the worlds, the order of the training's reset rate
    resets = []
    state = {"obs": obs}

    def step():
        before = task.episode_length.clone()
        state["obs"] = task.step(act(state["obs"]))[0]
        resets.append((task.episode_length < before + 1).any())

    out = {"substeps": _ms_per_call(be.step, reps, device),
           "reset_worlds": _ms_per_call(lambda: task.reset_done(done), reps, device),
           "reset_graph": _ms_per_call(lambda: be._launch(be._graph_reset, be._masked_reset), reps, device),
           "observation": _ms_per_call(task.observations, reps, device),
           "env_step": _ms_per_call(step, reps, device)}
    out["reset_step_fraction"] = float(torch.stack(resets).float().mean())
    return out


def bench_train(nworld: int, iters: int, device: str, clips, overrides: dict) -> dict:
    from atp_warp.tasks.training import TrainArgs, train

    res = train(TrainArgs(motions=clips, num_envs=nworld, device=device, max_iterations=iters,
                          log_dir=f"/tmp/bench_train_{nworld}", ppo_overrides=overrides, quiet=True))
    h = res["history"][1:] or res["history"]
    sps = sum(r["steps_per_s"] for r in h) / len(h)
    return {"nworld": nworld, "iters": iters, "control_steps_per_s": sps, "overrides": overrides,
            "collect_s": sum(r["collect_s"] for r in h) / len(h), "learn_s": sum(r["learn_s"] for r in h) / len(h)}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nworld", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--steps", type=int, default=20, help="control steps per measurement")
    ap.add_argument("--device", default=None, help="Warp/torch device, e.g. cuda:0 (default: cpu)")
    ap.add_argument("--motions", default="synthetic")
    ap.add_argument("--actions", choices=("random", "policy"), default="policy",
                    help="excitations of the env step: the shipped policy's (a trained policy's reset rate; its "
                         "inference is not timed) or random ones (every world resets within a few steps)")
    ap.add_argument("--train-iters", type=int, default=0, help="also time this many PPO iterations per N")
    ap.add_argument("--train-set", action="append", default=[], metavar="KEY=VALUE", help="PPO overrides")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    import torch
    import warp as wp

    from atp_warp.cli import parse_key_values
    from atp_warp.tasks.motions import resolve_motions

    device = args.device or "cpu"
    clips = resolve_motions(args.motions)
    res = {"bench": "env_step", "device": device,
           "device_name": torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu",
           "warp": wp.config.version, "env": []}
    for n in args.nworld:  # --out holds every finished row, so a run stopped at a time limit keeps them
        res["env"].append(bench_env(n, args.steps, device, clips, args.actions))
        save(res, args.out)
    if args.train_iters:
        over = parse_key_values(args.train_set, "--train-set")
        res["train"] = []
        for n in args.nworld:
            res["train"].append(bench_train(n, args.train_iters, device, clips, over))
            save(res, args.out)
    emit(res, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
