"""Exoskeleton dynamics throughput: batched Warp (N worlds) vs the numpy single instance looped, same run.

A pair-step is one world advanced by one integrator step (dt = configs/exo.yaml, 1 ms) of eqs. (jointsys),
(seasys) with random held inputs u, τ_e and the friction model on. Prints one JSON object (and writes it with
--out); the numpy single instance is the baseline every ratio is computed against (the Warp kernel with one world,
launched once per step, is reported next to it). ``--newton`` adds the time of
Newton's replicated-model import and of its M/g/Cq̇ evaluation next to ours (docs/design.md, "Newton").

    python bench/exo.py                                  # CPU-sized world counts on Warp's default device
    python bench/exo.py --nworld 1024 4096 16384 65536 --device cuda:0 --out bench/results/exo_gpu.json
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded


def _inputs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.5, 1.0, (n, 5))
    return (q, rng.uniform(-1, 1, (n, 5)), q[:, 2:] + rng.uniform(-0.02, 0.02, (n, 3)), np.zeros((n, 3)),
            rng.uniform(-3, 3, (n, 5)), rng.uniform(-1, 1, (n, 5)))


def bench_single(params, steps: int, method: str) -> dict:
    from atp_warp.sim.exo import dynamics as ed

    q, qd, th, thd, u, te = (a[0] for a in _inputs(1))
    s = ed.ExoState(q, qd, th, thd)
    t = time.perf_counter()
    for _ in range(steps):
        s = ed.step(params, s, u, te, method=method, model_friction=True)
    sec = time.perf_counter() - t
    return {"impl": "numpy float64, one instance", "steps": steps, "seconds": sec, "pair_steps_per_s": steps / sec}


def bench_single_warp(params, steps: int, method: str, device) -> dict:
    """The Warp kernel with one world, one launch per step (the latency-bound single-instance alternative)."""
    import warp as wp

    from atp_warp.sim.exo.dynamics_warp import ExoBatch

    b = ExoBatch(params, 1, device=device)
    q, qd, th, thd, u, te = (a[:1] for a in _inputs(1))
    b.set_state(q, qd, th, thd)
    b.u.assign(u.astype(np.float32))
    b.tau_e.assign(te.astype(np.float32))
    b.step(1, model_friction=True, method=method)
    wp.synchronize_device(b.device)
    t = time.perf_counter()
    for _ in range(steps):
        b.step(1, model_friction=True, method=method)
    wp.synchronize_device(b.device)
    sec = time.perf_counter() - t
    return {"impl": "warp float32, 1 world, one launch per step", "steps": steps, "seconds": sec,
            "pair_steps_per_s": steps / sec}


def bench_batched(params, nworld: int, launches: int, substeps: int, method: str, device) -> dict:
    import warp as wp

    from atp_warp.sim.exo.dynamics_warp import ExoBatch

    b = ExoBatch(params, nworld, device=device)
    q, qd, th, thd, u, te = _inputs(nworld)
    b.set_state(q, qd, th, thd)
    b.u.assign(u.astype(np.float32))
    b.tau_e.assign(te.astype(np.float32))
    t0 = time.perf_counter()
    b.step(1, model_friction=True, method=method)  # compile / load from the kernel cache
    wp.synchronize_device(b.device)
    first = time.perf_counter() - t0
    t = time.perf_counter()
    for _ in range(launches):
        b.step(substeps, model_friction=True, method=method)
    wp.synchronize_device(b.device)
    sec = time.perf_counter() - t
    ok = bool(np.all(np.isfinite(b.q.numpy())))
    return {"nworld": nworld, "launches": launches, "substeps": substeps, "seconds": sec, "first_call_s": first,
            "pair_steps_per_s": nworld * launches * substeps / sec, "finite": ok}


def bench_eval(params, nworld: int, reps: int, device, newton: bool) -> dict:
    """M, C, g, bias of every world: our kernel vs Newton's eval_fk + eval_inverse_dynamics_passive; and our
    kernel without the bias (M, C, g: what the controller takes, an empty bias array), same run."""
    import warp as wp

    from atp_warp.sim.exo import dynamics_warp as ew

    q, qd = _inputs(nworld)[:2]
    pw = ew.params_to_warp(params, device)
    qa = wp.array(q.astype(np.float32), dtype=ew.vec5, device=device)
    qda = wp.array(qd.astype(np.float32), dtype=ew.vec5, device=device)
    outs = [wp.zeros(nworld, dtype=t, device=device) for t in (ew.mat55, ew.mat55, ew.vec5, ew.vec5)]

    def evals_per_s(arrays) -> float:
        wp.launch(ew.exo_eval_kernel, dim=nworld, inputs=[pw, qa, qda, *arrays], device=device)  # warm-up
        wp.synchronize_device(device)
        t = time.perf_counter()
        for _ in range(reps):
            wp.launch(ew.exo_eval_kernel, dim=nworld, inputs=[pw, qa, qda, *arrays], device=device)
        wp.synchronize_device(device)
        return nworld * reps / (time.perf_counter() - t)

    res = {"nworld": nworld, "ours_evals_per_s": evals_per_s(outs),
           # without C q̇ + g (an empty bias array): the M, C, g the controller takes
           "ours_mcg_evals_per_s": evals_per_s([*outs[:3], wp.zeros(0, dtype=ew.vec5, device=device)])}
    if newton:
        from atp_warp.sim.exo.newton_ref import NewtonExoReference

        t0 = time.perf_counter()
        ref = NewtonExoReference(params.description, nworld, device=device)
        res["newton_build_s"] = time.perf_counter() - t0  # add_mjcf + replicate + finalize
        ref.compute(q, qd)
        t = time.perf_counter()
        for _ in range(reps):
            ref.compute()
        res["newton_evals_per_s"] = nworld * reps / (time.perf_counter() - t)
        M_n = ref.M.numpy()
        res["newton_max_rel_diff_M"] = float(np.abs(M_n - outs[0].numpy()).max() / np.abs(M_n).max())
    return res


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--nworld", type=int, nargs="+", default=[1024, 4096, 16384],
                    help="world counts of the batched path (default: a CPU-sized list; use up to 65536 on a GPU)")
    ap.add_argument("--launches", type=int, default=5, help="timed kernel launches per world count")
    ap.add_argument("--substeps", type=int, default=10, help="integrator steps per launch (inputs held)")
    ap.add_argument("--single-steps", type=int, default=1000, help="steps of the looped single instance")
    ap.add_argument("--method", choices=["rk4", "semi_implicit"], default=None,
                    help="integrator (default: configs/exo.yaml)")
    ap.add_argument("--device", default=None, help="Warp device (default: Warp's default)")
    ap.add_argument("--newton", action="store_true", help="also time Newton's import and M/g/Cq̇ evaluation")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.nworld) or min(args.launches, args.substeps, args.single_steps) < 1:
        print("bench/exo.py: --nworld, --launches, --substeps and --single-steps must be >= 1", file=sys.stderr)
        return 2

    import warp as wp

    wp.config.quiet = True
    from atp_warp.sim.exo.model import default_params

    params = default_params()
    method = args.method or params.method
    device = wp.get_device(args.device)
    single = bench_single(params, args.single_steps, method)
    single_warp = bench_single_warp(params, args.single_steps, method, device)
    batched = [bench_batched(params, n, args.launches, args.substeps, method, device) for n in args.nworld]
    evals = [bench_eval(params, n, args.launches, device, args.newton) for n in args.nworld]
    out = {
        "bench": "exo_dynamics",
        "device": str(device),
        "device_name": device.name,
        "cpu": cpu_name(),
        "warp": wp.__version__,
        "method": method,
        "dt_s": params.dt,
        "single": single,
        "single_warp_n1": single_warp,
        "batched": batched,
        "speedup_vs_single": {str(b["nworld"]): b["pair_steps_per_s"] / single["pair_steps_per_s"] for b in batched},
        "eval": evals,
    }
    emit(out, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
