"""One simulated exoskeleton under the ATP pipeline at 1 kHz: the single-instance closed loop.

:class:`ExoLoop` is the loop that :func:`atp_warp.control.scenarios.run_closed_loop` (wearer = motion source) and
the EMG study's exo conditions (:mod:`atp_warp.studies.wearer`, wearer = MyoArm) step, one sample at a time:

1. the caller gives the interaction torque τ_e on the robot (cuff law :meth:`ExoLoop.cuff_torque`,
   τ_e = K_c (q_w − q) + D_c (q̇_w − q̇), ``configs/pipeline.yaml``) and optionally the wearer pose q_h the IMUs
   measure and a torque τ_ext that acts on the exo without being measured (an obstacle);
2. at the IMU rate the :class:`~atp_warp.control.pipeline.ATPPipeline` gets the sensors (q, q̇, θ, θ̇, τ_e) and
   q_h; with ``imu_noise_rad`` > 0 (configs/pipeline.yaml) q_h gets N(0, σ²) noise and is rounded to the IMU
   codec's quantum (configs/hw.yaml ``imu``), as the hardware's IMU frames are;
   after each refiner step the robot-side target −α τ_d is ramped over one refiner period
   (:class:`~atp_warp.hw.stack.TauSchedule`);
3. the passivity controller (:class:`~atp_warp.hw.stack.FastController`, the hardware path's numpy controller)
   computes u, and the exo (:class:`~atp_warp.sim.exo.dynamics_warp.ExoBatch`, one world on Warp's CPU) steps
   with τ_e + τ_ext as its external torque.

The batched twin for many episodes is :class:`atp_warp.control.anomaly.loop_data.LoopBatch` (float32 Warp
controller), tied to this loop by tests/test_anomaly.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PlantState:
    """What the exo's sensors give the controller and the pipeline at one 1 kHz sample."""

    q: np.ndarray
    qd: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    tau_e: np.ndarray

    def features(self) -> np.ndarray:
        """The anomaly-window sample [21] (q, q̇, θ, θ̇, τ_e) the pipeline records."""
        return np.concatenate([self.q, self.qd, self.theta, self.theta_dot, self.tau_e])


class SimulatedImu:
    """The IMUs' reading of the wearer's pose q_h [4] in simulation: with ``imu_noise_rad`` σ > 0 (the pipeline
    config) q_h + N(0, σ²) (white, independent per sample and coordinate, drawn from ``seed``) rounded to the IMU
    codec's quantum (configs/hw.yaml ``imu``); with σ = 0 the exact pose (the default)."""

    def __init__(self, cfg: dict, seed: int = 0):
        from atp_warp.config import BadInput

        raw = cfg.get("imu_noise_rad", 0.0)
        try:
            self.sigma = float(raw)
        except (TypeError, ValueError):
            self.sigma = float("nan")
        if isinstance(raw, bool) or not 0.0 <= self.sigma < 0.1:  # NaN fails too
            raise BadInput(f"imu_noise_rad must be a std in rad in [0, 0.1), got {raw!r}")
        if self.sigma > 0.0:
            from atp_warp.hw.hwconfig import imu_quantum_rad

            self._rng, self._quantum = np.random.default_rng(seed), imu_quantum_rad()

    def __call__(self, q_h: np.ndarray) -> np.ndarray:
        if self.sigma == 0.0:
            return q_h
        noisy = np.asarray(q_h, float) + self.sigma * self._rng.standard_normal(4)
        return np.round(noisy / self._quantum) * self._quantum


class ExoLoop:
    """The 1 kHz loop (module doc) around one pipeline; ``q0`` [5] the exo's start pose (at rest, SEAs unloaded),
    ``alpha`` the fraction of the pipeline's τ_d the controller tracks."""

    def __init__(self, cfg: dict, pipeline, q0: np.ndarray, alpha: float = 1.0, imu_seed: int = 0):
        """``imu_seed``: the seed of the :class:`SimulatedImu` noise on q_h (``cfg["imu_noise_rad"]``)."""
        from atp_warp.control.passivity.gains import load_gains, load_tanks
        from atp_warp.hw.stack import FastController, TauSchedule
        from atp_warp.sim.exo.dynamics_warp import ExoBatch
        from atp_warp.sim.exo.model import default_params

        self.params = default_params()
        self.dt = self.params.dt
        self.pipeline, self.alpha = pipeline, float(alpha)
        self.K_c = np.asarray(cfg["cuff_stiffness_nm_rad"], float)
        self.D_c = np.asarray(cfg["cuff_damping_nms_rad"], float)
        q0 = np.asarray(q0, float)
        self.plant = ExoBatch(self.params, 1, "cpu")
        self.plant.set_state(q0, np.zeros(5), q0[2:], np.zeros(3))
        self._u, self._te = self.plant.u.numpy(), self.plant.tau_e.numpy()  # zero-copy views (CPU device)
        self._x = tuple(a.numpy() for a in (self.plant.q, self.plant.qd, self.plant.theta, self.plant.theta_d))
        self.ctrl = FastController(self.params, load_gains(str(cfg.get("controller_set", "exo"))), load_tanks(),
                                   self.dt)
        self.sched = TauSchedule(pipeline.dt)
        self.imu_every = max(1, round(1.0 / (float(cfg.get("imu_hz", 200.0)) * self.dt)))
        self.model_friction = bool(cfg.get("model_friction", True))
        self.imu = SimulatedImu(cfg, imu_seed)
        self.k = 0  # samples done
        self._refined = 0

    @property
    def t(self) -> float:
        """Time of the next sample (s)."""
        return self.k * self.dt

    @property
    def q(self) -> np.ndarray:
        return self._x[0][0].astype(float)

    @property
    def qd(self) -> np.ndarray:
        return self._x[1][0].astype(float)

    def cuff_torque(self, q_w: np.ndarray, qd_w: np.ndarray) -> np.ndarray:
        """τ_e = K_c (q_w − q) + D_c (q̇_w − q̇) at the current exo state (robot side)."""
        return self.K_c * (q_w - self.q) + self.D_c * (qd_w - self.qd)

    def step(self, tau_e: np.ndarray, q_h: np.ndarray | None = None, tau_ext: np.ndarray | None = None
             ) -> PlantState | None:
        """One 1 kHz sample (module doc); returns the sensor state the pipeline refined on, None if it did not."""
        q, qd, th, thd = (a[0].astype(float) for a in self._x)
        st = PlantState(q, qd, th, thd, np.asarray(tau_e, float))
        t, p, fresh = self.t, self.pipeline, None
        if self.k % self.imu_every == 0:
            if q_h is not None:
                q_h = self.imu(q_h)
            p.step(t, st.q, st.qd, st.theta, st.theta_dot, st.tau_e, q_h=q_h)
            if p.refined > self._refined:  # a refiner step: ramp to the new look-ahead τ_d
                self._refined = p.refined
                self.sched.set(t, -self.alpha * p.tau_d)
                fresh = st
        self._u[0][:] = self.ctrl.step(st, self.sched.value(t))
        self._te[0][:] = st.tau_e
        if tau_ext is not None:
            for j in np.flatnonzero(tau_ext):  # per joint: float64 sum, rounded once into the plant's float32
                self._te[0][j] = self._te[0][j] + tau_ext[j]
        self.plant.step(model_friction=self.model_friction)
        if not np.isfinite(self._x[0][0]).all():
            raise RuntimeError(f"exoskeleton diverged at t = {t:.3f} s")
        self.k += 1
        return fresh
