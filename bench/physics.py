"""MyoArm-24 physics throughput: single (mujoco C, one core) vs batched (mujoco-warp) vs CPU MuJoCo rollout.

Prints one JSON object (and writes it with --out): steps/s of each path measured in the same run, the batched
path at several world counts, its first-compile time separately, and the device names. The CPU ``rollout``
on all cores of the same machine is the baseline every ratio is computed against.

    python bench/physics.py                       # Warp's default device (CPU here)
    python bench/physics.py --nworld 1024 8192 32768 --steps 200 --device cuda:0
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import mujoco
import numpy as np
from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded


def bench_single(steps: int) -> float:
    from atp_warp.sim.backends import SingleBackend

    s = SingleBackend()
    ctrl = np.random.default_rng(0).uniform(0, 1, (steps, 24))
    t = time.perf_counter()
    for k in range(steps):
        s.mjd.ctrl[:] = ctrl[k]
        mujoco.mj_step(s.mjm, s.mjd)
    return steps / (time.perf_counter() - t)


def bench_rollout(nworld: int, steps: int, nthread: int) -> float:
    from mujoco import rollout

    from atp_warp.sim.myoarm import build_model

    m = build_model()
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    d0 = mujoco.MjData(m)
    state = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d0, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    init = np.tile(state, (nworld, 1))
    ctrl = np.random.default_rng(0).uniform(0, 1, (nworld, steps, m.nu))
    with rollout.Rollout(nthread=nthread) as r:
        r.rollout([m] * nworld, datas, init, ctrl[:, :2], nstep=2)  # warm the pool
        t = time.perf_counter()
        r.rollout([m] * nworld, datas, init, ctrl, nstep=steps)
        return nworld * steps / (time.perf_counter() - t)


def bench_batched(nworld: int, steps: int, device: str | None) -> dict:
    import torch
    import warp as wp

    from atp_warp.sim.backends import BackendConfig, BatchedBackend

    t0 = time.perf_counter()
    b = BatchedBackend(BackendConfig(nworld=nworld, device=device))
    wp.synchronize_device(b.device)
    setup = time.perf_counter() - t0
    b.ctrl.copy_(torch.rand(nworld, 24, device=b.torch_device))
    b.step()
    wp.synchronize_device(b.device)
    t = time.perf_counter()
    for _ in range(steps):
        b.step()
    wp.synchronize_device(b.device)
    dt = time.perf_counter() - t
    return {"nworld": nworld, "steps": steps, "steps_per_s": nworld * steps / dt, "setup_s": setup,
            "graph": b._graph is not None, "finite": bool(torch.isfinite(b.qpos).all())}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nworld", type=int, nargs="+", default=[16, 64], help="batched world counts")
    ap.add_argument("--steps", type=int, default=50, help="physics steps per batched measurement")
    ap.add_argument("--single-steps", type=int, default=2000, help="steps of the single-instance loop")
    ap.add_argument("--rollout-worlds", type=int, default=64, help="worlds of the CPU rollout baseline")
    ap.add_argument("--rollout-steps", type=int, default=100)
    ap.add_argument("--device", default=None, help="Warp device (cpu, cuda:0); default: Warp's default")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.nworld) or args.steps < 1:
        print("error: --nworld and --steps must be positive", file=sys.stderr)
        return 2

    import warp as wp

    wp.config.quiet = True
    wp.init()
    nthread = os.cpu_count() or 1
    # first compile (or kernel-cache load) timed on its own, on the smallest batch
    t0 = time.perf_counter()
    bench_batched(min(args.nworld), 1, args.device)
    first_compile_s = time.perf_counter() - t0
    res = {
        "bench": "physics",
        "model": "MyoArm-24 (nq=15, nu=24)",
        "timestep_s": 0.002,
        "cpu": cpu_name(),
        "cpu_cores": nthread,
        "warp_device": str(wp.get_device(args.device)),
        "warp_device_name": wp.get_device(args.device).name,
        "first_compile_or_cache_load_s": first_compile_s,
        "single_steps_per_s": bench_single(args.single_steps),
        "rollout_steps_per_s": bench_rollout(args.rollout_worlds, args.rollout_steps, nthread),
        "rollout_threads": nthread,
        "batched": [bench_batched(n, args.steps, args.device) for n in args.nworld],
    }
    for b in res["batched"]:
        b["ratio_vs_rollout"] = b["steps_per_s"] / res["rollout_steps_per_s"]
    emit(res, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
