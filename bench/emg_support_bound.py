"""How much can carrying part of the arm's weight lower MyoArm-24's summed activation at the EMG study's static
poses? The bound behind the study's support premise (atp_warp.studies.emg.support_premise, a property of the
study's fixed wearer since session 16).

Per static task of configs/emg.yaml, with α the study's assistance fraction:
- ``bound``: the least summed activation Σa, a ∈ [0, 1]²⁴, whose muscles hold the pose still
  (τ0 + A·a = τ_need, the linear programme of bench/muscle_feasibility.py, scipy ``linprog``) without support and
  with α·τ_grav carried through the cuffs (``JointForceMap``, as the premise applies it): no controller that
  holds the pose exactly can lower Σa by more than this;
- ``cmc``: computed muscle control (distill's expert: ω 20 rad/s, static optimisation, the energy metric) holding
  the pose for 3 s, its mean Σa after 1 s, without and with the support (applied every control period);
- per ``--policy``: the premise's numbers (``static_hold``, the holds of ``support_premise``) and the bound at the
  pose the policy really holds (its mean q_h after 1 s, with and without support).

    python bench/emg_support_bound.py --policy assets/policy/policy.pt --out bench/results/emg_support_bound.json
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from _common import emit
from atp_warp.cli import Parser, guarded

SECONDS, SKIP_S = 3.0, 1.0  # CMC's hold, as static_hold's defaults


def least_activation(pose, alpha: float) -> tuple[float, np.ndarray | None]:
    """(min Σa, its a [24]) holding ``pose`` still with ``alpha`` of the gravity load carried through the cuffs
    ((nan, None) where the muscles cannot)."""
    from scipy.optimize import linprog

    from atp_warp.sim import myoarm
    from atp_warp.sim.backends import SingleBackend
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.studies.wearer import JointForceMap
    from atp_warp.tasks.cmc import MuscleLinearisation

    be = SingleBackend()
    G = myoarm.info().G
    be.reset(qpos=G @ np.asarray(pose, float))
    need, t0, A = MuscleLinearisation(be.mjm, G)(be.mjd.qpos, be.mjd.qvel, np.zeros(4))
    carried = G.T @ JointForceMap(be.mjm)(be.mjd, alpha * MyoArmGravity().torque_h(np.asarray(pose, float)))
    r = linprog(np.ones(myoarm.NU), A_eq=A, b_eq=need - carried - t0, bounds=(0.0, 1.0))
    return (float(r.x.sum()), r.x) if r.success else (float("nan"), None)


def cmc_hold(pose, alpha: float) -> float:
    """CMC's mean Σa holding ``pose`` (after SKIP_S of SECONDS) with ``alpha`` of the gravity load carried."""
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.studies.wearer import JointForceMap
    from atp_warp.tasks.cmc import CMC, CMCConfig

    cmc = CMC(CMCConfig(omega=20.0, invert_lag=False, weight="energy"))
    fmap, grav, pose = JointForceMap(cmc.m), MyoArmGravity(), np.asarray(pose, float)
    cmc.reset(pose)
    n, k0 = round(SECONDS / cmc.task.control_dt), round(SKIP_S / cmc.task.control_dt)
    total = []
    for k in range(n):
        cmc.d.qfrc_applied[:] = fmap(cmc.d, alpha * grav.torque_h(cmc.q_h)) if alpha else 0.0
        cmc.control_step(pose, np.zeros(4), np.zeros(4))
        if k >= k0:
            total.append(cmc.d.act.sum())
    return float(np.mean(total))


def _change(none: float, supported: float) -> dict:
    return {"none": none, "supported": supported, "change": supported / none - 1.0}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[], help="a policy to measure (repeatable)")
    ap.add_argument("--out", help="JSON file (default: stdout)")
    a = ap.parse_args(argv)
    from atp_warp.config import load_config
    from atp_warp.studies.emg import assistance_fraction, static_hold, static_tasks

    from atp_warp.tasks.policy_io import load_policy

    for p in a.policy:
        load_policy(p)  # a bad file: one line, exit 2, before any work
    cfg = load_config("emg")
    alpha = assistance_fraction(cfg)
    tasks = {}
    for t in static_tasks(cfg):
        tasks[t.key] = {"pose": list(map(float, t.pose)),
                        "bound": _change(least_activation(t.pose, 0.0)[0], least_activation(t.pose, alpha)[0]),
                        "cmc": _change(cmc_hold(t.pose, 0.0), cmc_hold(t.pose, alpha)), "policies": {}}
    for p in a.policy:
        for k, row in tasks.items():  # support_premise's holds, with the poses they ended at
            (s0, q0), (s1, q1) = static_hold(row["pose"], 0.0, p), static_hold(row["pose"], alpha, p)
            row["policies"][p] = {**_change(s0, s1), "held_pose": {"none": q0.tolist(), "supported": q1.tolist()},
                                  "bound_at_held_pose": _change(least_activation(q0, 0.0)[0],
                                                                least_activation(q1, alpha)[0])}
    emit({"bench": "emg support bound", "alpha": alpha, "tasks": tasks,
          "command": "python bench/emg_support_bound.py " + " ".join(sys.argv[1:])}, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
