"""bench/pose_coverage.py --free-motion-s: only the training free-motion clips change length; free_motion_00 (held
out) and the split stay as they are, and the library is back to itself afterwards."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import pose_coverage  # noqa: E402

from atp_warp.tasks.motions import library, resolve_motions


def test_lengthened_free_motion(monkeypatch):
    before = library.synthetic_clip("free_motion_00").qpos.copy()
    held = [c.name for c in resolve_motions("synthetic:heldout")]
    monkeypatch.setattr(library, "FREE_OTHER_S", library.FREE_OTHER_S)  # restored after the test
    try:
        pose_coverage.lengthen_free_motion(60.0)
        assert library.synthetic_clip("free_motion_01").duration == 60.0
        np.testing.assert_array_equal(library.synthetic_clip("free_motion_00").qpos, before)
        assert [c.name for c in resolve_motions("synthetic:heldout")] == held
    finally:
        library._build.cache_clear()
