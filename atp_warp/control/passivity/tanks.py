"""The two virtual energy tanks of the passivity-based correction (paper: equ:F_cor, equ:q_cor, tab:passiv).

Torque tank, port (q̇, −F_f), power P_f = q̇ᵀF_f; observer tank, port (q̂̇, F̄_f − τ_e), power P_o = q̂̇ᵀ(F̄_f − τ_e):

    γ_f = 1 if P_f > 0 else 0           (torque controller passive)
    γ_o = 1 if P_o < 0 else 0           (observer passive)
    β   = 1 if H ≤ U else 0             (room left in the tank)
    α   = 1 for H ≥ L + δ,  ½[1 − cos(π (H − L)/δ)] on [L, L + δ],  0 below L
    Ḣ_f = t_f ṫ_f =  (β_f γ_f + α_f (1 − γ_f)) P_f                                       (t_f = √(2H_f))
    Ḣ_o = t_o ṫ_o = −(β_o γ_o + α_o (1 − γ_o)) P_o
    F̄_f = λ_f F_f,  q̂̇̄ = λ_o q̂̇,   λ = γ + α (1 − γ)                                    (equ:F_cor, equ:q_cor)

We integrate H directly (Ḣ = t ṫ), which avoids the 1/t singularity of the paper's ṫ at an empty tank.

Smooth γ (``eps_w`` > 0, our addition): the binary γ makes λ jump where the port power changes sign while the
tank is low, which makes θ_d (through F̄_f and q̂̇̄) and hence the storage jump. We use a one-sided smoothstep
that leaves the paper's value only on the passive side: γ_f = S(P_f/ε), γ_o = S(−P_o/ε) with S(x) = 0 for
x ≤ 0, 3x² − 2x³ on [0, 1], 1 above. The tank-related term of tab:passiv is then R_f = −(1 − β_f) γ_f P_f ≤ 0
and R_o = (1 − β_o) γ_o P_o ≤ 0 for every γ ∈ [0, 1] (γ > 0 only where the port is passive), so the table's
passivity argument holds unchanged; ε = 0 gives the paper's hard switch exactly.

Applied observer scale (our addition, ``tau_s``, ``L`` as reserve): H̄ (equ:wholeH) holds ½q̃̇̄ᵀMq̃̇̄ with
q̃̇̄ = q̇ − λ_o q̂̇, so its derivative has the term −λ̇_o q̂̇ᵀMq̃̇̄ that equ:Hdot_final leaves out: the control law
cancels it only when it uses d/dt q̂̇̄ = λ_o q̂̈ + λ̇_o q̂̇ (then equ:dynamic2 holds for q̃̇̄). The paper's
λ_o* = γ_o + α_o(1 − γ_o) jumps with γ_o and falls at up to ≈ P_o/δ_o in the band (α̇ = α'(H)Ḣ_o), so its
rate cannot be compensated (the feed-forward M λ̇_o q̂̇ is an impulse); every uncompensated change Δλ moves H̄
by −Δλ q̂̇ᵀMq̃̇̄ + ½Δλ² q̂̇ᵀMq̂̇ with no port power (up to ½q̂̇ᵀMq̂̇ per drop, docs/passivity.md). Ours: the
applied λ_o is a state that follows λ_o* through a first-order lag, λ' = λ + dt (λ* − λ)/τ, capped by the
reserve c(H) = min(1, H/L), and the controller uses its exact rate:

    λ_{k+1} = min(λ_k + dt (λ*_k − λ_k)/τ,  c(H_{k+1})),   H_{k+1} = H_k + dt Ḣ_o,k     (known at sample k)
    λ̇_k = (λ_{k+1} − λ_k)/dt                 (used in d/dt q̂̇̄; clipped at −1/τ: see below)

Above L the cap is 1 and λ_o is the lagged paper law; below L (α = 0) the tank's last L joules are a reserve
that pays for the lag's decay: λ_o ≤ H_o/L keeps Ḣ_o ≥ −H_o P_o/L, so the tank never empties. While
|P_o| ≤ L/τ (the reserve condition L_o ≥ P_max τ_o of :mod:`.conditions`), |λ̇_o| ≤ 1/τ and the compensation
is exact; beyond it the compensated rate is clipped at −1/τ (bounded torque) and the rest leaks as above.
τ ≤ dt gives the paper's law literally (λ_o = λ_o*, nothing compensated), which the start-up check rejects.
The tanks are charged for the scale actually applied:

    Ḣ_f = λ_f P_f · (β_f if P_f > 0 else 1),      Ḣ_o = −λ_o P_o · (β_o if P_o < 0 else 1)

so tab:passiv's tank-related term is R = −(1 − β_f) λ_f max(P_f, 0) + (1 − β_o) λ_o min(P_o, 0) ≤ 0 for every
applied λ ∈ [0, 1]. The torque tank's λ_f does not enter H̄ (F̄_f only enters the ports): it is the paper's
λ_f* (``tau_s`` ≤ dt, the default), optionally with its rises limited (``rise_s``, :func:`torque_scale`), or the
same lag without the reserve cap. Observer ``order`` 2 makes the λ_o lag critically damped (continuous λ̇_o):
both smooth θ_d, whose single-sample jumps came from these scales (docs/passivity.md, item 3).

Tank state names (for reports): ``full`` H > U, ``normal`` L + δ ≤ H ≤ U, ``transition`` L ≤ H < L + δ,
``empty`` H < L. Everything here is numpy (hardware path); :mod:`.controller_warp` has the Warp twins.
"""

from __future__ import annotations

import numpy as np

from .gains import Tank

STATES = ("empty", "transition", "normal", "full")


def alpha(H, L: float, delta: float):
    """α(H): 1 above L + δ, cosine transition on [L, L + δ], 0 below L."""
    x = np.clip((np.asarray(H, float) - L) / delta, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x))


def beta(H, U: float):
    """β(H) = 1 if H ≤ U else 0."""
    return np.where(np.asarray(H, float) <= U, 1.0, 0.0)


def smooth_step(x, eps: float):
    """One-sided γ: 0 for x ≤ 0, 1 for x ≥ ε (smoothstep in between); ε = 0: the hard switch x > 0."""
    x = np.asarray(x, float)
    if eps <= 0:
        return np.where(x > 0, 1.0, 0.0)
    y = np.clip(x / eps, 0.0, 1.0)
    return y * y * (3.0 - 2.0 * y)


def torque_tank(P_f: float, H_f: float, t: Tank) -> dict[str, float]:
    """γ_f, α_f, β_f and the paper's scale λ_f* = γ_f + α_f(1 − γ_f) (equ:F_cor) for P_f = q̇ᵀF_f."""
    g = float(smooth_step(P_f, t.eps_w))
    a = float(alpha(H_f, t.L, t.delta))
    return {"gamma": g, "alpha": a, "beta": float(beta(H_f, t.U)), "target": g + a * (1.0 - g)}


def observer_tank(P_o: float, H_o: float, t: Tank) -> dict[str, float]:
    """γ_o, α_o, β_o and the paper's scale λ_o* = γ_o + α_o(1 − γ_o) (equ:q_cor) for P_o = q̂̇ᵀ(F̄_f − τ_e)."""
    g = float(smooth_step(-P_o, t.eps_w))
    a = float(alpha(H_o, t.L, t.delta))
    return {"gamma": g, "alpha": a, "beta": float(beta(H_o, t.U)), "target": g + a * (1.0 - g)}


def lam_rate(lam: float, target: float, tau_s: float, dt: float) -> float:
    """λ̇ of the lag: (λ* − λ)/max(τ, dt) (reaches λ* in one sample when τ ≤ dt)."""
    return (target - lam) / max(tau_s, dt)


def reserve_cap(H: float, L: float) -> float:
    """c(H) = min(1, H/L): the most the observer tank may pay at energy H (1 from L up; L = 0: 1 while H > 0)."""
    if L > 0:
        return min(1.0, max(H, 0.0) / L)
    return 1.0 if H > 0 else 0.0


def observer_scale_next(lam: float, target: float, H_next: float, t: Tank, dt: float,
                        nu: float = 0.0) -> tuple[float, float, float]:
    """(λ_{k+1}, λ̇_k, ν_{k+1}) of the applied observer scale (module docstring): the lag towards λ*, capped by
    the reserve at the next sample's energy; λ̇ = (λ_{k+1} − λ_k)/dt clipped at −1/τ (the compensated rate).

    ``t.order`` 1: λ' = λ + dt (λ* − λ)/τ. 2: critically damped, ω = 2/τ, with its rate ν as a state
    (ν' = ν + dt (ω²(λ* − λ) − 2ων), λ' = λ + dt ν'): λ̇ is continuous, so the compensating feed-forward
    M λ̇_o q̂̇ has no steps (a full step of λ* peaks at ω/e = 0.74/τ, inside the −1/τ bound); ν_{k+1} is the
    realised rate (the cap may bind)."""
    cap = reserve_cap(H_next, t.L)
    if t.order == 2:
        w = 2.0 / t.tau_s
        nu_free = nu + dt * (w * w * (target - lam) - 2.0 * w * nu)
        nxt = min(max(lam + dt * nu_free, 0.0), cap)
    else:
        nxt = min(lam + dt * (target - lam) / t.tau_s, cap)
    return nxt, max((nxt - lam) / dt, -1.0 / t.tau_s), (nxt - lam) / dt


def torque_scale(target: float, lam_prev: float, t: Tank, dt: float) -> float:
    """Applied λ_f: the paper's λ_f* (``rise_s`` = 0), or λ_f* with its rises limited to dt/rise_s per sample
    (drops at once). λ_f ≤ λ_f* always, so the tank never pays more than under the paper's law (R ≤ 0 holds);
    without the limit λ_f jumps 0 → 1 in one sample where P_f changes sign in the band, and θ_d with it."""
    return min(target, lam_prev + dt / t.rise_s) if t.rise_s > 0 else target


def torque_rate(lam_f: float, P_f: float, beta_f: float) -> float:
    """Ḣ_f for the applied λ_f: λ_f β_f P_f while the port is passive (P_f > 0), λ_f P_f otherwise."""
    return lam_f * P_f * (beta_f if P_f > 0 else 1.0)


def observer_rate(lam_o: float, P_o: float, beta_o: float) -> float:
    """Ḣ_o for the applied λ_o: −λ_o β_o P_o while the port is passive (P_o < 0), −λ_o P_o otherwise."""
    return -lam_o * P_o * (beta_o if P_o < 0 else 1.0)


def state_index(H, t: Tank):
    """0 empty, 1 transition, 2 normal, 3 full (see :data:`STATES`), elementwise."""
    H = np.asarray(H, float)
    return np.where(H < t.L, 0, np.where(H < t.L + t.delta, 1, np.where(H <= t.U, 2, 3)))


def time_in_states(H: np.ndarray, t: Tank, dt: float) -> dict[str, float]:
    """Seconds spent in each tank state along a trajectory H[k] sampled every dt."""
    idx = state_index(H, t)
    return {name: float(np.count_nonzero(idx == i) * dt) for i, name in enumerate(STATES)}
