"""bench/muscle_feasibility.py against mujoco's own forward dynamics: with the linear programme's activation a*,
the reduced dynamics Gᵀ·M·q̈ of mj_forward equal the needed Gᵀ·M·G·q̈_ref where the frame is feasible, and fall
short by exactly the reported residual where it is not; the per-clip bookkeeping against a hand count."""

import sys
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import muscle_feasibility as mf  # noqa: E402


@pytest.fixture(scope="module")
def cap():
    return mf.Capacity()


def _reduced_accel_force(cap, q, qd, a):
    """Gᵀ·M·q̈ of mujoco's forward dynamics at (G q, G q̇) with activations a."""
    m, d, G = cap.m, cap.d, cap.G
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:], d.act[:] = G @ q, G @ qd, a
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return G.T @ M @ d.qacc, G.T @ M @ G


@pytest.mark.parametrize("q, qd, qdd", [
    ([0.0, 0.3, 0.0, 0.5], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]),     # arm hanging, still
    ([0.8, 1.2, 0.3, 1.2], [0.5, -0.3, 0.2, 1.0], [2.0, -1.0, 3.0, 5.0]),   # a moderate reach
])
def test_feasible_frame_reproduces_the_reference_acceleration(cap, q, qd, qdd):
    q, qd, qdd = map(np.array, (q, qd, qdd))
    need = cap.need_and_box(q, qd, qdd)[0]
    m, d, G = cap.m, cap.d, cap.G  # τ_need against mujoco's inverse dynamics at q̈ = G q̈_ref
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:], d.qacc[:] = G @ q, G @ qd, G @ qdd
    mujoco.mj_inverse(m, d)
    np.testing.assert_allclose(need, G.T @ d.qfrc_inverse, atol=1e-9)
    r, a = cap.residual(q, qd, qdd)
    assert r.sum() < 1e-6 and np.all((a >= -1e-9) & (a <= 1 + 1e-9))
    got, MG = _reduced_accel_force(cap, q, qd, a)
    np.testing.assert_allclose(got, MG @ qdd, atol=1e-6)


def test_infeasible_frame_falls_short_by_the_residual(cap):
    q, qd, qdd = np.array([0.8, 1.2, 0.3, 1.2]), np.zeros(4), np.array([0.0, 0.0, 0.0, 1000.0])  # 1000 rad/s²
    r, a = cap.residual(q, qd, qdd)
    assert r[3] > 1.0  # the elbow cannot be accelerated that hard
    got, MG = _reduced_accel_force(cap, q, qd, a)
    np.testing.assert_allclose(np.abs(MG @ qdd - got), r, atol=1e-6)


def test_clip_acceleration_from_its_velocities():
    seen = []
    fake = SimpleNamespace(residual=lambda q, qd, qdd: (seen.append(qdd.copy()) or np.zeros(4), None))
    t = np.arange(20) / 50.0  # 50 fps, q̇ = (t, 2t, -3t, 0.5 t²): q̈ = (1, 2, -3, t)
    clip = SimpleNamespace(qpos=np.zeros((20, 4)), qvel=np.c_[t, 2 * t, -3 * t, 0.5 * t**2], fps=50.0)
    mf.clip_feasibility(fake, clip, every=5, tol=0.01)
    np.testing.assert_allclose(np.array(seen)[1:-1], np.c_[np.ones(2), 2 * np.ones(2), -3 * np.ones(2), t[[5, 10]]],
                               atol=1e-9)


def test_clip_bookkeeping_by_hand():
    residuals = iter([[0, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0, 0.004], [0.3, 0, 0, 0.3]])
    fake = SimpleNamespace(residual=lambda q, qd, qdd: (np.array(next(residuals), float), None))
    clip = SimpleNamespace(qpos=np.zeros((8, 4)), qvel=np.zeros((8, 4)), fps=100.0)
    err = np.zeros((7, 4))
    err[1, :] = 0.2  # frame 2 (feasible, residual below tol)
    err[5, :] = 0.4  # frame 6 (infeasible)
    row = mf.clip_feasibility(fake, clip, every=2, tol=0.01, err=err)  # frames 0, 2, 4, 6
    assert row["frames"] == 4 and row["infeasible_share"] == pytest.approx(0.5)  # frames 2 and 6
    assert row["infeasible_share_per_joint"] == pytest.approx([0.25, 0.25, 0.0, 0.25])
    assert row["residual_nm_max"] == pytest.approx(0.6)
    # feasible frames 0 and 4 use err rows 0 and 3 (both 0); infeasible frames 2 and 6 use rows 1 and 5
    assert row["policy_rmse_rad_feasible"] == pytest.approx(0.0)
    assert row["policy_rmse_rad_infeasible"] == pytest.approx(np.sqrt((0.2**2 + 0.4**2) / 2))
