"""Batched (Warp, float32) passivity-based interaction controller: N exoskeletons, one kernel launch per step.

The twin of :class:`.controller_np.PassivityControllerNP` (same algorithm, steps 1–8 of its docstring, same
order of operations); tests run both on the same inputs. The API has the shape of newton's
``ControllerBase`` (``newton/_src/controllers/controller.py``): typed :class:`Inputs` / :class:`Outputs`
holding live ``wp.array`` ports (bind them to simulation buffers once), ``step(inputs=, outputs=, dt=)``
writing outputs by slot replacement, ``is_graphable()`` — True: ``step`` is one kernel launch with no host
synchronisation, so it can be captured in a CUDA graph with the plant. Like newton's *ModelFree* controllers
the caller supplies the dynamics terms M(q), C(q̇, q), g(q) and the friction estimate τ̂_f (e.g. from
``atp_warp.sim.exo.dynamics_warp``). We do not subclass newton's class: importing newton costs seconds, and
the 1 kHz hardware path must not pay for it; :class:`ControllerBase` below is the same interface.

Per world: its own gains and tank parameters (an array of :class:`PassivityParamsWarp`, so sweeps and the
randomised passivity tests run different controllers side by side) and its own controller and tank state;
:meth:`PassivityController.reset` re-initialises chosen worlds. Non-finite inputs or results give the safe
command u = 0 and ``flags`` 1 / 2 for that world only (no NaN is ever written to an output); so does a command
beyond ``u_abort_nm`` (flags 4, a diverging loop).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import warp as wp

from atp_warp.config import BadInput
from atp_warp.sim.exo.dynamics_warp import exo_solve, mat55, vec5
from atp_warp.structs import struct_array

from .controller_np import STORAGE_FIELDS, TANK_FIELDS
from .gains import CABLE, DIRECT, Gains, TankParams

vec12 = wp.types.vector(12, wp.float32)


class ControllerBase(ABC):
    """newton's ``ControllerBase`` interface: ``is_graphable``, ``input``, ``output``, ``step``."""

    @abstractmethod
    def is_graphable(self) -> bool:
        """Whether :meth:`step` is safe to capture in a graph."""

    @abstractmethod
    def input(self) -> Any:
        """A fresh input struct with zero-initialised arrays."""

    @abstractmethod
    def output(self) -> Any:
        """A fresh output struct."""

    @abstractmethod
    def step(self, *, inputs: Any, outputs: Any, dt: float | wp.array) -> None:
        """One control step of length dt [s]."""


@wp.struct
class PassivityParamsWarp:
    """One world's gains (see :class:`.gains.Gains`) and tank parameters (see :class:`.gains.Tank`), float32."""

    active: vec5
    direct: vec5  # diag(S₁) × active
    cable: wp.vec3  # active SEAs J3..J5
    K_p: vec5
    K_d: vec5
    K_v: vec5
    K_q: vec5
    K: wp.vec3
    B: wp.vec3
    K_s: wp.vec3
    K_theta: wp.vec3
    K_e: wp.vec3
    alpha_theta: float
    beta_e: float
    beta_q: float
    k_g: float
    sgn_eps: float
    tau_dot_cutoff_hz: float
    theta_d_filter_hz: float
    tanks: int  # 1: tanks on; 0: the ablation without tanks
    U_f: float
    L_f: float
    delta_f: float
    eps_f: float
    tau_f: float
    rise_f: float  # λ_f rises at most dt/rise_f per sample (0: λ_f*)
    U_o: float
    L_o: float
    delta_o: float
    eps_o: float
    tau_o: float
    order_o: int  # order of the λ_o lag (1 or 2)
    u_abort: vec5  # |u| above this: flag 4, safe torque off (controller_np)


def params_row(gains: Gains, tanks: TankParams) -> dict:
    """Host helper: the fields of one world's :class:`PassivityParamsWarp` from a gain set and tank parameters
    (for :func:`~atp_warp.structs.struct_array`)."""
    f = np.float32
    r = {"active": gains.active.astype(f), "direct": (DIRECT * gains.active).astype(f),
         "cable": (CABLE * gains.active)[2:].astype(f)}
    for k in ("K_p", "K_d", "K_v", "K_q", "K", "B", "K_s", "K_theta", "K_e"):
        r[k] = getattr(gains, k).astype(f)
    for k in ("alpha_theta", "beta_e", "beta_q", "k_g", "sgn_eps", "tau_dot_cutoff_hz", "theta_d_filter_hz"):
        r[k] = f(getattr(gains, k))
    r["u_abort"] = np.asarray(gains.u_abort_nm, float).astype(f)
    r["tanks"] = int(tanks.enabled)
    for suffix, t in (("f", tanks.torque), ("o", tanks.observer)):
        r[f"U_{suffix}"], r[f"L_{suffix}"], r[f"delta_{suffix}"] = f(t.U), f(t.L), f(t.delta)
        r[f"eps_{suffix}"], r[f"tau_{suffix}"] = f(t.eps_w), f(t.tau_s)
    r["rise_f"] = f(tanks.torque.rise_s)
    r["order_o"] = int(tanks.observer.order)
    return r


@wp.func
def _smooth_step(x: float, eps: float) -> float:
    """One-sided γ (tanks.smooth_step)."""
    if eps <= 0.0:
        if x > 0.0:
            return 1.0
        return 0.0
    y = wp.clamp(x / eps, 0.0, 1.0)
    return y * y * (3.0 - 2.0 * y)


@wp.func
def _alpha(H: float, L: float, delta: float) -> float:
    """Cosine transition α(H) on [L, L + δ] (tanks.alpha)."""
    x = wp.clamp((H - L) / delta, 0.0, 1.0)
    return 0.5 * (1.0 - wp.cos(wp.pi * x))


@wp.func
def _tank(gamma: float, H: float, U: float, L: float, delta: float) -> wp.vec4:
    """(γ, α, β, λ = γ + α(1 − γ)) of one tank."""
    a = _alpha(H, L, delta)
    b = float(0.0)
    if H <= U:
        b = 1.0
    return wp.vec4(gamma, a, b, gamma + a * (1.0 - gamma))


@wp.func
def _reserve_cap(H: float, L: float) -> float:
    """c(H) = min(1, H/L) (tanks.reserve_cap)."""
    if L > 0.0:
        return wp.min(1.0, wp.max(H, 0.0) / L)
    if H > 0.0:
        return 1.0
    return 0.0


@wp.func
def _sgn(x: float, eps: float) -> float:
    """sgn(x) or tanh(x/ε) (controller_np.smooth_sign)."""
    if eps > 0.0:
        return wp.tanh(x / eps)
    return wp.sign(x)


@wp.func
def _deriv_gain(cutoff_hz: float, dt: float) -> float:
    """ω of the dirty derivative (controller_np.derivative_gain)."""
    if cutoff_hz <= 0.0:
        return 1.0 / dt
    return wp.min(2.0 * wp.pi * cutoff_hz, 1.0 / dt)


@wp.kernel
def passivity_step_kernel(
    params: wp.array(dtype=PassivityParamsWarp), dt_s: float, dt_arr: wp.array(dtype=wp.float32), use_dt_arr: int,
    q_in: wp.array(dtype=vec5), qd_in: wp.array(dtype=vec5), th_in: wp.array(dtype=wp.vec3),
    thd_in: wp.array(dtype=wp.vec3), tau_e_in: wp.array(dtype=vec5), tau_d_in: wp.array(dtype=vec5),
    M_in: wp.array(dtype=mat55), C_in: wp.array(dtype=mat55), g_in: wp.array(dtype=vec5),
    tf_in: wp.array(dtype=wp.vec3),
    q_hat: wp.array(dtype=vec5), eta_q: wp.array(dtype=vec5), w_tau: wp.array(dtype=vec5),
    theta_hat_d: wp.array(dtype=wp.vec3), eta_e: wp.array(dtype=wp.vec3), th_f: wp.array(dtype=wp.vec3),
    th_f_dot: wp.array(dtype=wp.vec3), lam_f_s: wp.array(dtype=wp.float32), lam_o_s: wp.array(dtype=wp.float32),
    nu_o_s: wp.array(dtype=wp.float32),
    u_prev: wp.array(dtype=vec5),
    H_f: wp.array(dtype=wp.float32), H_o: wp.array(dtype=wp.float32), initialized: wp.array(dtype=wp.int32),
    u_out: wp.array(dtype=vec5), theta_d_out: wp.array(dtype=wp.vec3), F_bar_out: wp.array(dtype=vec5),
    qhdb_out: wp.array(dtype=vec5), tank_out: wp.array(dtype=vec12), storage_out: wp.array(dtype=vec5),
    flags_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    p = params[i]
    dt = dt_s
    if use_dt_arr != 0:
        dt = dt_arr[0]
    q = q_in[i]
    qd = qd_in[i]
    th = th_in[i]
    thd = thd_in[i]
    tau_e = tau_e_in[i]
    tau_d = tau_d_in[i]
    M = M_in[i]
    C = C_in[i]
    grav = g_in[i]
    tfh = tf_in[i]
    Hf = H_f[i]
    Ho = H_o[i]
    ok = (wp.isfinite(q) and wp.isfinite(qd) and wp.isfinite(th) and wp.isfinite(thd) and wp.isfinite(tau_e)
          and wp.isfinite(tau_d) and wp.isfinite(M) and wp.isfinite(C) and wp.isfinite(grav) and wp.isfinite(tfh))
    flag = int(0)
    if not ok:
        flag = 1
    else:
        init = initialized[i] == 0
        a = p.active
        c = p.cable
        qh = q_hat[i]
        eq = eta_q[i]
        wt = w_tau[i]
        if init:
            qh = q
            eq = qd

        # 1. torque error, dirty derivative, F_f
        tau_t = wp.cw_mul(tau_d - tau_e, a)
        if init:
            wt = tau_t
        tau_t_dot = _deriv_gain(p.tau_dot_cutoff_hz, dt) * (tau_t - wt)
        F_f = wp.cw_mul(wp.cw_mul(p.K_p, tau_t) + wp.cw_mul(p.K_d, tau_t_dot) + tau_e, a)

        # 2. torque tank (applied λ_f: a state following λ_f*, tanks.py)
        P_f = wp.dot(qd, F_f)
        tf = wp.vec4(1.0, 1.0, 1.0, 1.0)
        if p.tanks != 0:
            tf = _tank(_smooth_step(P_f, p.eps_f), Hf, p.U_f, p.L_f, p.delta_f)
        lag_f = p.tanks != 0 and p.tau_f > dt
        lam_f = tf[3]
        if lag_f:
            lam_f = lam_f_s[i]
            if init:
                lam_f = 1.0
        elif p.tanks != 0 and p.rise_f > 0.0 and not init:  # rises limited, drops at once (tanks.torque_scale)
            lam_f = wp.min(tf[3], lam_f_s[i] + dt / p.rise_f)
        if p.tanks != 0 and P_f <= 0.0 and Hf <= 0.0:
            lam_f = 0.0
        F_bar = lam_f * F_f

        # 3. joint observer output, observer tank
        q_t = q - qh
        qh_dot = eq + p.beta_q * q_t
        P_o = wp.dot(wp.cw_mul(qh_dot, a), F_bar - wp.cw_mul(tau_e, a))
        to = wp.vec4(1.0, 1.0, 1.0, 1.0)
        if p.tanks != 0:
            to = _tank(_smooth_step(-P_o, p.eps_o), Ho, p.U_o, p.L_o, p.delta_o)
        lag_o = p.tanks != 0 and p.tau_o > dt
        lam_o = to[3]
        if lag_o:
            lam_o = lam_o_s[i]
            if init:
                lam_o = _reserve_cap(Ho, p.L_o)
        if p.tanks != 0 and P_o >= 0.0 and Ho <= 0.0:
            lam_o = 0.0
        qh_dot_bar = lam_o * qh_dot
        qt_dot_bar = qd - qh_dot_bar
        rate_f = float(0.0)
        rate_o = float(0.0)
        if p.tanks != 0:
            rate_f = lam_f * P_f
            if P_f > 0.0:
                rate_f = rate_f * tf[2]
            rate_o = -lam_o * P_o
            if P_o < 0.0:
                rate_o = rate_o * to[2]
        lam_f_next = lam_f
        if lag_f:
            lam_f_next = lam_f + dt * (tf[3] - lam_f) / p.tau_f
        lam_o_next = lam_o
        lam_o_dot = float(0.0)
        nu_o_next = float(0.0)
        if lag_o:  # lag towards λ_o*, capped by the reserve at the next energy; compensated rate (tanks.py)
            cap = _reserve_cap(Ho + dt * rate_o, p.L_o)
            if p.order_o == 2:
                w = 2.0 / p.tau_o
                nu = nu_o_s[i]
                if init:
                    nu = 0.0
                nu_free = nu + dt * (w * w * (to[3] - lam_o) - 2.0 * w * nu)
                lam_o_next = wp.min(wp.max(lam_o + dt * nu_free, 0.0), cap)
            else:
                lam_o_next = wp.min(lam_o + dt * (to[3] - lam_o) / p.tau_o, cap)
            lam_o_dot = wp.max((lam_o_next - lam_o) / dt, -1.0 / p.tau_o)
            nu_o_next = (lam_o_next - lam_o) / dt

        # 4. η̇_q and the corrected desired acceleration
        up = u_prev[i]
        spring = wp.cw_mul(p.K, th - wp.vec3(q[2], q[3], q[4]))
        tau_in = tau_e
        tau_in[0] = tau_in[0] + up[0] * p.direct[0]
        tau_in[1] = tau_in[1] + up[1] * p.direct[1]
        for j in range(3):
            tau_in[j + 2] = tau_in[j + 2] + spring[j] + tfh[j]
        eta_q_dot = exo_solve(M, tau_in - C * eq - grav + wp.cw_mul(p.K_q, q_t))
        qh_ddot_bar = lam_o * (eta_q_dot + p.beta_q * (qd - qh_dot)) + lam_o_dot * qh_dot

        # 5. direct-drive law and θ_d
        r = M * qh_ddot_bar + C * qh_dot_bar + grav - wp.cw_mul(p.K_v, qt_dot_bar) - F_bar
        u = vec5(r[0] * p.direct[0], r[1] * p.direct[1], 0.0, 0.0, 0.0)
        theta_d = th
        for j in range(3):
            if c[j] > 0.0:
                theta_d[j] = q[j + 2] + (-p.k_g * _sgn(qt_dot_bar[j + 2], p.sgn_eps) - tfh[j] + r[j + 2]) / p.K[j]

        # 6. desired-input observer on the prefiltered command
        w = 2.0 * wp.pi * p.theta_d_filter_hz
        xf = th_f[i]
        vf = th_f_dot[i]
        thh = theta_hat_d[i]
        ee = eta_e[i]
        if init:
            xf = theta_d
            vf = thd
            thh = theta_d
            ee = thd
        af = w * w * (theta_d - xf) - 2.0 * w * vf
        e = xf - thh
        thh_dot = ee + p.beta_e * e
        eta_e_dot = af + wp.cw_div(wp.cw_mul(p.K_e, e), p.B)
        e_dot = vf - thh_dot

        # 7. sliding law
        dth = th - thh
        dth_dot = thd - thh_dot
        s = dth_dot + p.alpha_theta * dth
        thr_ddot = eta_e_dot + p.beta_e * e_dot - p.alpha_theta * dth_dot
        u_sea = wp.cw_mul(c, spring + wp.cw_mul(p.B, thr_ddot) - wp.cw_mul(p.K_s, s) - wp.cw_mul(p.K_theta, dth))
        for j in range(3):
            u[j + 2] = u_sea[j]

        # 8. storage, then the updates (only when everything is finite)
        qa = wp.cw_mul(qt_dot_bar, a)
        z = wp.cw_mul(thd - ee, c)
        sc = wp.cw_mul(s, c)
        dc = wp.cw_mul(dth, c)
        kin = 0.5 * wp.dot(qa, M * qa)
        zs = 0.5 * wp.dot(z, wp.cw_mul(p.B, z))
        ss = 0.5 * wp.dot(sc, wp.cw_mul(p.B, sc))
        ps = 0.5 * wp.dot(dc, wp.cw_mul(2.0 * p.alpha_theta * p.K_s + p.K_theta, dc))
        storage = vec5(kin, zs, ss, ps, kin + zs + ss + ps + Hf + Ho)
        if not (wp.isfinite(u) and wp.isfinite(storage) and wp.isfinite(theta_d) and wp.isfinite(eta_q_dot)
                and wp.isfinite(af) and wp.isfinite(F_bar) and wp.isfinite(qh_dot_bar)):
            flag = 2
        elif (wp.abs(u[0]) > p.u_abort[0] or wp.abs(u[1]) > p.u_abort[1] or wp.abs(u[2]) > p.u_abort[2]
              or wp.abs(u[3]) > p.u_abort[3] or wp.abs(u[4]) > p.u_abort[4]):
            flag = 4  # a diverging loop (controller_np): safe torque off
        else:
            q_hat[i] = qh + dt * qh_dot
            eta_q[i] = eq + dt * eta_q_dot
            w_tau[i] = wt + dt * tau_t_dot
            theta_hat_d[i] = thh + dt * thh_dot
            eta_e[i] = ee + dt * eta_e_dot
            th_f[i] = xf + dt * vf
            th_f_dot[i] = vf + dt * af
            lam_f_s[i] = lam_f_next
            lam_o_s[i] = lam_o_next
            nu_o_s[i] = nu_o_next
            u_prev[i] = u
            H_f[i] = Hf + dt * rate_f
            H_o[i] = Ho + dt * rate_o
            initialized[i] = 1
            u_out[i] = u
            theta_d_out[i] = wp.cw_mul(theta_d, c)
            F_bar_out[i] = F_bar
            qhdb_out[i] = qh_dot_bar
            tank_out[i] = vec12(Hf, Ho, tf[0], tf[1], tf[2], lam_f, to[0], to[1], to[2], lam_o, P_f, P_o)
            storage_out[i] = storage
    if flag != 0:  # safe torque off; observers restart from the next good sample, tanks keep their energy
        initialized[i] = 0
        u_prev[i] = vec5(0.0)
        u_out[i] = vec5(0.0)
        theta_d_out[i] = wp.vec3(0.0)
        F_bar_out[i] = vec5(0.0)
        qhdb_out[i] = vec5(0.0)
        tank_out[i] = vec12(Hf, Ho, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        storage_out[i] = vec5(0.0)
    flags_out[i] = flag


@wp.kernel
def _reset_kernel(mask: wp.array(dtype=wp.int32), H_f0: wp.array(dtype=wp.float32),
                  H_o0: wp.array(dtype=wp.float32), initialized: wp.array(dtype=wp.int32),
                  H_f: wp.array(dtype=wp.float32), H_o: wp.array(dtype=wp.float32), u_prev: wp.array(dtype=vec5)):
    i = wp.tid()
    if mask[i] != 0:
        initialized[i] = 0
        H_f[i] = H_f0[i]
        H_o[i] = H_o0[i]
        u_prev[i] = vec5(0.0)


class PassivityController(ControllerBase):
    """N worlds of the passivity-based controller (see the module docstring)."""

    class Inputs:
        """Live input ports, one entry per world (joint-indexed J1..J5 or SEA-indexed J3..J5)."""

        q: wp.array  # vec5 joint angles [rad]
        qd: wp.array  # vec5 joint rates [rad/s]
        theta: wp.array  # vec3 SEA motor angles θ [rad]
        theta_dot: wp.array  # vec3 motor rates θ̇ [rad/s]
        tau_e: wp.array  # vec5 measured interaction torque τ_e on the robot [Nm]
        tau_d: wp.array  # vec5 desired interaction torque τ_d [Nm]
        mass_matrix: wp.array  # mat55 M(q)
        coriolis_matrix: wp.array  # mat55 C(q̇, q)
        gravity: wp.array  # vec5 g(q)
        tau_f_hat: wp.array  # vec3 friction estimate τ̂_f of the SEA joints [Nm]

    class Outputs:
        """Output ports (overwritten by every step)."""

        u: wp.array  # vec5: S₁u joint torques J1, J2 and S₂u motor torques J3..J5 [Nm]
        theta_d: wp.array  # vec3 motor-side desired position θ_d (equ:desire_th) [rad]
        F_f_bar: wp.array  # vec5 corrected torque term F̄_f (equ:F_cor) [Nm]
        q_hat_dot_bar: wp.array  # vec5 corrected observer rate q̂̇̄ (equ:q_cor) [rad/s]
        tank: wp.array  # vec12: controller_np.TANK_FIELDS
        storage: wp.array  # vec5: controller_np.STORAGE_FIELDS (H̄ parts and H̄ of equ:wholeH)
        flags: wp.array  # int32: 0 ok, 1 non-finite input, 2 non-finite result, 4 |u| > u_abort (u = 0)

    TANK_FIELDS = TANK_FIELDS
    STORAGE_FIELDS = STORAGE_FIELDS

    def __init__(self, gains: Gains | Sequence[Gains], tanks: TankParams | Sequence[TankParams], nworld: int,
                 device: Any = None):
        self.device = wp.get_device(device)
        self.nworld = n = int(nworld)
        if n < 1:
            raise BadInput(f"nworld must be >= 1, got {nworld}")
        gl = [gains] * n if isinstance(gains, Gains) else list(gains)
        tl = [tanks] * n if isinstance(tanks, TankParams) else list(tanks)
        if len(gl) != n or len(tl) != n:
            raise BadInput(f"need one gain set and one tank set per world ({n}), got {len(gl)} and {len(tl)}")
        self.gains, self.tanks = gl, tl
        d = self.device
        self.params = struct_array(PassivityParamsWarp, [params_row(g, t) for g, t in zip(gl, tl)], d)
        self._dt_dummy = wp.zeros(1, dtype=wp.float32, device=d)
        z = lambda dtype: wp.zeros(n, dtype=dtype, device=d)  # noqa: E731
        self.q_hat, self.eta_q, self.w_tau, self.u_prev = z(vec5), z(vec5), z(vec5), z(vec5)
        self.theta_hat_d, self.eta_e, self.theta_d_f, self.theta_d_f_dot = z(wp.vec3), z(wp.vec3), z(wp.vec3), z(wp.vec3)
        self.lam_f, self.lam_o, self.H_f, self.H_o = z(wp.float32), z(wp.float32), z(wp.float32), z(wp.float32)
        self.nu_o = z(wp.float32)
        self.initialized = z(wp.int32)
        self.reset()

    def is_graphable(self) -> bool:
        return True

    def input(self) -> "PassivityController.Inputs":
        n, d = self.nworld, self.device
        x = PassivityController.Inputs()
        for k, dtype in (("q", vec5), ("qd", vec5), ("theta", wp.vec3), ("theta_dot", wp.vec3), ("tau_e", vec5),
                         ("tau_d", vec5), ("mass_matrix", mat55), ("coriolis_matrix", mat55), ("gravity", vec5),
                         ("tau_f_hat", wp.vec3)):
            setattr(x, k, wp.zeros(n, dtype=dtype, device=d))
        x.mass_matrix.assign(np.broadcast_to(np.eye(5, dtype=np.float32), (n, 5, 5)).copy())
        return x

    def output(self) -> "PassivityController.Outputs":
        n, d = self.nworld, self.device
        y = PassivityController.Outputs()
        for k, dtype in (("u", vec5), ("theta_d", wp.vec3), ("F_f_bar", vec5), ("q_hat_dot_bar", vec5),
                         ("tank", vec12), ("storage", vec5), ("flags", wp.int32)):
            setattr(y, k, wp.zeros(n, dtype=dtype, device=d))
        return y

    def reset(self, mask: np.ndarray | None = None, H_f0: Any = None, H_o0: Any = None) -> None:
        """Re-initialise the observers of the worlds in ``mask`` (default all) and set their tank energies
        (default: each world's configured H0). Host-side helper, not for use inside a captured graph."""
        n, d = self.nworld, self.device
        m = np.ones(n, np.int32) if mask is None else np.asarray(mask, bool).astype(np.int32)
        hf = np.array([t.torque.H0 for t in self.tanks]) if H_f0 is None else np.broadcast_to(H_f0, (n,))
        ho = np.array([t.observer.H0 for t in self.tanks]) if H_o0 is None else np.broadcast_to(H_o0, (n,))
        wp.launch(_reset_kernel, dim=n, device=d,
                  inputs=[wp.array(m, dtype=wp.int32, device=d), wp.array(hf, dtype=wp.float32, device=d),
                          wp.array(ho, dtype=wp.float32, device=d), self.initialized, self.H_f, self.H_o,
                          self.u_prev])

    def step(self, *, inputs: "PassivityController.Inputs", outputs: "PassivityController.Outputs",
             dt: float | wp.array) -> None:
        """One control sample for every world (one launch; ``dt`` a float or a 1-element float32 array)."""
        use_arr = isinstance(dt, wp.array)
        x, y = inputs, outputs
        wp.launch(passivity_step_kernel, dim=self.nworld, device=self.device, inputs=[
            self.params, 0.0 if use_arr else float(dt), dt if use_arr else self._dt_dummy, int(use_arr),
            x.q, x.qd, x.theta, x.theta_dot, x.tau_e, x.tau_d, x.mass_matrix, x.coriolis_matrix, x.gravity,
            x.tau_f_hat,
            self.q_hat, self.eta_q, self.w_tau, self.theta_hat_d, self.eta_e, self.theta_d_f, self.theta_d_f_dot,
            self.lam_f, self.lam_o, self.nu_o, self.u_prev, self.H_f, self.H_o, self.initialized,
            y.u, y.theta_d, y.F_f_bar, y.q_hat_dot_bar, y.tank, y.storage, y.flags])
