"""Batched (Warp) single-joint SEA study plant: N worlds of :mod:`.sea1d`'s model, each with its own plant,
contact surface and command, closed with :class:`.controller_warp.PassivityController`.

Per step (all on the device, graph-capturable): :func:`sea1d_inputs_kernel` writes the controller's padded
5-joint inputs (the SEA is J4) and τ_e, the controller steps, :func:`sea1d_step_kernel` integrates the plant
(semi-implicit Euler, as :func:`.sea1d.simulate`), accumulates the port energy W = Σ τ_e (q_{k+1} − q_k) and
keeps, per world, the running maximum of H̄_k − H̄_0 − W_k (the passivity check of the tests: the storage of
equ:wholeH, tanks included, against the energy that entered through the port) and the squared torque error.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import warp as wp

from atp_warp.sim.exo.dynamics_warp import mat55, vec5

from .controller_warp import PassivityController, vec12
from .gains import Gains, TankParams
from .sea1d import SEA1D, Command


@wp.struct
class SEA1DWarp:
    """One world's plant (:class:`.sea1d.SEA1D`) and command (:class:`.sea1d.Command`, one extra harmonic)."""

    M: float
    mgl: float
    K: float
    B: float
    c_v: float
    c_c: float
    v_s: float
    p1: float
    p3: float
    fit_range: float
    k_c: float
    b_c: float
    s_off: float
    s_amp: float
    s_freq: float
    c_bias: float
    c_amp1: float
    c_phase: float
    c_freq: float
    c_amp2: float
    c_freq2: float
    c_phase2: float


def plant_to_warp(p: SEA1D, c: Command) -> SEA1DWarp:
    """Host helper: one :class:`SEA1DWarp` (only the first extra harmonic of ``c`` is kept)."""
    w = SEA1DWarp()
    for k in ("M", "mgl", "K", "B", "c_v", "c_c", "v_s", "fit_range", "k_c", "b_c"):
        setattr(w, k, float(getattr(p, k)))
    w.p1, w.p3 = p.fric_poly
    w.s_off, w.s_amp, w.s_freq = p.surf_offset, p.surf_amp, p.surf_freq
    w.c_bias, w.c_amp1, w.c_phase, w.c_freq = c.bias, c.amp1, c.phase, c.freq
    a2, f2, ph2 = c.extra[0] if c.extra else (0.0, 0.0, 0.0)
    w.c_amp2, w.c_freq2, w.c_phase2 = a2, f2, ph2
    return w


@wp.func
def _contact(p: SEA1DWarp, q: float, qd: float, t: float) -> float:
    w = 2.0 * wp.pi * p.s_freq
    qs = p.s_off + p.s_amp * wp.sin(w * t)
    qsd = p.s_amp * w * wp.cos(w * t)
    pen = q - qs
    if pen > 0.0:
        return wp.min(-(p.k_c * pen + p.b_c * pen * (qd - qsd)), 0.0)
    return 0.0


@wp.kernel
def sea1d_inputs_kernel(plants: wp.array(dtype=SEA1DWarp), t: wp.array(dtype=wp.float32),
                        q: wp.array(dtype=wp.float32), qd: wp.array(dtype=wp.float32),
                        th: wp.array(dtype=wp.float32), thd: wp.array(dtype=wp.float32),
                        q_in: wp.array(dtype=vec5), qd_in: wp.array(dtype=vec5), th_in: wp.array(dtype=wp.vec3),
                        thd_in: wp.array(dtype=wp.vec3), tau_e_in: wp.array(dtype=vec5),
                        tau_d_in: wp.array(dtype=vec5), M_in: wp.array(dtype=mat55), g_in: wp.array(dtype=vec5),
                        tf_in: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    p = plants[i]
    ti = t[i]
    qi = q[i]
    qdi = qd[i]
    te = _contact(p, qi, qdi, ti)
    td = (p.c_bias + p.c_amp1 * wp.cos(2.0 * wp.pi * p.c_freq * ti + p.c_phase)
          + p.c_amp2 * wp.cos(2.0 * wp.pi * p.c_freq2 * ti + p.c_phase2))
    v = wp.clamp(qdi, -p.fit_range, p.fit_range)
    q_in[i] = vec5(0.0, 0.0, 0.0, qi, 0.0)
    qd_in[i] = vec5(0.0, 0.0, 0.0, qdi, 0.0)
    th_in[i] = wp.vec3(0.0, th[i], 0.0)
    thd_in[i] = wp.vec3(0.0, thd[i], 0.0)
    tau_e_in[i] = vec5(0.0, 0.0, 0.0, te, 0.0)
    tau_d_in[i] = vec5(0.0, 0.0, 0.0, td, 0.0)
    M = wp.identity(n=5, dtype=wp.float32)
    M[3, 3] = p.M
    M_in[i] = M
    g_in[i] = vec5(0.0, 0.0, 0.0, p.mgl * wp.sin(qi), 0.0)
    tf_in[i] = wp.vec3(0.0, p.p1 * v + p.p3 * v * v * v, 0.0)


@wp.kernel
def sea1d_step_kernel(plants: wp.array(dtype=SEA1DWarp), dt: float, t: wp.array(dtype=wp.float32),
                      q: wp.array(dtype=wp.float32), qd: wp.array(dtype=wp.float32),
                      th: wp.array(dtype=wp.float32), thd: wp.array(dtype=wp.float32),
                      tau_e_in: wp.array(dtype=vec5), tau_d_in: wp.array(dtype=vec5), u: wp.array(dtype=vec5),
                      storage: wp.array(dtype=vec5), tank: wp.array(dtype=vec12), flags: wp.array(dtype=wp.int32),
                      W: wp.array(dtype=wp.float64), lam_min: wp.array(dtype=wp.vec2),
                      H0: wp.array(dtype=wp.float64), viol_max: wp.array(dtype=wp.float64),
                      viol_last: wp.array(dtype=wp.float64), err2: wp.array(dtype=wp.float64),
                      count: wp.array(dtype=wp.int32), flag_any: wp.array(dtype=wp.int32)):
    i = wp.tid()
    p = plants[i]
    te = tau_e_in[i][3]
    H = wp.float64(storage[i][4])
    if count[i] == 0:
        H0[i] = H
    v = H - H0[i] - W[i]
    viol_max[i] = wp.max(viol_max[i], v)
    viol_last[i] = v
    flag_any[i] = flag_any[i] | flags[i]
    lm = lam_min[i]
    lam_min[i] = wp.vec2(wp.min(lm[0], tank[i][5]), wp.min(lm[1], tank[i][9]))
    dtau = wp.float64(tau_e_in[i][3] - tau_d_in[i][3])
    err2[i] = err2[i] + dtau * dtau
    count[i] = count[i] + 1
    qi = q[i]
    qdi = qd[i]
    spring = p.K * (th[i] - qi)
    fr = -(p.c_v * qdi + p.c_c * wp.tanh(qdi / p.v_s))
    qdd = (spring + te + fr - p.mgl * wp.sin(qi)) / p.M
    thdd = (u[i][3] - spring) / p.B
    qd_n = qdi + dt * qdd
    thd_n = thd[i] + dt * thdd
    W[i] = W[i] + wp.float64(te) * wp.float64(dt * qd_n)
    qd[i] = qd_n
    thd[i] = thd_n
    q[i] = qi + dt * qd_n
    th[i] = th[i] + dt * thd_n
    t[i] = t[i] + dt


@dataclasses.dataclass
class BatchResult:
    """Per world: max over the run of H̄_k − H̄_0 − W_k [J], its last value, W [J], torque RMSE [Nm], the OR of
    the controller flags over the run and the smallest applied λ_f, λ_o."""

    viol_max: np.ndarray
    viol_end: np.ndarray
    W: np.ndarray
    rmse: np.ndarray
    flags: np.ndarray
    lam_min: np.ndarray  # [N, 2] smallest applied λ_f, λ_o over the run (< 1: that tank's correction acted)


def run_batch(plants: Sequence[SEA1D], cmds: Sequence[Command], gains: Sequence[Gains],
              tanks: Sequence[TankParams], duration: float, dt: float, device=None) -> BatchResult:
    """Run N closed loops side by side on ``device`` for ``duration`` seconds (the passivity tests' engine)."""
    from .sea1d import initial_state

    n = len(plants)
    d = wp.get_device(device)
    ctrl = PassivityController(list(gains), list(tanks), n, device=d)
    X, Y = ctrl.input(), ctrl.output()
    pw = wp.array([plant_to_warp(p, c) for p, c in zip(plants, cmds)], dtype=SEA1DWarp, device=d)
    x0 = np.array([initial_state(p, float(c(0.0))) for p, c in zip(plants, cmds)], np.float32)
    q, qd, th, thd = (wp.array(x0[:, k].copy(), dtype=wp.float32, device=d) for k in range(4))
    t = wp.zeros(n, dtype=wp.float32, device=d)
    W, H0, vmax, vlast, err2 = (wp.zeros(n, dtype=wp.float64, device=d) for _ in range(5))
    vmax.fill_(-1e30)
    count, flag_any = wp.zeros(n, dtype=wp.int32, device=d), wp.zeros(n, dtype=wp.int32, device=d)
    lam_min = wp.array(np.ones((n, 2), np.float32), dtype=wp.vec2, device=d)
    for _ in range(int(round(duration / dt))):
        wp.launch(sea1d_inputs_kernel, dim=n, device=d, inputs=[pw, t, q, qd, th, thd, X.q, X.qd, X.theta,
                                                               X.theta_dot, X.tau_e, X.tau_d, X.mass_matrix,
                                                               X.gravity, X.tau_f_hat])
        ctrl.step(inputs=X, outputs=Y, dt=dt)
        wp.launch(sea1d_step_kernel, dim=n, device=d, inputs=[pw, float(dt), t, q, qd, th, thd, X.tau_e, X.tau_d,
                                                             Y.u, Y.storage, Y.tank, Y.flags, W, lam_min, H0, vmax,
                                                             vlast, err2, count, flag_any])
    return BatchResult(vmax.numpy(), vlast.numpy(), W.numpy(), np.sqrt(err2.numpy() / count.numpy()),
                       flag_any.numpy(), lam_min.numpy())
