"""What a model-based muscle controller reaches on the clips the policy is scored on (issue 10.3): computed muscle
control (``atp_warp.tasks.cmc``, mujoco C, one core) against the learned policy (``play.py``'s CPU rollout), same
clips, same start (the clip's first frame, zero activation), same run.

Per clip and controller: the per-coordinate RMSE and its mean (``play.py``'s numbers), the share of control steps
whose largest coordinate error exceeds ``--lost-rad`` (``lost_share``: where the controller has lost the clip),
the worst 10-s window's largest coordinate RMSE, and ms per control step. CMC knows the model and the clip's acceleration and the policy knows neither, so CMC's row
is what the muscles can follow with a perfect model and no look-ahead; it uses ``--omega`` (rad/s, each value
its own row) as its error bandwidth, in both variants of its step 3: ``cmc_*`` inverts one period's activation
lag, ``static_*`` is static optimisation with the lag left to the feedback. ``--policy-only``: the policy's rows
alone (e.g. a DAgger student's held-out numbers, ``atp_warp.tasks.distill``). JSON to stdout / --out.

    python bench/cmc.py --motions synthetic:heldout --omega 8 20 --out bench/results/cmc_heldout.json
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _common import cpu_name, emit, worst_window
from atp_warp.cli import Parser, guarded
from atp_warp.config import policy_label


def run_cmc(ctl, clip, seconds: float | None, dt: float) -> tuple[np.ndarray, float]:
    """(q_h − q_ref [n, 4] after each control step, seconds per step) of CMC on ``clip`` (at the control rate)."""
    from atp_warp.tasks.cmc import reference_acceleration
    from atp_warp.tasks.playback import rollout

    q, qd, qdd = clip.qpos, clip.qvel, reference_acceleration(clip, dt)
    n = len(q) - 1 if seconds is None else min(len(q) - 1, max(1, int(round(seconds / dt))))
    err = np.empty((n, 4))

    def record(i: int, k: int):
        err[i] = ctl.q_h - q[k + 1]

    t = time.perf_counter()
    rollout(ctl, q, qd, n, step=lambda k: ctl.control_step(q[k], qd[k], qdd[k]), after=record)
    return err, (time.perf_counter() - t) / n


def row(err: np.ndarray, lost_rad: float, s_per_step: float, window: int) -> dict:
    rmse = np.sqrt((err**2).mean(0))
    return {"rmse_rad": rmse.tolist(), "rmse_mean_rad": float(rmse.mean()),
            "lost_share": float((np.abs(err).max(1) > lost_rad).mean()),
            "worst_window_rad": worst_window(err, window), "ms_per_step": 1e3 * s_per_step}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motions", default="synthetic:heldout")
    ap.add_argument("--omega", type=float, nargs="+", default=[20.0], help="CMC error bandwidths ω, rad/s")
    ap.add_argument("--effort", type=float, default=1e-3, help="CMC effort weight ε, Nm²")
    ap.add_argument("--weight", choices=("torque", "energy"), default="torque",
                    help="CMC's residual metric: N m, or the coordinates' kinetic-energy metric rᵀ M_r⁻¹ r")
    ap.add_argument("--policy", default=None, help="the learned policy to compare (default: the shipped one)")
    ap.add_argument("--policy-only", action="store_true", help="only the policy's rows (no CMC)")
    ap.add_argument("--seconds", type=float, default=None, help="only the first S seconds of each clip")
    ap.add_argument("--lost-rad", type=float, default=0.2, help="lost: largest coordinate error above this")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from atp_warp.config import BadInput
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.tasks.cmc import CMC, CMCConfig
    from atp_warp.tasks.imitation import TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.playback import track
    from atp_warp.tasks.policy_io import load_policy

    finite = np.isfinite([*args.omega, args.effort, args.lost_rad, 1.0 if args.seconds is None else args.seconds])
    if (not finite.all() or min(args.omega) <= 0.0 or args.effort < 0.0 or args.lost_rad <= 0.0
            or (args.seconds is not None and args.seconds <= 0.0)):
        raise BadInput("need finite --omega > 0, --effort >= 0, --lost-rad > 0 and --seconds > 0")
    cfg = TaskConfig.from_yaml()
    clips = [c.resample(1.0 / cfg.control_dt) for c in resolve_motions(args.motions)]
    policy = NumpyPolicy(load_policy(args.policy))
    omegas = [] if args.policy_only else args.omega
    ctls = {f"{name}_omega{w:g}": CMC(CMCConfig(omega=w, effort=args.effort, invert_lag=inv,
                                                            weight=args.weight), cfg)
            for w in omegas for name, inv in (("cmc", True), ("static", False))}
    rows, window = {}, int(round(10.0 / cfg.control_dt))
    for c in clips:
        r = track(c, policy, seconds=args.seconds, task_cfg=cfg)
        s = r["_series"]  # per step: the control loop's own time (track's realtime factor), no set-up
        out = {"policy": row(s["q_h"] - s["q_ref"], args.lost_rad, cfg.control_dt / r["realtime_factor"], window)}
        for name, ctl in ctls.items():
            err, sps = run_cmc(ctl, c, args.seconds, cfg.control_dt)
            out[name] = row(err, args.lost_rad, sps, window)
        rows[c.name] = out
        print(f"{c.name:18s} " + "  ".join(f"{k} {v['rmse_mean_rad']:.4f}" for k, v in out.items()),
              file=sys.stderr, flush=True)
    mean = {k: float(np.mean([r[k]["rmse_mean_rad"] for r in rows.values()])) for k in next(iter(rows.values()))}
    emit({"bench": "cmc", "motions": args.motions, "seconds": args.seconds, "effort": args.effort, "weight": args.weight,
          "lost_rad": args.lost_rad, "policy": policy_label(args.policy), "cpu": cpu_name(),
          "rmse_mean_over_clips_rad": mean, "clips": rows}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
