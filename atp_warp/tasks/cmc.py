"""Computed muscle control (CMC, Thelen & Anderson 2006): a model-based muscle controller for MyoArm-24 on
mujoco C, the reference a learned policy can be measured against (and learn from).

Each control period T (configs/task.yaml's ``control_dt``, ``nsubsteps`` physics steps of h) it
1. asks for the coordinate acceleration q̈* = q̈_ref + K_p (q_ref − q_h) + K_d (q̇_ref − q̇_h) of the 4
   independent coordinates (K_p = ω², K_d = 2ζω: a critically damped error for ζ = 1);
2. turns it into the generalised force τ* = Gᵀ(M G q̈* + c(q, q̇) − τ_passive) [4] (the inverse dynamics on the
   coupled joints; Gᵀ removes the equality constraints' forces, as in ``bench/muscle_feasibility.py``; mujoco's
   constraints are soft, so its forward dynamics let ~0.1–0.2 rad/s² of the asked q̈* leak off the range of G,
   which the feedback absorbs);
3. allocates it to the 24 muscles: muscle i's force is linear in its activation, F_i = F0_i + a_i (F1_i − F0_i)
   (mujoco's muscle, gain(L, L̇)·a + bias(L, L̇), at the current state), and with the first-order activation
   dynamics ȧ = (u − a)/τ(u, a) (τ_act (0.5 + 1.5 a) rising, τ_deact / (0.5 + 1.5 a) falling, mujoco's Euler
   steps) an excitation u ∈ [0, 1] held over the period gives a mean activation ā between ā(u = 0) and
   ā(u = 1) (``mean_activation``). A bounded least-squares problem (scipy ``lsq_linear``) finds ā in that band
   minimising ‖τ0 + A ā − τ*‖² + ε‖ā‖² (ε: the effort weight, Nm²; ``weight="energy"``: the residual in the
   coordinates' kinetic-energy metric instead, (τ0 + A ā − τ*)ᵀ M_r⁻¹ (·)), and u follows from ā (``excitation_for``);
4. steps the physics ``nsubsteps`` times with ctrl = u.

Step 3 inverts one period's lag (a deadbeat activation), which makes u bang-bang (80–90 % of the excitations at 0 or 1,
mean |Δu| ≈ 0.5 per period on synthetic reach/circles clips). ``invert_lag=False`` is static optimisation
instead: ā over the whole box [0, 1]²⁴ and u = ā, the lag left to the feedback; its excitations are smooth (mean
|Δu| ≈ 0.001–0.04) and it held the shoulder shake that the inverting variant lost (docs/design.md).

Everything is computed on the current state (no look-ahead beyond the clip's q̈_ref); the muscle forces are
linearised at the start of the period.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from atp_warp.sim import myoarm
from atp_warp.sim.backends import BackendConfig, SingleBackend
from atp_warp.tasks.imitation import TaskConfig


def reference_acceleration(clip, dt: float) -> np.ndarray:
    """q̈_ref [frames, 4] of a clip at the control rate (central differences of its q̇)."""
    return np.gradient(clip.qvel, dt, axis=0)


class MuscleLinearisation:
    """The coordinate dynamics at one state, linear in the muscles' activations: ``lin(qpos, qvel, qdd)`` returns
    (τ* [4] = Gᵀ(M G q̈ + c − τ_passive), the torque the coordinates need for the acceleration q̈ [4], and τ0 [4],
    A [4, 24]) such that the 24 muscles with activations a ∈ [0, 1]²⁴ put τ0 + A·a on the 4 coordinates
    (actuator forces at a = 0 and a = 1 mapped through the moment arms). One ``mj_forward`` at a = 0, then only
    the actuation stage again at a = 1 (the rest does not depend on the activation). A scratch MjData keeps the
    caller's state untouched."""

    def __init__(self, m, G: np.ndarray):
        self.m, self.G = m, G
        self.scratch = mujoco.MjData(m)
        self.M = np.zeros((m.nv, m.nv))
        self.mom = np.zeros((m.nu, m.nv))

    def __call__(self, qpos, qvel, qdd):
        m, s, G = self.m, self.scratch, self.G
        s.qpos[:], s.qvel[:], s.act[:] = qpos, qvel, 0.0
        mujoco.mj_forward(m, s)
        f0 = s.actuator_force.copy()
        s.act[:] = 1.0
        mujoco.mj_fwdActuation(m, s)
        mujoco.mj_fullM(m, s, self.M)
        mujoco.mju_sparse2dense(self.mom, s.actuator_moment, s.moment_rownnz, s.moment_rowadr, s.moment_colind)
        arm = self.mom @ G  # [24, 4]: Gᵀ-torque per unit actuator force
        need = G.T @ (self.M @ (G @ qdd) + s.qfrc_bias - s.qfrc_passive)
        return need, arm.T @ f0, arm.T * (s.actuator_force - f0)


@dataclass
class CMCConfig:
    omega: float = 20.0     # rad/s, bandwidth ω of the coordinate error (K_p = ω², K_d = 2ζω); or one per coordinate [4]
    zeta: float = 1.0       # damping ratio ζ of the error dynamics
    effort: float = 1e-3    # ε, Nm² per unit activation² (prefers the least activation among equal torques)
    invert_lag: bool = True  # step 3 as above (True), or ā over the whole box [0, 1] and u = ā: static
    #                          optimisation, the activation lag left to the feedback (smooth excitations)
    weight: str = "torque"   # step 3's residual: "torque" ‖r‖² in N m², or "energy" rᵀ M_r⁻¹ r (M_r = GᵀMG, the
    #                          coordinates' inertia; r in the kinetic-energy metric, so a shortfall costs by the
    #                          acceleration error it makes, not by its N m: shoulder rotation and elbow, ~20× lighter
    #                          than shoulder elevation, are no longer the ones given up where the muscles fall short;
    #                          ε then weighs activation² against r's energy units, M_r⁻¹'s eigenvalues 0.7–22 /kg m²
    #                          at a mid-range pose, so the same ε is effectively 1–20 times weaker)


class CMC:
    """One MyoArm-24 driven by computed muscle control (module docstring). ``control_step`` has the shape of
    :meth:`atp_warp.control.torque_ref.TorqueReference.control_step` plus the reference acceleration."""

    def __init__(self, cfg: CMCConfig | None = None, task_cfg: TaskConfig | None = None,
                 sim: SingleBackend | None = None):
        """``sim``: drive this MyoArm-24 (e.g. a :class:`~atp_warp.control.torque_ref.TorqueReference`'s, to label
        the states a policy visits) instead of a new one."""
        from scipy.linalg import solve_triangular
        from scipy.optimize import lsq_linear

        self._lsq, self._solve_tri = lsq_linear, solve_triangular
        self.cfg = cfg or CMCConfig()
        self.task = task_cfg or TaskConfig.from_yaml()
        self.sim = sim or SingleBackend(BackendConfig(nsubsteps=self.task.nsubsteps, timestep=self.task.physics_dt))
        m = self.m = self.sim.mjm
        self.d = self.sim.mjd
        info = myoarm.info()
        self.G, self.ind = info.G, info.independent_idx
        if self.cfg.weight not in ("torque", "energy"):
            raise ValueError(f"CMCConfig.weight {self.cfg.weight!r}: 'torque' or 'energy'")
        self.lin = MuscleLinearisation(m, self.G)
        self.tau_act, self.tau_deact = m.actuator_dynprm[:, 0].copy(), m.actuator_dynprm[:, 1].copy()
        self.abar = np.zeros(m.nu)
        self.metric = np.zeros((4, m.nu))  # the last allocation's A (energy weight: L⁻¹A), see allocate

    def reset(self, q_h, qd_h=None) -> None:
        """Start at pose q_h [4] with velocity qd_h (zero when None), zero activation."""
        qd_h = np.zeros(4) if qd_h is None else np.asarray(qd_h, dtype=np.float64)
        self.sim.reset(qpos=self.G @ np.asarray(q_h, dtype=np.float64), qvel=self.G @ qd_h)
        self.abar[:] = 0.0

    @property
    def q_h(self) -> np.ndarray:
        return self.d.qpos[self.ind].copy()

    def mean_activation(self, a0: np.ndarray, u: float) -> np.ndarray:
        """ā [24]: the mean over the period's substeps of the activations mujoco integrates from a₀ under a constant
        excitation u (its Euler steps a ← a + h (u − a)/τ(u, a), the force of each substep using its first a)."""
        h, a, total = self.m.opt.timestep, a0.copy(), np.zeros_like(a0)
        for _ in range(self.task.nsubsteps):
            total += a
            tau = np.where(u > a, self.tau_act * (0.5 + 1.5 * a), self.tau_deact / (0.5 + 1.5 * a))
            a = np.clip(a + h * (u - a) / tau, 0.0, 1.0)
        return total / self.task.nsubsteps

    def excitation(self, q_ref, qd_ref, qdd_ref) -> np.ndarray:
        """The excitations u [24] of one period towards the reference (steps 1–3 of the module docstring)."""
        c, d = self.cfg, self.d
        q, qd = d.qpos[self.ind], d.qvel[self.ind]
        qdd = qdd_ref + c.omega**2 * (q_ref - q) + 2.0 * c.zeta * c.omega * (qd_ref - qd)
        if not c.invert_lag:
            self.abar = self.allocate(qdd, np.zeros(self.m.nu), np.ones(self.m.nu))
            return np.clip(self.abar, 0.0, 1.0)  # bvls may step outside its bounds by rounding
        a0 = np.clip(d.act, 0.0, 1.0)
        lo, hi = self.mean_activation(a0, 0.0), self.mean_activation(a0, 1.0)
        self.abar = self.allocate(qdd, lo, hi)  # the allocated mean activation ā of the period
        return self.excitation_for(a0, self.abar, lo, hi)

    def allocate(self, qdd: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """ā ∈ [lo, hi]²⁴ minimising ‖τ0 + A ā − τ*‖² + ε‖ā‖² (``weight="energy"``: ‖L⁻¹(τ0 + A ā − τ*)‖² with
        L Lᵀ = M_r = GᵀMG, i.e. rᵀ M_r⁻¹ r), τ* the torque of q̈* [4] at the current state. Keeps that metric's
        matrix (A, or L⁻¹A) as ``self.metric``: a student's miss δā of the label costs ‖metric · δā‖² more residual."""
        d = self.d
        need, t0, A = self.lin(d.qpos, d.qvel, qdd)
        if self.cfg.weight == "energy":  # ‖L⁻¹ r‖² = rᵀ M_r⁻¹ r with M_r = L Lᵀ
            L = np.linalg.cholesky(self.G.T @ self.lin.M @ self.G)
            x = self._solve_tri(L, np.c_[A, need, t0], lower=True)  # one triangular solve for all three
            A, need, t0 = x[:, :-2], x[:, -2], x[:, -1]
        self.metric = A  # [4, 24]: the residual's metric per unit activation (its ‖metric · δā‖² is what δā costs)
        w = np.sqrt(self.cfg.effort)
        return self._lsq(np.r_[A, w * np.eye(A.shape[1])], np.r_[need - t0, np.zeros(A.shape[1])],
                         bounds=(lo, np.maximum(hi, lo + 1e-12)), method="bvls").x

    @staticmethod
    def excitation_for(a0, abar, lo, hi) -> np.ndarray:
        """u [24] with mean activation ā: exact at the band's ends (u = 0 ↦ lo, u = a₀ ↦ a₀, u = 1 ↦ hi), linear
        in between."""
        up = a0 + (abar - a0) * (1.0 - a0) / np.maximum(hi - a0, 1e-12)
        dn = a0 - (a0 - abar) * a0 / np.maximum(a0 - lo, 1e-12)
        return np.clip(np.where(abar >= a0, up, dn), 0.0, 1.0)

    def control_step(self, q_ref, qd_ref, qdd_ref) -> np.ndarray:
        """One control period towards (q_ref, q̇_ref, q̈_ref) of the 4 coordinates; returns the excitations."""
        u = self.excitation(np.asarray(q_ref), np.asarray(qd_ref), np.asarray(qdd_ref))
        self.sim.step(u[None])
        return u
