"""Batched (Warp) controller/human pairs: N wearers (:mod:`.wearer`), N exoskeletons, the passivity controller
with its tanks and optionally the batched refiner, all on one device, one thread per pair.

One control sample k (t = k dt, dt = the controller's 1 ms), three launches (four with the refiner every
``refiner.dt_s``), graph-captured per refiner period on CUDA:

1. :func:`pair_inputs_kernel` — the wearer's intention (q_i, q̇_i, q̈_i) from the motion table (reversal, fight),
   the anatomical torque τ_r (reference-arm inverse dynamics, at t − latency), the wearer-side assistance τ_a
   (S(t/ramp)·gain·τ_r, or the refiner's answer interpolated over its period: the look-ahead point is reached
   at the next refiner step), the cuff torque τ_e = K_c(q_w − q) + D_c(q̇_w − q̇), the controller's inputs
   (τ_d = −τ_a, M, C, g, τ̂_f of the exo) and the wearer's muscle torque τ_m (its reflex stiffness through a
   ring buffer of ``delay`` samples).
2. :class:`~atp_warp.control.passivity.controller_warp.PassivityController` ``step`` (live ports bound to the
   pair state), per-pair gains and tanks.
3. :func:`pair_step_kernel` — bookkeeping of sample k (storage S_k = H̄_k − H_f − H_o from the controller's own
   equ:wholeH output, tank energies T_k, the margin W_k + S_0 + T_0 − S_k − T_k, the torque error, tank
   minimum and depletion, flags), the wearer's arm (semi-implicit Euler) and the exo (``exo_step``, the exo's
   integrator, friction model on, inputs held), and the port energy W += τ_eᵀ(q_{k+1} − q_k) (exact for the
   held τ_e).

The numpy twin is :func:`.single.run_single` (same order of operations, float64); tests compare them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import warp as wp

from atp_warp.control.passivity.controller_warp import PassivityController, vec12
from atp_warp.control.passivity.gains import control_dt
from atp_warp.sim.exo.dynamics_warp import (METHOD_IDS, ExoParamsWarp, exo_coriolis_matrix, exo_friction,
                                            exo_gravity, exo_inverse_dynamics, exo_mass_matrix, exo_solve, exo_step,
                                            mat55, params_to_warp, vec5)
from atp_warp.sim.exo.model import default_params
from atp_warp.structs import struct_array

from .params import Pair
from .wearer import MotionTable, ref_arm_for

wp.set_module_options({"enable_backward": False})

NTRACE = 37  # trace fields per sample, see TRACE_FIELDS
TRACE_FIELDS = (tuple(f"tau_d{j}" for j in range(1, 6)) + tuple(f"tau_e{j}" for j in range(1, 6))
                + ("H_f", "H_o", "port_power", "margin", "lam_f", "lam_o")
                + tuple(f"q{j}" for j in range(1, 6)) + tuple(f"q_int{j}" for j in range(1, 6))
                + tuple(f"qd{j}" for j in range(1, 6)) + tuple(f"theta{j}" for j in range(3, 6))
                + tuple(f"theta_d{j}" for j in range(3, 6)))
assert len(TRACE_FIELDS) == NTRACE
DEPLETED_ALPHA = 0.01  # a tank counts as depleted while its α ≤ this (H ≤ L + 0.064 δ)


@wp.struct
class PairParamsWarp:
    """One pair's wearer, cuff, assistance and disturbance parameters (:class:`.wearer.Wearer`), float32."""

    s_I: float
    s_g: float
    assist: float
    reliance: float
    K_h: vec5
    D_h: vec5
    delay: int
    K_c: vec5
    D_c: vec5
    latency: float
    ramp: float
    fric_scale: float
    col_t: float  # < 0: off
    col_dur: float
    col_tau: vec5
    rev_t: float  # < 0: off
    fight_t: float  # < 0: off
    fight_amp: vec5
    fight_w: float
    clip_start: int
    clip_len: int
    active: vec5
    tanks_on: int


def pair_row(pr: Pair, tab: MotionTable, dt: float) -> dict:
    """Host helper: the fields of one pair's :class:`PairParamsWarp` (for :func:`~atp_warp.structs.struct_array`)."""
    w = pr.wearer
    f = np.float32
    off = lambda x: f(x) if np.isfinite(x) else f(-1.0)  # noqa: E731
    return {"s_I": f(w.inertia_scale), "s_g": f(w.gravity_scale), "assist": f(w.assist_gain),
            "reliance": f(w.reliance), "K_h": w.stiffness.astype(f), "D_h": w.damping.astype(f),
            "delay": int(w.delay_steps(dt)), "K_c": w.cuff_k.astype(f), "D_c": w.cuff_d.astype(f),
            "latency": f(w.latency_s), "ramp": f(w.ramp_s), "fric_scale": f(w.friction_scale),
            "col_t": off(w.col_time), "col_dur": f(w.col_dur), "col_tau": w.col_torque.astype(f),
            "rev_t": off(w.rev_time), "fight_t": off(w.fight_time), "fight_amp": w.fight_amp.astype(f),
            "fight_w": f(2 * np.pi * w.fight_hz), "clip_start": int(tab.start[w.clip]),
            "clip_len": int(tab.length[w.clip]), "active": pr.gains.active.astype(f),
            "tanks_on": int(pr.tanks.enabled)}


# ------------------------------------------------------------------------------------------ device functions
@wp.func
def _sample(tab: wp.array(dtype=vec5), start: int, n: int, fps: float, s: float) -> vec5:
    f = wp.max(s, 0.0) * fps
    i = wp.min(int(wp.floor(f)), n - 2)
    w = wp.clamp(f - float(i), 0.0, 1.0)
    return (1.0 - w) * tab[start + i] + w * tab[start + i + 1]


@wp.func
def intention(p: PairParamsWarp, tq: wp.array(dtype=vec5), tqd: wp.array(dtype=vec5),
              tqdd: wp.array(dtype=vec5), fps: float, t: float):
    """(q_i, q̇_i, q̈_i) at t (:func:`.wearer.intention`)."""
    s = t
    sign = float(1.0)
    if p.rev_t >= 0.0 and t >= p.rev_t:
        s = wp.max(2.0 * p.rev_t - t, 0.0)
        sign = -1.0
    q = _sample(tq, p.clip_start, p.clip_len, fps, s)
    qd = sign * _sample(tqd, p.clip_start, p.clip_len, fps, s)
    qdd = _sample(tqdd, p.clip_start, p.clip_len, fps, s)
    if p.fight_t >= 0.0 and t >= p.fight_t:
        ph = p.fight_w * (t - p.fight_t)
        q = q + wp.sin(ph) * p.fight_amp
        qd = qd + (p.fight_w * wp.cos(ph)) * p.fight_amp
        qdd = qdd - (p.fight_w * p.fight_w * wp.sin(ph)) * p.fight_amp
    return q, qd, qdd


@wp.func
def _ramp(t: float, ramp_s: float) -> float:
    if ramp_s <= 0.0:
        return 1.0
    x = wp.clamp(t / ramp_s, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@wp.func
def _no_j5(v: vec5) -> vec5:
    return vec5(v[0], v[1], v[2], v[3], 0.0)


@wp.func
def _tau_r(ref: ExoParamsWarp, q: vec5, qd: vec5, qdd: vec5) -> vec5:
    """Anatomical torque: reference-arm inverse dynamics, J5 zeroed."""
    return _no_j5(exo_inverse_dynamics(ref, q, qd, qdd))


@wp.func
def assistance(p: PairParamsWarp, ref: ExoParamsWarp, tq: wp.array(dtype=vec5), tqd: wp.array(dtype=vec5),
               tqdd: wp.array(dtype=vec5), fps: float, t: float) -> vec5:
    """Nominal wearer-side assistance S(t/ramp)·gain·τ_r(t − latency)."""
    qi, qdi, qddi = intention(p, tq, tqd, tqdd, fps, wp.max(t - p.latency, 0.0))
    return (_ramp(t, p.ramp) * p.assist) * _tau_r(ref, qi, qdi, qddi)


@wp.kernel
def pair_inputs_kernel(
    pairs: wp.array(dtype=PairParamsWarp), exo: ExoParamsWarp, ref: ExoParamsWarp,
    tq: wp.array(dtype=vec5), tqd: wp.array(dtype=vec5), tqdd: wp.array(dtype=vec5), fps: float, dt: float,
    use_refiner: int, ref_period: int, step: wp.array(dtype=wp.int32),
    q: wp.array(dtype=vec5), qd: wp.array(dtype=vec5), qw: wp.array(dtype=vec5), qdw: wp.array(dtype=vec5),
    ref_from: wp.array(dtype=vec5), ref_to: wp.array(dtype=vec5), ring: wp.array2d(dtype=vec5),
    tau_e: wp.array(dtype=vec5), tau_d: wp.array(dtype=vec5), M: wp.array(dtype=mat55), C: wp.array(dtype=mat55),
    g: wp.array(dtype=vec5), tfh: wp.array(dtype=wp.vec3), tau_m: wp.array(dtype=vec5), q_int: wp.array(dtype=vec5),
):
    i = wp.tid()
    p = pairs[i]
    k = step[i]
    t = float(k) * dt
    qi, qdi, qddi = intention(p, tq, tqd, tqdd, fps, t)
    id_ref = exo_inverse_dynamics(ref, qi, qdi, qddi)
    g_ref = exo_gravity(ref, qi)
    expected = (_ramp(t, p.ramp) * p.assist) * _no_j5(id_ref)
    ta = expected
    if p.latency > 0.0:
        ta = assistance(p, ref, tq, tqd, tqdd, fps, t)
    if use_refiner != 0:
        j = float(k % ref_period) / float(ref_period)
        ta = ref_from[i] + j * (ref_to[i] - ref_from[i])
    qx = q[i]
    qdx = qd[i]
    qwi = qw[i]
    qdwi = qdw[i]
    te = wp.cw_mul(p.K_c, qwi - qx) + wp.cw_mul(p.D_c, qdwi - qdx)
    tau_e[i] = te
    tau_d[i] = -ta
    M[i] = exo_mass_matrix(exo, qx)
    C[i] = exo_coriolis_matrix(exo, qx, qdx)
    g[i] = exo_gravity(exo, qx)
    tfh[i] = exo_friction(exo, wp.vec3(qdx[2], qdx[3], qdx[4]))
    # wearer muscles: own inverse dynamics (scaled), less the expected assistance, delayed impedance, collision
    ff = p.s_I * (id_ref - g_ref) + p.s_g * g_ref - p.reliance * expected
    nslot = ring.shape[1]
    ring[i, k % nslot] = wp.cw_mul(p.K_h, qi - qwi)  # reflex stiffness: acts a reaction delay late
    fbd = wp.cw_mul(p.D_h, qdi - qdwi)  # intrinsic muscle damping: instantaneous
    if k >= p.delay:
        fbd = fbd + ring[i, (k - p.delay) % nslot]
    col = vec5(0.0)
    if p.col_t >= 0.0 and t >= p.col_t and t < p.col_t + p.col_dur:
        col = wp.sin(wp.pi * (t - p.col_t) / p.col_dur) * p.col_tau
    tau_m[i] = ff + fbd + col
    q_int[i] = qi


@wp.kernel
def refiner_inputs_kernel(pairs: wp.array(dtype=PairParamsWarp), ref: ExoParamsWarp, tq: wp.array(dtype=vec5),
                          tqd: wp.array(dtype=vec5), tqdd: wp.array(dtype=vec5), fps: float, dt: float,
                          ref_dt: float, step: wp.array(dtype=wp.int32), ref_to: wp.array(dtype=vec5),
                          tau_r: wp.array3d(dtype=wp.float32), tau_prev: wp.array2d(dtype=wp.float32)):
    """The refiner's horizon: nominal assistance at t + (m + 1) Δt, m < N (the exact intention predictor)."""
    i = wp.tid()
    p = pairs[i]
    t = float(step[i]) * dt
    for m in range(tau_r.shape[1]):
        a = assistance(p, ref, tq, tqd, tqdd, fps, t + float(m + 1) * ref_dt)
        for j in range(5):
            tau_r[i, m, j] = a[j]
    cur = ref_to[i]
    for j in range(5):
        tau_prev[i, j] = cur[j]


@wp.kernel
def refiner_outputs_kernel(tau_d: wp.array2d(dtype=wp.float32), ref_from: wp.array(dtype=vec5),
                           ref_to: wp.array(dtype=vec5)):
    i = wp.tid()
    ref_from[i] = ref_to[i]
    ref_to[i] = vec5(tau_d[i, 0], tau_d[i, 1], tau_d[i, 2], tau_d[i, 3], tau_d[i, 4])


@wp.kernel
def pair_step_kernel(
    pairs: wp.array(dtype=PairParamsWarp), exo: ExoParamsWarp, ref: ExoParamsWarp, dt: float, method: int,
    step: wp.array(dtype=wp.int32),
    q: wp.array(dtype=vec5), qd: wp.array(dtype=vec5), th: wp.array(dtype=wp.vec3), thd: wp.array(dtype=wp.vec3),
    qw: wp.array(dtype=vec5), qdw: wp.array(dtype=vec5),
    tau_e: wp.array(dtype=vec5), tau_d: wp.array(dtype=vec5), tau_m: wp.array(dtype=vec5),
    tfh: wp.array(dtype=wp.vec3), u: wp.array(dtype=vec5), storage: wp.array(dtype=vec5), tank: wp.array(dtype=vec12),
    flags: wp.array(dtype=wp.int32), q_int: wp.array(dtype=vec5),
    W: wp.array(dtype=wp.float64), W_at: wp.array(dtype=wp.float64), S0: wp.array(dtype=wp.float64),
    T0: wp.array(dtype=wp.float64), margin: wp.array(dtype=wp.float64), err2: wp.array(dtype=wp.float64),
    tank_min: wp.array(dtype=wp.float32),
    depleted: wp.array(dtype=wp.int32), flag_any: wp.array(dtype=wp.int32),
    log_slot: wp.array(dtype=wp.int32), trace: wp.array3d(dtype=wp.float32),
):
    i = wp.tid()
    p = pairs[i]
    k = step[i]
    st = storage[i]
    tk = tank[i]
    S = wp.float64(st[4] - tk[0] - tk[1])
    T = wp.float64(tk[0] + tk[1])
    if k == 0:
        S0[i] = S
        T0[i] = T
    m = W[i] + S0[i] + T0[i] - S - T
    margin[i] = m
    W_at[i] = W[i]
    te = tau_e[i]
    td = tau_d[i]
    e = wp.cw_mul(te - td, p.active)
    err2[i] = err2[i] + wp.float64(wp.dot(e, e))
    tank_min[i] = wp.min(tank_min[i], wp.min(tk[0], tk[1]))
    if p.tanks_on != 0 and (tk[3] <= DEPLETED_ALPHA or tk[7] <= DEPLETED_ALPHA):
        depleted[i] = depleted[i] + 1
    flag_any[i] = flag_any[i] | flags[i]
    qi = q[i]
    qdi = qd[i]
    ls = log_slot[i]
    if ls >= 0 and k < trace.shape[1]:
        for j in range(5):
            trace[ls, k, j] = td[j]
            trace[ls, k, 5 + j] = te[j]
            trace[ls, k, 16 + j] = qi[j]
            trace[ls, k, 21 + j] = q_int[i][j]
            trace[ls, k, 26 + j] = qdi[j]
        trace[ls, k, 10] = tk[0]
        trace[ls, k, 11] = tk[1]
        trace[ls, k, 12] = wp.dot(qdi, te)
        trace[ls, k, 13] = float(m)
        trace[ls, k, 14] = tk[5]
        trace[ls, k, 15] = tk[9]
        for j in range(3):
            trace[ls, k, 31 + j] = th[i][j]
            trace[ls, k, 34 + j] = thd[i][j]
    # wearer arm: M_w q̈_w = τ_m − τ_e − (C_w q̇_w + g_w), semi-implicit Euler
    qwi = qw[i]
    qdwi = qdw[i]
    gw = exo_gravity(ref, qwi)
    bias = p.s_I * (exo_inverse_dynamics(ref, qwi, qdwi, vec5(0.0)) - gw) + p.s_g * gw
    qddw = exo_solve(p.s_I * exo_mass_matrix(ref, qwi), tau_m[i] - te - bias)
    qdw_n = qdwi + dt * qddw
    qdw[i] = qdw_n
    qw[i] = qwi + dt * qdw_n
    # exoskeleton: one step with u, τ_e and the friction-model error held
    tf = (p.fric_scale - 1.0) * tfh[i]
    qn, qdn, thn, thdn = exo_step(exo, qi, qdi, th[i], thd[i], u[i], te, tf, dt, method, 1)
    W[i] = W[i] + wp.float64(wp.dot(te, qn - qi))
    q[i] = qn
    qd[i] = qdn
    th[i] = thn
    thd[i] = thdn
    step[i] = k + 1


@wp.kernel
def _init_kernel(pairs: wp.array(dtype=PairParamsWarp), exo: ExoParamsWarp, tq: wp.array(dtype=vec5),
                 tqd: wp.array(dtype=vec5), tqdd: wp.array(dtype=vec5), fps: float, q: wp.array(dtype=vec5),
                 qd: wp.array(dtype=vec5), th: wp.array(dtype=wp.vec3), thd: wp.array(dtype=wp.vec3),
                 qw: wp.array(dtype=vec5), qdw: wp.array(dtype=vec5)):
    i = wp.tid()
    q0, qd0, qdd0 = intention(pairs[i], tq, tqd, tqdd, fps, 0.0)
    g0 = exo_gravity(exo, q0)
    q[i] = q0
    qd[i] = qd0
    qw[i] = q0
    qdw[i] = qd0
    th[i] = wp.vec3(q0[2] + g0[2] / exo.K[0], q0[3] + g0[3] / exo.K[1], q0[4] + g0[4] / exo.K[2])
    thd[i] = wp.vec3(qd0[2], qd0[3], qd0[4])


def initial_state(exo_params, q0: np.ndarray, qd0: np.ndarray) -> tuple[np.ndarray, ...]:
    """(q, q̇, θ, θ̇) at the start: on the intention, SEA springs holding the exo's own gravity."""
    from atp_warp.sim.exo import dynamics as ed

    g0 = ed.gravity(exo_params, q0)
    return q0.copy(), qd0.copy(), q0[2:] + g0[2:] / exo_params.K, qd0[2:].copy()


# ------------------------------------------------------------------------------------------------- host side
@dataclasses.dataclass
class BatchResult:
    """Per pair (float64 numpy): the CONTRACTS §3 numbers (see :data:`.runner.METRICS`) and optional traces."""

    torque_rmse_nm: np.ndarray
    port_energy_j: np.ndarray
    storage_initial_j: np.ndarray
    tank_min_j: np.ndarray
    tank_depleted_s: np.ndarray
    passivity_margin_j: np.ndarray
    flags: np.ndarray
    nonfinite: np.ndarray
    steps: int
    traces: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)  # local index → [steps, NTRACE]


class PairBatch:
    """N pairs on one device. All pairs must share one refiner configuration (:meth:`.params.Pair.refiner_key`).

    ``run(steps)`` simulates every pair from t = 0 for ``steps`` control samples and returns a
    :class:`BatchResult`; ``log`` lists local pair indices whose per-sample traces are kept (rerun logging).
    """

    def __init__(self, pairs: Sequence[Pair], tab: MotionTable, device=None, log: Sequence[int] = ()):
        if not pairs:
            raise ValueError("PairBatch needs at least one pair")
        keys = {p.refiner_key() for p in pairs}
        if len(keys) != 1:
            raise ValueError("all pairs of a PairBatch must share one refiner configuration")
        self.device = d = wp.get_device(device)
        self.pairs, self.tab, self.n = list(pairs), tab, len(pairs)
        self.dt = control_dt()
        exo_p = default_params()
        self.exo = params_to_warp(exo_p, d)
        self.ref = params_to_warp(ref_arm_for(pairs[0].wearer), d)
        self.method = METHOD_IDS[exo_p.method]
        self.ctrl = PassivityController([p.gains for p in pairs], [p.tanks for p in pairs], self.n, device=d)
        self.X, self.Y = self.ctrl.input(), self.ctrl.output()
        self.params = struct_array(PairParamsWarp, [pair_row(p, tab, self.dt) for p in pairs], d)
        self.tq, self.tqd, self.tqdd = (wp.array(a.astype(np.float32), dtype=vec5, device=d)
                                        for a in (tab.q, tab.qd, tab.qdd))
        self.fps = float(tab.fps)
        self.log = list(log)
        self.refiner_cfg = pairs[0].refiner
        nslot = max(p.wearer.delay_steps(self.dt) for p in pairs) + 1
        z = lambda dtype, shape=None: wp.zeros(shape or self.n, dtype=dtype, device=d)  # noqa: E731
        self.q, self.qd, self.qw, self.qdw = z(vec5), z(vec5), z(vec5), z(vec5)
        self.th, self.thd = z(wp.vec3), z(wp.vec3)
        self.tau_m, self.q_int, self.ref_from, self.ref_to = z(vec5), z(vec5), z(vec5), z(vec5)
        self.ring = z(vec5, (self.n, nslot))
        self.step_k = z(wp.int32)
        self.W, self.W_at, self.S0, self.T0, self.margin, self.err2 = (z(wp.float64) for _ in range(6))
        self.tank_min = wp.array(np.full(self.n, np.inf, np.float32), dtype=wp.float32, device=d)
        self.depleted, self.flag_any = z(wp.int32), z(wp.int32)
        slots = np.full(self.n, -1, np.int32)
        for s, i in enumerate(self.log):
            slots[i] = s
        self.log_slot = wp.array(slots, dtype=wp.int32, device=d)
        X = self.X
        X.q, X.qd, X.theta, X.theta_dot = self.q, self.qd, self.th, self.thd  # live ports
        self.refiner = None
        if self.refiner_cfg is not None:
            from atp_warp.control.refiner import BatchedTorqueRefiner

            self.refiner = BatchedTorqueRefiner(self.n, self.refiner_cfg, device=d)
            self.RI, self.RO = self.refiner.input(), self.refiner.output()
            self.period = int(round(self.refiner_cfg.dt / self.dt))
        else:
            self.period = 10
        wp.launch(_init_kernel, dim=self.n, device=d, inputs=[self.params, self.exo, self.tq, self.tqd, self.tqdd,
                                                               self.fps, self.q, self.qd, self.th, self.thd, self.qw,
                                                               self.qdw])

    def _control_step(self) -> None:
        d, X, Y = self.device, self.X, self.Y
        wp.launch(pair_inputs_kernel, dim=self.n, device=d, inputs=[
            self.params, self.exo, self.ref, self.tq, self.tqd, self.tqdd, self.fps, float(self.dt),
            int(self.refiner is not None), self.period, self.step_k, self.q, self.qd, self.qw, self.qdw,
            self.ref_from, self.ref_to, self.ring, X.tau_e, X.tau_d, X.mass_matrix, X.coriolis_matrix, X.gravity,
            X.tau_f_hat, self.tau_m, self.q_int])
        self.ctrl.step(inputs=X, outputs=Y, dt=self.dt)
        wp.launch(pair_step_kernel, dim=self.n, device=d, inputs=[
            self.params, self.exo, self.ref, float(self.dt), self.method, self.step_k, self.q, self.qd, self.th,
            self.thd, self.qw, self.qdw, X.tau_e, X.tau_d, self.tau_m, X.tau_f_hat, Y.u, Y.storage, Y.tank, Y.flags,
            self.q_int, self.W, self.W_at, self.S0, self.T0, self.margin, self.err2, self.tank_min, self.depleted,
            self.flag_any, self.log_slot, self.trace])

    def _block(self) -> None:
        """One refiner period of control samples (the refiner first, when on)."""
        if self.refiner is not None:
            d = self.device
            wp.launch(refiner_inputs_kernel, dim=self.n, device=d, inputs=[
                self.params, self.ref, self.tq, self.tqd, self.tqdd, self.fps, float(self.dt),
                float(self.refiner_cfg.dt), self.step_k, self.ref_to, self.RI.tau_r, self.RI.tau_prev])
            self.refiner.step(inputs=self.RI, outputs=self.RO, dt=self.refiner_cfg.dt)
            wp.launch(refiner_outputs_kernel, dim=self.n, device=d, inputs=[self.RO.tau_d, self.ref_from,
                                                                            self.ref_to])
        for _ in range(self.period):
            self._control_step()

    def run(self, steps: int, progress=None) -> BatchResult:
        """Simulate ``steps`` samples (rounded up to whole refiner periods); ``progress(n_pair_steps)`` is
        called after every period."""
        nblk = -(-int(steps) // self.period)
        steps = nblk * self.period
        self.trace = wp.zeros((max(len(self.log), 1), steps if self.log else 1, NTRACE), dtype=wp.float32,
                              device=self.device)
        graph = None
        if self.device.is_cuda:
            self._block()  # runs the first period and loads every module before the capture
            nblk -= 1
            if progress:
                progress(self.period * self.n)
            with wp.ScopedCapture(device=self.device) as cap:  # recorded, not run
                self._block()
            graph = cap.graph
        for _ in range(nblk):
            if graph is not None:
                wp.capture_launch(graph)
            else:
                self._block()
            if progress:
                progress(self.period * self.n)
        wp.synchronize_device(self.device)
        return self._result(steps)

    def _result(self, steps: int) -> BatchResult:
        f8 = lambda a: a.numpy().astype(np.float64)  # noqa: E731
        nact = np.array([p.gains.active.sum() for p in self.pairs])
        state = np.concatenate([a.numpy().reshape(self.n, -1) for a in (self.q, self.qd, self.th, self.thd,
                                                                        self.qw, self.qdw)], axis=1)
        traces = {}
        if self.log:
            tr = self.trace.numpy()
            traces = {i: tr[s] for s, i in enumerate(self.log)}
        return BatchResult(
            torque_rmse_nm=np.sqrt(f8(self.err2) / (steps * nact)), port_energy_j=f8(self.W_at),
            storage_initial_j=f8(self.S0), tank_min_j=f8(self.tank_min),
            tank_depleted_s=f8(self.depleted) * self.dt, passivity_margin_j=f8(self.margin),
            flags=self.flag_any.numpy().astype(np.int64), nonfinite=~np.all(np.isfinite(state), axis=1),
            steps=steps, traces=traces)
