"""The whole ATP assistance pipeline as one object (paper Fig. 3, ``DESIGN.md``), single instance on one CPU core.

    q_m ──f⁻¹──▶ q_h ──MyoArm + policy──▶ τ_h ──J⁻ᵀ(q_h)──▶ τ_r            (every IMU sample, 200 Hz)
    (q_m, q̇_m) window ──intention predictor──▶ q̂_m(t+10 … t+70 ms) ──f⁻¹, J⁻ᵀ──▶ τ_r sequence [N_p, 5]
    (q, q̇, θ, θ̇, τ_e) window ──anomaly scorer──▶ s, ∂s/∂τ_e                  (every refiner step, 100 Hz)
    SafeRefiner(τ_r sequence, s, ∂f_a/∂τ_e) ──▶ τ_d (wearer side, 10 ms look-ahead point)
    robot-side desired interaction torque −τ_d ──▶ passivity controller (:class:`~atp_warp.hw.stack.FastController`)

:class:`ATPPipeline` ``step(t, q_m, qd_m, theta, thetad, tau_e, q_h=None)`` is called at the IMU rate and
returns the robot-side τ_d in force (it changes at the refiner rate; :attr:`ATPPipeline.refined` counts the
refiner steps); the last values of q_h, τ_h, τ_r, the τ_r sequence, s, ∂s/∂τ_e, τ_d and the conditioning
σ_min(E_h) are attributes, for logging (:meth:`ATPPipeline.record`). ``q_h`` is the wearer's pose measured by
the IMUs (the paper's experiments; ``atp_warp.hw`` passes it): when given and finite it replaces f⁻¹(q_m).
This class is the one implementation of the stack: the closed-loop scenarios call it directly and the
hardware loop runs it behind its assistance lane (:mod:`atp_warp.hw.stack`, inline or in its own process).

Pieces, all injected (each is the repository's own object by default):

* ``source`` — τ_h: a :class:`~atp_warp.hw.stack.PolicyAssist` (TorqueReference: MyoArm-24 + policy),
  :class:`~atp_warp.hw.stack.GravityAssist` (the paper's gravity-compensation baseline) or
  :class:`~atp_warp.hw.stack.ZeroAssist`, or any object with ``tau_h(t, q_h) -> [4]``. A stateless source
  (gravity: ``torque_h(q_h)``) is evaluated at the predicted poses too; the policy's musculoskeletal state
  cannot be rolled 70 ms ahead in real time, so its τ_h is held over the horizon and only the pose-dependent
  map J⁻ᵀ(q̂_h) follows the prediction.
* ``predictor`` — protocol :class:`Predictor`: ``window`` (samples at the refiner rate), ``horizons_s`` and
  ``predict(q_window [W,5], qd_window [W,5]) -> q̂_m [H,5]``; :class:`~atp_warp.control.intention.
  IntentionPredictor` (``assets/intention/intention.pt``) when shipped, else the named fallback
  :class:`ConstantVelocityPredictor`. Its horizons are interpolated onto the refiner's N_p points.
* ``scorer`` — protocol :class:`Scorer`: ``window`` and ``score_and_grad(window [W,21]) -> (s, ∂s/∂τ_e [5])``
  with τ_e the **robot-side** measured interaction torque, the window's features those of
  :class:`~atp_warp.control.anomaly.model.FeatureWindow` (q, q̇ [5], θ, θ̇ [3], τ_e [5], 100 Hz, oldest first);
  :class:`~atp_warp.control.anomaly.model.AnomalyScorer` (``assets/anomaly/anomaly.pt``) when shipped, else
  the named fallback :class:`AnalyticScorer` (:class:`TorqueJumpScorer` + :class:`ConditioningScorer`, gradients
  in closed form). :class:`ZeroScorer` is s = 0 (the "no guidance" lane of ``hw.stack``).
  Because the gradient is robot side and τ_d wearer side (τ_e ≈ −τ_d under tracking), the refiner is built with
  ``grad_sign = −1`` (``configs/refiner.yaml`` documents the switch).
* ``guidance`` — False runs the same refiner with ∂f_a/∂τ_e = 0 (s is still scored and logged): the paper's
  "without anomaly-score guidance" comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from atp_warp.config import ASSETS, BadInput

NFEAT = 21  # q, q̇ [5], θ, θ̇ [3], τ_e [5] (atp_warp.control.anomaly.data.FEATURES)


# ------------------------------------------------------------------------------------------ protocols
class Predictor(Protocol):
    window: int
    horizons_s: np.ndarray

    def predict(self, q_window: np.ndarray, qd_window: np.ndarray) -> np.ndarray: ...


class Scorer(Protocol):
    window: int

    def score_and_grad(self, window: np.ndarray) -> tuple[float, np.ndarray]: ...


# ------------------------------------------------------------------------------------------ fallbacks
class ConstantVelocityPredictor:
    """Fallback predictor: q̂_m(t + h) = q_m(t) + h q̇_m(t) (the baseline the learned predictor must beat)."""

    name = "constant_velocity"

    def __init__(self, horizons_s):
        self.window = 1
        self.horizons_s = np.asarray(horizons_s, float)

    def predict(self, q_window: np.ndarray, qd_window: np.ndarray) -> np.ndarray:
        return q_window[-1][None, :] + self.horizons_s[:, None] * qd_window[-1][None, :]


class ZeroScorer:
    """s = 0, ∂s/∂τ_e = 0: no anomaly information (the stand-in of ``hw.stack``)."""

    name = "zero"
    window = 1

    def score_and_grad(self, window: np.ndarray) -> tuple[float, np.ndarray]:
        return 0.0, np.zeros(5)


class TorqueJumpScorer:
    """Analytic stand-in for the collision part of f_a: an abrupt change of the interaction torque.

    r = τ_e(newest) − mean(τ_e over the older W−1 samples) (robot side, N m),
    s = ½ Σ_j max(0, |r_j| − r0_j)² / σ_j²,   ∂s/∂τ_e,newest = sign(r) max(0, |r| − r0) / σ².
    Zero while the cuff load changes slowly (any steady assistance), large when the wearer reverses against the
    cuff. Known gradient, so the tests can check the refiner's reaction exactly.
    """

    name = "torque_jump"

    def __init__(self, window: int = 16, r0_nm=(2.0, 2.0, 1.5, 1.5, 0.5), sigma_nm=(1.0, 1.0, 1.0, 1.0, 1.0)):
        self.window = int(window)
        self.r0 = np.asarray(r0_nm, float)
        self.sigma = np.asarray(sigma_nm, float)

    def score_and_grad(self, window: np.ndarray) -> tuple[float, np.ndarray]:
        tau_e = np.asarray(window, float)[:, 16:21]
        r = tau_e[-1] - tau_e[:-1].mean(axis=0) if len(tau_e) > 1 else np.zeros(5)
        ex = np.maximum(np.abs(r) - self.r0, 0.0) / self.sigma
        return 0.5 * float(ex @ ex), np.sign(r) * ex / self.sigma


class ConditioningScorer:
    """Analytic stand-in for the singularity part of f_a: closeness to J1 = J2 = 0 (σ_min(E_h) → 0).

    c = σ_min(E_h(f⁻¹(q_m))) (:meth:`KinMap.conditioning`), s = ½ max(0, c0 − c)² / σ_c²,
    ∂s/∂q_m by central differences on J1, J2; the torque sensitivity is that of the pose a torque produces over
    the refiner horizon, ∂s/∂τ_wearer = k_c ∂s/∂q_m (k_c [rad/(N m)] a constant compliance), and robot side
    ∂s/∂τ_e = −k_c ∂s/∂q_m. The QP then biases τ_d towards larger conditioning: away from the singular region.
    """

    name = "conditioning"

    def __init__(self, c0: float = 0.2, sigma_c: float = 0.05, compliance_rad_nm: float = 0.02, h_rad: float = 1e-3,
                 kinmap=None):
        from atp_warp.sim.exo.kinmap import default_kinmap

        self.window = 1
        self.c0, self.sigma_c, self.k_c, self.h = float(c0), float(sigma_c), float(compliance_rad_nm), float(h_rad)
        self.km = kinmap or default_kinmap()

    def _s(self, q_m: np.ndarray) -> float:
        c = self.km.conditioning(self.km.inverse(q_m))
        return 0.5 * max(0.0, self.c0 - c) ** 2 / self.sigma_c**2

    def score_and_grad(self, window: np.ndarray) -> tuple[float, np.ndarray]:
        q_m = np.asarray(window, float)[-1, :5]
        s = self._s(q_m)
        g = np.zeros(5)
        if s > 0.0 or self._s(q_m + np.array([0, self.h * 10, 0, 0, 0])) > 0.0 or self._s(
                q_m - np.array([0, self.h * 10, 0, 0, 0])) > 0.0:
            for j in (0, 1):
                e = np.zeros(5)
                e[j] = self.h
                g[j] = (self._s(q_m + e) - self._s(q_m - e)) / (2 * self.h)
        return s, -self.k_c * g


class AnalyticScorer:
    """Fallback f_a while no trained model is shipped: :class:`TorqueJumpScorer` + :class:`ConditioningScorer`."""

    name = "analytic"

    def __init__(self, jump: TorqueJumpScorer | None = None, cond: ConditioningScorer | None = None):
        self.jump = jump or TorqueJumpScorer()
        self.cond = cond or ConditioningScorer()
        self.window = max(self.jump.window, self.cond.window)

    def score_and_grad(self, window: np.ndarray) -> tuple[float, np.ndarray]:
        w = np.asarray(window, float)
        s1, g1 = self.jump.score_and_grad(w[-self.jump.window:])
        s2, g2 = self.cond.score_and_grad(w[-self.cond.window:])
        return s1 + s2, g1 + g2


def default_scorer(path: str | Path | None = None):
    """The trained :class:`AnomalyScorer` if its model file exists, else :class:`AnalyticScorer` (named)."""
    p = Path(path) if path is not None else ASSETS / "anomaly" / "anomaly.pt"
    if p.is_file():
        from atp_warp.control.anomaly.model import AnomalyScorer

        sc = AnomalyScorer(p)
        sc.name = "anomaly_model"
        return sc
    return AnalyticScorer()


def default_predictor(horizons_s, path: str | Path | None = None):
    """The trained :class:`IntentionPredictor` if its model file exists, else :class:`ConstantVelocityPredictor`."""
    p = Path(path) if path is not None else ASSETS / "intention" / "intention.pt"
    if p.is_file():
        from atp_warp.control.intention import IntentionPredictor

        pr = IntentionPredictor(p)
        pr.name = "intention_model"
        return pr
    return ConstantVelocityPredictor(horizons_s)


# ------------------------------------------------------------------------------------------ the pipeline
@dataclass
class PipelineRecord:
    """One refiner step, for logging (wearer side unless named robot)."""

    t: float
    q_h: np.ndarray
    tau_h: np.ndarray
    tau_r: np.ndarray
    tau_r_seq: np.ndarray
    s: float
    grad_s: np.ndarray  # ∂s/∂τ_e as the scorer gave it (robot side)
    tau_d: np.ndarray
    conditioning: float
    flag: int  # SafeRefiner flag: 0 ok, 1 non-finite input, 2 rejected solution


class _Ring:
    def __init__(self, n: int, width: int):
        self.buf = np.zeros((max(n, 1), width))
        self.count = 0

    def push(self, x) -> None:
        self.buf[:-1] = self.buf[1:]
        self.buf[-1] = x
        if self.count == 0:
            self.buf[:] = x  # start as if the first sample had been held
        self.count += 1


class ATPPipeline:
    """q_m → … → robot-side τ_d (module docstring). ``refiner`` is a :class:`SafeRefiner`."""

    def __init__(self, source, refiner=None, scorer=None, predictor=None, guidance: bool = True,
                 predict_points: int = 3, kinmap=None, keep_records: bool = True):
        from atp_warp.control.refiner import RefinerConfig, SafeRefiner
        from atp_warp.sim.exo.kinmap import default_kinmap

        self.source = source
        self.refiner = refiner if refiner is not None else SafeRefiner(RefinerConfig.load(grad_sign=-1.0))
        cfg = self.cfg = self.refiner.cfg
        if cfg.n_joints != 5:
            raise BadInput(f"pipeline: the refiner must have 5 joints (exo J1..J5), got {cfg.n_joints}")
        self.dt, self.N = cfg.dt, cfg.horizon
        self.horizon_s = cfg.dt * np.arange(1, self.N + 1)
        self.km = kinmap or default_kinmap()
        self.scorer = scorer if scorer is not None else default_scorer()
        self.predictor = predictor if predictor is not None else default_predictor(self.horizon_s)
        self.guidance = bool(guidance)
        if not 1 <= predict_points <= self.N:
            raise BadInput(f"pipeline: predict_points must lie in [1, {self.N}], got {predict_points}")
        self._pts = np.unique(np.round(np.linspace(0, self.N - 1, predict_points)).astype(int)) if predict_points > 1 \
            else np.array([self.N - 1])
        self._feat = _Ring(int(self.scorer.window), NFEAT)
        self._qhist = _Ring(int(self.predictor.window), 10)
        self.t_next: float | None = None
        self.q_h = np.zeros(4)
        self.q_m = np.zeros(5)  # the exo's measured pose of the last good sample: E_m of τ_r on its branch
        self.tau_h = np.zeros(4)
        self._tau_r = np.zeros(5)
        self._tau_r_due = False  # q_h / τ_h changed since τ_r was mapped (the map runs only when τ_r is read)
        self.tau_r_seq = np.zeros((self.N, 5))
        self.s, self.grad_s = 0.0, np.zeros(5)
        self.tau_d = np.zeros(5)  # wearer side
        self.conditioning = float("nan")
        self.refined = 0  # refiner steps so far
        self.keep_records = bool(keep_records)  # False: no per-step log (a long hardware run)
        self.records: list[PipelineRecord] = []

    @property
    def tau_r(self) -> np.ndarray:
        """τ_r = J⁻ᵀ(q_h) τ_h [5] of the last good sample, with E_m at the measured exo pose q_m (f has two
        branches; the exo is on one), evaluated on first read."""
        if self._tau_r_due:
            self._tau_r = self.km.torque_to_exo(self.q_h, self.tau_h, q_m=self.q_m)
            self._tau_r_due = False
        return self._tau_r

    # ---- pieces ------------------------------------------------------------------------------------------
    def _tau_h(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return np.asarray(self.source.tau_h(t, q_h), float)  # hw.stack's sources and any object with tau_h

    def _stateless(self):
        """The source's τ_h(q_h) where it depends on the pose alone (``stateless``: GravityAssist), else None."""
        return (lambda q_h: self.source.tau_h(0.0, q_h)) if getattr(self.source, "stateless", False) else None

    def predicted_tau_r(self, q_m: np.ndarray) -> np.ndarray:
        """τ_r at the N_p future points: J⁻ᵀ(f⁻¹(q̂_m)) τ_h at ``predict_points`` of them, linear in between."""
        q_hat = self.predictor.predict(self._qhist.buf[:, :5], self._qhist.buf[:, 5:])
        hs = np.asarray(self.predictor.horizons_s, float)
        q_pred = np.stack([np.interp(self.horizon_s, hs, q_hat[:, j]) for j in range(5)], axis=1)
        if not np.isfinite(q_pred).all():
            return np.tile(self.tau_r, (self.N, 1))
        grav = self._stateless()
        pts = []
        for k in self._pts:
            qh = self.km.inverse(q_pred[k])
            pts.append(self.km.torque_to_exo(qh, grav(qh) if grav is not None else self.tau_h, q_m=q_pred[k]))
        pts = np.asarray(pts)
        if len(self._pts) == 1:
            return np.tile(pts[0], (self.N, 1))
        return np.stack([np.interp(np.arange(self.N), self._pts, pts[:, j]) for j in range(5)], axis=1)

    # ---- the step ----------------------------------------------------------------------------------------
    def step(self, t: float, q_m, qd_m, theta, thetad, tau_e, q_h=None) -> np.ndarray:
        """One IMU sample; returns the robot-side desired interaction torque −τ_d [5] in force after it.

        q_h: the measured wearer pose [4] (IMUs), else f⁻¹(q_m). Non-finite sensors never reach the maps:
        τ_h/τ_r are held, and the refiner's fallback (hold and decay) takes over through a non-finite τ_r
        sequence.
        """
        q_m, qd_m = np.asarray(q_m, float), np.asarray(qd_m, float)
        ok = bool(np.isfinite(q_m).all() and np.isfinite(qd_m).all())
        if q_h is not None:
            q_h = np.asarray(q_h, float)
            ok = ok and bool(np.isfinite(q_h).all())
        if ok:
            self.q_h = self.km.inverse(q_m) if q_h is None else q_h.copy()
            self.q_m = q_m.copy()
            self.tau_h = self._tau_h(t, self.q_h)
            self._tau_r_due = True  # τ_r = J⁻ᵀ(q_h) τ_h, mapped when read (refiner steps, logging)
        if self.t_next is None:
            self.t_next = t
        if t + 1e-9 < self.t_next:
            return -self.tau_d
        while self.t_next <= t + 1e-9:
            self.t_next += self.dt
        x = np.concatenate([q_m, qd_m, np.asarray(theta, float), np.asarray(thetad, float), np.asarray(tau_e, float)])
        if ok and np.isfinite(x).all():
            self._qhist.push(np.concatenate([q_m, qd_m]))
            self._feat.push(x)
            self.tau_r_seq = self.predicted_tau_r(q_m)
            self.s, self.grad_s = self.scorer.score_and_grad(self._feat.buf.copy())
            self.conditioning = self.km.conditioning(self.q_h)
            seq = self.tau_r_seq
        else:
            seq = np.full((self.N, 5), np.nan)  # SafeRefiner: hold the last safe τ_d and decay to zero
        grad = np.asarray(self.grad_s, float) if self.guidance else np.zeros(5)
        s = float(self.s) if self.guidance else 0.0
        self.tau_d = self.refiner.step(seq, s, grad)
        self.refined += 1
        if not self.keep_records:
            return -self.tau_d
        self.records.append(PipelineRecord(t, self.q_h.copy(), self.tau_h.copy(), self.tau_r.copy(),
                                           np.array(self.tau_r_seq, copy=True), float(self.s),
                                           np.array(self.grad_s, float), self.tau_d.copy(), self.conditioning,
                                           self.refiner.flag))
        return -self.tau_d

    def record(self) -> dict[str, np.ndarray]:
        """The refiner-rate log as arrays: t, q_h, tau_h, tau_r, tau_d, s, grad_s, conditioning, flag."""
        r = self.records
        return {"t": np.array([x.t for x in r]), "q_h": np.array([x.q_h for x in r]).reshape(-1, 4),
                "tau_h": np.array([x.tau_h for x in r]).reshape(-1, 4),
                "tau_r": np.array([x.tau_r for x in r]).reshape(-1, 5),
                "tau_d": np.array([x.tau_d for x in r]).reshape(-1, 5), "s": np.array([x.s for x in r]),
                "grad_s": np.array([x.grad_s for x in r]).reshape(-1, 5),
                "conditioning": np.array([x.conditioning for x in r]), "flag": np.array([x.flag for x in r])}

