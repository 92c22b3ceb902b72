"""Passivity controller + exoskeleton throughput: batched Warp (N worlds) vs the single-instance path, same run.

A pair-step is one world advanced by one control sample (1 ms): the exo's M, C, g, τ̂_f and a spring-damper
wearer (τ_e = −k(q − q_h(t)) − b q̇ towards a moving arm pose, τ_d a sinusoid per joint) are evaluated, the
passivity controller (configs/controller.yaml ``exo``, configs/tanks.yaml) computes u, and the exo dynamics
(atp_warp.sim.exo, eqs. jointsys/seasys, friction model on) integrate one step.

* batched: three kernel launches per pair-step (inputs, controller, exo step); the controller's ports are bound
  to the exo's state arrays (newton-style live ports). On CUDA the pair-step is captured in a CUDA graph
  (``is_graphable()``) and replayed.
* single: :class:`PassivityControllerNP` + the numpy exo dynamics (float64), one world, a Python loop — the
  hardware path. Every ratio is against it.

    python bench/controller.py                                   # CPU-sized world counts
    python bench/controller.py --device cuda:0 --nworld 1024 16384 65536 --out bench/results/controller_gpu.json
"""

from __future__ import annotations

import sys
import time

import numpy as np
import warp as wp
from _common import cpu_name, emit

from atp_warp.sim.exo import dynamics_warp as dw
from atp_warp.sim.exo.dynamics_warp import vec5
from atp_warp.cli import Parser, guarded

Q0 = np.array([0.4, 0.6, 0.2, 1.0, 0.0])
K_H, B_H = np.array([20.0, 20.0, 5.0, 10.0, 2.0]), np.array([1.0, 1.0, 0.2, 0.5, 0.1])
TD_AMP, W_H = np.array([2.0, 2.0, 0.5, 1.0, 0.2]), 2 * np.pi * 0.5


def wearer(t: float, q: np.ndarray, qd: np.ndarray, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(τ_e, τ_d) of the bench's wearer model at time t."""
    q_h = Q0 + 0.2 * np.sin(W_H * t + phase + np.arange(5))
    return -K_H * (q - q_h) - B_H * qd, -TD_AMP * (1.0 + 0.3 * np.sin(W_H * t + phase))


@wp.kernel(enable_backward=False)
def wearer_kernel(p: dw.ExoParamsWarp, t: wp.array(dtype=wp.float32), dt: float, q: wp.array(dtype=vec5),
                  qd: wp.array(dtype=vec5), q0: vec5, kh: vec5, bh: vec5, tda: vec5, wh: float,
                  tau_e: wp.array(dtype=vec5), tau_d: wp.array(dtype=vec5), tfh: wp.array(dtype=wp.vec3)):
    """The wearer's (τ_e, τ_d) (``wearer`` above, phase 0.1 i per world) and the friction estimate; the model
    matrices come from dynamics_warp's own ``exo_eval_kernel``, so this module inlines no M / C (their backward
    and a second inlined copy made this bench's cold CUDA compile exceed 9 minutes, session 23)."""
    i = wp.tid()
    ti = t[i]
    qi = q[i]
    qdi = qd[i]
    ph = float(i) * 0.1
    te = vec5()
    td = vec5()
    for j in range(5):
        qh = q0[j] + 0.2 * wp.sin(wh * ti + ph + float(j))
        te[j] = -kh[j] * (qi[j] - qh) - bh[j] * qdi[j]
        td[j] = -tda[j] * (1.0 + 0.3 * wp.sin(wh * ti + ph))
    tau_e[i] = te
    tau_d[i] = td
    tfh[i] = dw.exo_friction(p, wp.vec3(qdi[2], qdi[3], qdi[4]))
    t[i] = ti + dt



def bench_single(steps: int) -> dict:
    from atp_warp.control.passivity.controller_np import PassivityControllerNP, Sensors
    from atp_warp.control.passivity.gains import control_dt, load_gains, load_tanks
    from atp_warp.sim.exo import dynamics as ed
    from atp_warp.sim.exo.model import default_params

    p, g, dt = default_params(), load_gains("exo"), control_dt()
    ctrl = PassivityControllerNP(g, load_tanks(), dt)
    s = ed.ExoState(Q0.copy(), np.zeros(5), Q0[2:].copy(), np.zeros(3))
    flags = 0
    t0 = time.perf_counter()
    for k in range(steps):
        tau_e, tau_d = wearer(k * dt, s.q, s.qd)
        x = Sensors(s.q, s.qd, s.theta, s.theta_d, tau_e, tau_d, ed.mass_matrix(p, s.q),
                    ed.coriolis_matrix(p, s.q, s.qd), ed.gravity(p, s.q), ed.friction_torque(p, s.qd[2:]))
        out = ctrl.step(x)
        flags |= out.flags
        s = ed.step(p, s, out.u, tau_e, dt=dt, method="semi_implicit", model_friction=True)
    sec = time.perf_counter() - t0
    t1 = time.perf_counter()
    for k in range(steps):
        ctrl.step(x)
    ctrl_sec = time.perf_counter() - t1
    return {"impl": "numpy float64 controller + numpy exo, one world", "steps": steps, "seconds": sec,
            "pair_steps_per_s": steps / sec, "controller_only_steps_per_s": steps / ctrl_sec, "flags": int(flags),
            "final_q": s.q.tolist()}


def bench_batched(nworld: int, steps: int, device) -> dict:
    from atp_warp.control.passivity.controller_warp import PassivityController
    from atp_warp.control.passivity.gains import control_dt, load_gains, load_tanks
    from atp_warp.sim.exo.model import default_params

    d = wp.get_device(device)
    params, dt = default_params(), control_dt()
    exo = dw.ExoBatch(params, nworld, device=d)
    exo.set_state(Q0, np.zeros(5), Q0[2:], np.zeros(3))
    ctrl = PassivityController(load_gains("exo"), load_tanks(), nworld, device=d)
    X, Y = ctrl.input(), ctrl.output()
    X.q, X.qd, X.theta, X.theta_dot, X.tau_e = exo.q, exo.qd, exo.theta, exo.theta_d, exo.tau_e  # live ports
    Y.u = exo.u
    t = wp.zeros(nworld, dtype=wp.float32, device=d)
    no_bias = wp.zeros(0, dtype=vec5, device=d)  # empty: exo_eval_kernel skips C q̇ + g (the controller takes C, g)
    consts = [vec5(*Q0), vec5(*K_H), vec5(*B_H), vec5(*TD_AMP), float(W_H)]

    def pair_step():
        wp.launch(dw.exo_eval_kernel, dim=nworld, device=d, inputs=[exo.p, exo.q, exo.qd, X.mass_matrix,
                                                                    X.coriolis_matrix, X.gravity, no_bias])
        wp.launch(wearer_kernel, dim=nworld, device=d, inputs=[exo.p, t, float(dt), exo.q, exo.qd, *consts,
                                                               exo.tau_e, X.tau_d, X.tau_f_hat])
        ctrl.step(inputs=X, outputs=Y, dt=dt)
        exo.step(1, model_friction=True, dt=dt, method="semi_implicit")

    pair_step()  # compile / load
    wp.synchronize_device(d)
    graph = None
    if d.is_cuda and ctrl.is_graphable():
        with wp.ScopedCapture(device=d) as cap:
            pair_step()
        graph = cap.graph
    run = (lambda: wp.capture_launch(graph)) if graph is not None else pair_step
    for _ in range(10):
        run()
    wp.synchronize_device(d)
    t0 = time.perf_counter()
    for _ in range(steps):
        run()
    wp.synchronize_device(d)
    sec = time.perf_counter() - t0
    flags = Y.flags.numpy()
    return {"nworld": nworld, "steps": steps, "seconds": sec, "pair_steps_per_s": nworld * steps / sec,
            "graph": graph is not None, "worlds_flagged_last_step": int(np.count_nonzero(flags)),
            "finite_state": bool(np.all(np.isfinite(exo.q.numpy())))}


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nworld", type=int, nargs="+", default=[1, 64, 1024], help="batched world counts")
    ap.add_argument("--steps", type=int, default=300, help="timed pair-steps per world count")
    ap.add_argument("--single-steps", type=int, default=300, help="timed steps of the single-instance path")
    ap.add_argument("--device", default=None, help="Warp device (default: Warp's default)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    if min(args.nworld) < 1 or args.steps < 1 or args.single_steps < 1:
        print("error: --nworld, --steps and --single-steps must be >= 1", file=sys.stderr)
        return 2
    wp.config.quiet = True
    wp.init()
    dev = wp.get_device(args.device)
    single = bench_single(args.single_steps)
    batched = [bench_batched(n, args.steps, dev) for n in args.nworld]
    for b in batched:
        b["speedup_vs_single"] = b["pair_steps_per_s"] / single["pair_steps_per_s"]
    name = dev.name if dev.is_cuda else cpu_name()
    emit({"bench": "controller", "device": str(dev), "device_name": name, "single": single, "batched": batched,
          "baseline": "single (numpy controller + numpy exo, same run)"}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
