"""The paper's cable-driven 5-DoF exoskeleton: description + parameters, dynamics, kinematic map to MyoArm.

* :mod:`.model`          ``assets/exo5.xml`` + ``configs/exo.yaml`` → :class:`ExoParams` (validated)
* :mod:`.dynamics`       single instance (numpy float64): M, C, g, RNEA, eqs. (jointsys)/(seasys), step, energy
* :mod:`.dynamics_warp`  batched twin (Warp float32): ``@wp.func`` interface + :class:`ExoBatch`
* :mod:`.kinmap`         q_h ↔ q_m map f, f⁻¹, Jacobian J, τ_r = J⁻ᵀ τ_h with damping, conditioning
* :mod:`.gravity`        MyoArm gravity compensation in exo coordinates (the paper's baseline)
* :mod:`.newton_ref`     the description imported into a replicated Newton model (reference in tests)

Warp is imported only by :mod:`.dynamics_warp` (and on demand by :func:`.dynamics.params_to_warp`).
"""

from .dynamics import ExoState
from .model import JOINT_NAMES, ExoParams, default_params, load_exo

__all__ = ["ExoParams", "ExoState", "JOINT_NAMES", "default_params", "load_exo"]
