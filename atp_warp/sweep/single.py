"""One controller/human pair as a single instance (numpy float64): the twin of :mod:`.pairs_warp`.

The same pair, the same order of operations per control sample, with the hardware-path pieces:
:class:`~atp_warp.control.passivity.controller_np.PassivityControllerNP`, the numpy exo dynamics
(:mod:`atp_warp.sim.exo.dynamics`), the numpy wearer (:mod:`.wearer`) and, when the pair's refiner is on,
:class:`~atp_warp.control.refiner.TorqueRefiner` (proxsuite). Used by the tests (batched == single) and by
``bench/sweep.py`` as the single-path baseline.
"""

from __future__ import annotations

import numpy as np

from atp_warp.control.passivity.controller_np import PassivityControllerNP, Sensors
from atp_warp.control.passivity.gains import control_dt
from atp_warp.sim.exo import dynamics as ed
from atp_warp.sim.exo.model import default_params

from .pairs_warp import DEPLETED_ALPHA, NTRACE, BatchResult, initial_state
from .params import Pair
from .wearer import (MotionTable, anatomical_torque, arm_acceleration, arm_feedforward, collision_torque,
                     intention, ramp, ref_arm_for)


def _assistance(ref, tab: MotionTable, w, t: float) -> np.ndarray:
    """Nominal wearer-side assistance S(t/ramp)·gain·τ_r(t − latency)."""
    qi, qdi, qddi = intention(tab, w, max(t - w.latency_s, 0.0))
    return ramp(t, w.ramp_s) * w.assist_gain * anatomical_torque(ref, qi, qdi, qddi)


def run_single(pair: Pair, tab: MotionTable, steps: int, trace: bool = False) -> BatchResult:
    """Simulate one pair for ``steps`` control samples (rounded up to whole refiner periods like the batch)."""
    dt = control_dt()
    exo = default_params()
    w = pair.wearer
    ref = ref_arm_for(w)
    ctrl = PassivityControllerNP(pair.gains, pair.tanks, dt)
    refiner = None
    period = 10
    if pair.refiner is not None:
        from atp_warp.control.refiner import TorqueRefiner

        refiner = TorqueRefiner(pair.refiner)
        period = int(round(pair.refiner.dt / dt))
    steps = -(-int(steps) // period) * period
    q0, qd0, _ = intention(tab, w, 0.0)
    q, qd, th, thd = initial_state(exo, q0, qd0)
    qw, qdw = q0.copy(), qd0.copy()
    delay = w.delay_steps(dt)
    ring = np.zeros((delay + 1, 5))
    ref_from, ref_to = np.zeros(5), np.zeros(5)
    act = pair.gains.active
    W = err2 = 0.0
    S0 = T0 = margin = W_at = 0.0
    tank_min, depleted, flags = np.inf, 0, 0
    tr = np.zeros((steps, NTRACE)) if trace else None
    for k in range(steps):
        t = k * dt
        if refiner is not None and k % period == 0:
            seq = np.array([_assistance(ref, tab, w, t + (m + 1) * pair.refiner.dt)
                            for m in range(pair.refiner.horizon)])
            ref_from, ref_to = ref_to, np.array(refiner.step(seq, 0.0, np.zeros(5), ref_to))
        # 1. intention, assistance, cuff, controller inputs, muscles (pair_inputs_kernel)
        qi, qdi, qddi = intention(tab, w, t)
        expected = ramp(t, w.ramp_s) * w.assist_gain * anatomical_torque(ref, qi, qdi, qddi)
        ta = _assistance(ref, tab, w, t) if w.latency_s > 0 else expected
        if refiner is not None:
            ta = ref_from + (k % period) / period * (ref_to - ref_from)
        tau_e = w.cuff_k * (qw - q) + w.cuff_d * (qdw - qd)
        tau_d = -ta
        tfh = ed.friction_torque(exo, qd[2:])
        x = Sensors(q, qd, th, thd, tau_e, tau_d, ed.mass_matrix(exo, q), ed.coriolis_matrix(exo, q, qd),
                    ed.gravity(exo, q), tfh)
        ff = arm_feedforward(ref, w, qi, qdi, qddi) - w.reliance * expected
        ring[k % len(ring)] = w.stiffness * (qi - qw)  # reflex stiffness, a reaction delay late
        fbd = w.damping * (qdi - qdw) + (ring[(k - delay) % len(ring)] if k >= delay else 0.0)
        tau_m = ff + fbd + collision_torque(w, t)
        # 2. controller
        out = ctrl.step(x)
        # 3. bookkeeping of sample k, then the wearer and the exo (pair_step_kernel)
        tk = out.tank
        S, T = out.storage[4] - tk[0] - tk[1], tk[0] + tk[1]
        if k == 0:
            S0, T0 = S, T
        margin, W_at = W + S0 + T0 - S - T, W
        e = (tau_e - tau_d) * act
        err2 += float(e @ e)
        tank_min = min(tank_min, tk[0], tk[1])
        depleted += int(pair.tanks.enabled and (tk[3] <= DEPLETED_ALPHA or tk[7] <= DEPLETED_ALPHA))
        flags |= out.flags
        if tr is not None:
            tr[k] = np.concatenate([tau_d, tau_e, [tk[0], tk[1], qd @ tau_e, margin, tk[5], tk[9]], q, qi, qd, th,
                                    thd])
        qdw = qdw + dt * arm_acceleration(ref, w, qw, qdw, tau_m - tau_e)
        qw = qw + dt * qdw
        s = ed.step(exo, ed.ExoState(q, qd, th, thd), out.u, tau_e, (w.friction_scale - 1.0) * tfh, dt=dt,
                    model_friction=True)
        W += float(tau_e @ (s.q - q))
        q, qd, th, thd = s
    state = np.concatenate([q, qd, th, thd, qw, qdw])
    one = lambda v: np.array([v], float)  # noqa: E731
    return BatchResult(
        torque_rmse_nm=one(np.sqrt(err2 / (steps * act.sum()))), port_energy_j=one(W_at), storage_initial_j=one(S0),
        tank_min_j=one(tank_min), tank_depleted_s=one(depleted * dt), passivity_margin_j=one(margin),
        flags=np.array([flags]), nonfinite=np.array([not np.all(np.isfinite(state))]), steps=steps,
        traces={0: tr} if tr is not None else {})
