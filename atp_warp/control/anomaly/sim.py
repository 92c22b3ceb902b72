"""Batched Warp simulation of the exoskeleton with a wearer in the cuffs, in transparent mode (τ_d = 0).

One kernel launch simulates every world over its whole episode at the exo's integrator rate (``params.dt``,
1 kHz) and records one sample per ``nsub`` steps (100 Hz). Per integrator step, in this order:

* wearer: q_w, q̇_w by cubic Hermite interpolation of the wearer's samples (positions and rates at 100 Hz);
* cuff (the interaction torque on the robot, what the cuff sensors measure, eq. jointsys' τ_e):
  τ_e = K_c (q_w − q) + D_c (q̇_w − q̇);
* transparent-mode law (documented stand-in for the passivity controller with τ_d = 0, see
  :mod:`atp_warp.control.anomaly.data`): direct drive u₁,₂ = g₁,₂(q); SEA target spring torque
  τ_s* = g₃..₅(q) − c_f τ̂_f(q̇), θ* = q + τ_s*/K, u₃..₅ = τ_s* + K_pθ (θ* − θ) + K_dθ (q̇ − θ̇);
* obstacle (collision scenario only): a one-sided stiff wall on one joint, placed where that joint is when it
  appears: τ_w = −dir · max(0, k_w p + d_w dir q̇_j) with p = dir (q_j − q_wall) > 0 the penetration. It acts
  on the exo (added to the external torque of eq. jointsys) but is not part of the measured τ_e;
* one RK4 step of eqs. (jointsys), (seasys) with the friction model τ_f = τ̂_f(q̇) on the SEA joints.

Sample k records (q, q̇, θ, θ̇, τ_e) at t = k / rate, before the steps that lead to sample k + 1.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from atp_warp.sim.exo.dynamics_warp import (METHOD_IDS, ExoParamsWarp, exo_friction, exo_gravity, exo_step,
                                            params_to_warp, vec5)
from atp_warp.sim.exo.model import ExoParams

wp.set_module_options({"enable_backward": False})


@wp.func
def _hermite(p0: vec5, v0: vec5, p1: vec5, v1: vec5, h: float, u: float):
    """Cubic Hermite position and rate at fraction u of an interval of length h."""
    u2 = u * u
    u3 = u2 * u
    p = (2.0 * u3 - 3.0 * u2 + 1.0) * p0 + (u3 - 2.0 * u2 + u) * h * v0 + (3.0 * u2 - 2.0 * u3) * p1 \
        + (u3 - u2) * h * v1
    v = ((6.0 * u2 - 6.0 * u) * p0 + (3.0 * u2 - 4.0 * u + 1.0) * h * v0 + (6.0 * u - 6.0 * u2) * p1
         + (3.0 * u2 - 2.0 * u) * h * v1) / h
    return p, v


@wp.func
def _cuff(kc: vec5, dc: vec5, qw: vec5, qdw: vec5, q: vec5, qd: vec5) -> vec5:
    return wp.cw_mul(kc, qw - q) + wp.cw_mul(dc, qdw - qd)


@wp.kernel
def transparent_kernel(p: ExoParamsWarp, dt: float, method: int, nsub: int, h: float,
                       wq: wp.array2d(dtype=vec5), wqd: wp.array2d(dtype=vec5), length: wp.array(dtype=int),
                       kc: vec5, dc: vec5, fric_comp: float, kp: wp.vec3, kd: wp.vec3,
                       wall_joint: wp.array(dtype=int), wall_dir: wp.array(dtype=float),
                       wall_on: wp.array(dtype=int), wall_k: float, wall_d: float,
                       out_q: wp.array2d(dtype=vec5), out_qd: wp.array2d(dtype=vec5),
                       out_th: wp.array2d(dtype=wp.vec3), out_thd: wp.array2d(dtype=wp.vec3),
                       out_te: wp.array2d(dtype=vec5), out_tw: wp.array2d(dtype=float)):
    i = wp.tid()
    n = length[i]
    q = wq[i, 0]
    qd = wqd[i, 0]
    g0 = exo_gravity(p, q)
    th = wp.vec3(0.0)
    thd = wp.vec3(0.0)
    for j in range(3):
        th[j] = q[j + 2] + g0[j + 2] / p.K[j]  # springs preloaded with the gravity load
        thd[j] = qd[j + 2]
    jw = wall_joint[i]
    dirw = wall_dir[i]
    qwall = float(0.0)
    tw = float(0.0)
    zero3 = wp.vec3(0.0)
    for k in range(n):
        qw = wq[i, k]
        qdw = wqd[i, k]
        out_q[i, k] = q
        out_qd[i, k] = qd
        out_th[i, k] = th
        out_thd[i, k] = thd
        out_te[i, k] = _cuff(kc, dc, qw, qdw, q, qd)
        out_tw[i, k] = tw
        if k == n - 1:
            break
        if jw >= 0 and k == wall_on[i]:
            qwall = q[jw]
        for s in range(nsub):
            qw, qdw = _hermite(wq[i, k], wqd[i, k], wq[i, k + 1], wqd[i, k + 1], h, float(s) / float(nsub))
            te = _cuff(kc, dc, qw, qdw, q, qd)
            g = exo_gravity(p, q)
            fr = exo_friction(p, wp.vec3(qd[2], qd[3], qd[4]))
            u = vec5()
            u[0] = g[0]
            u[1] = g[1]
            for j in range(3):
                ts = g[j + 2] - fric_comp * fr[j]
                th_star = q[j + 2] + ts / p.K[j]
                u[j + 2] = ts + kp[j] * (th_star - th[j]) + kd[j] * (qd[j + 2] - thd[j])
            ext = te
            tw = float(0.0)
            if jw >= 0 and k >= wall_on[i]:
                pen = dirw * (q[jw] - qwall)
                if pen > 0.0:
                    tw = -dirw * wp.max(0.0, wall_k * pen + wall_d * dirw * qd[jw])
                ext[jw] = ext[jw] + tw
            q, qd, th, thd = exo_step(p, q, qd, th, thd, u, ext, zero3, dt, method, 1)


def simulate(params: ExoParams, wearer_q: np.ndarray, wearer_qd: np.ndarray, length: np.ndarray, rate_hz: float,
             cuff_k, cuff_d, friction_comp: float, sea_kp, sea_kd, wall_joint=None, wall_dir=None, wall_on=None,
             wall_k: float = 0.0, wall_d: float = 0.0, device: str = "cpu") -> dict[str, np.ndarray]:
    """Run :func:`transparent_kernel` on N worlds; wearer_q/qd [N, S, 5] at rate_hz, length [N] samples used.

    Returns numpy float32 arrays ``q``, ``qd`` [N, S, 5], ``theta``, ``theta_d`` [N, S, 3], ``tau_e`` [N, S, 5]
    (cuff torque on the robot) and ``tau_wall`` [N, S] (obstacle torque on its joint); samples past a world's
    length are zero.
    """
    wearer_q = np.asarray(wearer_q, np.float32)
    n, S, _ = wearer_q.shape
    nsub = int(round(1.0 / (rate_hz * params.dt)))
    if abs(nsub * params.dt * rate_hz - 1.0) > 1e-9:
        raise ValueError(f"rate {rate_hz} Hz is not a whole number of {params.dt} s integrator steps")
    d = wp.get_device(device)
    none = wall_joint is None
    wall_joint = np.full(n, -1, np.int32) if none else np.asarray(wall_joint, np.int32)
    wall_dir = np.ones(n, np.float32) if wall_dir is None else np.asarray(wall_dir, np.float32)
    wall_on = np.zeros(n, np.int32) if wall_on is None else np.asarray(wall_on, np.int32)

    def arr(x, dtype):
        return wp.array(np.ascontiguousarray(x), dtype=dtype, device=d)

    out = {k: wp.zeros((n, S), dtype=t, device=d) for k, t in
           (("q", vec5), ("qd", vec5), ("theta", wp.vec3), ("theta_d", wp.vec3), ("tau_e", vec5),
            ("tau_wall", float))}
    wp.launch(transparent_kernel, dim=n, device=d, inputs=[
        params_to_warp(params, d), float(params.dt), METHOD_IDS[params.method], nsub, float(1.0 / rate_hz),
        arr(wearer_q, vec5), arr(np.asarray(wearer_qd, np.float32), vec5), arr(np.asarray(length, np.int32), int),
        vec5(*np.asarray(cuff_k, np.float32)), vec5(*np.asarray(cuff_d, np.float32)), float(friction_comp),
        wp.vec3(*np.asarray(sea_kp, np.float32)), wp.vec3(*np.asarray(sea_kd, np.float32)),
        arr(wall_joint, int), arr(wall_dir, float), arr(wall_on, int), float(wall_k), float(wall_d),
        out["q"], out["qd"], out["theta"], out["theta_d"], out["tau_e"], out["tau_wall"]])
    return {k: v.numpy() for k, v in out.items()}
