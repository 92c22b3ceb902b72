"""``atp-motions`` / ``python -m atp_warp.tasks.motions``: list, show, validate, convert and export motions.

Exit codes (CONTRACTS §4): 0 success, 2 bad input with one line on stderr, 1 anything else.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput
from atp_warp.sim.myoarm import INDEPENDENT
from atp_warp.tasks.motions import library
from atp_warp.tasks.motions.clip import resample, save_clip
from atp_warp.tasks.motions.importers import load_motion_file
from atp_warp.tasks.motions.resolve import HELDOUT_FRACTION, resolve_motions


FPS_MAX = 10_000.0


def _positive_fps(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not 10 <= v <= FPS_MAX:  # NaN fails too; above FPS_MAX a 5-minute clip would not fit in memory
        raise argparse.ArgumentTypeError(f"fps must lie in [10, {FPS_MAX:g}], got {s}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="atp-motions", description="Motion clips for atp-warp: the synthetic library, files "
                "(CONTRACTS §1 .npz, AMASS .npz, .bvh, .csv) and folders of them.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=Parser)
    common = Parser(add_help=False)
    common.add_argument("--fps", type=_positive_fps, default=None, help="resample to this rate (Hz)")
    common.add_argument("--clip-to-range", action="store_true",
                        help="clip angles outside the MyoArm ranges instead of rejecting the clip")
    s = sub.add_parser("list", parents=[common], help="list clips with durations and their train/held-out split")
    s.add_argument("spec", nargs="?", default=library.LIBRARY,
                   help="file, folder or library name (default: synthetic); ':train' / ':heldout' suffix allowed")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s = sub.add_parser("show", parents=[common], help="per-clip statistics: ranges and peak velocities")
    s.add_argument("spec", help="file, folder or library name")
    s = sub.add_parser("validate", parents=[common], help="check motion files against CONTRACTS §1")
    s.add_argument("files", nargs="+", help="motion files or folders")
    s = sub.add_parser("convert", parents=[common], help="import AMASS / BVH / CSV into a CONTRACTS §1 .npz")
    s.add_argument("input", help="input motion file")
    s.add_argument("output", help="output .npz")
    s.add_argument("--side", choices=("right", "left"), default="right", help="which arm (default right)")
    s = sub.add_parser("export", parents=[common], help="write clips as CONTRACTS §1 .npz files into a folder")
    s.add_argument("spec", help="file, folder or library name")
    s.add_argument("out_dir", help="output folder (created)")
    return p


def _cmd_list(args) -> int:
    clips = resolve_motions(args.spec, args.fps, args.clip_to_range)
    names = [c.name for c in clips]
    if library.is_library_spec(args.spec.rsplit(":", 1)[0]):
        names = library.clip_names()  # the library's own split, whatever part of it is listed
    _, held = library.split_names(names, HELDOUT_FRACTION)
    rows = [dict(name=c.name, family=library.family_of(c.name), fps=c.fps, frames=c.num_frames,
                 seconds=round(c.duration, 3), split="heldout" if c.name in held else "train") for c in clips]
    total = sum(c.duration for c in clips)
    if args.json:
        print(json.dumps({"spec": args.spec, "clips": rows, "count": len(rows), "total_seconds": round(total, 3)}))
        return 0
    print(f"{'name':<22} {'family':<16} {'fps':>7} {'frames':>8} {'seconds':>9}  split")
    for r in rows:
        print(f"{r['name']:<22} {r['family']:<16} {r['fps']:>7g} {r['frames']:>8d} {r['seconds']:>9.1f}  {r['split']}")
    print(f"{len(rows)} clips, {total / 60:.1f} min ({total:.1f} s)")
    return 0


def _cmd_show(args) -> int:
    for c in resolve_motions(args.spec, args.fps, args.clip_to_range):
        print(f"{c.name}: {c.num_frames} frames at {c.fps:g} fps = {c.duration:.2f} s  (source: {c.source})")
        lo, hi, vmax = c.qpos.min(0), c.qpos.max(0), np.abs(c.qvel).max(0)
        for j, n in enumerate(INDEPENDENT):
            print(f"  {n:<14} [{lo[j]:+.3f}, {hi[j]:+.3f}] rad   max |qvel| {vmax[j]:.2f} rad/s")
    return 0


def _cmd_validate(args) -> int:
    for f in args.files:
        for c in resolve_motions(f, args.fps, args.clip_to_range):
            print(f"ok {c.name}: {c.num_frames} frames, {c.duration:.2f} s at {c.fps:g} fps")
    return 0


def _cmd_convert(args) -> int:
    out = Path(args.output)
    if out.suffix.lower() != ".npz":
        raise BadInput(f"{out}: output must be a .npz file")
    clip = load_motion_file(args.input, args.clip_to_range, side=args.side)
    if args.fps:
        clip = resample(clip, args.fps)
    save_clip(clip, out)
    print(f"wrote {out}: {clip.num_frames} frames, {clip.duration:.2f} s at {clip.fps:g} fps")
    return 0


def _cmd_export(args) -> int:
    clips = resolve_motions(args.spec, args.fps, args.clip_to_range)
    out = Path(args.out_dir)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out}: exists and is not a folder")
    for c in clips:
        save_clip(c, out / f"{c.name}.npz")
    print(f"wrote {len(clips)} clips to {out}")
    return 0


COMMANDS = {"list": _cmd_list, "show": _cmd_show, "validate": _cmd_validate, "convert": _cmd_convert,
            "export": _cmd_export}


@contextlib.contextmanager
def _quiet_model_build():
    """Keep stderr to the one error line (CONTRACTS §4): MuJoCo's C warnings become Python warnings (no
    MUJOCO_LOG.TXT), and the known harmless one from building MyoArm (see pyproject's pytest filters) is dropped."""
    import mujoco

    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: warnings.warn(f"MuJoCo: {msg}", UserWarning, stacklevel=2))
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Attaching a spec with an empty prefix")
            yield
    finally:
        mujoco.set_mju_user_warning(previous)


@guarded
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    with _quiet_model_build():
        return COMMANDS[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
