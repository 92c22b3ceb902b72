"""Gain conditions of the passivity proof: equ:con1 – equ:con3 and k_g > ζ, checked before any start.

With K̄_v = S₂K_vS₂ᵀ (K_v restricted to the active cable SEAs) and diagonal gains, λ of a product of diagonals is
the elementwise product, so with a ≜ α_θ² λmin[K̄_v K_s] + α_θ λmin[K̄_v K_θ] and b ≜ β_e λmin[K_s]:

* equ:con1   a > ¼ λmax[K²]
* equ:con2   b > ¼ λmax[K_e]
* equ:con3   λmin[K_e] (b − ¼λmax[K_e]) (a − ¼λmax[K²]) > ¼ λmax[K_s(α_θ²K_s + α_θK_θ)] λmax[K²]
* k_g > ζ    the robust term dominates the friction-estimate error (last-but-one term of equ:Hdot ≤ 0)
* P_r > 0    (ours) the dissipation matrix of our realization of the motor side (:func:`p_realized`,
             docs/passivity.md) is positive definite; it replaces equ:con2–3's role for Bż = −K_e e

Tank conditions (ours, :func:`evaluate_tanks`; the paper's proof omits the term −λ̇_o q̂̇ᵀMq̃̇̄ of Ḣ̄, which
only a compensated, rate-bounded observer scale removes — tanks.py, docs/passivity.md):

* observer_lag      τ_o > dt: λ_o is a lagged state whose rate the controller compensates (τ_o ≤ dt is the
                    paper's instantaneous λ_o*, whose jumps move H̄ with no port power)
* observer_reserve  L_o > P_max τ_o: the reserve below L pays for the lag's decay at the design bound P_max of
                    the observer-port power, so λ_o never has to fall faster than 1/τ_o (no uncompensated drop)

Only active SEAs enter equ:con1–3 (a set without an active SEA passes them trivially). The margin of a
condition is lhs − rhs; a violated one (margin ≤ 0) raises :class:`BadInput` naming it and its margin, which
the CLIs turn into exit code 2. :func:`p_matrix` builds the paper's P (equ:Hdot) for a diagnostic λmin[P].
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atp_warp.config import BadInput

from .gains import Gains, TankParams


@dataclasses.dataclass(frozen=True)
class Condition:
    """One inequality lhs > rhs."""

    name: str
    formula: str
    lhs: float
    rhs: float

    @property
    def margin(self) -> float:
        """lhs − rhs (> 0: satisfied)."""
        return self.lhs - self.rhs

    @property
    def ok(self) -> bool:
        return bool(self.margin > 0)


def evaluate(g: Gains) -> list[Condition]:
    """All four conditions for gain set ``g`` (in the order con1, con2, con3, k_g > ζ)."""
    sea = g.active[2:] > 0
    out: list[Condition] = []
    if np.any(sea):
        Kv = g.K_v[2:][sea]
        Ks, Kth, Ke, K = g.K_s[sea], g.K_theta[sea], g.K_e[sea], g.K[sea]
        al, be = g.alpha_theta, g.beta_e
        a = al**2 * np.min(Kv * Ks) + al * np.min(Kv * Kth)
        b = be * np.min(Ks)
        k2 = 0.25 * np.max(K**2)
        ke4 = 0.25 * np.max(Ke)
        out += [
            Condition("equ:con1", "alpha_theta^2 lmin[Kv Ks] + alpha_theta lmin[Kv Ktheta] > lmax[K^2]/4", a, k2),
            Condition("equ:con2", "beta_e lmin[Ks] > lmax[Ke]/4", b, ke4),
            Condition("equ:con3", "lmin[Ke](beta_e lmin[Ks] - lmax[Ke]/4)(con1 lhs - rhs) > "
                      "lmax[Ks(alpha_theta^2 Ks + alpha_theta Ktheta)] lmax[K^2]/4",
                      float(np.min(Ke) * (b - ke4) * (a - k2)),
                      float(0.25 * np.max(Ks * (al**2 * Ks + al * Kth)) * np.max(K**2))),
        ]
    else:
        out += [Condition(n, "no active SEA", np.inf, 0.0) for n in ("equ:con1", "equ:con2", "equ:con3")]
    out.append(Condition("k_g>zeta", "k_g > zeta (friction-estimate error bound)", g.k_g, g.zeta))
    if np.any(sea):
        out.append(Condition("P_r>0", "lmin[P_r] > 0 (dissipation of the realized SEA loop)",
                             float(np.linalg.eigvalsh(p_realized(g)).min()), 0.0))
    else:
        out.append(Condition("P_r>0", "no active SEA", np.inf, 0.0))
    return out


def require(g: Gains) -> list[Condition]:
    """Raise :class:`BadInput` (one line: every violated condition with its margin) unless all hold."""
    return _all_hold(evaluate(g), f"controller gains '{g.name}'")


def evaluate_tanks(t: TankParams, dt: float) -> list[Condition]:
    """The tank conditions (module docstring) for tank parameters ``t`` and control period ``dt``."""
    if not t.enabled:
        return [Condition(n, "tanks disabled", np.inf, 0.0) for n in ("observer_lag", "observer_reserve")]
    o = t.observer
    return [
        Condition("observer_lag", "observer tau_s > control dt (compensated lambda_o)", o.tau_s, dt),
        Condition("observer_reserve", "observer L > P_max_w tau_s (reserve for the lambda_o decay)", o.L,
                  o.P_max_w * o.tau_s),
    ]


def require_tanks(t: TankParams, dt: float, src: str = "tanks") -> list[Condition]:
    """Raise :class:`BadInput` (one line, every violated tank condition with its margin) unless all hold."""
    return _all_hold(evaluate_tanks(t, dt), src)


def _all_hold(conds: list[Condition], src: str) -> list[Condition]:
    """``conds`` if every one holds, else :class:`BadInput` naming each violated one with its margin."""
    bad = [c for c in conds if not c.ok]
    if bad:
        parts = "; ".join(f"{c.name} violated ({c.formula}: {c.lhs:.6g} vs {c.rhs:.6g}, margin {c.margin:.6g})"
                          for c in bad)
        raise BadInput(f"{src}: {parts}")
    return conds


def p_matrix(g: Gains) -> np.ndarray:
    """The paper's P (equ:Hdot) over y = [q̃̇ (active SEAs), Δθ̂, Δθ̂̇, e] for the active SEAs (diagonal gains).

    The direct-drive block of K_v is decoupled (positive by :func:`.gains.validate`) and left out.
    """
    sea = g.active[2:] > 0
    m = int(sea.sum())
    Kv = np.diag(g.K_v[2:][sea])
    Ks, Kth, Ke, K = (np.diag(v[sea]) for v in (g.K_s, g.K_theta, g.K_e, g.K))
    al, be = g.alpha_theta, g.beta_e
    Z = np.zeros((m, m))
    return np.block([
        [Kv, -K / 2, Z, K / 2],
        [-K / 2, al**2 * Ks + al * Kth, Z, Z],
        [Z, Z, Ks, Ke / 2],
        [K / 2, Z, Ke / 2, be * Ke],
    ])


def p_realized(g: Gains) -> np.ndarray:
    """Dissipation matrix of our realization over y = [q̃̇ (active SEAs), Δθ̂, Δθ̂̇] (e ≡ 0, docs/passivity.md).

    With equ:closed-loop2 exact and Bż = −(Bα_θ + K_s)Δθ̂̇ − (α_θK_s + K_θ)Δθ̂, the storage of equ:wholeH
    satisfies Ḣ = (port and tank terms) − k_g-term − yᵀP_r y − q̃̇ᵀS₂ᵀK(θ_d − θ̂_d), with
    P_r = [[K̄_v, −K/2, 0], [−K/2, α_θ²K_s + α_θK_θ, (α_θK_s + K_θ)/2], [0, (α_θK_s + K_θ)/2, 2K_s + Bα_θ]].
    """
    sea = g.active[2:] > 0
    m = int(sea.sum())
    Kv = np.diag(g.K_v[2:][sea])
    Ks, Kth, K, B = (np.diag(v[sea]) for v in (g.K_s, g.K_theta, g.K, g.B))
    al = g.alpha_theta
    Z = np.zeros((m, m))
    X = (al * Ks + Kth) / 2
    return np.block([[Kv, -K / 2, Z], [-K / 2, al**2 * Ks + al * Kth, X], [Z, X, 2 * Ks + al * B]])
