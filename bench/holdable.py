"""Which poses of a clip can MyoArm-24's muscles hold at all, and what does that cost a tracker? (issue 10.3's
long-clip target, docs/design.md)

A pose q is *holdable* when some activation a ∈ [0, 1]²⁴ holds it at rest: the least total |residual| of
``bench/muscle_feasibility.py``'s linear programme at (q, q̇ = 0, q̈ = 0) is at most ``--tol`` Nm. For every
``--every``-th frame of each clip that is not, the *nearest holdable pose* p* = argmin ‖p − q‖₂ over holdable p
inside the coordinates' ranges: first the nearest found by moving one coordinate alone (rings of ``STEP_RAD``, the
first holdable pose), then SLSQP from there (aiming at AIM · tol; kept only where it ends holdable and nearer).

``floor_rmse_rad``: the per-coordinate RMSE over the tested frames of p* − q (0 where holdable; frames without a p*
are left out and counted in ``no_nearest_found``), and its mean over the 4 coordinates (play.py's number);
``shortfall_share_per_joint``: the share of tested frames where holding the pose falls short by more than ``--tol``
in that coordinate (the programme's residual per coordinate). A tracker that sat at p* wherever the clip's pose cannot be held and on
the clip everywhere else would score this. It is an estimate, not a bound: the arm can pass through a pose it
cannot hold without resting there, and it must also get to p* and back, which costs more.

``--write-clip DIR``: writes ``<name>_holdable.npz`` (CONTRACTS §1): the clip with the offsets p* − q,
linearly interpolated between the tested frames and smoothed over ``--smooth-s`` (moving average, twice),
added to its poses, clipped to the ranges, velocities derived anew. Smoothing shrinks short offsets, so this
repeats on the moved clip ``--passes`` times (a clip the muscles can nearly hold, to play and compare; each
pass's unholdable share is in the JSON). JSON to stdout / --out.

    python bench/holdable.py --motions synthetic/free_motion_00 --write-clip build/holdable --out F
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from _common import emit
from atp_warp.cli import Parser, guarded

STEP_RAD = 0.02     # ring spacing of the one-coordinate search
MAX_RAD = 1.5       # farthest one-coordinate move tried
AIM = 0.5           # SLSQP aims at a residual of AIM · tol, so that its end point (met to rounding) holds at tol


class Holdable:
    """Static holding capacity of MyoArm-24 (``muscle_feasibility.Capacity`` at q̇ = q̈ = 0) and nearest poses."""

    def __init__(self, tol: float = 0.01):
        from muscle_feasibility import Capacity

        from atp_warp.sim import myoarm

        self.cap, self.tol = Capacity(), tol
        self.range_h = myoarm.info().range_h

    def shortfall(self, q) -> np.ndarray:
        """|residual| [4] (N m) per coordinate of holding pose q [4] at rest, at the least total |residual|."""
        z = np.zeros(4)
        return self.cap.residual(np.asarray(q, dtype=float), z, z)[0]

    def residual(self, q) -> float:
        """Least total |residual| (N m) of holding pose q [4] at rest."""
        return float(self.shortfall(q).sum())

    def holds(self, q) -> bool:
        return self.residual(q) <= self.tol

    def _one_coordinate(self, q: np.ndarray) -> np.ndarray | None:
        lo, hi = self.range_h[:, 0], self.range_h[:, 1]
        for r in np.arange(STEP_RAD, MAX_RAD + 1e-9, STEP_RAD):
            for c in range(4):
                for s in (1.0, -1.0):
                    p = q.copy()
                    p[c] += s * r
                    if lo[c] <= p[c] <= hi[c] and self.holds(p):
                        return p
        return None

    def nearest(self, q) -> np.ndarray | None:
        """p* [4]: the nearest holdable pose to q (q itself when holdable; None when no one-coordinate move of up
        to MAX_RAD holds)."""
        from scipy.optimize import minimize

        q = np.asarray(q, dtype=float)
        if self.holds(q):
            return q.copy()
        p0 = self._one_coordinate(q)
        if p0 is None:
            return None
        r = minimize(lambda p: ((p - q) ** 2).sum(), p0, jac=lambda p: 2.0 * (p - q), method="SLSQP",
                     bounds=self.range_h, constraints=[{"type": "ineq", "fun": lambda p: AIM * self.tol - self.residual(p)}],
                     options={"maxiter": 50, "eps": 1e-4})
        better = ((r.x - q) ** 2).sum() < ((p0 - q) ** 2).sum() and self.holds(r.x)
        return r.x if better else p0


def clip_floor(h: Holdable, clip, every: int) -> tuple[dict, np.ndarray]:
    """(the clip's JSON row, offsets p* − q [tested frames, 4]) at frames 0, every, 2·every, …"""
    frames = np.arange(0, clip.num_frames, every)
    off, short = np.zeros((len(frames), 4)), np.zeros((len(frames), 4))
    for j, k in enumerate(frames):
        short[j] = h.shortfall(clip.qpos[k])
        if short[j].sum() <= h.tol:
            continue
        p = h.nearest(clip.qpos[k])
        off[j] = np.nan if p is None else p - clip.qpos[k]
    lost = np.isnan(off).any(1)
    moved = lost | (np.abs(np.nan_to_num(off)).sum(1) > 0)
    rmse = np.sqrt((off[~lost] ** 2).mean(0))  # frames without a p* left out (counted in no_nearest_found)
    return {"frames": int(len(frames)), "unholdable_share": float(moved.mean()),
            "shortfall_share_per_joint": (short > h.tol).mean(0).tolist(),
            "no_nearest_found": int(lost.sum()), "floor_rmse_rad": rmse.tolist(), "floor_rmse_mean_rad": float(rmse.mean()),
            "median_distance_rad": float(np.median(np.linalg.norm(off[moved & ~lost], axis=1)))
            if (moved & ~lost).any() else 0.0}, np.nan_to_num(off)


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Moving average of x [T, k] over n samples (made odd, so centred), twice (a triangular kernel), edges held."""
    from scipy.ndimage import uniform_filter1d

    if n <= 1:
        return x
    for _ in range(2):
        x = uniform_filter1d(x, n | 1, axis=0, mode="nearest")
    return x


def holdable_clip(h: Holdable, clip, off: np.ndarray, every: int, smooth_s: float):
    """The clip moved by the offsets (interpolated, smoothed, clipped to the ranges), velocities derived anew."""
    from atp_warp.tasks.motions.clip import Clip

    frames = np.arange(0, clip.num_frames, every)
    t = np.arange(clip.num_frames)
    dense = np.stack([np.interp(t, frames, off[:, i]) for i in range(4)], 1)
    q = clip.qpos + smooth(dense, max(1, int(round(smooth_s * clip.fps))))
    q = np.clip(q, h.range_h[:, 0], h.range_h[:, 1])
    return Clip(fps=clip.fps, qpos=q, source=f"holdable:{clip.source or clip.name}", name=f"{clip.name}_holdable")


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motions", default="synthetic/free_motion_00")
    ap.add_argument("--every", type=int, default=10, help="test every n-th frame of each clip (at the control rate)")
    ap.add_argument("--tol", type=float, default=0.01, help="unholdable: least total residual above this (N m)")
    ap.add_argument("--write-clip", default=None, metavar="DIR", help="write <name>_holdable.npz here")
    ap.add_argument("--smooth-s", type=float, default=0.5, help="smoothing window of the written clip's offsets, s")
    ap.add_argument("--passes", type=int, default=3, help="projections of the written clip (each on the last)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from atp_warp.config import BadInput
    from atp_warp.tasks.imitation import TaskConfig
    from atp_warp.tasks.motions import resolve_motions

    if args.every < 1 or not 0.0 < args.tol < 1e3 or not 0.0 <= args.smooth_s <= 10.0 or args.passes < 1:
        raise BadInput("need --every >= 1, 0 < --tol < 1000, 0 <= --smooth-s <= 10 and --passes >= 1")
    cfg = TaskConfig.from_yaml()
    clips = [c.resample(1.0 / cfg.control_dt) for c in resolve_motions(args.motions)]
    h, rows = Holdable(args.tol), {}
    for c in clips:
        row, off = clip_floor(h, c, args.every)
        if args.write_clip is not None:
            hc, shares = c, []
            for i in range(args.passes):
                hc = holdable_clip(h, hc, off, args.every, args.smooth_s)
                hc.name, hc.source = f"{c.name}_holdable", f"holdable:{c.source or c.name}"
                off = clip_floor(h, hc, args.every)[1]
                shares.append(float((np.abs(off).sum(1) > 0).mean()))
            path = Path(args.write_clip) / f"{hc.name}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            hc.save(path)
            row["written"] = {"path": str(path), "smooth_s": args.smooth_s, "unholdable_share_after_each_pass": shares,
                              "shift_rmse_rad": np.sqrt(((hc.qpos - c.qpos) ** 2).mean(0)).tolist()}
        rows[c.name] = row
        print(f"{c.name:20s} unholdable {row['unholdable_share']:.3f} floor {row['floor_rmse_mean_rad']:.4f} rad",
              file=sys.stderr, flush=True)
    emit({"bench": "holdable", "motions": args.motions, "every": args.every, "tol_nm": args.tol, "clips": rows},
         args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
