"""Recovery from large tracking errors (issue 10.3's dominant failure, docs/design.md): the deterministic policy
started off the reference, as a perturbed reference-state initialisation would, and played for ``--horizon`` s.

For every clip, ``--starts`` start frames evenly spaced over the clip and every offset δ of ``--offsets`` (rad),
the arm starts at q_h = clamp(q_h,ref(t0) + δ·e_joint, range of q_h) with the reference's velocity, zero
activation (mujoco C, one core, as ``play.py``); δ = 0 is the on-reference baseline of the same starts. Per offset:
``recovered`` (share of trials whose |error| of ``--joint`` stays below ``--tol`` over the last second),
``t_recover_s_median`` (median time until that error first falls below ``--tol``; trials that never do count as
infinite, and the median is None when they are more than half), ``err_end_rad_median``, the mean-over-joints
RMSE of the horizon, and the offsets after clamping (``offset_rad_median``, ``clamped_share``: where the
reference is within δ of the joint's bound, the trial starts on the bound; ``recovered_clamped`` and
``recovered_unclamped`` split ``recovered`` by that). Training terminates an episode at
``terminate_err_rad`` (configs/task.yaml, 0.5 rad), so offsets beyond it are states the policy never trained in.
JSON to stdout / --out.

    python bench/recovery.py --policy assets/policy/policy.pt --motions synthetic:heldout --out F
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded
from atp_warp.config import policy_label


def trial(tr, q_ref, qd_ref, k0: int, delta: float, j: int, n: int, range_h) -> tuple[np.ndarray, float]:
    """(|q_h - q_ref| [n, 4] after each of n control steps, the offset on coordinate ``j`` after clamping) of one
    start at frame k0 with offset ``delta`` on coordinate ``j``."""
    q0 = q_ref[k0].copy()
    q0[j] += delta
    q0 = np.clip(q0, range_h[:, 0], range_h[:, 1])
    from atp_warp.tasks.playback import rollout

    err = np.empty((n, 4))

    def record(i: int, k: int):
        err[i] = np.abs(tr.q_h - q_ref[k + 1])

    if rollout(tr, q_ref, qd_ref, n, k0, q0, after=record) < n:
        raise ValueError(f"start frame {k0} + {n} steps runs past the clip ({len(q_ref)} frames)")
    return err, float(q0[j] - q_ref[k0, j])


def summarize(errs: list[np.ndarray], delta: float, starts: list[float], j: int, tol: float, tail: int,
              dt: float) -> dict:
    """The per-offset numbers of the module docstring from the trials' error series and their offsets after
    clamping (``starts``); ``t_recover_s_median`` is None when more than half the trials never recover."""
    ej = np.array([e[:, j] for e in errs])  # [trials, n]; row k: after control step k + 1
    below = ej < tol
    first = np.where(below.any(1), (below.argmax(1) + 1) * dt, np.inf)
    t_med = float(np.median(first))
    ok = ej[:, -tail:].max(1) < tol
    clamped = np.abs(np.asarray(starts) - delta) > 1e-9
    return {"trials": len(errs), "recovered": float(np.mean(ok)),
            "recovered_clamped": float(np.mean(ok[clamped])) if clamped.any() else None,
            "recovered_unclamped": float(np.mean(ok[~clamped])) if (~clamped).any() else None,
            "t_recover_s_median": t_med if np.isfinite(t_med) else None,
            "err_end_rad_median": float(np.median(ej[:, -1])),
            "rmse_mean_rad": float(np.mean([np.sqrt((e**2).mean(0)).mean() for e in errs])),
            "offset_rad_median": float(np.median(starts)),
            "clamped_share": float(np.mean(clamped))}


def check(joint: str, starts: int, horizon: float, tol: float) -> int:
    """The index of ``joint`` among the 4 coordinates; BadInput for a bad joint, start count, horizon or tol."""
    from atp_warp.config import BadInput
    from atp_warp.sim import myoarm

    if joint not in myoarm.INDEPENDENT:
        raise BadInput(f"--joint {joint!r}: not one of {', '.join(myoarm.INDEPENDENT)}")
    if starts < 1 or horizon <= 1.0 or tol <= 0.0:
        raise BadInput("need --starts >= 1, --horizon > 1 s (its last second is scored) and --tol > 0")
    return myoarm.INDEPENDENT.index(joint)


def too_short(clip, horizon: float, dt: float) -> bool:
    """Whether ``clip`` at the control rate has no start frame with ``horizon`` seconds after it."""
    return len(clip.resample(1.0 / dt).qpos) <= int(round(horizon / dt)) + 1


def clip_trials(tr, clip, deltas: list[float], j: int, starts: int, horizon: float) -> dict:
    """{δ: ([error series of each start], [offset after clamping of each start])} of one clip."""
    from atp_warp.config import BadInput
    from atp_warp.sim import myoarm

    dt = tr.cfg.control_dt
    r = clip.resample(1.0 / dt)
    n = int(round(horizon / dt))
    if too_short(clip, horizon, dt):
        raise BadInput(f"{clip.name}: shorter than --horizon {horizon} s")
    out = {d: ([], []) for d in deltas}
    for k0 in np.linspace(0, len(r.qpos) - n - 2, starts).astype(int):
        for d in deltas:
            e, d_eff = trial(tr, r.qpos, r.qvel, int(k0), d, j, n, myoarm.info().range_h)
            out[d][0].append(e)
            out[d][1].append(d_eff)
    return out


def merge(per_clip: list[dict], deltas: list[float], j: int, tol: float, dt: float) -> dict:
    """``by_offset`` of the module docstring over every clip's :func:`clip_trials`."""
    tail = int(round(1.0 / dt))
    return {f"{d:+.2f}": summarize([e for c in per_clip for e in c[d][0]], d, [x for c in per_clip for x in c[d][1]],
                                   j, tol, tail, dt) for d in deltas}


def run(policy: str | None, motions: str, offsets: list[float], joint: str, starts: int, horizon: float,
        tol: float) -> dict:
    from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
    from atp_warp.tasks.imitation import TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.policy_io import load_policy

    j = check(joint, starts, horizon, tol)
    cfg = TaskConfig.from_yaml()
    tr = TorqueReference(NumpyPolicy(load_policy(policy)), cfg)
    tail = int(round(1.0 / cfg.control_dt))
    deltas = [0.0] + [d for d in offsets if d != 0.0]
    clips, per_clip = resolve_motions(motions), []
    for c in clips:
        per_clip.append(clip_trials(tr, c, deltas, j, starts, horizon))
        errs = per_clip[-1][deltas[-1]][0]
        print(f"{c.name:20s} recovered at δ={deltas[-1]:+.2f}: "
              f"{np.mean([e[-tail:, j].max() < tol for e in errs]):.2f}", file=sys.stderr, flush=True)
    return {"policy": policy_label(policy), "motions": motions, "clips": [c.name for c in clips],
            "joint": joint, "starts_per_clip": starts, "horizon_s": horizon, "tol_rad": tol,
            "terminate_err_rad": cfg.terminate_err_rad, "cpu": cpu_name(),
            "by_offset": merge(per_clip, deltas, j, tol, cfg.control_dt)}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=None, help="policy file (default: the shipped one)")
    ap.add_argument("--motions", default="synthetic:heldout")
    ap.add_argument("--offsets", default="-1.0,-0.45,0.45,1.0", help="start offsets δ in rad, comma-separated")
    ap.add_argument("--joint", default="elbow_flexion", help="the coordinate that starts off the reference")
    ap.add_argument("--starts", type=int, default=6, help="start frames per clip, evenly spaced")
    ap.add_argument("--horizon", type=float, default=4.0, help="seconds played from each start")
    ap.add_argument("--tol", type=float, default=0.2, help="recovered: |error| below this (rad)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from atp_warp.config import BadInput

    try:
        offsets = [float(s) for s in args.offsets.split(",") if s.strip()]
    except ValueError:
        raise BadInput(f"--offsets {args.offsets!r}: not comma-separated numbers") from None
    if not all(np.isfinite(offsets)) or len(set(offsets)) != len(offsets):
        raise BadInput(f"--offsets {args.offsets!r}: need finite numbers, each once")
    emit({"bench": "recovery", **run(args.policy, args.motions, offsets, args.joint, args.starts, args.horizon,
                                    args.tol)}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
