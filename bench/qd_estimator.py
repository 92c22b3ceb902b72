"""The q̇_h estimator of the streaming torque reference under IMU noise (``TorqueReference``, configs/pipeline.yaml
``qd_window_s``).

``TorqueReference.update`` gets the wearer's pose q_h at the IMU rate and estimates q̇_h from it: the least-squares
slope over a window (0: the backward difference of two samples). On the device the pose carries the IMU's noise and
its CAN codec's quantum (configs/hw.yaml ``imu``). This bench streams the held-out clips at 200 Hz with
N(0, σ²) pose noise, rounded to that quantum, through every window, and compares each run with the ideal sensor
(no noise, no quantum, backward difference) on the same clip:

* ``tau_err_nm``: RMS of τ_h − τ_h,ideal per coordinate (the policy's loop is chaotic, so any change moves τ_h
  by ~1 N m: the rows at σ = 0 show that floor and the window's lag);
* ``tau_step_nm``: RMS of τ_h's change between IMU samples (roughness);
* ``qd_err_rad_s``: RMS of the estimate against the clip's exact q̇;
* ``tracking_rmse_rad``: the MyoArm's pose against the clip.

    python bench/qd_estimator.py --noise 0 1e-3 3e-3 --windows 0 0.02 0.04 0.08 --out bench/results/qd_estimator.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded


def stream(policy, q_imu: np.ndarray, qd0: np.ndarray, rate: float, window: float, qd_true: np.ndarray) -> dict:
    """``TorqueReference.update`` over the samples q_imu [n, 4] at ``rate`` Hz (started at q_imu[0] with velocity
    qd0); τ_h and the MyoArm pose after every sample, and the q̇_h estimate's RMS error against qd_true [n, 4]."""
    from atp_warp.control.torque_ref import TorqueReference

    tr = TorqueReference(policy, qd_window=window)
    tr.reset(q_imu[0], qd0, 0.0)
    n = len(q_imu)
    tau, q = np.empty((n, 4)), np.empty((n, 4))
    tau[0], q[0] = tr.tau_h, tr.q_h
    qd = np.empty((n - 1, 4))
    for k in range(1, n):
        tau[k], q[k], qd[k - 1] = tr.update(q_imu[k], k / rate), tr.q_h, tr.qd_h
    return {"tau": tau, "q": q, "qd_err": qd - qd_true[1:]}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motions", default="synthetic:heldout")
    ap.add_argument("--seconds", type=float, default=8.0, help="first seconds of every clip")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 1e-3, 3e-3], help="pose noise std [rad]")
    ap.add_argument("--windows", type=float, nargs="+", default=[0.0, 0.02, 0.04, 0.08], help="qd_window_s [s]")
    ap.add_argument("--seeds", type=int, default=2, help="noise draws per clip (σ > 0)")
    ap.add_argument("--imu-rate", type=float, default=200.0, help="Hz (paper: 200)")
    ap.add_argument("--checkpoint", default=None, help="policy (default: the shipped one)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from atp_warp.control.torque_ref import QD_WINDOW_MAX_S

    if (not np.isfinite([args.seconds, args.imu_rate] + args.noise + args.windows).all() or args.seeds < 1
            or args.seconds * args.imu_rate < 1 or args.imu_rate <= 0 or min(args.noise) < 0
            or not 0 <= min(args.windows) <= max(args.windows) <= QD_WINDOW_MAX_S):
        print("error: --seconds (at least one IMU period), --seeds and --imu-rate must be positive and finite; "
              f"--noise >= 0; --windows in [0, {QD_WINDOW_MAX_S}] s", file=sys.stderr)
        return 2
    from tqdm import tqdm

    from atp_warp.config import BadInput
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.hw.hwconfig import imu_quantum_rad
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.policy_io import load_policy

    try:
        clips = resolve_motions(args.motions, fps=args.imu_rate)
        policy = NumpyPolicy(load_policy(args.checkpoint))
    except (BadInput, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    quantum = imu_quantum_rad()
    n_of = {c.name: min(c.num_frames, int(round(args.seconds * args.imu_rate)) + 1) for c in clips}
    runs = [(s, w) for s in args.noise for w in args.windows]
    bar = tqdm(total=len(clips) * (1 + sum(1 if s == 0 else args.seeds for s, _ in runs)), desc="streams")
    t0 = time.perf_counter()
    ideal = {}
    for c in clips:
        n = n_of[c.name]
        ideal[c.name] = stream(policy, c.qpos[:n], c.qvel[0], args.imu_rate, 0.0, c.qvel[:n])
        bar.update()
    rows = []
    for sigma, window in runs:
        acc = {k: [] for k in ("tau_err_nm", "tau_step_nm", "qd_err_rad_s", "tracking_rmse_rad")}
        for ci, c in enumerate(clips):
            n = n_of[c.name]
            for seed in range(1 if sigma == 0 else args.seeds):
                rng = np.random.default_rng([seed, ci])
                q_imu = np.round((c.qpos[:n] + sigma * rng.standard_normal((n, 4))) / quantum) * quantum
                r = stream(policy, q_imu, c.qvel[0], args.imu_rate, window, c.qvel[:n])
                acc["tau_err_nm"].append(np.sqrt(((r["tau"] - ideal[c.name]["tau"]) ** 2).mean(0)))
                acc["tau_step_nm"].append(np.sqrt((np.diff(r["tau"], axis=0) ** 2).mean(0)))
                acc["qd_err_rad_s"].append(np.sqrt((r["qd_err"] ** 2).mean(0)))
                acc["tracking_rmse_rad"].append(np.sqrt(((r["q"] - c.qpos[:n]) ** 2).mean()))
                bar.update()
        rows.append({"noise_rad": sigma, "qd_window_s": window,
                     **{k: np.mean(v, 0).tolist() for k, v in acc.items()}})
    bar.close()
    ideal_tracking = float(np.mean([np.sqrt(((ideal[c.name]["q"] - c.qpos[:n_of[c.name]]) ** 2).mean()) for c in clips]))
    res = {"bench": "qd_estimator", "cpu": cpu_name(), "cpu_count": os.cpu_count(), "motions": args.motions,
           "clips": [c.name for c in clips], "seconds": args.seconds, "imu_rate_hz": args.imu_rate,
           "imu_quantum_rad": quantum, "seeds": args.seeds, "checkpoint": args.checkpoint or "shipped",
           "ideal_tracking_rmse_rad": ideal_tracking, "rows": rows, "wall_s": time.perf_counter() - t0}
    for r in rows:
        print(f"σ {r['noise_rad']:.0e} window {r['qd_window_s']:.3f} s: τ err {np.round(r['tau_err_nm'], 2)} N m, "
              f"τ step {np.round(r['tau_step_nm'], 2)}, q̇ err {np.round(r['qd_err_rad_s'], 3)} rad/s, "
              f"tracking {r['tracking_rmse_rad']:.4f} rad", file=sys.stderr)
    emit(res, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
