"""Online torque refinement (paper eq. ``opt_all``): the refinement QP, single (proxsuite) and batched (Warp).

``TorqueRefiner`` (one exoskeleton, hw/play) and ``BatchedTorqueRefiner`` (N worlds, sweeps; imported lazily
because it pulls in Warp) share ``RefinerConfig`` (``configs/refiner.yaml``). Torques are wearer side: the
robot-side desired interaction torque is ``robot_side(tau_d) = -tau_d``.
"""

from .prox import RefinerSolution, TorqueRefiner
from .qp import CondensedQP, FullQP, RefinerConfig, repair, robot_side, rollout
from .safe import SafeRefiner

__all__ = [
    "BatchedTorqueRefiner",
    "CondensedQP",
    "FullQP",
    "RefinerConfig",
    "RefinerSolution",
    "SafeRefiner",
    "TorqueRefiner",
    "repair",
    "robot_side",
    "rollout",
]


def __getattr__(name):
    if name == "BatchedTorqueRefiner":
        from .warp_solver import BatchedTorqueRefiner

        return BatchedTorqueRefiner
    raise AttributeError(name)
