"""``python sweep.py --config configs/sweeps/<name>.yaml --out DIR``: controller/human pair sweeps (issue 7).

Everything is checked before anything is written (CONTRACTS §4): unknown parameter names, empty grids,
malformed YAML, out-of-range values, bad flags ⇒ one line on stderr, exit 2, no output. Pairs whose gains break
the conditions of the passivity proof are rejected before the run (listed on stderr and in summary.json).
A chunk that fails (or Ctrl-C) keeps the finished chunks' rows in results.csv, says so in summary.json and
exits 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="sweep.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=None, help="sweep config (configs/sweeps/*.yaml)")
    ap.add_argument("--out", default=None, help="output folder: results.csv, summary.json, plot_*.png")
    ap.add_argument("--shard", default=None, metavar="K/W",
                    help="run shard K of W into OUT/shard-K-of-W (default under torchrun: RANK/WORLD_SIZE)")
    ap.add_argument("--merge", default=None, metavar="OUT", help="join OUT/shard-*-of-W into OUT/results.csv")
    ap.add_argument("--device", default=None, help="Warp device, cpu or cuda:0 (default: cuda:0 if present)")
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds per pair (config: seconds)")
    ap.add_argument("--seed", type=int, default=None, help="random-sampling seed (config: seed)")
    ap.add_argument("--chunk", type=int, default=None, help="pairs per batch at most (config: chunk)")
    ap.add_argument("--limit", type=int, default=None, help="run only pairs 0..LIMIT-1 (smoke runs)")
    ap.add_argument("--rrd", default=None, help="folder for rerun logs of --rrd-pairs (pair_<id>.rrd)")
    ap.add_argument("--rrd-pairs", default="0", help="comma-separated pair ids to log with --rrd (default 0)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def _pair_ids(s: str) -> list[int]:
    try:
        ids = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise BadInput(f"--rrd-pairs: expected comma-separated pair ids, got {s!r}") from None
    if not ids or min(ids) < 0:
        raise BadInput(f"--rrd-pairs: expected non-negative pair ids, got {s!r}")
    return ids


def _device(name: str | None) -> str:
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR  # no banner, no module-load lines, no driver warning on CPU machines
    wp.init()
    if name is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if name != "cpu" and not (name.startswith("cuda") and wp.is_cuda_available()):
        raise BadInput(f"--device: {name!r} is not available here (have: cpu"
                       f"{', cuda:0' if wp.is_cuda_available() else ''})")
    try:
        wp.get_device(name)
    except (RuntimeError, ValueError) as e:
        raise BadInput(f"--device: {e}") from None
    return name


@guarded
def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    from .shards import merge, parse_shard, shard_dir, take_shard

    if args.merge:
        s = merge(Path(args.merge))
        print(f"merged {s['shards']} shards: {s['pairs']} pairs ({s['passive_pairs']} passive, {s['nan_pairs']} NaN) "
              f"into {Path(args.merge) / 'results.csv'}", file=sys.stderr)
        return 0
    if not args.config or not args.out:
        raise BadInput("--config and --out are required (or --merge OUT)")
    from atp_warp.dist import rank_info

    rank = rank_info()
    k, w = parse_shard(args.shard) if args.shard else (rank.rank, rank.world_size)
    if rank.distributed and args.device is None:
        args.device = rank.device
    from .plan import load_sweep, make_plan
    from .runner import MAX_STDERR_REJECTS, check_rrd_pairs, run
    from .wearer import motion_table

    if args.limit is not None and args.limit < 1:
        raise BadInput("--limit must be >= 1")
    rrd_pairs = _pair_ids(args.rrd_pairs) if args.rrd else []
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out: {out} exists and is not a folder")
    cfg = load_sweep(args.config, args.seconds, args.seed, args.chunk)
    device = _device(args.device)
    from atp_warp.config import load_config

    speed = load_config("wearer").get("motion", {}).get("max_speed_rad_s", 5.0)
    tab = motion_table(cfg.motions, cfg.seconds + 0.2, float(speed))  # + the refiner's horizon
    plan = make_plan(cfg, tab.names, args.limit)
    if not plan.pairs:
        raise BadInput(f"{cfg.path}: all {len(plan.rejected)} pairs break the gain conditions (first: "
                       f"{plan.rejected[0]['violated'][0]})")
    if w > 1:
        plan.pairs = take_shard(plan.pairs, k, w)
        out = shard_dir(out, k, w)
        if not plan.pairs:
            raise BadInput(f"shard {k}/{w} has no pairs ({len(plan.pairs)} planned): use fewer shards")
    check_rrd_pairs(plan, rrd_pairs)
    for r in plan.rejected[:MAX_STDERR_REJECTS]:
        vals = ", ".join(f"{k}={v}" for k, v in r["params"].items())
        print(f"rejected pair {r['pair']} ({vals}): {'; '.join(r['violated'])}", file=sys.stderr)
    if len(plan.rejected) > MAX_STDERR_REJECTS:
        print(f"... and {len(plan.rejected) - MAX_STDERR_REJECTS} more rejected pairs (summary.json lists all)",
              file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    try:
        s = run(plan, tab, out, device, cfg.chunk, Path(args.rrd) if args.rrd else None, rrd_pairs,
                progress=not args.no_progress, t_start=t_start)
    except KeyboardInterrupt:  # the runner has kept the finished chunks and said so
        return 1
    print(f"{s['pairs']} pairs ({s['passive_pairs']} passive, {s['nan_pairs']} NaN, {s['flagged_pairs']} flagged, "
          f"{s['rejected_pairs']} rejected) "
          f"in {s['wall_s']:.1f} s, {s['pair_steps_per_s']:.3g} pair-steps/s on {s['device']}; "
          f"wrote {out / 'results.csv'}", file=sys.stderr)
    return 0
