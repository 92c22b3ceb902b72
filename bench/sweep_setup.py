"""Host-side set-up cost of a sweep, per pair (before the first GPU step): planning a population config
(:func:`atp_warp.sweep.plan.make_plan`: build and check every pair), and building the batch
(:class:`atp_warp.sweep.pairs_warp.PairBatch`: parameters to Warp arrays). Baselines in the same run, the
paths used until session 5: the tank check with the control period parsed from ``configs/controller.yaml`` per
pair, and the parameter arrays through Warp struct instances (:func:`atp_warp.structs.struct_instances`).

    python bench/sweep_setup.py --out bench/results/sweep_setup_cpu.json
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded


def _ms_per(fn, items) -> tuple[float, list]:
    t = time.perf_counter()
    out = [fn(x) for x in items]
    return 1e3 * (time.perf_counter() - t) / len(items), out


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--config", default="configs/sweeps/population.yaml", help="sweep config to plan")
    ap.add_argument("--pairs", type=int, default=2000, help="pairs to plan and batch")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.pairs < 1:
        print("bench/sweep_setup.py: --pairs must be >= 1", file=sys.stderr)
        return 2
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    from atp_warp.control.passivity.controller_warp import PassivityParamsWarp, params_row
    from atp_warp.control.passivity.gains import control_dt
    from atp_warp.structs import struct_array, struct_instances
    from atp_warp.sweep.pairs_warp import PairBatch, PairParamsWarp, pair_row
    from atp_warp.sweep.params import gain_violations
    from atp_warp.sweep.plan import load_sweep, make_plan
    from atp_warp.sweep.wearer import motion_table

    cfg = load_sweep(args.config)
    tab = motion_table(cfg.motions, 1.0, 5.0)
    t = time.perf_counter()
    plan = make_plan(cfg, tab.names, limit=args.pairs)
    plan_ms = 1e3 * (time.perf_counter() - t) / args.pairs
    pairs = [p for _, _, p in plan.pairs]
    dt = control_dt()
    once_ms, once = _ms_per(lambda p: gain_violations(p.gains, p.tanks, dt), pairs)
    parsed_ms, parsed = _ms_per(lambda p: gain_violations(p.gains, p.tanks), pairs)
    if once != parsed:
        raise AssertionError("gain_violations differs with the period passed once")
    PairBatch(pairs[:4], tab, device="cpu")  # compile / cache load
    t = time.perf_counter()
    PairBatch(pairs, tab, device="cpu")
    batch_ms = 1e3 * (time.perf_counter() - t) / len(pairs)
    rows = [(PassivityParamsWarp, [params_row(p.gains, p.tanks) for p in pairs]),
            (PairParamsWarp, [pair_row(p, tab, dt) for p in pairs])]
    conv = {}
    for name, fn in (("struct_array", struct_array), ("struct_instances (baseline)", struct_instances)):
        t = time.perf_counter()
        for struct, r in rows:
            fn(struct, r, "cpu")
        conv[name] = 1e3 * (time.perf_counter() - t) / len(pairs)
    conv["ratio"] = conv["struct_instances (baseline)"] / conv["struct_array"]
    emit({"bench": "sweep_setup", "machine": cpu_name(), "config": args.config, "pairs": args.pairs,
          "make_plan_ms_per_pair": plan_ms, "PairBatch_ms_per_pair": batch_ms,
          "parameter_arrays_ms_per_pair": conv,
          "tank_check_ms_per_pair": {"period_once": once_ms, "config_parsed_per_pair (baseline)": parsed_ms,
                                     "ratio": parsed_ms / once_ms}}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
