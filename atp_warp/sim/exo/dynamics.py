"""Single-instance (numpy, float64) dynamics of the 5-DoF exoskeleton: eqs. (jointsys) and (seasys).

    M(q) q̈ + C(q, q̇) q̇ + g(q) = S₁ u + S₂ᵀ K (θ − S₂ q) + τ_e + S₂ᵀ τ_f          (jointsys)
    B θ̈ + K (θ − S₂ q) = S₂ u                                                      (seasys)

S₁ = diag(1, 1, 0, 0, 0) selects the direct-drive joints J1, J2, S₂ = [0, I₃] the cable SEAs J3..J5.
All quantities are in the base frame (body ``J0_base``) with the origin at the shoulder centre.

Algorithms (world/base-frame spatial algebra, 5 links):
* ``mass_matrix``: composite rigid body algorithm (CRBA) with composite inertias about the base origin,
  plus the J1/J2 rotor armature on the diagonal (as MuJoCo's ``mj_fullM``).
* ``bias`` / ``inverse_dynamics``: recursive Newton–Euler (RNEA); ``gravity`` = RNEA at q̇ = q̈ = 0.
* ``coriolis_matrix``: the factorisation C = Σₖ mₖ Jᵥₖᵀ J̇ᵥₖ + J_ωₖᵀ Iₖ J̇_ωₖ + J_ωₖᵀ [ωₖ]ₓ Iₖ J_ωₖ, which gives
  C q̇ = RNEA's Coriolis/centrifugal term and Ṁ − 2C skew-symmetric (paper condition 2).
* ``step``: classical RK4 (default, configs/exo.yaml) or semi-implicit Euler — q̇, θ̇ from the accelerations at
  the start of the step, then q, θ from the new rates; with a configuration-dependent M this is first order in
  energy (not symplectic), so passivity bookkeeping should use RK4. Inputs u, τ_e, τ_f are held over the step.
  Joint limits are not enforced (the controller and the tests keep the arm inside ``jnt_range``).
The batched Warp twin (:mod:`.dynamics_warp`) implements the same formulas in float32.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .model import NJ, ExoParams


class ExoState(NamedTuple):
    """State of one exoskeleton: joint angles/rates q, q̇ [5] and SEA motor angles/rates θ, θ̇ [3]."""

    q: np.ndarray
    qd: np.ndarray
    theta: np.ndarray
    theta_d: np.ndarray

    @staticmethod
    def rest(q: np.ndarray | None = None) -> "ExoState":
        """At rest at q (default 0), springs unloaded (θ = S₂ q)."""
        q = np.zeros(NJ) if q is None else np.asarray(q, dtype=float).copy()
        return ExoState(q, np.zeros(NJ), q[2:].copy(), np.zeros(3))


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=float).tolist()
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b for [..., 3] arrays (np.cross is slow for small inputs)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _rcumsum(a: np.ndarray) -> np.ndarray:
    """Suffix sums over links: out[k] = Σ_{j ≥ k} a[j] (composite / subtree quantities)."""
    return np.cumsum(a[::-1], axis=0)[::-1]


def _shift(a: np.ndarray) -> np.ndarray:
    """out[k] = a[k − 1], out[0] = 0 (the parent link's quantity; the base is fixed)."""
    return np.concatenate([np.zeros_like(a[:1]), a[:-1]])


def forward_kinematics(params: ExoParams, q: np.ndarray):
    """Per link k: rotation R [5,3,3], joint origin o [5,3], joint axis z [5,3], com x [5,3], com inertia Iw
    [5,3,3], all in the base frame."""
    R = np.eye(3)
    o = np.zeros(3)
    Rs, os_ = np.empty((NJ, 3, 3)), np.empty((NJ, 3))
    for k in range(NJ):
        o = o + R @ params.p0[k]
        R = R @ params.R0[k] @ rotation(params.axis[k], q[k])
        Rs[k], os_[k] = R, o
    z = np.einsum("kab,kb->ka", Rs, params.axis)
    x = os_ + np.einsum("kab,kb->ka", Rs, params.com)
    Iw = Rs @ params.inertia @ Rs.transpose(0, 2, 1)
    return Rs, os_, z, x, Iw


def mass_matrix(params: ExoParams, q: np.ndarray) -> np.ndarray:
    """M(q) [5,5] by CRBA (composite inertias about the base origin) + armature (paper condition 1: SPD).

    Subtree j has mass m_j^c, first moment h_j^c and rotational inertia I_j^c about the origin; a unit rate of
    joint j moves it with ω = z_j, v_O = o_j × z_j, i.e. momentum L_j = m^c v_O + z_j × h^c,
    H_j = I^c z_j + h^c × v_O, and M_ij = z_i·H_j + (o_i × z_i)·L_j for i ≤ j.
    """
    return _crba(params, forward_kinematics(params, np.asarray(q, dtype=float)))


def _crba(params: ExoParams, fk) -> np.ndarray:
    _, o, z, x, Iw = fk
    m = params.mass
    mc = _rcumsum(m)
    hc = _rcumsum(m[:, None] * x)
    Io = Iw + m[:, None, None] * (np.einsum("ka,ka->k", x, x)[:, None, None] * np.eye(3)
                                  - x[:, :, None] * x[:, None, :])
    Ic = _rcumsum(Io)
    v = _cross(o, z)
    L = mc[:, None] * v + _cross(z, hc)
    H = np.einsum("jab,jb->ja", Ic, z) + _cross(hc, v)
    A = z @ H.T + v @ L.T  # A[i, j] = z_i·H_j + v_i·L_j, valid for i ≤ j
    return np.triu(A) + np.triu(A, 1).T + np.diag(params.armature)


def inverse_dynamics(params: ExoParams, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                     gravity_scale: float = 1.0) -> np.ndarray:
    """RNEA: M q̈ + C q̇ + gravity_scale · g [5] (base-frame recursions written as prefix/suffix sums)."""
    q, qd, qdd = (np.asarray(a, dtype=float) for a in (q, qd, qdd))
    return _rnea(params, forward_kinematics(params, q), qd, qdd, gravity_scale)


def _rnea(params: ExoParams, fk, qd: np.ndarray, qdd: np.ndarray, gravity_scale: float) -> np.ndarray:
    _, o, z, x, Iw = fk
    w = np.cumsum(z * qd[:, None], axis=0)  # ω_k
    w_p = _shift(w)  # ω_{k−1}
    wd = np.cumsum(z * qdd[:, None] + _cross(w_p, z) * qd[:, None], axis=0)  # ω̇_k
    r = o - _shift(o)  # origin k is fixed in link k−1
    a_o = -gravity_scale * params.gravity + np.cumsum(_cross(_shift(wd), r) + _cross(w_p, _cross(w_p, r)), axis=0)
    c = x - o
    f = params.mass[:, None] * (a_o + _cross(wd, c) + _cross(w, _cross(w, c)))
    n = np.einsum("kab,kb->ka", Iw, wd) + _cross(w, np.einsum("kab,kb->ka", Iw, w))
    F = _rcumsum(f)
    N0 = _rcumsum(n + _cross(x, f))  # subtree moment about the base origin
    return np.einsum("ka,ka->k", z, N0 - _cross(o, F)) + params.armature * qdd


def bias(params: ExoParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """C(q, q̇) q̇ + g(q) [5] (MuJoCo's ``qfrc_bias``)."""
    return inverse_dynamics(params, q, qd, np.zeros(NJ))


def gravity(params: ExoParams, q: np.ndarray) -> np.ndarray:
    """g(q) [5]: the joint torque that holds the chain still against gravity."""
    return inverse_dynamics(params, q, np.zeros(NJ), np.zeros(NJ))


def coriolis_matrix(params: ExoParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """C(q, q̇) [5,5] with C q̇ = Coriolis/centrifugal torque and Ṁ − 2C skew-symmetric (condition 2)."""
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    _, o, z, x, Iw = forward_kinematics(params, q)
    w = np.cumsum(z * qd[:, None], axis=0)
    od = np.cumsum(_cross(_shift(w), o - _shift(o)), axis=0)  # velocity of joint origin k
    xd = od + _cross(w, x - o)  # com velocity of link k
    zd = _cross(w, z)  # ż_j
    mask = np.tril(np.ones((NJ, NJ)))[:, :, None]  # [k, j]: joint j moves link k
    dx = x[:, None, :] - o[None, :, :]  # x_k − o_j
    Jv = _cross(np.broadcast_to(z, dx.shape), dx) * mask
    Jvd = (_cross(np.broadcast_to(zd, dx.shape), dx)
           + _cross(np.broadcast_to(z, dx.shape), xd[:, None, :] - od[None, :, :])) * mask
    Jw = np.broadcast_to(z, dx.shape) * mask
    Jwd = np.broadcast_to(zd, dx.shape) * mask
    IJw = np.einsum("kab,kjb->kja", Iw, Jw)
    rot = np.einsum("kab,kjb->kja", Iw, Jwd) + _cross(np.broadcast_to(w[:, None, :], dx.shape), IJw)
    return np.einsum("k,kia,kja->ij", params.mass, Jv, Jvd) + np.einsum("kia,kja->ij", Jw, rot)


def friction_torque(params: ExoParams, qd_sea: np.ndarray) -> np.ndarray:
    """τ̂_f [3] on J3..J5: −tanh(v/ε)(c₀ + c₁|v| + c₂v² + c₃|v|³), v = q̇ of the SEA joints (configs/exo.yaml)."""
    v = np.asarray(qd_sea, dtype=float)
    a = np.abs(v)
    c = params.friction_coeffs
    mag = c[:, 0] + a * (c[:, 1] + a * (c[:, 2] + a * c[:, 3]))
    return -np.tanh(v / params.friction_smoothing) * mag


def forward_dynamics(params: ExoParams, state: ExoState, u: np.ndarray, tau_e: np.ndarray | None = None,
                     tau_f: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(q̈ [5], θ̈ [3]) from eqs. (jointsys), (seasys); u [5] control input, τ_e [5] interaction torque,
    τ_f [3] joint-side disturbance/friction torque of the SEA joints."""
    q, qd, th, thd = state
    u = np.asarray(u, dtype=float)
    tau_e = np.zeros(NJ) if tau_e is None else np.asarray(tau_e, dtype=float)
    tau_f = np.zeros(3) if tau_f is None else np.asarray(tau_f, dtype=float)
    spring = params.K * (th - q[2:])  # K (θ − S₂ q)
    fk = forward_kinematics(params, np.asarray(q, dtype=float))
    rhs = tau_e - _rnea(params, fk, np.asarray(qd, dtype=float), np.zeros(NJ), 1.0)
    rhs[:2] += u[:2]
    rhs[2:] += spring + tau_f
    qdd = np.linalg.solve(_crba(params, fk), rhs)
    thdd = (u[2:] - spring) / params.B
    return qdd, thdd


def step(params: ExoParams, state: ExoState, u: np.ndarray, tau_e: np.ndarray | None = None,
         tau_f: np.ndarray | None = None, dt: float | None = None, method: str | None = None,
         model_friction: bool = False) -> ExoState:
    """One integration step of length dt (default ``params.dt``) with the inputs held.

    model_friction: add the configured τ̂_f(q̇) to τ_f (re-evaluated at every RK4 stage).
    """
    dt = params.dt if dt is None else dt
    method = params.method if method is None else method
    tau_f = np.zeros(3) if tau_f is None else np.asarray(tau_f, dtype=float)

    def deriv(s: ExoState):
        tf = tau_f + friction_torque(params, s.qd[2:]) if model_friction else tau_f
        return forward_dynamics(params, s, u, tau_e, tf)

    if method == "semi_implicit":
        qdd, thdd = deriv(state)
        qd = state.qd + dt * qdd
        thd = state.theta_d + dt * thdd
        return ExoState(state.q + dt * qd, qd, state.theta + dt * thd, thd)
    if method == "rk4":
        def add(s, ds, h):
            return ExoState(s.q + h * ds[0], s.qd + h * ds[1], s.theta + h * ds[2], s.theta_d + h * ds[3])

        def f(s):
            qdd, thdd = deriv(s)
            return (s.qd, qdd, s.theta_d, thdd)

        k1 = f(state)
        k2 = f(add(state, k1, dt / 2))
        k3 = f(add(state, k2, dt / 2))
        k4 = f(add(state, k3, dt))
        incr = tuple((a + 2 * b + 2 * c + d) / 6 for a, b, c, d in zip(k1, k2, k3, k4))
        return add(state, incr, dt)
    raise ValueError(f"unknown integrator {method!r}")


def energy(params: ExoParams, state: ExoState) -> float:
    """Stored energy (J): ½q̇ᵀMq̇ + ½θ̇ᵀBθ̇ + ½(θ−S₂q)ᵀK(θ−S₂q) + gravity potential (zero at the base origin).

    Its rate is q̇ᵀ(S₁u + τ_e + S₂ᵀτ_f) + θ̇ᵀS₂u: conserved for the unforced, frictionless system.
    """
    q, qd, th, thd = state
    fk = forward_kinematics(params, np.asarray(q, dtype=float))
    x = fk[3]
    dth = th - q[2:]
    return float(0.5 * qd @ _crba(params, fk) @ qd + 0.5 * thd @ (params.B * thd)
                 + 0.5 * dth @ (params.K * dth) - params.mass @ (x @ params.gravity))


def params_to_warp(params: ExoParams, device=None):
    """Host helper: the :class:`.dynamics_warp.ExoParamsWarp` struct (float32) of these parameters."""
    from .dynamics_warp import params_to_warp as _ptw

    return _ptw(params, device)
