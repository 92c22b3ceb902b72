"""Single-instance torque refiner: ``opt_all`` solved by proxsuite (dense, warm-started) for hw/play at 100 Hz.

One :class:`TorqueRefiner` holds one proxsuite QP, initialised once; each :meth:`TorqueRefiner.step` only
refreshes the data that changed (preallocated numpy buffers, ``qp.update(...)``, ``qp.solve()`` warm-started
from the previous result) and returns the torque at the look-ahead point. The anomaly sensitivity g enters
the QP matrices (condensed: H gains ``w_s B^T B``; full: A holds ``-dt g^T``), so those are refreshed too,
but only when g changed since the previous step.

The solver's answer is made exactly feasible by :func:`qp.repair` (clip into U, forward-simulate, clip into
T), a move of at most the solver tolerance, then put on a grid (:func:`grid_path`, at most half a quantum more),
so every applied torque lies in T and every rate in U, and refiners almost always agree bit for bit on the same
data (see :func:`quantise`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite

from .qp import CondensedQP, FullQP, RefinerConfig, check_limits, repair


_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


@dataclass
class RefinerSolution:
    """Full refined horizon of one step (wearer-side torques; the robot side tracks -tau_d)."""

    tau_d: np.ndarray  # (N, n) tau_d^{t+1..t+N} [N m]
    u_d: np.ndarray  # (N, n) u_d^{t..t+N-1} [N m/s]
    s: np.ndarray  # (N,) linearised anomaly score s^{t+1..t+N}
    tau_applied: np.ndarray  # (n,) tau_d at the look-ahead point, = tau_d[lookahead - 1]
    iterations: int  # proxsuite iterations of this step
    status: str  # proxsuite status name


TAU_QUANTUM = 2.0**-20  # [N m] the refined torque's grid (~9.5e-7; docs/emg.md "Reproducibility")


def quantise(tau: np.ndarray) -> np.ndarray:
    """Round ``tau`` in place to the TAU_QUANTUM grid (exact: a power of two). proxsuite's solution of the same
    data differs between refiners and processes (by where its buffers happen to be aligned): in the last bits,
    and where that changes its iteration count, by up to its tolerance (eps_abs 1e-9: 6e-10 N m measured). The
    closed loops of the EMG study and of the singularity scenario amplified such differences into a few % of a
    muscle's activation and 0.4 N m of guidance bias. A value that disagrees by d lands on another grid point
    with probability d / TAU_QUANTUM: 6e-4 at the measured 6e-10, ≤ 1e-3 at eps_abs, ~1e-9 for last bits. The grid
    is 1.4e-5 of an AK80 torque code (0.07 N m). A tighter tolerance instead costs iterations and stalls with T
    active (eps_abs 1e-11: 45 instead of 2.6 iterations per step on tests/test_refiner.py's smooth loop at 1.5 T,
    6 cold re-inits on bench/refiner.py's trajectory at 1.5 T; docs/benchmarks.md)."""
    np.round(tau * (1.0 / TAU_QUANTUM), out=tau)
    tau *= TAU_QUANTUM
    return tau


def grid_path(tau: np.ndarray, tau0: np.ndarray, v_lo: np.ndarray, v_hi: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """The feasible path ``tau`` (k, n) after ``tau0`` put on the grid in place, staying exactly feasible: each
    point is rounded (:func:`quantise`), then clipped into [previous + dt u_min, previous + dt u_max] and into T
    (``lim``: the refiner's (tau_min, tau_max, ...)). The rate interval always meets T (it holds the previous
    point, which is in T), and clipping a point of the interval into T keeps it there, so every step is in U and
    every point in T."""
    lo, hi = lim[0].reshape(-1), lim[1].reshape(-1)
    prev = tau0
    for k in range(tau.shape[0]):
        p = quantise(tau[k])
        np.minimum(np.maximum(p, prev + v_lo, out=p), prev + v_hi, out=p)
        np.minimum(np.maximum(p, lo, out=p), hi, out=p)
        prev = p
    return tau


class TorqueRefiner:
    """``opt_all`` for one exoskeleton, proxsuite dense, warm-started.

    Args:
        cfg: the refiner config (``RefinerConfig.load()`` when None).
        formulation: ``"condensed"`` (variables v = u_d dt; T as inequality rows, U as proxsuite's box) or
            ``"full"`` (tau_d, u_d, s with the dynamics as equalities; T, U as the box); default from cfg.
        eps_abs: proxsuite tolerance (default from cfg).
    """

    def __init__(self, cfg: RefinerConfig | None = None, formulation: str | None = None,
                 eps_abs: float | None = None):  # fmt: skip
        self.cfg = cfg = cfg if cfg is not None else RefinerConfig.load()
        self.formulation = formulation or cfg.prox.formulation
        if self.formulation not in ("condensed", "full"):
            raise ValueError(f"formulation must be condensed|full, got {self.formulation!r}")
        N, n = cfg.horizon, cfg.n_joints
        self.N, self.n = N, n
        self._tau0 = np.zeros(n)
        self._g_bytes = b""  # raw bytes of the last gradient; b"" forces the first matrix update
        if self.formulation == "condensed":
            self.prob = CondensedQP(cfg)
        else:
            self.prob = FullQP(cfg)
        self.prob.build(np.zeros((N, n)), 0.0, np.zeros(n), self._tau0)
        self._eps_abs = eps_abs
        self._new_qp()
        self._lim = (cfg.tau_min, cfg.tau_max, cfg.u_min, cfg.u_max)
        self._lo_v, self._hi_v = cfg.u_min * cfg.dt, cfg.u_max * cfg.dt
        self._applied = np.zeros(n)
        self._s0 = 0.0
        self.cold_solves = 0  # steps that fell back to a fresh proxsuite init (see _cold_solve)
        self._la = cfg.lookahead

    def _new_qp(self) -> None:
        """A fresh proxsuite QP on the problem's current data, solved cold; later solves warm-start."""
        p, ps = self.prob, self.cfg.prox
        if self.formulation == "condensed":
            qp = proxsuite.proxqp.dense.QP(p.nv, 0, p.nv, box_constraints=True)
        else:
            qp = proxsuite.proxqp.dense.QP(p.nx, p.neq, 0, box_constraints=True)
        st = qp.settings
        st.eps_abs = ps.eps_abs if self._eps_abs is None else self._eps_abs
        st.eps_rel = ps.eps_rel
        st.max_iter = ps.max_iter
        st.verbose = False
        # Never infeasible (0 in U, tau0 clamped into T) and H > 0: proxsuite's infeasibility tests can only
        # misfire here (they did, warm-started across very different instances), so they are switched off.
        st.eps_primal_inf = 0.0
        st.eps_dual_inf = 0.0
        if self.formulation == "condensed":
            qp.init(p.H, p.h, None, None, p.C, p.l, p.u, p.v_lo, p.v_hi)
        else:
            qp.init(p.H, p.h, p.A, p.b, None, None, None, p.x_lo, p.x_hi)
        qp.solve()
        st.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self.qp = qp

    def _cold_solve(self) -> None:
        """Start over with a fresh QP. Warm-started across a jump to an unrelated instance, proxsuite can stall
        until max_iter, and the same object then stays stalled (a re-init or cold re-solve did not recover)."""
        self.cold_solves += 1
        self._new_qp()

    def set_limits(self, tau_min=None, tau_max=None, u_min=None, u_max=None) -> None:
        """Change T and/or U at run time (per-joint arrays; None keeps the current one)."""
        lim = [np.asarray(a, float).copy() if a is not None else b
               for a, b in zip((tau_min, tau_max, u_min, u_max), self._lim)]  # fmt: skip
        check_limits(*lim)
        self._lim = tuple(lim)
        self._lo_v, self._hi_v = lim[2] * self.cfg.dt, lim[3] * self.cfg.dt
        if self.formulation == "condensed":
            self.prob.set_T(lim[0], lim[1])
            self.prob.v_lo[:] = np.tile(self._lo_v, self.N)
            self.prob.v_hi[:] = np.tile(self._hi_v, self.N)
            self.qp.update(l_box=self.prob.v_lo, u_box=self.prob.v_hi)
        else:
            nt = self.N * self.n
            self.prob.x_lo[:nt], self.prob.x_hi[:nt] = np.tile(lim[0], self.N), np.tile(lim[1], self.N)
            self.prob.x_lo[nt : 2 * nt], self.prob.x_hi[nt : 2 * nt] = np.tile(lim[2], self.N), np.tile(lim[3], self.N)
            self.qp.update(l_box=self.prob.x_lo, u_box=self.prob.x_hi)

    def step(self, tau_r_seq: np.ndarray, s: float, grad_s: np.ndarray, tau_prev: np.ndarray) -> np.ndarray:
        """One refinement step; returns tau_d at the look-ahead point, shape (n,) (wearer side).

        Args:
            tau_r_seq: (N, n) reference torques tau_r^{t+1..t+N} from the intention predictor [N m].
            s: current anomaly score s^t.
            grad_s: df_a/dtau_e, (n,) for the whole horizon or (N, n) per step (times cfg.grad_sign).
            tau_prev: (n,) tau_d^t, the previous desired torque; clamped into T.
        Returns the applied torque (a view of an internal buffer: copy it to keep it); the whole horizon is
        :meth:`solution`. The matrices are refreshed only when g differs from the previous step's.
        """
        lim = self._lim
        grad_s = np.asarray(grad_s, dtype=np.float64)
        tau0 = np.minimum(np.maximum(tau_prev, lim[0], out=self._tau0), lim[1], out=self._tau0)
        gb = grad_s.tobytes()  # the matrices change only with g: compare the raw bytes (cheapest test)
        new_g = gb != self._g_bytes
        p, qp = self.prob, self.qp
        if new_g:
            p.set_grad(grad_s)  # (n,) broadcasts over the horizon; applies cfg.grad_sign; checks the shape
            self._g_bytes = gb
        p.set_vectors(tau_r_seq, s, tau0)
        if self.formulation == "condensed":
            if new_g:
                qp.update(H=p.H, g=p.h, l=p.l, u=p.u)
            else:
                qp.update(g=p.h, l=p.l, u=p.u)
        elif new_g:
            qp.update(g=p.h, A=p.A, b=p.b)
        else:
            qp.update(g=p.h, b=p.b)
        qp.solve()
        if qp.results.info.status != _SOLVED:
            self._cold_solve()
        self._s0 = float(s)
        # applied point: the repaired solution's entry la (repair, then grid_path), without the rest of the horizon
        x = self.qp.results.x
        out = self._applied
        if self._la == 1 and self.formulation == "condensed":  # the default: a few small numpy calls
            np.minimum(np.maximum(x[: self.n], self._lo_v, out=out), self._hi_v, out=out)
            out += tau0
            np.minimum(np.maximum(out, lim[0], out=out), lim[1], out=out)
            return grid_path(out[None, :], tau0, self._lo_v, self._hi_v, lim)[0]
        out[:] = self._path()[self._la - 1]
        return out

    def _path(self) -> np.ndarray:
        """The last solve's refined horizon tau_d (N, n): proxsuite's increments repaired (:func:`repair`), then
        put on the grid (:func:`grid_path`); what :meth:`step` applies and :meth:`solution` reports."""
        x = self.qp.results.x
        v = x if self.formulation == "condensed" else x[self.N * self.n : 2 * self.N * self.n] * self.cfg.dt
        tau, _ = repair(self.cfg, v, self._tau0, self._lim)
        return grid_path(tau, self._tau0, self._lo_v, self._hi_v, self._lim)

    def solution(self) -> RefinerSolution:
        """The whole refined horizon of the last :meth:`step` (repaired to be exactly feasible)."""
        cfg = self.cfg
        tau = self._path()
        u = np.diff(tau, axis=0, prepend=self._tau0[None, :]) / cfg.dt
        u = np.clip(u, self._lim[2], self._lim[3])  # removes a rounding ulp of the division only
        s = self._s0 + np.cumsum(np.sum(self.prob.g2d * u * cfg.dt, axis=1))
        return RefinerSolution(
            tau_d=tau, u_d=u, s=s, tau_applied=tau[cfg.lookahead - 1].copy(),
            iterations=int(self.qp.results.info.iter), status=self.qp.results.info.status.name,
        )  # fmt: skip

    def raw(self) -> np.ndarray:
        """proxsuite's primal solution of the last step, unrepaired (condensed: v; full: [tau, u, s])."""
        return np.array(self.qp.results.x)
