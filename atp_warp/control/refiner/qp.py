"""The refinement QP ``opt_all`` of the paper: configuration, condensed and full (non-condensed) matrices.

Paper eq. (opt_all), with t the current refiner step and N = N_p the horizon::

    min_{tau_d, u_d, s}  sum_{i=t}^{t+N} ||tau_d^i - tau_r^i||_Q^2 + ||u_d^i||_R^2 + w_s (s^i)^2
    s.t.  tau_d^{i+1} = tau_d^i + u_d^i dt
          s^{i+1}     = s^i + g_i^T u_d^i dt,        g_i = df_a/dtau_e (linearised anomaly sensitivity)
          tau_d in T = [tau_min, tau_max],  u_d in U = [u_min, u_max]

The i = t terms of tau_d and s are constants (tau_d^t = the previous desired torque, s^t = the current score)
and u_d^{t+N} enters only its own cost, so it is 0 at the optimum. What remains is N steps of
u_d^{t..t+N-1} and N future points tau_d^{t+1..t+N}, s^{t+1..t+N}; the caller gives the N future reference
points tau_r^{t+1..t+N} (the intention predictor's 70 ms window) and g for each of the N steps (or one g for
all). The applied torque is tau_d at the look-ahead point i = t + lookahead (10 ms: i = t+1).

Sign convention (paper): tau_d is the assistive torque delivered to the WEARER; the desired interaction torque
on the robot side, the one the passivity controller tracks, is ``-tau_d`` (:func:`robot_side`). g must be the
sensitivity of s to the wearer-side torque (``grad_sign`` in the config flips a robot-side gradient).

Both formulations minimise J/2 (same minimiser as J) in proxsuite's form ``1/2 x^T H x + h^T x``:

* **condensed** — variables ``v = u_d dt`` only (the per-step torque increment in N m; a fixed diagonal scaling
  of u_d that keeps the Hessian O(1)), stacked step-major ``v[k*n + j]``. tau_d and s are eliminated by the
  dynamics: ``tau = 1 (x) tau0 + Lk v`` with ``Lk = L (x) I_n`` (L = lower-triangular ones) and
  ``s = s0 1 + B v`` with ``B = L G``, ``G[k, k*n+j] = g[k, j]``. Then
  ``H = Lk^T Qb Lk + Rb/dt^2 + w_s B^T B``, ``h = Lk^T Qb (1 (x) tau0 - tau_r) + w_s s0 B^T 1``, the T box
  becomes the rows ``tau_min - tau0 <= Lk v <= tau_max - tau0`` and U the box ``dt u_min <= v <= dt u_max``.
  Because g changes every step, H changes with it (by the rank-N term w_s B^T B).
* **full** — variables ``x = [tau^1..tau^N (N n), u^0..u^{N-1} (N n), s^1..s^N (N)]`` in the paper's own
  units; ``H = diag(Qb, Rb, w_s I)``, ``h = [-Qb tau_r, 0, 0]``; the dynamics are the equality rows
  ``A x = b`` (g enters A); T and U are box rows on the tau and u blocks, s is free.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from atp_warp.config import BadInput, load_config


def _per_joint(d: dict[str, Any], key: str, n: int, positive: bool = False) -> np.ndarray:
    if key not in d:
        raise BadInput(f"refiner config: missing key '{key}'")
    a = np.asarray(d[key], dtype=np.float64).reshape(-1)
    if a.size == 1:
        a = np.full(n, a[0])
    if a.size != n or not np.all(np.isfinite(a)):
        raise BadInput(f"refiner config: '{key}' must be {n} finite numbers (or one), got {d[key]!r}")
    if positive and np.any(a <= 0):
        raise BadInput(f"refiner config: '{key}' must be > 0 (diagonal SPD weight), got {d[key]!r}")
    return a


@dataclass(frozen=True)
class ProxSettings:
    formulation: str = "condensed"  # condensed | full
    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 1000


@dataclass(frozen=True)
class WarpSettings:
    dtype: str = "float32"  # float32 | float64
    iterations: int = 100
    adapt_every: int = 10  # per-world rho adaptation period (0: fixed)
    rho_tau: float = 0.2  # ADMM penalties, times rho (which starts at mean diag H0)
    rho_u: float = 1.2
    sigma: float = 1e-6  # times mean diag H0
    alpha: float = 1.6


@dataclass(frozen=True)
class SafetySettings:
    """Input guards of :class:`~atp_warp.control.refiner.safe.SafeRefiner` (``safety:`` in refiner.yaml)."""

    fallback_decay_s: float = 0.2  # non-finite input: hold the last safe tau_d, decaying to 0 with this time constant
    tau_r_factor: float = 2.0  # tau_r is clipped into factor * T before the QP (a target beyond T only pushes to T)
    grad_max: float = 1.0e3  # |df_a/dtau_e| per entry is clipped to this
    s_max: float = 1.0e3  # |s| is clipped to this


@dataclass(frozen=True)
class RefinerConfig:
    """Parameters of ``opt_all`` (configs/refiner.yaml); arrays are per joint, shape (n_joints,)."""

    n_joints: int
    dt: float  # Δt [s]
    horizon: int  # N_p
    lookahead: int  # applied point i = t + lookahead (1..N_p)
    Q: np.ndarray
    R: np.ndarray
    w_s: float
    grad_sign: float
    tau_min: np.ndarray  # T [N m]
    tau_max: np.ndarray
    u_min: np.ndarray  # U [N m/s]
    u_max: np.ndarray
    prox: ProxSettings = field(default_factory=ProxSettings)
    warp: WarpSettings = field(default_factory=WarpSettings)
    safety: SafetySettings = field(default_factory=SafetySettings)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RefinerConfig":
        try:
            n = int(d["n_joints"])
            dt = float(d["dt_s"])
            horizon_s, lookahead_s = float(d["horizon_s"]), float(d.get("lookahead_s", d["dt_s"]))
            w_s, grad_sign = float(d.get("w_s", 1.0)), float(d.get("grad_sign", 1.0))
            prox = ProxSettings(**d.get("prox", {}))
            warp = WarpSettings(**d.get("warp", {}))
            safety = SafetySettings(**d.get("safety", {}))
        except KeyError as e:
            raise BadInput(f"refiner config: missing key {e}") from None
        except (TypeError, ValueError) as e:
            raise BadInput(f"refiner config: {e}") from None
        if n < 1 or not dt > 0 or not horizon_s >= dt * 0.999:
            raise BadInput("refiner config: need n_joints >= 1, dt_s > 0 and horizon_s >= dt_s")
        horizon = int(round(horizon_s / dt))
        lookahead = int(round(lookahead_s / dt))
        if not 1 <= lookahead <= horizon:
            raise BadInput(f"refiner config: lookahead_s must lie in [dt_s, horizon_s], got {lookahead_s}")
        if not (w_s >= 0 and grad_sign in (1.0, -1.0)):
            raise BadInput("refiner config: need w_s >= 0 and grad_sign = +1 or -1")
        if prox.formulation not in ("condensed", "full"):
            raise BadInput(f"refiner config: prox.formulation must be condensed|full, got {prox.formulation!r}")
        if warp.dtype not in ("float32", "float64") or warp.iterations < 1 or warp.adapt_every < 0:
            raise BadInput("refiner config: warp.dtype must be float32|float64, iterations >= 1, adapt_every >= 0")
        if not (warp.rho_tau > 0 and warp.rho_u > 0 and warp.sigma > 0 and 0 < warp.alpha < 2):
            raise BadInput("refiner config: warp needs rho_tau, rho_u, sigma > 0 and 0 < alpha < 2")
        if not (safety.fallback_decay_s > 0 and safety.tau_r_factor >= 1 and safety.grad_max > 0 and safety.s_max > 0):
            raise BadInput("refiner config: safety needs fallback_decay_s > 0, tau_r_factor >= 1, grad_max, s_max > 0")
        cfg = cls(
            n_joints=n, dt=dt, horizon=horizon, lookahead=lookahead,
            Q=_per_joint(d, "Q", n, positive=True), R=_per_joint(d, "R", n, positive=True),
            w_s=w_s, grad_sign=grad_sign,
            tau_min=_per_joint(d, "tau_min_nm", n), tau_max=_per_joint(d, "tau_max_nm", n),
            u_min=_per_joint(d, "u_min_nm_s", n), u_max=_per_joint(d, "u_max_nm_s", n),
            prox=prox, warp=warp, safety=safety,
        )  # fmt: skip
        check_limits(cfg.tau_min, cfg.tau_max, cfg.u_min, cfg.u_max)
        return cfg

    @classmethod
    def load(cls, name: str = "refiner", **overrides: Any) -> "RefinerConfig":
        """``configs/<name>.yaml``; ``overrides`` replace top-level keys (e.g. ``n_joints=3, Q=1.0``)."""
        d = dict(load_config(name))
        d.update(overrides)
        return cls.from_dict(d)


def check_limits(tau_min, tau_max, u_min, u_max) -> None:
    """T and U must be boxes that contain "hold the torque": tau_min <= tau_max and u_min <= 0 <= u_max.

    Then u_d = 0 is feasible from any tau0 in T, so the QP is never infeasible (tau0 is clamped into T).
    """
    if np.any(np.asarray(tau_min) > np.asarray(tau_max)):
        raise BadInput("refiner limits: tau_min must be <= tau_max")
    if np.any(np.asarray(u_min) > 0) or np.any(np.asarray(u_max) < 0):
        raise BadInput("refiner limits: need u_min <= 0 <= u_max (holding the torque must be allowed)")


def robot_side(tau_d: np.ndarray) -> np.ndarray:
    """Desired interaction torque on the robot side: ``-tau_d`` (paper; tau_d is what the wearer receives)."""
    return -np.asarray(tau_d)


def lower_ones(N: int) -> np.ndarray:
    """L[k, m] = 1 for m <= k: prefix sums over the horizon (tau^{k+1} = tau^0 + sum_{m<=k} v_m)."""
    return np.tril(np.ones((N, N)))


def grad_per_step(cfg: RefinerConfig, grad: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """g as (N, n), times grad_sign: a (n,) gradient is used for every step of the horizon."""
    g = np.asarray(grad, dtype=np.float64)
    if out is None:
        out = np.empty((cfg.horizon, cfg.n_joints))
    if g.shape == (cfg.n_joints,) or g.shape == (cfg.horizon, cfg.n_joints):
        np.multiply(g, cfg.grad_sign, out=out)
        return out
    raise ValueError(f"grad_s must have shape ({cfg.n_joints},) or ({cfg.horizon}, {cfg.n_joints}), got {g.shape}")


class CondensedQP:
    """Condensed ``opt_all`` (variables v = u_d dt, step-major); buffers preallocated for the real-time loop."""

    def __init__(self, cfg: RefinerConfig):
        self.cfg = cfg
        N, n, dt = cfg.horizon, cfg.n_joints, cfg.dt
        self.N, self.n, self.nv = N, n, N * n
        self.L = lower_ones(N)
        self.Lk = np.kron(self.L, np.eye(n))  # tau = tau0 + Lk v
        Qb = np.tile(cfg.Q, N)
        self.Qb = Qb
        self.LkTQ = self.Lk.T * Qb  # Lk^T Qb
        self.H0 = self.LkTQ @ self.Lk + np.diag(np.tile(cfg.R, N) / dt**2)
        self.C = self.Lk  # T rows
        self.t_lo, self.t_hi = cfg.tau_min.copy(), cfg.tau_max.copy()  # T (settable)
        self.v_lo, self.v_hi = np.tile(cfg.u_min * dt, N), np.tile(cfg.u_max * dt, N)  # dt U
        # B^T B = (L^T L (x) 1 1^T) * (g g^T) with g flattened step-major, and B^T 1 = (N - k) g[k, :]:
        # H and the s0 term of h are elementwise products with precomputed matrices (a 1 kHz-cheap update).
        self._LTLw = np.kron(self.L.T @ self.L, np.ones((n, n))) * cfg.w_s
        self._cnt = np.repeat(np.arange(N, 0, -1, dtype=float), n) * cfg.w_s  # w_s (N - k) for entry (k, j)
        # per-call buffers (few numpy calls per step: each costs ~0.5 us)
        self.H = self.H0.copy()
        self.h = np.zeros(self.nv)
        self._lu = np.zeros((2, N, n))  # T rows' bounds: [t_lo - tau0; t_hi - tau0] per step
        self.l, self.u = self._lu[0].reshape(-1), self._lu[1].reshape(-1)  # views
        self._lim = np.stack([self.t_lo, self.t_hi])[:, None, :]  # (2, 1, n) copy: change T with set_T
        self.g = np.zeros(self.nv)  # g flattened step-major (times grad_sign)
        self.g2d = self.g.reshape(N, n)  # view
        # h = [Lk^T Qb | w_s B^T 1] @ [tau0 - tau_r ; s0]: one product (the last column is set with g)
        self._Mh = np.zeros((self.nv, self.nv + 1))
        self._Mh[:, : self.nv] = self.LkTQ
        self.B1 = self._Mh[:, self.nv]  # view: w_s B^T 1
        self._e = np.zeros(self.nv + 1)
        self._e2d = self._e[: self.nv].reshape(N, n)  # view

    def set_T(self, t_lo: np.ndarray, t_hi: np.ndarray) -> None:
        """Change the torque box T (per joint)."""
        self.t_lo[:], self.t_hi[:] = t_lo, t_hi
        self._lim[0, 0], self._lim[1, 0] = t_lo, t_hi

    def set_grad(self, grad: np.ndarray) -> np.ndarray:
        """H = H0 + w_s B^T B for this g; also w_s B^T 1 for :meth:`set_vectors`. Returns H."""
        g = grad_per_step(self.cfg, grad, out=self.g2d).reshape(-1)
        np.multiply.outer(g, g, out=self.H)
        self.H *= self._LTLw
        self.H += self.H0
        np.multiply(self._cnt, g, out=self.B1)
        return self.H

    def set_vectors(self, tau_r_seq: np.ndarray, s0: float, tau0: np.ndarray) -> None:
        """h, l, u for this (tau_r, s0, tau0); call :meth:`set_grad` first (B^T 1 must be current)."""
        np.subtract(tau0, tau_r_seq, out=self._e2d)  # (N, n): tau0 - tau_r^k
        self._e[self.nv] = s0
        np.matmul(self._Mh, self._e, out=self.h)
        np.subtract(self._lim, tau0, out=self._lu)  # T rows: t_lo - tau0 <= Lk v <= t_hi - tau0

    def B(self) -> np.ndarray:
        """B = L G (N, N n): s = s0 + B v (explicit, for tests)."""
        G = np.zeros((self.N, self.nv))
        for k in range(self.N):
            G[k, k * self.n : (k + 1) * self.n] = self.g[k * self.n : (k + 1) * self.n]
        return self.L @ G

    def build(self, tau_r_seq, s0, grad, tau0):
        """(H, h, C, l, u, v_lo, v_hi) for one instance (fresh copies: for tests and references)."""
        self.set_grad(grad)
        self.set_vectors(np.asarray(tau_r_seq, float), float(s0), np.asarray(tau0, float))
        return self.H.copy(), self.h.copy(), self.C, self.l.copy(), self.u.copy(), self.v_lo, self.v_hi

    def objective(self, v: np.ndarray, tau_r_seq, s0, grad, tau0) -> float:
        """J of the paper (not halved) at increments v, by forward simulation — an independent evaluation."""
        tau, u, s = rollout(self.cfg, v, s0, grad, tau0)
        cfg = self.cfg
        e = tau - np.asarray(tau_r_seq)
        return float(np.sum(e * e * cfg.Q) + np.sum(u * u * cfg.R) + cfg.w_s * np.sum(s * s))


class FullQP:
    """Non-condensed ``opt_all``: x = [tau (N n), u (N n), s (N)], dynamics as equalities A x = b."""

    def __init__(self, cfg: RefinerConfig):
        self.cfg = cfg
        N, n, dt = cfg.horizon, cfg.n_joints, cfg.dt
        self.N, self.n = N, n
        nt = N * n
        self.nx, self.neq = 2 * nt + N, nt + N
        self.H = np.diag(np.concatenate([np.tile(cfg.Q, N), np.tile(cfg.R, N), np.full(N, cfg.w_s)]))
        A = np.zeros((self.neq, self.nx))
        A[:nt, :nt] = np.eye(nt) - np.eye(nt, k=-n)  # tau^{k+1} - tau^k
        A[:nt, nt : 2 * nt] = -dt * np.eye(nt)  # - dt u^k
        A[nt:, 2 * nt :] = np.eye(N) - np.eye(N, k=-1)  # s^{k+1} - s^k
        self.A = A  # the block A[nt:, nt:2nt] = -dt G is set per call
        self.b = np.zeros(self.neq)
        self.h = np.zeros(self.nx)
        big = 1e20  # s is free; proxsuite treats |bound| >= 1e20 as infinite
        self.x_lo = np.concatenate([np.tile(cfg.tau_min, N), np.tile(cfg.u_min, N), np.full(N, -big)])
        self.x_hi = np.concatenate([np.tile(cfg.tau_max, N), np.tile(cfg.u_max, N), np.full(N, big)])
        self.g2d = np.zeros((N, n))  # g per step (times grad_sign)
        self._Ag = A[nt:, nt : 2 * nt].reshape(N, N, n)  # view: row k, block k
        self._diag = np.arange(N)
        self._hq = self.h[:nt].reshape(N, n)  # view

    def set_grad(self, grad: np.ndarray) -> np.ndarray:
        g = grad_per_step(self.cfg, grad, out=self.g2d)
        self._Ag[self._diag, self._diag, :] = -self.cfg.dt * g
        return self.A

    def set_vectors(self, tau_r_seq: np.ndarray, s0: float, tau0: np.ndarray) -> None:
        np.multiply(tau_r_seq, -self.cfg.Q, out=self._hq)
        self.b[: self.n] = tau0
        self.b[self.N * self.n] = s0

    def build(self, tau_r_seq, s0, grad, tau0):
        """(H, h, A, b, x_lo, x_hi) for one instance (fresh copies)."""
        self.set_grad(grad)
        self.set_vectors(np.asarray(tau_r_seq, float), float(s0), np.asarray(tau0, float))
        return self.H, self.h.copy(), self.A.copy(), self.b.copy(), self.x_lo, self.x_hi

    def split(self, x: np.ndarray):
        """x -> (tau (N, n), u (N, n), s (N,))."""
        nt = self.N * self.n
        return x[:nt].reshape(self.N, self.n), x[nt : 2 * nt].reshape(self.N, self.n), x[2 * nt :]


def rollout(cfg: RefinerConfig, v: np.ndarray, s0: float, grad, tau0):
    """Forward-simulate the dynamics from increments v (N n,): (tau (N, n), u (N, n), s (N,))."""
    vv = np.asarray(v, float).reshape(cfg.horizon, cfg.n_joints)
    g = grad_per_step(cfg, grad)
    tau = np.asarray(tau0, float) + np.cumsum(vv, axis=0)
    s = float(s0) + np.cumsum(np.sum(g * vv, axis=1))
    return tau, vv / cfg.dt, s


def repair(cfg: RefinerConfig, v: np.ndarray, tau0: np.ndarray, lim: tuple | None = None):
    """Make a solver's increments exactly feasible (solvers stop at a residual, ~1e-7 N m here).

    ``tau = clip(tau0 + cumsum(clip(v, dt U)), T)`` and ``u = diff([tau0; tau]) / dt``. clip is monotone and
    1-Lipschitz, so each re-derived increment lies between 0 and the clipped v_k (tau0 in T): every tau^k is in
    T and every u^k in U, and the move is at most the solver's constraint violation. ``lim`` =
    (tau_min, tau_max, u_min, u_max) overrides the config's limits. Returns (tau (N, n), u (N, n)).
    """
    t_lo, t_hi, u_lo, u_hi = (cfg.tau_min, cfg.tau_max, cfg.u_min, cfg.u_max) if lim is None else lim
    vv = np.clip(np.asarray(v, float).reshape(cfg.horizon, cfg.n_joints), u_lo * cfg.dt, u_hi * cfg.dt)
    tau = np.clip(np.asarray(tau0, float) + np.cumsum(vv, axis=0), t_lo, t_hi)
    u = np.diff(tau, axis=0, prepend=np.asarray(tau0, float)[None, :]) / cfg.dt
    return tau, np.clip(u, u_lo, u_hi)  # the last clip only removes a rounding ulp
