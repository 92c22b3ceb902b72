"""The whole ATP pipeline (atp_warp.control.pipeline) and its paper scenarios (atp_warp.control.scenarios).

The default pipeline loads the shipped anomaly model and intention predictor (assets/anomaly, assets/intention).
The collision test injects the analytic TorqueJumpScorer explicitly (its gradient is checked here against finite
differences), so its threshold does not depend on the trained model.
"""

import numpy as np
import pytest
import torch

from atp_warp.config import load_config
from atp_warp.control import scenarios as S
from atp_warp.control.pipeline import ATPPipeline, ConstantVelocityPredictor, TorqueJumpScorer, ZeroScorer

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cfg():
    return dict(load_config("pipeline"))


@pytest.fixture(scope="module")
def refinement(cfg):
    """3 s of the compound movement, closed loop, policy τ_h, default (shipped) scorer and predictor."""
    res, runs = S.scenario_refinement(cfg, 3.0)
    return res, runs["run"]


def test_tau_d_inside_T_and_U_over_a_run(refinement):
    from atp_warp.control.refiner import RefinerConfig

    _, run = refinement
    c = RefinerConfig.load()
    tau = run["tau_d"]
    assert len(tau) >= 290 and np.isfinite(tau).all()
    assert (tau >= c.tau_min - 1e-9).all() and (tau <= c.tau_max + 1e-9).all()
    du = np.diff(np.vstack([np.zeros(5), tau]), axis=0)
    assert (du >= c.u_min * c.dt - 1e-9).all() and (du <= c.u_max * c.dt + 1e-9).all()
    assert (run["flag"] == 0).all()
    assert np.abs(tau).max() > 1.0  # it does assist


def test_refinement_lowers_total_variation_and_hf_power(refinement):
    res, _ = refinement
    # measured 0.73 alone and 0.85 after the anomaly tests (TorchScript's executor warms up differently and the
    # closed loop amplifies the ulp differences); the high-frequency power is the stabler statement
    assert res["tv_ratio_refined_over_raw"] < 0.92
    for j in range(3):
        assert res["refined_tau_d"]["hf_power_fraction"][j] < res["raw_tau_r"]["hf_power_fraction"][j]
        assert res["gravity"]["total_variation_nm_s"][j] < res["raw_tau_r"]["total_variation_nm_s"][j]


class _FixedTauH:
    def __init__(self, tau_h):
        self.v = np.asarray(tau_h, float)

    def tau_h(self, t, q_h):
        return self.v


def test_tau_r_is_J_inverse_transpose_tau_h_power_balance():
    """τ_rᵀ q̇_m = τ_hᵀ q̇_h with q̇_m = J q̇_h, for the pipeline's τ_r, away from the singularity."""
    from atp_warp.sim.exo.kinmap import default_kinmap

    km = default_kinmap()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q_h = np.array([rng.uniform(-0.2, 1.0), rng.uniform(0.5, 1.2), rng.uniform(-0.3, 0.5), rng.uniform(0.3, 1.5)])
        tau_h = rng.normal(0, 3, 4)
        qd_h = rng.normal(0, 1, 4)
        pipe = ATPPipeline(_FixedTauH(tau_h), scorer=ZeroScorer(), predictor=ConstantVelocityPredictor([0.01]))
        pipe.step(0.0, km.forward(q_h), np.zeros(5), np.zeros(3), np.zeros(3), np.zeros(5))
        np.testing.assert_allclose(pipe.q_h, q_h, atol=1e-8)
        qd_m = km.jacobian(q_h) @ qd_h
        assert pipe.tau_r @ qd_m == pytest.approx(tau_h @ qd_h, rel=1e-6, abs=1e-9)


def test_measured_pose_replaces_the_inverse_map():
    """step(..., q_h=IMU pose) uses that pose (the hardware loop's case), not f⁻¹(q_m); τ_r = J⁻ᵀ(q_h) τ_h; the
    refiner runs every dt (``refined`` counts it) and keep_records=False logs nothing."""
    from atp_warp.sim.exo.kinmap import default_kinmap

    km = default_kinmap()
    q_h, tau_h = np.array([0.3, 0.8, 0.1, 1.1]), np.array([1.0, 2.0, 0.5, 1.0])
    pipe = ATPPipeline(_FixedTauH(tau_h), scorer=ZeroScorer(), predictor=ConstantVelocityPredictor([0.01]),
                       keep_records=False)
    q_m = km.forward(q_h + np.array([0.2, -0.1, 0.1, 0.0]))  # the exo elsewhere (cuff compliance)
    z5, z3 = np.zeros(5), np.zeros(3)
    for k, t in enumerate((0.0, 0.005, 0.01)):
        pipe.step(t, q_m, z5, z3, z3, z5, q_h=q_h)
        assert pipe.refined == (1, 1, 2)[k]
    np.testing.assert_array_equal(pipe.q_h, q_h)
    np.testing.assert_allclose(pipe.tau_r, km.torque_to_exo(q_h, tau_h, q_m=q_m), atol=1e-12)
    assert pipe.records == [] and np.abs(pipe.tau_d).sum() > 0
    plain = ATPPipeline(_FixedTauH(tau_h), scorer=ZeroScorer(), predictor=ConstantVelocityPredictor([0.01]))
    plain.step(0.0, q_m, z5, z3, z3, z5)
    np.testing.assert_allclose(plain.q_h, km.inverse(q_m), atol=1e-12)
    assert np.abs(plain.q_h - q_h).max() > 0.05 and len(plain.records) == 1


def test_jump_scorer_gradient_matches_finite_differences():
    sc = TorqueJumpScorer()
    rng = np.random.default_rng(1)
    w = rng.normal(0, 0.1, (sc.window, 21))
    w[-1, 16:21] += np.array([4.0, -3.0, 2.5, 0.1, 1.2])
    s, g = sc.score_and_grad(w)
    assert s > 0
    for j in range(5):
        e = np.zeros_like(w)
        e[-1, 16 + j] = 1e-6
        fd = (sc.score_and_grad(w + e)[0] - sc.score_and_grad(w - e)[0]) / 2e-6
        assert g[j] == pytest.approx(fd, abs=1e-5)


def test_collision_guidance_lowers_refined_torque(cfg):
    """Injected TorqueJumpScorer (known gradient): after the abrupt reversal, ‖τ_d‖ with guidance < without."""
    from atp_warp.hw.stack import GravityAssist

    cfg = {**cfg, "collision": {**cfg["collision"], "obstacle_at_s": None}}  # the reversal alone
    res, runs = S.scenario_collision(cfg, 2.0, scorer=TorqueJumpScorer(), source=GravityAssist())
    t0 = cfg["collision"]["reversal_at_s"]
    assert runs[True]["s"][runs[True]["t"] >= t0].max() > 1.0  # the reversal is scored as anomalous
    assert res["mean_tau_d_norm_unguided_nm"] > 1.0
    assert res["drop_ratio"] < 0.97
    t = runs[True]["t"]
    diff = np.linalg.norm(runs[True]["tau_d"] - runs[False]["tau_d"], axis=1)
    before, win = (t > 0.5) & (t < t0 - 0.1), (t >= t0) & (t <= t0 + cfg["collision"]["window_s"])
    assert diff[before].mean() < 0.5 * diff[win].mean()  # the guidance acts at the reversal, not before


def test_nonfinite_sensor_gives_safe_decay():
    pipe = ATPPipeline(_FixedTauH([0.0, 5.0, 0.0, 1.0]), scorer=ZeroScorer(),
                       predictor=ConstantVelocityPredictor([0.01]))
    q_m = np.array([0.3, 0.6, 0.1, 1.0, 0.0])
    z5, z3 = np.zeros(5), np.zeros(3)
    for k in range(20):
        pipe.step(0.01 * k, q_m, z5, z3, z3, z5)
    held = np.abs(pipe.tau_d).sum()
    assert held > 1.0
    bad = q_m.copy()
    bad[1] = np.nan
    out = pipe.step(0.2, bad, z5, z3, z3, z5)
    assert np.isfinite(out).all() and pipe.refiner.flag == 1
    assert np.abs(pipe.tau_d).sum() < held


def test_cli_bad_input_exit_2(tmp_path, capsys, monkeypatch):
    assert S.main(["--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert S.main(["--scenario", "collision", "--out", str(tmp_path), "--seconds", "-1"]) == 2
    assert S.main(["--scenario", "collision", "--out", str(tmp_path), "--config", "no_such_cfg"]) == 2
    monkeypatch.setattr(S, "run_closed_loop", lambda *a, **k: pytest.fail("a bad --policy must stop before any loop"))
    (tmp_path / "junk.pt").write_bytes(b"not a policy")
    assert S.main(["--scenario", "collision", "--out", str(tmp_path), "--policy", " "]) == 2
    assert S.main(["--scenario", "collision", "--out", str(tmp_path), "--policy", str(tmp_path / "junk.pt")]) == 2
    assert S.main(["--scenario", "collision", "--out", str(tmp_path), "--policy", str(tmp_path / "none.pt")]) == 2
    assert not (tmp_path / "scenarios.json").exists() and not list(tmp_path.glob("*.png"))
    capsys.readouterr()


def test_cli_policy_needs_a_policy_source(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(S, "load_config", lambda name: {**load_config(name), "source": "gravity"})
    assert S.main(["--scenario", "refinement", "--out", str(tmp_path), "--policy", "assets/policy/policy.pt"]) == 2
    assert "--policy needs a config whose source is policy" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_cli_records_the_policy_it_ran(tmp_path, capsys, monkeypatch):
    """``--policy`` is the τ_h source of the run, and scenarios.json names it repo-relative with its sha256."""
    import hashlib
    import json

    from atp_warp.config import ROOT

    wearer, built, build = ROOT / "assets" / "wearer" / "policy.pt", [], S.build_pipeline
    monkeypatch.setattr(S, "build_pipeline", lambda *a, **k: built.append(k["policy_path"]) or build(*a, **k))
    assert S.main(["--scenario", "refinement", "--seconds", "0.5", "--out", str(tmp_path), "--policy", str(wearer)]) == 0
    res = json.loads((tmp_path / "scenarios.json").read_text())["refinement"]
    assert built == [str(wearer)] and res["policy"] == "assets/wearer/policy.pt"
    assert res["policy_sha256"] == hashlib.sha256(wearer.read_bytes()).hexdigest()
    assert (tmp_path / "refinement.png").stat().st_size > 1000
    capsys.readouterr()
