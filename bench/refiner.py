"""Refinement QP ``opt_all`` speed: proxsuite single instance (condensed, full) vs batched Warp, one run.

Prints one JSON object (and writes it with --out):

* ``baseline_us``: proxsuite's raw warm-started solve of a random dense 21-variable, 42-inequality QP whose
  linear term moves a little every call (``qp.update(g=...)``, ``qp.solve()``) — the reference the issue
  quotes as ~21 us on an idle core of this machine. Measured in the same rounds as the refiner, so
  ``ratio_to_baseline`` is robust to the load other processes put on the (shared) cores;
  ``us_at_21us_baseline`` = ratio x 21 us is the estimate for an idle core.
* ``prox.<formulation>``: us per full refinement step ``TorqueRefiner.step`` (numpy updates of H (g changes
  every step), h, l, u; ``qp.update``; ``qp.solve`` warm-started; look-ahead extraction) in closed loop on a
  synthetic 100 Hz trajectory (smooth motion + spikes, varying score and gradient); median and min over
  interleaved rounds; also with a fixed gradient (no matrix update). ``condensed_t_active``: the same on a
  trajectory of 1.5 x T (the torque box active about half of the time).
* ``prox.condensed_eps_abs_<e>`` (``--eps-abs e ...``): the condensed refiner at other proxsuite tolerances, on
  both trajectories (``..._t_active``): what a tighter tolerance costs (docs/emg.md "Reproducibility").
* ``warp``: QP solves/s of ``BatchedTorqueRefiner`` at several world counts (one kernel launch per step, CUDA
  graph on a GPU), first compile / cache load separately.

    python bench/refiner.py                          # Warp on its default device (CPU here)
    python bench/refiner.py --nworld 65536 1048576 --device cuda:0 --out bench/results/refiner_h100.json
"""

import argparse
import os
import platform
import sys
import time

import numpy as np

from _common import cpu_name, emit

from atp_warp.control.refiner import RefinerConfig, TorqueRefiner
from atp_warp.cli import Parser, guarded


def trajectory(cfg: RefinerConfig, steps: int, seed: int = 0, amp_of_t: float = 0.7):
    """Synthetic inputs at the refiner rate: tau_r windows (amplitude ``amp_of_t`` x T), scores, gradients."""
    rng = np.random.default_rng(seed)
    N, n = cfg.horizon, cfg.n_joints
    t = np.arange(steps + N) * cfg.dt
    amp = amp_of_t * np.minimum(-cfg.tau_min, cfg.tau_max)
    ref = amp * np.sin(2 * np.pi * 0.5 * t[:, None] + np.arange(n)) + rng.normal(0, 0.1, (steps + N, n)) * amp
    ref[rng.random(steps + N) < 0.02] *= 1.8  # muscle-controller spikes
    seqs = [np.ascontiguousarray(ref[k + 1 : k + 1 + N]) for k in range(steps)]
    grads = [0.2 * np.sin(0.01 * k + np.arange(n)) for k in range(steps)]
    scores = [1.0 + 0.5 * np.sin(0.02 * k) for k in range(steps)]
    return seqs, scores, grads


def time_refiner(r: TorqueRefiner, data, fixed_grad: bool) -> tuple[float, float]:
    seqs, scores, grads = data
    tau = np.zeros(r.n)
    its = 0
    t0 = time.perf_counter()
    for k in range(len(seqs)):
        cold = r.cold_solves
        tau = r.step(seqs[k], scores[k], grads[0] if fixed_grad else grads[k], tau)
        its += r.qp.results.info.iter + (r.cold_solves - cold) * r.cfg.prox.max_iter  # a stalled solve ran to max_iter
    return (time.perf_counter() - t0) / len(seqs) * 1e6, its / len(seqs)


def make_baseline(steps: int, seed: int = 1):
    import proxsuite

    rng = np.random.default_rng(seed)
    nv, m = 21, 42
    M = rng.normal(size=(nv, nv))
    H = M @ M.T + np.eye(nv)
    g = rng.normal(size=nv)
    C = rng.normal(size=(m, nv))
    qp = proxsuite.proxqp.dense.QP(nv, 0, m)
    qp.settings.eps_abs = 1e-7
    qp.init(H, g, None, None, C, -np.ones(m), np.ones(m))
    qp.solve()
    qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    gs = [g + 0.01 * rng.normal(size=nv) for _ in range(steps)]

    def run() -> float:
        t0 = time.perf_counter()
        for k in range(steps):
            qp.update(g=gs[k])
            qp.solve()
        return (time.perf_counter() - t0) / steps * 1e6

    return run


def bench_prox(cfg: RefinerConfig, steps: int, rounds: int, eps_abs: tuple = ()) -> dict:
    data, data_t = trajectory(cfg, steps), trajectory(cfg, steps, amp_of_t=1.5)
    base = make_baseline(steps)
    refiners = {f: TorqueRefiner(cfg, f) for f in ("condensed", "full")}
    tight, t_active = {}, {"condensed_t_active": TorqueRefiner(cfg, "condensed")}
    for e in eps_abs:  # distinct after formatting (main checks)
        tight[f"condensed_eps_abs_{e:g}"] = TorqueRefiner(cfg, "condensed", eps_abs=e)
        t_active[f"condensed_eps_abs_{e:g}_t_active"] = TorqueRefiner(cfg, "condensed", eps_abs=e)
    rows: dict[str, list] = {"baseline": []}
    for _ in range(rounds):  # interleaved, so every path sees the same background load
        rows["baseline"].append(base())
        for f, r in refiners.items():
            rows.setdefault(f, []).append(time_refiner(r, data, False))
            rows.setdefault(f + "_fixed_grad", []).append(time_refiner(r, data, True))
        for k, r in tight.items():
            rows.setdefault(k, []).append(time_refiner(r, data, False))
        for k, r in t_active.items():
            rows.setdefault(k, []).append(time_refiner(r, data_t, False))
    b = np.array(rows["baseline"])
    out = {"baseline_us": {"median": float(np.median(b)), "min": float(b.min())}, "prox": {}}
    for key, vals in rows.items():
        if key == "baseline":
            continue
        us = np.array([v[0] for v in vals])
        ratio = np.median(us / b)
        out["prox"][key] = {
            "us_per_step_median": float(np.median(us)), "us_per_step_min": float(us.min()),
            "iterations_mean": float(np.mean([v[1] for v in vals])),
            "ratio_to_baseline": float(ratio), "us_at_21us_baseline": float(21.0 * ratio),
        }  # fmt: skip
    out["prox"]["cold_solves"] = {f: r.cold_solves for f, r in {**refiners, **tight, **t_active}.items()}
    return out


def bench_warp(cfg: RefinerConfig, nworlds: list[int], steps: int, device: str | None,
               max_unroll: int | None = None) -> dict:  # fmt: skip
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    from atp_warp.control.refiner import BatchedTorqueRefiner

    dev = wp.get_device(device)
    res = {"device": f"{dev.alias} ({dev.name})", "iterations": cfg.warp.iterations, "dtype": cfg.warp.dtype,
           "graph": bool(dev.is_cuda), "max_unroll": max_unroll, "nworld": {}}  # fmt: skip
    f = np.float32 if cfg.warp.dtype == "float32" else np.float64
    for nw in nworlds:
        rng = np.random.default_rng(nw)
        t0 = time.perf_counter()
        br = BatchedTorqueRefiner(nw, cfg, device=dev, max_unroll=max_unroll)
        inp, out = br.input(), br.output()
        span = cfg.tau_max - cfg.tau_min
        inp.tau_r.assign(rng.uniform(cfg.tau_min - 0.3 * span, cfg.tau_max + 0.3 * span, (nw, br.N, br.n)).astype(f))
        inp.s.assign(rng.uniform(0, 3, nw).astype(f))
        inp.grad_s.assign(rng.normal(0, 0.3, (nw, br.N, br.n)).astype(f))
        inp.tau_prev.assign(rng.uniform(cfg.tau_min, cfg.tau_max, (nw, br.n)).astype(f))
        br.step(inputs=inp, outputs=out, dt=cfg.dt)
        wp.synchronize_device(dev)
        first = time.perf_counter() - t0
        graph = None
        if dev.is_cuda:
            with wp.ScopedCapture(device=dev) as cap:
                br.step(inputs=inp, outputs=out, dt=cfg.dt)
            graph = cap.graph
        n_steps = steps if dev.is_cuda else max(1, min(steps, 200_000 // nw))
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            if graph is not None:
                wp.capture_launch(graph)
            else:
                br.step(inputs=inp, outputs=out, dt=cfg.dt)
        wp.synchronize_device(dev)
        el = time.perf_counter() - t0
        res["max_unroll"] = br.max_unroll
        res["nworld"][str(nw)] = {"solves_per_s": nw * n_steps / el, "us_per_batch_step": el / n_steps * 1e6,
                                  "steps": n_steps, "first_compile_or_cache_load_s": first}  # fmt: skip
    return res


def check_warp(cfg: RefinerConfig, nworld: int, device: str | None, seed: int = 7) -> dict:
    """Worst relative error of the batched solver on ``device`` against proxsuite (eps 1e-10), random
    instances with active T and U bounds (tau_r beyond T, large jumps from tau_prev)."""
    import warp as wp

    from atp_warp.control.refiner import BatchedTorqueRefiner

    rng = np.random.default_rng(seed)
    N, n = cfg.horizon, cfg.n_joints
    span = cfg.tau_max - cfg.tau_min
    tau_r = rng.uniform(cfg.tau_min - 0.3 * span, cfg.tau_max + 0.3 * span, (nworld, N, n))
    s0, grad = rng.uniform(0, 3, nworld), rng.normal(0, 0.3, (nworld, N, n))
    tau_prev = rng.uniform(cfg.tau_min, cfg.tau_max, (nworld, n))
    f = np.float32 if cfg.warp.dtype == "float32" else np.float64
    br = BatchedTorqueRefiner(nworld, cfg, device=device)
    inp, out = br.input(), br.output()
    for arr, val in ((inp.tau_r, tau_r), (inp.s, s0), (inp.grad_s, grad), (inp.tau_prev, tau_prev)):
        arr.assign(val.astype(f))
    br.step(inputs=inp, outputs=out, dt=cfg.dt)
    wp.synchronize_device(br.device)
    tw, uw, sw = out.tau_d_seq.numpy(), out.u_d_seq.numpy(), out.s_seq.numpy()
    worst = {"tau_d": 0.0, "u_d": 0.0, "s": 0.0}
    for w in range(nworld):
        r = TorqueRefiner(cfg, eps_abs=1e-10)
        r.step(tau_r[w], s0[w], grad[w], tau_prev[w])
        sol = r.solution()
        worst["tau_d"] = max(worst["tau_d"], float(np.abs(tw[w] - sol.tau_d).max() / np.abs(sol.tau_d).max()))
        worst["u_d"] = max(worst["u_d"], float(np.abs(uw[w] - sol.u_d).max() / np.abs(sol.u_d).max()))
        worst["s"] = max(worst["s"], float(np.abs(sw[w] - sol.s).max() / max(np.abs(sol.s).max(), 1.0)))
    return {"device": str(br.device), "nworld": nworld, "worst_relative_error": worst}


@guarded
def main(argv=None) -> int:
    ap = Parser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    ap.add_argument("--steps", type=int, default=1000, help="refiner steps per timing round (proxsuite)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (proxsuite)")
    ap.add_argument("--eps-abs", type=float, nargs="+", default=[], metavar="E",
                    help="also time the condensed refiner at these proxsuite tolerances (e.g. 1e-11)")
    ap.add_argument("--nworld", type=int, nargs="+", default=[256, 1024, 4096], help="Warp world counts")
    ap.add_argument("--warp-steps", type=int, default=20, help="batched steps per world count (GPU)")
    ap.add_argument("--device", default=None, help="Warp device (default: Warp's default)")
    ap.add_argument("--max-unroll", type=int, default=None, help="Warp loop-unroll limit (default 16 CUDA, 1 CPU)")
    ap.add_argument("--pin", type=int, default=None, help="pin this process to one CPU core (Linux)")
    ap.add_argument("--skip-warp", action="store_true")
    ap.add_argument("--skip-prox", action="store_true")
    ap.add_argument("--check", type=int, default=0, metavar="K",
                    help="also compare the batched solver on --device with proxsuite on K random instances")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    if not all(0.0 < e < 1.0 for e in a.eps_abs):
        ap.error(f"--eps-abs: tolerances must lie in (0, 1), got {a.eps_abs}")
    if len({f"{e:g}" for e in a.eps_abs}) < len(a.eps_abs):
        ap.error(f"--eps-abs: tolerances must differ in their first 6 digits, got {a.eps_abs}")
    if a.pin is not None:
        os.sched_setaffinity(0, {a.pin})
    cfg = RefinerConfig.load()
    nv = cfg.horizon * cfg.n_joints
    import proxsuite
    import warp

    warp.config.log_level = warp.LOG_WARNING  # stdout carries the JSON only
    res = {
        "bench": "refiner", "date": time.strftime("%Y-%m-%d"), "cpu": cpu_name(), "cpu_count": os.cpu_count(),
        "pinned_core": a.pin, "python": platform.python_version(), "proxsuite": proxsuite.__version__,
        "warp": warp.config.version, "horizon": cfg.horizon, "n_joints": cfg.n_joints,
        "qp_size": {"condensed": {"variables": nv, "inequality_rows": nv, "box": nv},
                    "full": {"variables": 2 * nv + cfg.horizon, "equalities": nv + cfg.horizon, "box": 2 * nv}},
        "load_avg_1min": os.getloadavg()[0],
    }  # fmt: skip
    if not a.skip_prox:
        res.update(bench_prox(cfg, a.steps, a.rounds, tuple(a.eps_abs)))
    if not a.skip_warp:
        res["warp"] = bench_warp(cfg, a.nworld, a.warp_steps, a.device, a.max_unroll)
    if a.check:
        res["warp_check"] = check_warp(cfg, a.check, a.device)
    emit(res, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
