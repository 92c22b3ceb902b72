"""Gravity compensation of the wearer's arm in exo coordinates: the paper's baseline assistance.

At the measured pose q_m the MyoArm pose is q_h = f⁻¹(q_m) (expanded to q15 = G q_h). The arm's gravity load on
the independent coordinates is, by virtual work over the admissible variations δq15 = G δq_h,

    τ_h,grav = Gᵀ qfrc_bias(q15, q̇ = 0)          (= ∂U/∂q_h, U the arm's gravitational potential)

and the exo joint torque that carries it is τ_r = J⁻ᵀ(q_h) τ_h,grav (equ:tau_ref, damped near the arm-down
singularity). Sign: the torque to apply to the wearer (the τ_d convention of the refiner; the robot-side
desired interaction torque is its negative). Single instance, MuJoCo C on the CPU.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .kinmap import KinMap, default_kinmap


class MyoArmGravity:
    """τ_h,grav(q_h) from MyoArm-24 (``mj_kinematics`` + ``mj_comPos`` + ``mj_rne`` at zero velocity)."""

    def __init__(self, model: mujoco.MjModel | None = None, kinmap: KinMap | None = None):
        from atp_warp.sim import myoarm

        self.model = myoarm.build_model() if model is None else model
        self.data = mujoco.MjData(self.model)
        self.G = myoarm.coupling_matrix(self.model)
        self.kinmap = default_kinmap() if kinmap is None else kinmap
        self._out = np.zeros(self.model.nv)

    def torque_h(self, q_h: np.ndarray) -> np.ndarray:
        """τ_h,grav [4] (N m) holding the MyoArm still at q_h against gravity."""
        d = self.data
        d.qpos[:] = self.G @ np.asarray(q_h, dtype=float)
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        mujoco.mj_rne(self.model, d, 0, self._out)
        return self.G.T @ self._out

    def potential(self, q_h: np.ndarray) -> float:
        """Gravitational potential U(q_h) = −Σ m_b gᵀ x_b of the arm (J), for checks."""
        d = self.data
        d.qpos[:] = self.G @ np.asarray(q_h, dtype=float)
        mujoco.mj_kinematics(self.model, d)
        return float(-self.model.body_mass @ (d.xipos @ self.model.opt.gravity))

    def compensation_exo(self, q_m: np.ndarray, damped: bool = True) -> np.ndarray:
        """τ_r [5] (N m, exo joints, τ_r5 = 0): the gravity-compensation assistance at the measured pose q_m."""
        q_h = self.kinmap.inverse(q_m)
        return self.kinmap.torque_to_exo(q_h, self.torque_h(q_h), damped)
