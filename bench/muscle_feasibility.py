"""Can MyoArm-24's muscles follow a clip at all? (issue 10.3's targets, docs/design.md): for every ``--every``-th
frame, the torque the 4 coordinates need to follow the reference exactly, against what the 24 muscles can give.

Needed: τ_need = Gᵀ(M·G·q̈_ref + c(q, q̇) − τ_passive), the generalised force of the inverse dynamics on q_h
(G: the coupling of the 15 joints to the 4 coordinates; Gᵀ removes the equality constraints' forces, which act
along J_eq with J_eq·G = 0). Available: with the clip's pose and velocity, muscle i's force is linear in its
activation, F_i(a) = F0_i + a·(F1_i − F0_i) (mujoco's muscle: gain(L, L̇)·a + bias(L)), so the torques reachable
with a ∈ [0, 1]²⁴ form a box image; a linear programme (scipy ``linprog``) finds the activation closest to τ_need
(least total |residual|, Nm). A frame is infeasible when that residual exceeds ``--tol`` Nm. Joint limits take
no part (library clips stay inside the ranges). With ``--policy``, the frame's tracking error of that policy
(``play.py``'s rollout) is split into feasible and infeasible frames. JSON to stdout / --out.

    python bench/muscle_feasibility.py --motions synthetic:heldout --policy assets/policy/policy.pt --out F
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from _common import emit
from atp_warp.cli import Parser, guarded
from atp_warp.config import repo_relative


class Capacity:
    """Torque needed and the least residual reachable by the muscles at one state of the 4 coordinates."""

    def __init__(self):
        from atp_warp.sim import myoarm
        from atp_warp.sim.backends import SingleBackend
        from atp_warp.tasks.cmc import MuscleLinearisation

        be = SingleBackend()
        self.m, self.d, self.G = be.mjm, be.mjd, myoarm.info().G
        self.lin = MuscleLinearisation(self.m, self.G)

    def need_and_box(self, q, qd, qdd):
        """(τ_need [4], τ0 [4], A [4, 24]): reachable torques are τ0 + A·a, a ∈ [0, 1]²⁴."""
        return self.lin(self.G @ q, self.G @ qd, qdd)

    def residual(self, q, qd, qdd) -> tuple[np.ndarray, np.ndarray]:
        """(|τ0 + A·a* − τ_need| [4] in Nm, a* [24]) at the activation a* of least total |residual|."""
        from scipy.optimize import linprog

        need, t0, A = self.need_and_box(q, qd, qdd)
        n, k = A.shape[1], len(need)
        # variables [a (n), s+ (k), s- (k)]: A a + s+ - s- = need - t0, minimise Σ s
        cost = np.r_[np.zeros(n), np.ones(2 * k)]
        res = linprog(cost, A_eq=np.c_[A, np.eye(k), -np.eye(k)], b_eq=need - t0,
                      bounds=[(0, 1)] * n + [(0, None)] * (2 * k), method="highs")
        if res.status != 0:
            raise RuntimeError(f"linprog: {res.message}")
        return np.abs(res.x[n : n + k] - res.x[n + k :]), res.x[:n]


def clip_feasibility(cap: Capacity, clip, every: int, tol: float, err: np.ndarray | None = None) -> dict:
    """The per-clip numbers of the module docstring; ``err`` [frames, 4]: the policy's |q_h − q_ref| at the clip's
    frames 1.. (play.py's rollout at the control rate, the clip resampled to it)."""
    q, qd = clip.qpos, clip.qvel
    qdd = np.gradient(qd, 1.0 / clip.fps, axis=0)
    frames = np.arange(0, len(q), every)
    r = np.array([cap.residual(q[k], qd[k], qdd[k])[0] for k in frames])
    bad = r.sum(1) > tol
    row = {"frames": int(len(frames)), "infeasible_share": float(bad.mean()),
           "infeasible_share_per_joint": (r > tol).mean(0).tolist(),
           "residual_nm_p99": float(np.quantile(r.sum(1), 0.99)), "residual_nm_max": float(r.sum(1).max())}
    if err is not None:
        e = err[np.clip(frames - 1, 0, len(err) - 1)]
        row["policy_rmse_rad_feasible"] = float(np.sqrt((e[~bad] ** 2).mean(0)).mean()) if (~bad).any() else None
        row["policy_rmse_rad_infeasible"] = float(np.sqrt((e[bad] ** 2).mean(0)).mean()) if bad.any() else None
    return row


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motions", default="synthetic:heldout")
    ap.add_argument("--every", type=int, default=10, help="test every n-th frame of each clip (at the control rate)")
    ap.add_argument("--tol", type=float, default=0.01, help="infeasible: least total residual above this (Nm)")
    ap.add_argument("--policy", default=None, help="also split this policy's tracking error (play.py's rollout)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from atp_warp.config import BadInput
    from atp_warp.tasks.imitation import TaskConfig
    from atp_warp.tasks.motions import resolve_motions

    if args.every < 1 or args.tol <= 0.0:
        raise BadInput("need --every >= 1 and --tol > 0")
    cfg = TaskConfig.from_yaml()
    clips = [c.resample(1.0 / cfg.control_dt) for c in resolve_motions(args.motions)]
    policy = None
    if args.policy is not None:
        from atp_warp.control.torque_ref import NumpyPolicy
        from atp_warp.tasks.playback import track
        from atp_warp.tasks.policy_io import load_policy

        policy = NumpyPolicy(load_policy(args.policy))
    cap, rows = Capacity(), {}
    for c in clips:
        err = None
        if policy is not None:
            s = track(c, policy, task_cfg=cfg)["_series"]
            err = np.abs(s["q_h"] - s["q_ref"])
        rows[c.name] = clip_feasibility(cap, c, args.every, args.tol, err)
        print(f"{c.name:20s} infeasible {rows[c.name]['infeasible_share']:.3f}", file=sys.stderr, flush=True)
    emit({"bench": "muscle_feasibility", "motions": args.motions, "every": args.every, "tol_nm": args.tol,
          "policy": repo_relative(args.policy) if args.policy else None, "clips": rows}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
