"""How far the held-out clips' poses lie from the poses the muscle controller trains on (docs/design.md, "what
limits tracking"): for every 5th frame of each held-out clip, the distance (4-D, rad, Euclidean over q_h) to the
nearest frame of the training clips (scipy ``cKDTree``); median, p90 and max per clip. A pose the training never
visits is one the policy must extrapolate to. JSON to stdout / --out.

    python bench/pose_coverage.py --train synthetic:train --heldout synthetic:heldout

``--free-motion-s S`` asks what if: the library's free-motion clips after the first (free_motion_01.., all in the
training split; free_motion_00, held out, keeps its 300 s and its poses) were S s long instead of 240 s. A longer
clip is slowed to the speed limit over its whole length, so its first 240 s differ from the library's clip.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from _common import emit
from atp_warp.cli import Parser, guarded


def coverage(train_spec: str, heldout_spec: str, every: int = 5) -> dict:
    from scipy.spatial import cKDTree

    from atp_warp.tasks.motions import resolve_motions

    train = resolve_motions(train_spec)
    tree = cKDTree(np.concatenate([c.qpos for c in train]))
    rows = {}
    for c in resolve_motions(heldout_spec):
        d, _ = tree.query(c.qpos[::every])
        rows[c.name] = {"median_rad": float(np.median(d)), "p90_rad": float(np.quantile(d, 0.9)),
                        "max_rad": float(d.max()), "frames": int(len(d))}
    return {"train": train_spec, "train_clips": len(train), "train_minutes": sum(c.duration for c in train) / 60,
            "heldout": heldout_spec, "every": every, "clips": rows}


def lengthen_free_motion(seconds: float) -> None:
    """The what-if of ``--free-motion-s`` (this process only): free_motion_NN, NN >= 1, become ``seconds`` long."""
    from atp_warp.tasks.motions import library as lib

    lib.FREE_OTHER_S = seconds
    lib._build.cache_clear()  # the clips built so far are of the library's length


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", default="synthetic:train")
    ap.add_argument("--heldout", default="synthetic:heldout")
    ap.add_argument("--every", type=int, default=5, help="use every n-th frame of the held-out clips")
    ap.add_argument("--free-motion-s", type=float, default=None,
                    help="what if the training free-motion clips were this long (s; the library: 240)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.free_motion_s is not None:
        if not 10.0 <= args.free_motion_s <= 7200.0:
            from atp_warp.config import BadInput

            raise BadInput(f"--free-motion-s {args.free_motion_s}: must lie in [10, 7200] s")
        lengthen_free_motion(args.free_motion_s)
    emit({"bench": "pose_coverage", "free_motion_s": args.free_motion_s,
          **coverage(args.train, args.heldout, args.every)}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
