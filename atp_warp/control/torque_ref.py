"""The anatomical torque reference τ_h = f_π(q_m) (equ:tau_ref) as a streaming object for one CPU core.

``TorqueReference`` owns one MyoArm-24 on mujoco C and the exported muscle-controller policy evaluated in
numpy (the TorchScript's normaliser and MLP weights, read once). Each ``update(q_h, t)`` takes one measured
pose of the 4 independent coordinates at the IMU rate (200 Hz in the paper), estimates q̇_h as the least-squares
slope of the samples of the last ``qd_window_s`` (configs/pipeline.yaml; 0: the backward difference of the last
two samples; see :func:`lsq_slope`), advances the musculoskeletal simulation by whole control periods up to
``t`` with that pose as the reference p_r = G q_h, and returns τ_h = Gᵀ qfrc_actuator [4] (muscle torque on
the independent coordinates). The observation is built by the same ``fill_observation`` as training.
"""

from __future__ import annotations

import mujoco
import numpy as np

from atp_warp.config import BadInput, load_config
from atp_warp.sim import myoarm
from atp_warp.sim.backends import BackendConfig, SingleBackend
from atp_warp.tasks.imitation import OBS_DIM, TaskConfig, fill_observation
from atp_warp.tasks.policy_io import mean_activation_np


class NumpyPolicy:
    """Deterministic MLP policy (rsl-rl MLPModel export: normaliser → Linear/ELU … → Linear → the
    :class:`~atp_warp.tasks.policy_io.MeanActivation` head where the export has one) in numpy."""

    def __init__(self, jit_module):
        sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in jit_module.state_dict().items()}
        self.mean = sd.get("obs_normalizer._mean", np.zeros((1, OBS_DIM), np.float32))
        std = sd.get("obs_normalizer._std", np.ones((1, OBS_DIM), np.float32))
        eps = float(getattr(jit_module.obs_normalizer, "eps", 0.0)) if "obs_normalizer._std" in sd else 0.0
        self.inv_std = 1.0 / (std + eps)
        idx = sorted({int(k.split(".")[1]) for k in sd if k.startswith("mlp.") and k.endswith(".weight")})
        self.layers = [(sd[f"mlp.{i}.weight"].T.copy(), sd[f"mlp.{i}.bias"]) for i in idx]
        # the MeanActivation head of the export (absent in exports before it: then the MLP's mean is the action)
        self.head = ((sd["deterministic_output.std"].astype(np.float64), float(sd["deterministic_output.offset"]),
                      float(sd["deterministic_output.scale"])) if "deterministic_output.std" in sd else None)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """float32 forward pass (the policy was trained in float32)."""
        x = ((obs - self.mean) * self.inv_std).astype(np.float32)
        last = len(self.layers) - 1
        for i, (W, b) in enumerate(self.layers):
            x = x @ W + b
            if i < last:
                x = np.maximum(x, 0.0) + np.expm1(np.minimum(x, 0.0))  # ELU
        x = x.astype(np.float64)
        return x if self.head is None else mean_activation_np(x, *self.head)


def single_thread_blas() -> None:
    """Limit BLAS to one thread for the rest of the process: on small matrices a multi-threaded BLAS spins
    against the physics (measured 3.3x slower streaming on the 2-core dev box). The single-core paths
    (play on CPU, hw) are one-core by design."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def lsq_slope(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Least-squares slope dq/dt [4] of the samples (t [n], q [n, 4]), n ≥ 2: the velocity of the line through them,
    which for evenly spaced samples is the velocity at the window's centre (a lag of half the window). Two samples
    give the backward difference exactly."""
    if len(t) == 2:
        return (q[1] - q[0]) / (t[1] - t[0])
    dt = t - t.mean()
    return dt @ (q - q.mean(0)) / (dt @ dt)


QD_WINDOW_MAX_S = 0.2  # a longer window lags q̇_h by > 0.1 s (and "40" meant as ms would be 40 s)


def qd_window_s(value=None) -> float:
    """The q̇_h estimator's window [s]: ``value``, else configs/pipeline.yaml ``qd_window_s``; in
    [0, QD_WINDOW_MAX_S]."""
    w = load_config("pipeline").get("qd_window_s", 0.0) if value is None else value
    msg = f"qd_window_s must be a number of seconds in [0, {QD_WINDOW_MAX_S}], got {w!r}"
    try:
        w = float(w)
    except (TypeError, ValueError):
        raise BadInput(msg) from None
    if not 0.0 <= w <= QD_WINDOW_MAX_S:  # NaN fails too
        raise BadInput(msg)
    return w


class TorqueReference:
    """Streaming τ_h from q_h (see module docstring)."""

    def __init__(self, policy, task_cfg: TaskConfig | None = None, qd_window: float | None = None):
        """``policy``: TorchScript or :class:`NumpyPolicy`; None builds the simulation and observation alone (the
        DAgger expert's episodes, ``atp_warp.tasks.distill``) until ``self.policy`` is set. ``qd_window``: the
        q̇_h estimator's window in seconds (default configs/pipeline.yaml ``qd_window_s``; 0: backward
        difference)."""
        self.qd_window = qd_window_s(qd_window)
        single_thread_blas()
        self.cfg = task_cfg or TaskConfig.from_yaml()
        self.policy = policy if policy is None or isinstance(policy, NumpyPolicy) else NumpyPolicy(policy)
        self.sim = SingleBackend(BackendConfig(nsubsteps=self.cfg.nsubsteps, timestep=self.cfg.physics_dt))
        info = myoarm.info()
        self.G = info.G
        self.ten = info.muscle_tendon_idx
        self.inv_fmax = 1.0 / self.sim.mjm.actuator_gainprm[:, 2].copy()
        self.obs = np.zeros((1, OBS_DIM))
        self.tau_h = np.zeros(4)
        self.qd_h = np.zeros(4)  # the last q̇_h estimate of update()
        self.t_sim = None
        self._t, self._q = [], []  # the samples (t, q_h) that the next q̇_h estimate can use, oldest first

    def reset(self, q_h, qd_h=None, t: float = 0.0) -> None:
        """Start at pose q_h (rest, zero activation) at time t."""
        q_h = np.asarray(q_h, dtype=np.float64)
        qd_h = np.zeros(4) if qd_h is None else np.asarray(qd_h, dtype=np.float64)
        self.sim.reset(qpos=self.G @ q_h, qvel=self.G @ qd_h)
        self.t_sim, self._t, self._q = t, [t], [q_h.copy()]
        self.tau_h[:] = 0.0
        self.qd_h[:] = qd_h

    def observation(self, q_ref, qd_ref) -> np.ndarray:
        """The policy's observation [1, 162] (``self.obs``, overwritten) of the current state and the reference
        (q_ref, qd_ref) of the 4 coordinates."""
        d = self.sim.mjd
        fill_observation(self.obs, self.cfg, d.qpos, d.qvel, self.G @ q_ref, self.G @ qd_ref,
                         d.ten_length[self.ten], d.ten_velocity[self.ten], d.actuator_force * self.inv_fmax)
        return np.nan_to_num(self.obs, copy=False, nan=0.0, posinf=0.0, neginf=0.0)

    def action(self, q_ref, qd_ref) -> np.ndarray:
        """The policy's excitations [24] for the reference (q_ref, qd_ref) of the 4 coordinates, written to ctrl."""
        if self.policy is None:
            raise RuntimeError("TorqueReference built without a policy: set .policy before action() / control_step()")
        d = self.sim.mjd
        obs = self.observation(q_ref, qd_ref)
        a = np.clip(self.cfg.action_offset + self.cfg.action_scale * self.policy(obs)[0], 0.0, 1.0)
        d.ctrl[:] = a
        return a

    def control_step(self, q_ref, qd_ref) -> np.ndarray:
        """One control period towards the reference (q_ref, qd_ref) of the 4 coordinates; returns the excitations."""
        d = self.sim.mjd
        a = self.action(q_ref, qd_ref)
        for _ in range(self.cfg.nsubsteps):
            mujoco.mj_step(self.sim.mjm, d)
        self.tau_h[:] = d.qfrc_actuator @ self.G
        return a

    def update(self, q_h, t: float) -> np.ndarray:
        """New measurement q_h [4] at time t [s]; returns τ_h [4] in Nm (a copy)."""
        q_h = np.asarray(q_h, dtype=np.float64)
        if not self._t:
            self.reset(q_h, t=t)
            return self.tau_h.copy()
        self.qd_h[:] = qd_h = self._estimate_qd(q_h, t)
        while self.t_sim + self.cfg.control_dt <= t + 1e-9:
            self.control_step(q_h, qd_h)
            self.t_sim += self.cfg.control_dt
        return self.tau_h.copy()

    def _estimate_qd(self, q_h: np.ndarray, t: float) -> np.ndarray:
        """Take the sample (t, q_h) and return q̇_h: the least-squares slope of the samples within ``qd_window`` s
        of t, and always of the previous one (so a gap in the stream falls back to the backward difference). A
        sample not later than the previous one restarts the history with q̇_h = 0."""
        if t <= self._t[-1]:
            self._t, self._q = [t], [q_h.copy()]
            return np.zeros(4)
        ts, qs = self._t, self._q
        ts.append(t)
        qs.append(q_h.copy())
        start = t - self.qd_window - 1e-9
        while len(ts) > 2 and ts[0] < start:  # time-ordered: drop what left the window (always keep two)
            del ts[0], qs[0]
        if len(ts) == 2:  # the backward difference (the window-0 path, and after a gap)
            return (qs[1] - qs[0]) / (ts[1] - ts[0])
        return lsq_slope(np.asarray(ts), np.asarray(qs))

    @property
    def q_h(self) -> np.ndarray:
        return self.sim.mjd.qpos[myoarm.info().independent_idx].copy()

