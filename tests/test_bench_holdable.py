"""bench/holdable.py: a holdable pose is held by mujoco's forward dynamics with the programme's activations, the
nearest holdable pose is holdable and no holdable pose lies clearly nearer (random poses in the smaller ball),
and the floor's bookkeeping against a hand count."""

import sys
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import holdable as hb  # noqa: E402

HANGING = np.array([0.0, 0.3, 0.0, 0.5])        # arm down, elbow a little flexed
RAISED_ROTATED = np.array([0.11, 0.39, 1.17, 1.83])  # free_motion_00 at 8.5 s: ~9 N m short in shoulder rotation


@pytest.fixture(scope="module")
def h():
    return hb.Holdable(tol=0.01)


def _reduced_accel(h, q, a):
    """Gᵀ·M·q̈ (N m) of mujoco's forward dynamics at rest at pose G q with activations a."""
    cap = h.cap
    m, d, G = cap.m, cap.d, cap.G
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.act[:] = G @ q, a
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return G.T @ M @ d.qacc


def test_holdable_pose_is_held_by_mujoco(h):
    assert h.holds(HANGING)
    np.testing.assert_array_equal(h.nearest(HANGING), HANGING)
    z = np.zeros(4)
    _, a = h.cap.residual(HANGING, z, z)
    assert np.abs(_reduced_accel(h, HANGING, a)).max() < 0.05  # held: no net torque on the coordinates
    assert np.abs(_reduced_accel(h, HANGING, np.zeros(24))).max() > 0.5  # and not by passive forces alone


def test_nearest_holdable_pose_is_held_and_nothing_clearly_nearer_is(h):
    q = RAISED_ROTATED
    assert h.residual(q) > 1.0
    p = h.nearest(q)
    assert h.holds(p)
    assert np.all(p >= h.range_h[:, 0]) and np.all(p <= h.range_h[:, 1])
    r = np.linalg.norm(p - q)
    assert 0.02 < r < 1.0
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(100, 4))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    # 50 poses uniform in the 4-ball of radius 0.9 r, and 50 on its sphere (where a nearer p* would most likely be)
    radii = 0.9 * r * np.r_[rng.uniform(size=50) ** 0.25, np.ones(50)][:, None]
    inside = np.clip(q + dirs * radii, h.range_h[:, 0], h.range_h[:, 1])
    assert not any(h.holds(x) for x in inside)
    # and the holdable set is where p* says: half-way from q to p* is not held, a little past p* is
    assert not h.holds(q + 0.5 * (p - q)) and h.holds(q + 1.2 * (p - q))


def test_floor_bookkeeping_by_hand():
    poses = np.zeros((30, 4))
    shift = {0: np.array([0.3, 0.0, 0.0, 0.0]), 20: np.array([0.0, 0.0, -0.4, 0.0])}  # frames 0 and 20 unholdable
    fake = SimpleNamespace(nearest=lambda q: None if q[1] == 9.0 else q + shift.get(int(q[0]), 0.0), tol=0.01,
                           shortfall=lambda q: np.array([0.0, 0.0, 5.0 if int(q[0]) != 10 else 0.0, 0.2]))
    poses[:, 0] = np.arange(30)  # the fake reads the frame number off coordinate 0
    poses[10, 1] = 9.0  # frame 10: no nearest found
    clip = SimpleNamespace(num_frames=30, qpos=poses)
    row, off = hb.clip_floor(fake, clip, every=10)  # frames 0, 10, 20
    assert row["frames"] == 3 and row["no_nearest_found"] == 1
    assert row["unholdable_share"] == pytest.approx(1.0)
    # frame 10 has no p*: left out of the floor (2 frames), counted unholdable
    np.testing.assert_allclose(row["floor_rmse_rad"], [0.3 / np.sqrt(2), 0.0, 0.4 / np.sqrt(2), 0.0])
    np.testing.assert_allclose(row["shortfall_share_per_joint"], [0.0, 0.0, 2 / 3, 1.0])
    assert row["median_distance_rad"] == pytest.approx(0.35)
    np.testing.assert_allclose(off[1], 0.0)


def test_smoothing_and_zero_offsets_keep_the_clip(h):
    from atp_warp.tasks.motions.clip import Clip

    x = np.tile(np.array([[1.0, -2.0]]), (50, 1))
    np.testing.assert_allclose(hb.smooth(x, 7), x)
    ramp = np.linspace(0.0, 1.0, 50)[:, None]
    np.testing.assert_allclose(hb.smooth(ramp, 5)[10:40], ramp[10:40], atol=1e-12)  # linear in, linear out
    t = np.arange(101) / 100.0
    q = HANGING + 0.1 * np.sin(2 * np.pi * t)[:, None] * np.array([1.0, 1.0, 1.0, 0.5])
    clip = Clip(fps=100.0, qpos=q, name="wave")
    out = hb.holdable_clip(h, clip, np.zeros((11, 4)), 10, 0.5)
    np.testing.assert_allclose(out.qpos, q)
    assert out.name == "wave_holdable"
