"""The refiner as it may face a device: no input can make it emit NaN or leave T and U (issue 6.5).

``SafeRefiner.step`` guards :class:`TorqueRefiner`:

* finite but absurd inputs are clipped before the QP: τ_r into ``tau_r_factor`` × T (a target beyond T only
  pushes τ_d to T), ∂f_a/∂τ_e entries to ±``grad_max``, s to ±``s_max``; τ_prev is clamped into T by the QP;
* a non-finite input (NaN/Inf anywhere in τ_r, s, ∂f_a/∂τ_e or τ_prev), or a solver answer that is not finite
  or not inside T and U, selects the **fallback**: hold the torque in force (τ_prev if finite, else the last
  safe τ_d) and decay it to zero, τ ← τ · exp(−Δt / ``fallback_decay_s``), the step clipped into Δt·U and the
  torque into T.
  ``flag`` is 1 for a non-finite input, 2 for a rejected solver answer, 0 otherwise.
The first good input after a fallback solves normally again (the QP starts from the decayed τ_d, so the
rate limit holds across the switch).
"""

from __future__ import annotations

import math

import numpy as np

from .prox import TorqueRefiner
from .qp import RefinerConfig

OK, NONFINITE_INPUT, BAD_SOLUTION = 0, 1, 2


class SafeRefiner:
    def __init__(self, cfg: RefinerConfig | None = None, formulation: str | None = None):
        self.refiner = TorqueRefiner(cfg, formulation)
        self.cfg = c = self.refiner.cfg
        self.tau_safe = np.zeros(c.n_joints)  # last applied, always finite and inside T
        self._decay = math.exp(-c.dt / c.safety.fallback_decay_s)
        self._r_lo, self._r_hi = c.safety.tau_r_factor * c.tau_min, c.safety.tau_r_factor * c.tau_max
        self.flag = OK
        self.counts = {"ok": 0, "nonfinite_input": 0, "bad_solution": 0}

    def _fallback(self, flag: int, tau_prev: np.ndarray) -> np.ndarray:
        """Decay from the torque in force: τ_prev when it is finite (clamped into T), else the last safe τ_d."""
        c = self.cfg
        start = np.clip(tau_prev, c.tau_min, c.tau_max) if np.isfinite(tau_prev).all() else self.tau_safe
        step = np.clip(start * self._decay - start, c.u_min * c.dt, c.u_max * c.dt)
        self.tau_safe = np.clip(start + step, c.tau_min, c.tau_max)
        self.flag = flag
        self.counts["nonfinite_input" if flag == NONFINITE_INPUT else "bad_solution"] += 1
        return self.tau_safe.copy()

    def step(self, tau_r_seq, s, grad_s, tau_prev=None) -> np.ndarray:
        """Refined τ_d to apply (wearer side, shape (n,)); ``tau_prev`` defaults to the last applied τ_d."""
        c = self.cfg
        tau_r_seq = np.asarray(tau_r_seq, dtype=np.float64)
        grad_s = np.asarray(grad_s, dtype=np.float64)
        tau_prev = self.tau_safe if tau_prev is None else np.asarray(tau_prev, dtype=np.float64)
        s = float(s)
        if not (np.isfinite(tau_r_seq).all() and np.isfinite(grad_s).all() and np.isfinite(tau_prev).all()
                and math.isfinite(s)):
            return self._fallback(NONFINITE_INPUT, tau_prev)
        tau = self.refiner.step(np.clip(tau_r_seq, self._r_lo, self._r_hi),
                                min(max(s, -c.safety.s_max), c.safety.s_max),
                                np.clip(grad_s, -c.safety.grad_max, c.safety.grad_max), tau_prev)
        prev = np.clip(tau_prev, c.tau_min, c.tau_max)
        du = tau - prev
        tol = 1e-9
        if not (np.isfinite(tau).all() and (tau >= c.tau_min - tol).all() and (tau <= c.tau_max + tol).all()
                and (du >= c.u_min * c.dt - tol).all() and (du <= c.u_max * c.dt + tol).all()):
            return self._fallback(BAD_SOLUTION, tau_prev)
        self.tau_safe = np.clip(tau, c.tau_min, c.tau_max)
        self.flag = OK
        self.counts["ok"] += 1
        return self.tau_safe.copy()
