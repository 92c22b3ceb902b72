"""Streaming anatomical torque reference on one CPU core (issue 3.5): real-time factor of ``TorqueReference``
fed q_h at the IMU rate, against the physics alone (the same 5 mujoco steps per control period, no policy,
no observation) measured in the same run.

    python bench/torque_ref.py --motion synthetic/free_motion_00 --seconds 60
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


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motion", default="synthetic/free_motion_00")
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated seconds to stream")
    ap.add_argument("--imu-rate", type=float, default=200.0, help="measurement rate in Hz (paper: 200)")
    ap.add_argument("--checkpoint", default=None, help="policy (default: the shipped one)")
    ap.add_argument("--qd-window", type=float, default=None,
                    help="q̇_h window [s] (default configs/pipeline.yaml qd_window_s; the hardware: 0.04)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.imu_rate <= 0:
        print("error: --seconds and --imu-rate must be positive", file=sys.stderr)
        return 2
    from atp_warp.config import BadInput
    from atp_warp.control.torque_ref import qd_window_s

    try:
        window = qd_window_s(args.qd_window)
    except BadInput as e:
        print(f"error: --qd-window: {e}", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)
    from atp_warp.control.torque_ref import TorqueReference
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.policy_io import load_policy

    clip = resolve_motions(args.motion)[0].resample(args.imu_rate)
    n = min(clip.num_frames, int(args.seconds * args.imu_rate) + 1)
    tr = TorqueReference(load_policy(args.checkpoint), qd_window=window)
    tr.update(clip.qpos[0], 0.0)
    t0 = time.perf_counter()
    for k in range(1, n):
        tr.update(clip.qpos[k], k / args.imu_rate)
    wall = time.perf_counter() - t0
    sim_s = (n - 1) / args.imu_rate
    # the physics alone for the same simulated time
    m, d = tr.sim.mjm, mujoco.MjData(tr.sim.mjm)
    steps = int(round(sim_s / m.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    wall_phys = time.perf_counter() - t0
    res = {"bench": "torque_ref", "cpu": cpu_name(), "cpu_count": os.cpu_count(), "motion": args.motion,
           "imu_rate_hz": args.imu_rate, "qd_window_s": window, "control_dt_s": tr.cfg.control_dt, "sim_seconds": sim_s,
           "realtime_factor": sim_s / wall, "us_per_imu_update": 1e6 * wall / (n - 1),
           "physics_only_realtime_factor": sim_s / wall_phys, "ratio_vs_physics_only": wall_phys / wall,
           "tau_h_finite": bool(np.isfinite(tr.tau_h).all())}
    emit(res, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
