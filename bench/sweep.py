"""Controller/human pair throughput (issue 7): pair-steps/s of the batched Warp path and of the single path, same run.

A pair-step is one pair advanced by one control sample (1 ms): the wearer's intention, muscles and arm, the cuff
torque, the exo's M, C, g, τ̂_f, the passivity controller with both tanks, the exo step (configs/exo.yaml
integrator, friction model on) and the energy bookkeeping (:mod:`atp_warp.sweep.pairs_warp`); with
``--refiner`` also the batched refinement QP every 10 ms.

* batched: :class:`atp_warp.sweep.pairs_warp.PairBatch` at each ``--nworld`` (default wearers on the
  ``synthetic/elbow_flexion`` clips), three launches per step, on CUDA one graph per refiner period;
  a short warm-up run first (compile / cache load, reported separately).
* single (the baseline): :func:`atp_warp.sweep.single.run_single` on one pair — the numpy controller, numpy exo
  and wearer, proxsuite refiner: the hardware-path pieces in a Python loop on one core.

    python bench/sweep.py                                   # Warp CPU device, CPU-sized world counts
    python bench/sweep.py --device cuda:0 --nworld 16384 131072 1048576 --steps 1000 --out bench/results/sweep_h100.json
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--nworld", type=int, nargs="+", default=[64, 512], help="pairs per batch (default CPU-sized)")
    ap.add_argument("--steps", type=int, default=500, help="timed control samples of the batched path")
    ap.add_argument("--single-steps", type=int, default=300, help="timed control samples of the single path")
    ap.add_argument("--refiner", action="store_true", help="run the refiner in the loop (both paths)")
    ap.add_argument("--device", default=None, help="Warp device (default: Warp's default)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if min(args.nworld) < 1 or args.steps < 1 or args.single_steps < 1:
        print("bench/sweep.py: --nworld, --steps and --single-steps must be >= 1", file=sys.stderr)
        return 2
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    from atp_warp.sweep.pairs_warp import PairBatch
    from atp_warp.sweep.params import build_pair
    from atp_warp.sweep.single import run_single
    from atp_warp.sweep.wearer import motion_table

    dev = wp.get_device(args.device)
    seconds = max(args.steps, args.single_steps) / 1000.0 + 0.2
    tab = motion_table("synthetic/elbow_flexion", seconds, 5.0)
    over = {"refiner.enabled": bool(args.refiner)}

    def pairs(n):
        return [build_pair(over, tab.names, i) for i in range(n)]

    one = pairs(1)[0]
    run_single(one, tab, 10)  # imports, proxsuite set-up
    t0 = time.perf_counter()
    r1 = run_single(one, tab, args.single_steps)
    sec = time.perf_counter() - t0
    single = {"impl": "numpy controller + numpy exo + numpy wearer" + (" + proxsuite refiner" if args.refiner else ""),
              "steps": r1.steps, "seconds": sec, "pair_steps_per_s": r1.steps / sec}
    print(f"sweep bench: single {single['pair_steps_per_s']:.0f} pair-steps/s", file=sys.stderr, flush=True)
    batched = []
    for n in args.nworld:  # progress on stderr: building 10⁵ pairs in Python takes a while (a GPU slot is short)
        print(f"sweep bench: {n} pairs: building and compiling ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        PairBatch(pairs(min(n, 4)), tab, device=dev).run(10)  # compile or load the modules
        warm = time.perf_counter() - t0
        b = PairBatch(pairs(n), tab, device=dev)  # set-up cost per pair: bench/sweep_setup.py
        t0 = time.perf_counter()
        r = b.run(args.steps)
        sec = time.perf_counter() - t0
        batched.append({"nworld": n, "steps": r.steps, "seconds": sec, "pair_steps_per_s": n * r.steps / sec,
                        "speedup_vs_single": n * r.steps / sec / single["pair_steps_per_s"],
                        "first_compile_or_cache_load_s": warm, "graph": dev.is_cuda,
                        "nan_pairs": int((r.nonfinite | (r.flags != 0)).sum())})
        print(f"sweep bench: {n} pairs: {batched[-1]['pair_steps_per_s']:.0f} pair-steps/s", file=sys.stderr, flush=True)
    name = dev.name if dev.is_cuda else cpu_name()
    emit({"bench": "sweep", "device": str(dev), "device_name": name, "refiner": bool(args.refiner),
          "control_dt_s": 0.001, "single": single, "batched": batched,
          "baseline": "single (numpy pair, one core, same run)"}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
