"""Computed muscle control (atp_warp.tasks.cmc) against mujoco itself: the linearisation reproduces mujoco's
actuator torques at any activation, the allocated activations produce the asked coordinate acceleration in
mujoco's forward dynamics, the activation band matches mujoco's integrated activation dynamics, and the closed
loop follows a clip; bench/cmc.py's bookkeeping and bad input."""

import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from atp_warp.config import BadInput
from atp_warp.tasks.cmc import CMC, CMCConfig, reference_acceleration
from atp_warp.tasks.motions import resolve_motions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import cmc as cmc_bench  # noqa: E402


@pytest.fixture(scope="module")
def ctl():
    return CMC()


def _start(ctl, q, qd, act):
    ctl.reset(q, qd)
    ctl.d.act[:] = act
    mujoco.mj_forward(ctl.m, ctl.d)


def test_linearisation_is_mujocos_actuator_torque(ctl):
    rng = np.random.default_rng(0)
    _start(ctl, [0.6, 1.0, 0.2, 1.1], [0.3, -0.4, 0.5, 1.0], 0.0)
    bias, t0, A = ctl.lin(ctl.d.qpos, ctl.d.qvel, np.zeros(4))  # at q̈ = 0: τ* = Gᵀ(c − τ_passive)
    for _ in range(3):
        a = rng.uniform(0, 1, 24)
        ctl.d.act[:] = a
        mujoco.mj_forward(ctl.m, ctl.d)
        np.testing.assert_allclose(t0 + A @ a, ctl.G.T @ ctl.d.qfrc_actuator, rtol=1e-9, atol=1e-9)
    # the torque of an asked q̈* against mujoco's inverse dynamics at qacc = G q̈* (Gᵀ drops the constraint forces)
    qdd = np.array([1.0, -2.0, 0.5, 3.0])
    need = ctl.lin(ctl.d.qpos, ctl.d.qvel, qdd)[0]
    ctl.d.qacc[:] = ctl.G @ qdd
    mujoco.mj_inverse(ctl.m, ctl.d)
    np.testing.assert_allclose(need, ctl.G.T @ ctl.d.qfrc_inverse, rtol=1e-7, atol=1e-7)
    assert np.abs(need - bias).max() > 0.1  # the inertial part is not negligible at this q̈*


@pytest.mark.parametrize("q, qd, qdd", [
    ([0.5, 0.8, 0.1, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]),    # hold a moderate pose
    ([0.5, 0.8, 0.1, 1.0], [0.2, 0.1, -0.1, 0.3], [1.0, -1.0, 0.5, 2.0]),  # a moderate reach
])
def test_allocation_produces_the_asked_acceleration(ctl, q, qd, qdd):
    """With the activations allocated over the whole box [0, 1]²⁴ put on the muscles, mujoco's forward dynamics
    give Gᵀ M q̈ = Gᵀ M G q̈* (ε shifts the torque by a few mNm) and q̈ of the coordinates within 0.3 rad/s²."""
    q, qd, qdd = map(np.array, (q, qd, qdd))
    _start(ctl, q, qd, 0.0)
    a = ctl.allocate(qdd, np.zeros(24), np.ones(24))
    ctl.d.act[:] = a
    mujoco.mj_forward(ctl.m, ctl.d)
    M = np.zeros((ctl.m.nv, ctl.m.nv))
    mujoco.mj_fullM(ctl.m, ctl.d, M)
    got, want = ctl.G.T @ M @ ctl.d.qacc, ctl.G.T @ M @ ctl.G @ qdd
    np.testing.assert_allclose(got, want, atol=0.01)
    # the coordinates' own accelerations: mujoco's equality constraints are soft, so some of q̈* leaks off G
    np.testing.assert_allclose(ctl.d.qacc[ctl.ind], qdd, atol=0.3)
    assert 0.0 < a.max() <= 1.0  # the muscles work against gravity


@pytest.mark.parametrize("a0, u", [(0.1, 1.0), (0.8, 0.0), (0.4, 0.6), (0.6, 0.2)])
def test_activation_band_matches_mujocos_activation_dynamics(ctl, a0, u):
    """mean_activation against the mean of the activations mujoco integrates over the period's substeps, and
    excitation_for inverting it exactly at the band's ends and within 0.05 in between."""
    _start(ctl, [0.5, 0.8, 0.1, 1.0], np.zeros(4), a0)
    a = np.full(24, a0)
    ctl.d.ctrl[:] = u
    seen = []
    for _ in range(ctl.task.nsubsteps):
        seen.append(ctl.d.act.copy())  # the activation each substep's forces use
        mujoco.mj_step(ctl.m, ctl.d)
    want = np.mean(seen, 0)
    np.testing.assert_allclose(ctl.mean_activation(a, u), want, atol=1e-12)
    assert abs(want[0] - a0) > 0.02  # the test is not trivially "nothing moved"
    lo, hi = ctl.mean_activation(a, 0.0), ctl.mean_activation(a, 1.0)
    np.testing.assert_allclose(ctl.excitation_for(a, lo, lo, hi), 0.0, atol=1e-12)
    np.testing.assert_allclose(ctl.excitation_for(a, hi, lo, hi), 1.0, atol=1e-12)
    np.testing.assert_allclose(ctl.excitation_for(a, a, lo, hi), a0, atol=1e-12)
    np.testing.assert_allclose(ctl.excitation_for(a, want, lo, hi), u, atol=0.05)


def test_closed_loop_follows_a_clip_that_the_muscles_can_follow(ctl):
    clip = resolve_motions("synthetic/lateral_raise_00")[0].resample(1.0 / ctl.task.control_dt)
    err, _ = cmc_bench.run_cmc(ctl, clip, 2.0, ctl.task.control_dt)
    moved = np.abs(clip.qpos[1 : len(err) + 1] - clip.qpos[0]).max()
    assert moved > 0.5                              # the clip raises the arm by 0.5 rad ...
    assert np.sqrt((err**2).mean(0)).max() < 0.02   # ... and CMC follows it within 0.02 rad per coordinate


def test_static_variant_excites_with_the_allocated_activation(ctl):
    """invert_lag=False: u is the allocation over the whole box, and its excitations are smooth where the
    lag-inverting variant's chatter (the reason distillation labels with it)."""
    clip = resolve_motions("synthetic/lateral_raise_00")[0].resample(1.0 / ctl.task.control_dt)
    static = CMC(CMCConfig(invert_lag=False), ctl.task)
    us = {}
    for name, c in (("invert", ctl), ("static", static)):
        q, qd, qdd = clip.qpos, clip.qvel, reference_acceleration(clip, c.task.control_dt)
        c.reset(q[0], qd[0])
        us[name] = np.array([c.control_step(q[k], qd[k], qdd[k]) for k in range(100)])
    assert np.abs(np.diff(us["static"], axis=0)).mean() < 0.2 * np.abs(np.diff(us["invert"], axis=0)).mean()
    assert np.abs(static.q_h - clip.qpos[100]).max() < 0.05  # and it still follows the clip


def test_bench_rows_and_bad_input(tmp_path, capsys):
    out = tmp_path / "cmc.json"
    assert cmc_bench.main(["--motions", "synthetic/elbow_flexion_00", "--seconds", "0.3", "--omega", "10", "20",
                           "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    clip = d["clips"]["elbow_flexion_00"]
    assert set(clip) == {"policy", "cmc_omega10", "cmc_omega20", "static_omega10", "static_omega20"}
    for r in clip.values():
        assert len(r["rmse_rad"]) == 4 and r["rmse_mean_rad"] == pytest.approx(np.mean(r["rmse_rad"]))
        assert 0.0 <= r["lost_share"] <= 1.0
    assert d["rmse_mean_over_clips_rad"]["cmc_omega20"] == clip["cmc_omega20"]["rmse_mean_rad"]
    assert cmc_bench.main(["--motions", "synthetic/elbow_flexion_00", "--seconds", "0.3", "--policy-only",
                           "--out", str(out)]) == 0
    assert set(json.loads(out.read_text())["clips"]["elbow_flexion_00"]) == {"policy"}
    e = np.array([[0.0, 0.3, 0, 0], [0.1, 0, 0, 0], [0, 0, 0, 0], [0, 0, -0.25, 0]])
    r = cmc_bench.row(e, 0.2, 0.001, 2)
    assert r["lost_share"] == 0.5 and r["ms_per_step"] == 1.0
    assert r["worst_window_rad"] == pytest.approx(np.sqrt(0.09 / 2))  # steps 0-1, coordinate 1
    assert r["rmse_rad"][1] == pytest.approx(np.sqrt(0.09 / 4))
    for bad in (["--omega", "0"], ["--seconds", "0"], ["--lost-rad", "nan"], ["--effort", "inf"]):
        assert cmc_bench.main([*bad, "--motions", "synthetic/elbow_flexion_00"]) == 2


def test_energy_weight_is_optimal_in_the_inertia_metric():
    """Where the muscles fall short of τ*, each weighting's allocation is the least-squares optimum of its own
    metric (‖r‖² in N m, rᵀ M_r⁻¹ r with M_r = GᵀMG, computed here with an explicit inverse), each beats the other's
    allocation there, and the energy metric gives up less acceleration on the light coordinates."""
    q, qd = np.array([0.3, 0.6, 0.2, 1.0]), np.array([0.2, -0.3, 0.5, 0.4])
    qdd = np.array([40.0, -60.0, 300.0, -250.0])  # beyond what the muscles can give
    alloc = {}
    for weight in ("torque", "energy"):
        c = CMC(CMCConfig(invert_lag=False, effort=1e-3, weight=weight))
        _start(c, q, qd, np.zeros(c.m.nu))
        alloc[weight] = c.allocate(qdd, np.zeros(c.m.nu), np.ones(c.m.nu))
    need, t0, A = c.lin(c.d.qpos, c.d.qvel, qdd)  # the same state for both
    Mr_inv = np.linalg.inv(c.G.T @ c.lin.M @ c.G)

    def cost(a, metric):
        r = t0 + A @ a - need
        return (r @ r if metric == "torque" else r @ Mr_inv @ r) + 1e-3 * a @ a

    # each is the optimum of its own metric, solved here independently with W = (M_r⁻¹)^½ (not the code's L⁻¹)
    from scipy.linalg import sqrtm
    from scipy.optimize import lsq_linear

    for weight, W in (("torque", np.eye(4)), ("energy", np.real(sqrtm(Mr_inv)))):
        ref = lsq_linear(np.r_[W @ A, np.sqrt(1e-3) * np.eye(A.shape[1])],
                         np.r_[W @ (need - t0), np.zeros(A.shape[1])], bounds=(0.0, 1.0), method="bvls").x
        np.testing.assert_allclose(alloc[weight], ref, atol=1e-6)
    assert cost(alloc["torque"], "torque") < cost(alloc["energy"], "torque")
    assert cost(alloc["energy"], "energy") < cost(alloc["torque"], "energy")
    # the acceleration shortfall M_r⁻¹ r on the two light coordinates (shoulder rotation, elbow) is smaller
    short = {w: np.abs(Mr_inv @ (t0 + A @ a - need))[2:] for w, a in alloc.items()}
    assert short["energy"].sum() < short["torque"].sum()
    with pytest.raises(ValueError, match="weight"):
        CMC(CMCConfig(weight="newton"))
