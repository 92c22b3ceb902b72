"""Launches per control step of the imitation env on the mujoco-warp backend: torch ops (counted at the dispatcher,
views and allocations left out) and Warp launches, the backend's captured pieces (the substeps, the masked reset)
counted as one launch each, as they are on CUDA. A count, not a time, so it is the same on any machine: the
GPU-side overhead of an env step at small world counts is roughly one short kernel per launch (issue 10.1's
env / raw ratio at 1 024 worlds, docs/benchmarks.md). Also counted: ``wp.from_torch`` wrappers per step (host
work), with the host time of one wrapper timed in the same run (``from_torch_host_us``). JSON to stdout / --out.

    python bench/env_ops.py --steps 20
"""

from __future__ import annotations

import argparse
import sys

from _common import emit
from atp_warp.cli import Parser, guarded


def count(steps: int, nworld: int, task_set: dict) -> dict:
    import torch
    import warp as wp
    from atp_warp.sim.backends import BackendConfig, BatchedBackend
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.opcount import TorchOpCounter
    from atp_warp.tasks.vecenv import MyoArmVecEnv

    cfg = TaskConfig.from_yaml(**task_set)
    b = BatchedBackend(BackendConfig(nworld=nworld, nsubsteps=cfg.nsubsteps, device="cpu"))
    env = MyoArmVecEnv(ImitationTask(b, resolve_motions("synthetic:train"), cfg, seed=0))
    n, inside = {"launches": 0, "wrappers": 0}, {"depth": 0}
    launch, backend_launch, from_torch = wp.launch, b._launch, wp.from_torch

    def counted_from_torch(*a, **k):  # host-side work per step: one Warp array wrapper per call
        n["wrappers"] += 1
        return from_torch(*a, **k)

    def counted_launch(*a, **k):
        n["launches"] += inside["depth"] == 0
        return launch(*a, **k)

    def counted_backend_launch(graph, fn):  # one captured graph on CUDA: one launch
        n["launches"] += 1
        inside["depth"] += 1
        try:
            return backend_launch(graph, fn)
        finally:
            inside["depth"] -= 1

    gen = torch.Generator().manual_seed(0)
    wp.launch, b._launch, wp.from_torch = counted_launch, counted_backend_launch, counted_from_torch
    try:
        for _ in range(3):
            env.step(torch.rand(nworld, 24, generator=gen) * 0.2 - 0.1)
        ops, n["launches"], n["wrappers"] = TorchOpCounter(), 0, 0
        with ops:
            for _ in range(steps):
                env.step(torch.zeros(nworld, 24))
    finally:
        wp.launch, wp.from_torch = launch, from_torch
    return {"torch_ops_per_step": ops.total / steps, "warp_launches_per_step": n["launches"] / steps,
            "from_torch_wrappers_per_step": n["wrappers"] / steps,
            "torch_ops": {k: v / steps for k, v in sorted(ops.ops.items(), key=lambda kv: -kv[1])}}


def wrapper_cost_us(nworld: int, calls: int = 2000, rounds: int = 5) -> float:
    """Host time of one ``wp.from_torch`` of a [nworld] int64 tensor (µs, median of ``rounds``): what each
    wrapper per step costs the host, the one timed figure here (machine-dependent, unlike the counts)."""
    import time

    import torch
    import warp as wp

    wp.init()
    t = torch.zeros(nworld, dtype=torch.long)
    res = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(calls):
            wp.from_torch(t)
        res.append((time.perf_counter() - t0) / calls * 1e6)
    return sorted(res)[rounds // 2]


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--nworld", type=int, default=8)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    train_like = {"rsi_noise_rad": 0.1, "rsi_clip_weight": "duration"}  # the next training's RSI settings
    emit({"bench": "env_ops", "steps": args.steps, "nworld": args.nworld,
          "default_task": count(args.steps, args.nworld, {}),
          "rsi_noise_and_duration_weights": count(args.steps, args.nworld, train_like),
          "from_torch_host_us": wrapper_cost_us(args.nworld)}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
