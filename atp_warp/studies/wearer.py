"""The simulated wearer of the EMG study and the four assistance conditions.

Wearer (:class:`Wearer`). MyoArm-24 on mujoco C (one core), driven by a muscle-controller policy that tracks
the task (in the EMG study the fixed ``wearer_policy`` of configs/emg.yaml, not the policy under study): every control period (10 ms) the policy reads the wearer's state and the task reference and sets the 24
excitations, then the physics runs 5 steps of 2 ms. The exoskeleton acts on the arm only through
``qfrc_applied``, set before every physics step.

Exo torque → MyoArm joint forces (:class:`JointForceMap`), by virtual work, in two stages:

1. exo joints → q_h. With q̇_m = J(q_h) q̇_h (:meth:`~atp_warp.sim.exo.kinmap.KinMap.jacobian`), a torque τ_m [5]
   of the exoskeleton on the wearer does work τ_mᵀ δq_m = (Jᵀ τ_m)ᵀ δq_h, so the generalised force on the 4
   independent coordinates is τ_h = Jᵀ(q_h) τ_m (J's fifth row is zero: J5 has no MyoArm counterpart).
2. q_h → 15 joints. The admissible variations of the coupled arm are δq15 = G δq_h (myoarm.info().G), so any
   joint-force vector f with Gᵀ f = τ_h does the same virtual work fᵀ G δq_h = τ_hᵀ δq_h; components in the null
   space of Gᵀ are taken up by the 11 equality constraints. The exoskeleton's cuffs apply a moment to the upper
   arm and a couple across the elbow, so f is chosen as exactly that:
       m = E⁻ᵀ τ_h[:3],  E = J_ω,hum G[:, :3]  (humerus angular velocity per q̇_h[:3], world frame),
       f = J_ω,humᵀ m + τ_h[3] e_elbow,
   J_ω,hum the humerus' rotational Jacobian over the 15 joints (``mj_jacBody``) and e_elbow the unit vector of
   the elbow dof (a couple ±τ₄ about the elbow axis on ulna and humerus does work τ₄ δq_elbow). Then
   Gᵀ f = Eᵀ m ⊕ τ_h[3] = τ_h. Near the arm-down singularity (σ_min(E) < the kinematic map's
   ``damping_threshold``) E⁻ᵀ is damped as in :meth:`KinMap.torque_to_exo`. This f equals ``mj_applyFT`` of
   the moment on the humerus and the elbow couple (tested), and it is the distribution that matches the
   gravitational load qfrc_bias best under MuJoCo's soft equality constraints (docs/emg.md).

Conditions (:func:`run_trial`):

* ``no_exo`` — τ = 0.
* ``open_loop`` — the ATP pipeline's τ_r source (:class:`~atp_warp.hw.stack.PolicyAssist`: its own MyoArm +
  policy, τ_r = J⁻ᵀ(q_h) τ_h, exactly what :class:`~atp_warp.control.pipeline.ATPPipeline` computes before the
  refiner) sampled at the IMU rate on the wearer's pose; α τ_r is the wearer-side exo torque τ_m, held between
  samples: raw τ_r, no refinement, no interaction controller, an ideal torque source without exo dynamics.
* ``gravity`` / ``atp`` — the exoskeleton is simulated (:class:`~atp_warp.sim.exo.dynamics_warp.ExoBatch`, 1 kHz)
  under the passivity controller (:class:`~atp_warp.hw.stack.FastController`) that tracks the robot-side
  −α τ_d of the pipeline (gravity: :class:`~atp_warp.hw.stack.GravityAssist` source; atp: the policy source),
  ramped by :class:`~atp_warp.hw.stack.TauSchedule`, as ``control.scenarios.run_closed_loop`` does; the
  pipeline gets the exo's sensors and, where ``ATPPipeline.step`` takes it, the wearer's pose q_h as the IMUs
  measure it (paper: IMUs drive the musculoskeletal model), else f⁻¹(q_m). The
  exoskeleton is coupled to the arm by the cuffs of configs/pipeline.yaml: the robot feels
  τ_e = K_c (q_w − q) + D_c (q̇_w − q̇) with q_w = f(q_h), the wearer τ_m = −τ_e (mean over each 2 ms arm
  step). Within a control period q_w is linearised, q_w ≈ f(q_h,k) + J_k (q_h − q_h,k) (error ~1e-4 rad at 2
  rad/s; f and J cost ~0.3 ms each).

The pipeline's own MyoArm (the model of the wearer that produces τ_h) is a second instance, fed by the measured
pose; the wearer's MyoArm is never read by the assistance.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.sim import myoarm
from atp_warp.tasks.imitation import TaskConfig

CONDITIONS = ("no_exo", "gravity", "open_loop", "atp")


class JointForceMap:
    """τ_h [4] on q_h → joint forces f [15] applied by the cuffs (module docstring, stage 2)."""

    def __init__(self, model: mujoco.MjModel, damping_max: float | None = None, damping_threshold: float | None = None):
        from atp_warp.sim.exo.kinmap import default_kinmap

        km = default_kinmap()
        self.model = model
        self.G = myoarm.coupling_matrix(model)
        self.hum = model.body("humerus_r").id
        self.elbow_dof = int(model.joint("elbow_flexion_r").dofadr[0])
        self.damping_max = km.damping_max if damping_max is None else float(damping_max)
        self.damping_threshold = km.damping_threshold if damping_threshold is None else float(damping_threshold)
        self._jr = np.zeros((3, model.nv))

    def humerus_moment(self, data: mujoco.MjData, tau_h: np.ndarray) -> np.ndarray:
        """m [3] (world frame): the moment on the humerus that does the work of τ_h[:3] (damped near arm-down)."""
        from atp_warp.sim.exo.kinmap import damped_inverse_transpose

        mujoco.mj_jacBody(self.model, data, None, self._jr, self.hum)
        return damped_inverse_transpose(self._jr @ self.G[:, :3], np.asarray(tau_h, float)[:3], self.damping_max,
                                        self.damping_threshold)

    def __call__(self, data: mujoco.MjData, tau_h: np.ndarray) -> np.ndarray:
        """f = J_ω,humᵀ m + τ_h[3] e_elbow at the kinematics currently in ``data`` (after mj_forward / mj_step)."""
        m = self.humerus_moment(data, tau_h)  # also refreshes self._jr
        f = self._jr.T @ m
        f[self.elbow_dof] += float(tau_h[3])
        return f


class CuffPose:
    """The exoskeleton pose q_w = f(q_h) that the wearer's arm imposes, kept on the exoskeleton's branch.

    f has two exact (J1, J2, J3) solutions; without a hint :meth:`KinMap.forward` picks one by a range test, and a
    wearer who drifts near the exo's range edges (the shipped policy does, by 0.5–1 rad at the elevated holds)
    makes that choice jump by ~π while the mechanism cannot. Here each pose is the solution nearest the last one
    (``forward(q_h, near=q_w)``) and J = E_m(q_w)⁻¹ E_h(q_h) on the same branch (``jacobian(q_h, q_m=q_w)``).
    """

    def __init__(self, kinmap, q_h0: np.ndarray):
        self.km = kinmap
        self.q_m = kinmap.forward(np.asarray(q_h0, float))

    def update(self, q_h: np.ndarray) -> np.ndarray:
        self.q_m = self.km.forward(np.asarray(q_h, float), near=self.q_m)
        return self.q_m.copy()

    def jacobian(self, q_h: np.ndarray) -> np.ndarray:
        """J [5,4] (q̇_w = J q̇_h) at the current branch pose (call :meth:`update` first)."""
        return self.km.jacobian(np.asarray(q_h, float), q_m=self.q_m)


def exo_to_qh(kinmap, q_h: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
    """τ_h = Jᵀ(q_h) τ_m [4]: the exoskeleton's joint torques on the wearer as a force on q_h (stage 1)."""
    return kinmap.jacobian(q_h).T @ np.asarray(tau_m, float)


class Wearer:
    """MyoArm-24 + the policy tracking a task, with the exoskeleton's force as ``qfrc_applied``."""

    def __init__(self, policy: NumpyPolicy, task_cfg: TaskConfig | None = None):
        self.tr = TorqueReference(policy, task_cfg)  # its MyoArm, observation buffer and numpy policy
        self.cfg = self.tr.cfg
        self.m, self.d = self.tr.sim.mjm, self.tr.sim.mjd
        self.fmap = JointForceMap(self.m)
        self.ind = myoarm.info().independent_idx

    def reset(self, q_h: np.ndarray, qd_h: np.ndarray | None = None) -> None:
        self.tr.reset(q_h, qd_h)
        self.d.qfrc_applied[:] = 0.0

    def act(self, q_ref: np.ndarray, qd_ref: np.ndarray) -> np.ndarray:
        """The policy's excitations for the reference (written to ctrl; the physics steps are :meth:`physics_step`)."""
        return self.tr.action(q_ref, qd_ref)

    def physics_step(self, tau_h: np.ndarray | None = None) -> None:
        """One physics step (2 ms) with τ_h [4] on q_h applied through :class:`JointForceMap` (None: nothing)."""
        if tau_h is None:
            self.d.qfrc_applied[:] = 0.0
        else:
            self.d.qfrc_applied[:] = self.fmap(self.d, tau_h)
        mujoco.mj_step(self.m, self.d)

    @property
    def q_h(self) -> np.ndarray:
        return self.d.qpos[self.ind].copy()

    @property
    def qd_h(self) -> np.ndarray:
        return self.d.qvel[self.ind].copy()


@dataclasses.dataclass
class TrialLog:
    """Per control period (100 Hz): time, activations [T, 24], excitations, q_h, reference, τ_h on the wearer."""

    t: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray
    q_h: np.ndarray
    q_ref: np.ndarray
    tau_h: np.ndarray  # mean exoskeleton force on q_h over the period [T, 4] (N m)


@dataclasses.dataclass
class Assistance:
    """Everything a condition needs besides the wearer (built once per study, shared over trials)."""

    pipeline_cfg: dict  # configs/pipeline.yaml
    policy: NumpyPolicy
    guidance: bool = True
    scorer: object = None
    predictor: object = None
    _sources: dict = dataclasses.field(default_factory=dict)

    def source(self, kind: str, q_h0: np.ndarray):
        """The pipeline's τ_r source, ``policy`` (:class:`PolicyAssist`, its MyoArm reset at q_h0) or ``gravity``."""
        from atp_warp.hw.stack import GravityAssist, PolicyAssist

        if kind not in self._sources:
            self._sources[kind] = (PolicyAssist(self.policy, qd_window=self.pipeline_cfg.get("qd_window_s"))
                                   if kind == "policy" else GravityAssist())
        src = self._sources[kind]
        if kind == "policy":
            src.ref.reset(q_h0)
        return src

    def pipeline(self, kind: str, q_h0: np.ndarray):
        """A fresh ATPPipeline (new refiner and buffers) around :meth:`source`; scorer and predictor built once."""
        from atp_warp.control.scenarios import build_pipeline

        pipe = build_pipeline(self.pipeline_cfg, self.guidance, self.scorer, self.predictor, self.source(kind, q_h0))
        self.scorer, self.predictor = pipe.scorer, pipe.predictor  # stateless: reused over trials
        return pipe


def run_trial(condition: str, wearer: Wearer, clip, assist: Assistance | None = None, alpha: float = 1.0,
              probe=None, imu_seed: int = 0) -> TrialLog:
    """Track ``clip`` (at the policy rate) from its first frame under one condition (module docstring), the
    exoskeleton delivering the fraction ``alpha`` of the pipeline's torque. ``probe(k, step)``, if given, is called
    after control period k with the condition's stepper (``step.loop``: the :class:`ExoLoop` of an exo condition).
    ``imu_seed``: the seed of the simulated IMU noise on the pipeline's q_h (``imu_noise_rad`` of the pipeline
    config; :class:`~atp_warp.control.exo_loop.SimulatedImu`)."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}")
    cfg = wearer.cfg
    if abs(clip.fps * cfg.control_dt - 1.0) > 1e-9:
        raise ValueError(f"clip at {clip.fps} fps, the policy runs at {1 / cfg.control_dt} Hz")
    q_all, qd_all = clip.qpos, clip.qvel
    n = len(q_all) - 1
    wearer.reset(q_all[0], qd_all[0])
    log = TrialLog(np.arange(1, n + 1) * cfg.control_dt, np.empty((n, myoarm.NU)), np.empty((n, myoarm.NU)),
                   np.empty((n, 4)), q_all[1:n + 1].copy(), np.zeros((n, 4)))
    step = _STEPPERS[condition](wearer, assist, q_all[0], float(alpha), int(imu_seed))
    for k in range(n):
        wearer.act(q_all[k + 1], qd_all[k + 1])
        log.tau_h[k] = step(k * cfg.control_dt)
        log.act[k], log.ctrl[k], log.q_h[k] = wearer.d.act, wearer.d.ctrl, wearer.q_h
        if probe is not None:
            probe(k, step)
    return log


def _no_exo(wearer: Wearer, assist, q_h0, alpha, imu_seed):
    def step(t0: float) -> np.ndarray:
        for _ in range(wearer.cfg.nsubsteps):
            wearer.physics_step(None)
        return np.zeros(4)

    return step


def _open_loop(wearer: Wearer, assist: Assistance, q_h0, alpha: float, imu_seed: int):
    from atp_warp.control.exo_loop import SimulatedImu
    from atp_warp.sim.exo.kinmap import default_kinmap

    km = default_kinmap()
    src = assist.source("policy", q_h0)  # the pipeline's τ_r source: τ_r = J⁻ᵀ(q_h) τ_h (PolicyAssist)
    dt = wearer.cfg.physics_dt
    imu_dt = 1.0 / float(assist.pipeline_cfg.get("imu_hz", 200.0))
    imu = SimulatedImu(assist.pipeline_cfg, imu_seed)
    state = {"t_imu": 0.0, "tau_m": np.zeros(5)}

    def step(t0: float) -> np.ndarray:
        acc = np.zeros(4)
        J = km.jacobian(wearer.q_h)  # once per control period (as in the exo conditions)
        for s in range(wearer.cfg.nsubsteps):
            t = t0 + s * dt
            if t + 1e-9 >= state["t_imu"]:  # an IMU sample of the wearer's pose (f⁻¹(f(q_h)) = q_h exactly)
                state["tau_m"] = alpha * src(t, imu(wearer.q_h))
                state["t_imu"] += imu_dt
            tau_h = J.T @ state["tau_m"]  # stage 1 (exo_to_qh) with the period's J
            wearer.physics_step(tau_h)
            acc += tau_h
        return acc / wearer.cfg.nsubsteps

    return step


def _exo(kind: str):
    def make(wearer: Wearer, assist: Assistance, q_h0, alpha: float, imu_seed: int):
        from atp_warp.control.exo_loop import ExoLoop
        from atp_warp.sim.exo.kinmap import default_kinmap

        pipe = assist.pipeline(kind, q_h0)
        cuff = CuffPose(default_kinmap(), q_h0)
        loop = ExoLoop(assist.pipeline_cfg, pipe, cuff.q_m.copy(), alpha, imu_seed=imu_seed)
        dt_e = loop.dt
        ratio = round(wearer.cfg.physics_dt / dt_e)
        if ratio < 1 or abs(ratio * dt_e - wearer.cfg.physics_dt) > 1e-12:
            raise ValueError(f"arm step {wearer.cfg.physics_dt} s is not a multiple of the exo step {dt_e} s")

        def step(t0: float) -> np.ndarray:
            qh_k = wearer.q_h
            qw_k = cuff.update(qh_k)
            J = cuff.jacobian(qh_k)
            acc = np.zeros(4)
            for s in range(wearer.cfg.nsubsteps):
                q_h, qd_h = wearer.q_h, wearer.qd_h
                qd_w = J @ qd_h
                q_w = qw_k + J @ (q_h - qh_k)
                te_sum = np.zeros(5)
                for e in range(ratio):
                    tau_e = loop.cuff_torque(q_w + e * dt_e * qd_w, qd_w)
                    try:
                        loop.step(tau_e, q_h=q_h)  # the IMUs measure the wearer's pose
                    except RuntimeError as err:
                        raise RuntimeError(f"{err} ({kind})") from None
                    te_sum += tau_e
                tau_h = J.T @ (-te_sum / ratio)  # stage 1 with the period's J (exo_to_qh)
                wearer.physics_step(tau_h)
                acc += tau_h
            return acc / wearer.cfg.nsubsteps

        step.loop = loop
        return step

    return make


_STEPPERS = {"no_exo": _no_exo, "open_loop": _open_loop, "gravity": _exo("gravity"), "atp": _exo("policy")}
