"""Anomaly score f_a (issue 6 item 2): data generator physics, determinism, autograd gradient, export, AUROC."""

import dataclasses
import functools
import subprocess
import sys

import numpy as np
import pytest
import torch

from atp_warp.config import ASSETS, BadInput
from atp_warp.control.anomaly import data as D
from atp_warp.control.anomaly.model import (AnomalyModel, AnomalyScorer, FeatureWindow, ModelConfig, auroc,
                                            load_script, save_script)

torch.set_num_threads(1)
SHIPPED = ASSETS / "anomaly" / "anomaly.pt"


@functools.lru_cache(maxsize=1)
def small_cfg() -> D.DataConfig:
    cfg = D.DataConfig.load()
    return dataclasses.replace(cfg, max_clip_s=16.0, segment_s=16.0,
                               collision={**cfg.collision, "episodes": 24},
                               singularity={**cfg.singularity, "episodes": 6, "dwell_s": [1.5, 1.5]})


@functools.lru_cache(maxsize=1)
def small_heldout() -> dict:
    """Held-out clips cut to 16 s: normal, collision and singularity recordings (a few seconds to make)."""
    cfg = small_cfg()
    return {"normal": D.normal_recording(cfg.motions_heldout, cfg, 1),
            "collision": D.collision_recording(cfg.motions_heldout, cfg),
            "singularity": D.singularity_recording(cfg)}


def _windows(rec, W, stride=1, anomalous=None):
    return D.windows(rec, D.window_ends(rec, W, stride, anomalous), W)


def _tiny_model(seed=0) -> AnomalyModel:
    torch.manual_seed(seed)
    cfg = dataclasses.replace(ModelConfig.load(), hidden=32, blocks=1, pose_hidden=16, pose_blocks=1)
    m = AnomalyModel(cfg)
    m.set_normalisation(torch.randn(64, m.window, 21) * torch.rand(21) + torch.randn(21))
    return m.eval()


# ---------------------------------------------------------------------------------------------- generator
def test_transparent_sim_matches_numpy_twin():
    """The Warp data generator (cuff + transparent law + obstacle + RK4) against the same laws written with the
    numpy float64 dynamics, 150 ms with the obstacle hit at 50 ms."""
    from atp_warp.sim.exo import dynamics as ed
    from atp_warp.sim.exo.model import default_params

    from atp_warp.control.anomaly import sim

    p, cfg = default_params(), D.DataConfig.load()
    rate, h, S = 100.0, 0.01, 16
    t = np.arange(S) * h
    q0 = np.array([0.6, 0.9, 0.2, 1.0, 0.0])
    v = np.array([1.5, -1.0, 0.8, 2.0, 0.0])
    wq, wqd = q0 + np.outer(np.sin(3 * t), v) / 3, np.outer(np.cos(3 * t), v)
    kc, dc = np.array(cfg.cuff_stiffness_nm_rad), np.array(cfg.cuff_damping_nms_rad)
    kp, kd, cf = np.array(cfg.sea_kp_nm_rad), np.array(cfg.sea_kd_nms_rad), cfg.friction_compensation
    wall = (0, 1.0, 5, 3000.0, 30.0)
    out = sim.simulate(p, wq[None], wqd[None], [S], rate, kc, dc, cf, kp, kd, [wall[0]], [wall[1]], [wall[2]],
                       wall[3], wall[4])
    g0 = ed.gravity(p, q0)
    s = ed.ExoState(q0.copy(), wqd[0].copy(), q0[2:] + g0[2:] / p.K, wqd[0, 2:].copy())
    ref_q, ref_te, qwall = [], [], None
    for k in range(S):
        ref_q.append(s.q.copy())
        ref_te.append(kc * (wq[k] - s.q) + dc * (wqd[k] - s.qd))
        if k == S - 1:
            break
        if k == wall[2]:
            qwall = s.q[wall[0]]
        for j in range(10):
            u_ = j / 10
            pw = ((2 * u_**3 - 3 * u_**2 + 1) * wq[k] + (u_**3 - 2 * u_**2 + u_) * h * wqd[k]
                  + (3 * u_**2 - 2 * u_**3) * wq[k + 1] + (u_**3 - u_**2) * h * wqd[k + 1])
            vw = ((6 * u_**2 - 6 * u_) * wq[k] + (3 * u_**2 - 4 * u_ + 1) * h * wqd[k]
                  + (6 * u_ - 6 * u_**2) * wq[k + 1] + (3 * u_**2 - 2 * u_) * h * wqd[k + 1]) / h
            te = kc * (pw - s.q) + dc * (vw - s.qd)
            g = ed.gravity(p, s.q)
            ts = g[2:] - cf * ed.friction_torque(p, s.qd[2:])
            u = np.concatenate([g[:2], ts + kp * (s.q[2:] + ts / p.K - s.theta) + kd * (s.qd[2:] - s.theta_d)])
            if qwall is not None:
                pen = wall[1] * (s.q[wall[0]] - qwall)
                if pen > 0:
                    te[wall[0]] -= wall[1] * max(0.0, wall[3] * pen + wall[4] * wall[1] * s.qd[wall[0]])
            s = ed.step(p, s, u, te, model_friction=True)
    ref_q, ref_te = np.array(ref_q), np.array(ref_te)
    assert np.abs(out["q"][0] - ref_q).max() < 2e-4
    assert np.abs(out["tau_e"][0] - ref_te).max() < 0.05 * np.abs(ref_te).max()
    assert out["tau_wall"][0, 6:].min() < -1.0  # the obstacle pushed back on J1 after it appeared
    # the obstacle (nearly) stops J1 while the wearer keeps going: the cuff torque grows against it
    assert abs(ref_q[-1, 0] - ref_q[wall[2], 0]) < 0.25 * abs(wq[-1, 0] - wq[wall[2], 0]) and ref_te[-1, 0] > 20.0


def test_rates_fourth_order_and_reversal_warp():
    h = 0.01
    t = np.arange(200) * h
    q = np.sin(2 * np.pi * 2 * t)[:, None]
    assert np.abs(D.rates(q, h)[2:-2, 0] - 4 * np.pi * np.cos(4 * np.pi * t[2:-2])).max() < 2e-3
    s = D.reversal_warp(t, t_rev=1.0, dur=0.1, rho=2.0, retreat=0.3)
    assert np.allclose(s[t < 1.0], t[t < 1.0])  # the clip is followed until the reversal
    sd = np.gradient(s, h)
    assert sd[(t > 1.12) & (t < 1.38)].max() < -1.9  # then replayed backwards at rho = 2
    assert np.abs(sd[t > 1.55]).max() < 1e-6 and s[-1] > 0.2  # and held still


def test_anomalies_are_physical_and_labelled():
    recs = small_heldout()
    n, c, s = recs["normal"], recs["collision"], recs["singularity"]
    te_n = np.abs(n.x[n.valid][:, D.TAU_E]).max(1)
    te_c = np.abs(c.x[c.valid & c.label][:, D.TAU_E]).max(1)
    assert np.median(te_c) > 3 * np.median(te_n)  # collisions: the wearer pushes against a stopped exo
    q12_s = np.hypot(*s.x[s.valid & s.label][:, :2].T)
    assert q12_s.max() < 0.13 and np.hypot(*n.x[n.valid][:, :2].T).min() > 0.15  # singular pose: J1 = J2 ≈ 0
    assert c.label.any() and s.label.any() and not n.label.any()


def test_config_rejects_bad_input():
    with pytest.raises(BadInput, match="unknown data keys"):
        D.DataConfig.load({"data": {"bogus": 1}})
    with pytest.raises(BadInput, match="cuff_stiffness"):
        D.DataConfig.load({"data": {"cuff_stiffness_nm_rad": [1.0, 2.0]}})
    with pytest.raises(BadInput, match="levels"):
        ModelConfig.load({"model": {}, "score": {"window_levels": [0]}})


# ---------------------------------------------------------------------------------------------- the score
def test_score_deterministic_and_export_equal(tmp_path):
    m = _tiny_model()
    w = torch.randn(7, m.window, 21)
    s1, s2 = m(w), m(w)
    assert torch.equal(s1, s2)
    scripted = load_script(save_script(m, tmp_path / "a.pt") and tmp_path / "a.pt")
    assert torch.allclose(scripted(w), s1, rtol=1e-5, atol=1e-6)
    a, ga, gqa = m.score_and_grad(w[0])
    b, gb, gqb = scripted.score_and_grad(w[0])
    assert torch.allclose(a, b, rtol=1e-5) and torch.allclose(ga, gb, rtol=1e-4, atol=1e-7)
    assert torch.allclose(gqa, gqb, rtol=1e-4, atol=1e-7)


def test_grad_matches_finite_difference():
    m = _tiny_model(1).double()
    w = torch.randn(m.window, 21, dtype=torch.float64)
    _, g, gq = m.score_and_grad(w)
    assert g.shape == (m.window, 5) and gq.shape == (m.window, 5)
    h = 1e-5
    for row in (m.window - 1, 3):
        for j in range(5):
            wp_, wm = w.clone(), w.clone()
            wp_[row, D.TAU_E.start + j] += h
            wm[row, D.TAU_E.start + j] -= h
            with torch.no_grad():
                fd = (m(wp_[None]) - m(wm[None]))[0] / (2 * h)
            assert abs(fd - g[row, j]) <= 1e-6 + 1e-5 * abs(fd)
    assert torch.all(g[:, :] != 0)


def test_tiny_model_trained_seconds_detects_collisions():
    """A small model trained ~10 s on normal windows of 3 training clips separates collisions (AUROC > 0.8)."""
    from atp_warp.control.anomaly.train import scores, train_anomaly

    cfg = dataclasses.replace(small_cfg(), motions_train="synthetic/reach:train", max_clip_s=30.0, segment_s=30.0)
    tr = D.normal_recording(cfg.motions_train, cfg, 0)
    mcfg = dataclasses.replace(ModelConfig.load(), hidden=64, blocks=1, pose_hidden=32, pose_blocks=1)
    W = mcfg.window
    m = train_anomaly(mcfg, {"steps": 400, "batch": 128, "lr": 3e-3}, _windows(tr, W), log=None)
    recs = small_heldout()
    a = auroc(scores(m, _windows(recs["normal"], W, 5), error=True),
              scores(m, _windows(recs["collision"], W, 1, True), error=True))
    assert a > 0.8


@functools.lru_cache(maxsize=1)
def small_loop() -> dict:
    """What the pipeline feeds the score, made by the pipeline's own closed loop (policy assistance, passivity
    controller, exo, wearer): 4 s of two held-out clips (normal), three held-out collision episodes and one
    singularity approach, simulated together (~30 s)."""
    from atp_warp.config import load_config
    from atp_warp.control.anomaly import loop_data as L

    cfg = dataclasses.replace(D.DataConfig.load(), loop={**D.DataConfig.load().loop, "segment_s": 4.0})
    cfg = dataclasses.replace(cfg, singularity={**cfg.singularity, "dwell_s": [1.5, 1.5], "descent_s": [1.0, 1.0]})
    normal, nw, _ = L.normal_paths("synthetic/reach_01", cfg, 1, (1.0,), 5)
    n2, nw2, _ = L.normal_paths("synthetic/circles_02", cfg, 1, (0.5,), 5)
    coll, cw, obs, spans = L.collision_paths(cfg.motions_heldout, cfg, 3)
    sing = D.singularity_paths(cfg, 1, seed_offset=7)
    paths = normal + n2 + coll + sing
    runs = L.run_episodes(dict(load_config("pipeline")), paths, 8, [None, None] + obs + [None],
                          nw + nw2 + cw + [D.wearer_from_qh(sing[0], cfg.rate_hz)])
    assert not any(r["diverged"] for r in runs)
    def rec(rs):
        return L._recording(rs, cfg)

    c = rec(runs[2:5])
    k = np.arange(c.x.shape[1])[None, :]
    a, b, before = (np.array([sp[m] for sp in spans])[:, None] for m in range(3))
    c.label = (k >= a) & (k <= b)
    c.valid &= c.label | (k < before)
    sg = rec(runs[5:])
    sg.label = runs[5]["conditioning"][None, :] < cfg.singularity["threshold"]
    return {"normal": rec(runs[:2]), "collision": c, "singularity": sg}


def test_shipped_model_pipeline_normal_scores_like_training_normal():
    """The shipped f_a on windows the pipeline itself produces: its normal motion is calibrated (the training
    normal level, e <= 1 at the 99 % quantile; the model trained on the transparent stand-in gave e ~ 2.2 here) and
    scores below its collisions and its singularity approach."""
    assert SHIPPED.is_file(), "assets/anomaly/anomaly.pt is shipped (python -m atp_warp.control.anomaly.train)"
    from atp_warp.control.anomaly.train import scores

    sc = AnomalyScorer()
    recs = small_loop()
    W = sc.window
    e_n = scores(sc.module, _windows(recs["normal"], W, 1), error=True)
    assert np.quantile(e_n, 0.5) < 0.9 and np.quantile(e_n, 0.95) < 1.05, np.quantile(e_n, [0.5, 0.95])
    s_n = scores(sc.module, _windows(recs["normal"], W, 1))
    assert np.quantile(s_n, 0.9) < 0.5  # the refiner sees (almost) no score in normal motion [N m]
    for name in ("collision", "singularity"):
        e_a = scores(sc.module, _windows(recs[name], W, 1, True), error=True)
        assert auroc(e_n, e_a) > 0.9, name
        assert np.median(e_a) > np.quantile(e_n, 0.9), name


def test_shipped_scorer_api_and_sensitivity():
    from atp_warp.control.anomaly.train import scores

    sc = AnomalyScorer()
    W = sc.window
    win = _windows(small_loop()["collision"], W, 1, True)[5]
    s, g = sc.score_and_grad(win)
    assert np.isfinite(s) and s > 1.0 and g.shape == (5,) and np.all(np.isfinite(g))
    assert s == sc.score(win) == sc.score_and_grad(win)[0]  # deterministic
    assert float(scores(sc.module, win[None])[0]) == pytest.approx(s, rel=1e-6)
    s3, g_tau, g_q = sc.score_and_grads(win)
    assert s3 == s and g_tau.shape == g_q.shape == (W, 5)
    m = sc.module  # the refiner's sensitivity: newest grad_rows rows, pose path, J5 masked
    r, C, mask = int(m.grad_rows), m.pose_response.numpy(), m.sens_mask.numpy()
    assert r == 7 and mask.tolist() == [1, 1, 1, 1, 0] and C[0] > 0
    np.testing.assert_allclose(g, mask * (g_tau[-r:].sum(0) - C * g_q[-r:].sum(0)), rtol=1e-5, atol=1e-9)
    fw = FeatureWindow(W)
    for row in win:
        fw.push(row[:5], row[5:10], row[10:13], row[13:16], row[16:21])
    assert fw.full and sc.score(fw.array()) == s
    bad = win.copy()
    bad[3, 2] = np.nan
    with pytest.raises(BadInput):
        sc.score_and_grad(bad)


def test_score_is_hinged_error_and_sensitivity_definition():
    """s = G softplus(b (e − 1)) / b of the calibrated error e, and the refiner's sensitivity is
    mask · Σ_newest rows (∂s/∂τ_e − C_h ∂s/∂q), both checked against their definitions on a tiny model."""
    cfg = dataclasses.replace(ModelConfig.load(), hidden=32, blocks=1, pose_hidden=16, pose_blocks=1, grad_rows=3,
                              pose_response_rad_nm=(0.1, 0.2, 0.0, 0.3, 0.4), sensitivity_joints=(1, 1, 1, 0, 1))
    torch.manual_seed(0)
    m = AnomalyModel(cfg).double().eval()
    w = torch.randn(m.window, 21, dtype=torch.float64)
    with torch.no_grad():
        e = m.error(w[None])[0]
    G, b = cfg.gain_nm, cfg.sharpness
    assert float(m(w[None])[0]) == pytest.approx(G * float(torch.nn.functional.softplus(b * (e - 1))) / b, rel=1e-9)
    s, g = m.sensitivity(w)
    s2, gt, gq = m.score_and_grad(w)
    assert float(s) == float(s2)
    ref = (gt[-3:].sum(0) - torch.tensor(cfg.pose_response_rad_nm, dtype=torch.float64) * gq[-3:].sum(0))
    ref[3] = 0.0
    assert torch.allclose(g, ref, rtol=1e-7, atol=1e-12) and g[3] == 0 and g[0] != 0
    h = 1e-4  # a torque offset held over the newest 3 rows, J1: its finite difference is the τ_e part of g
    wp_, wm = w.clone(), w.clone()
    wp_[-3:, 16] += h
    wm[-3:, 16] -= h
    with torch.no_grad():
        fd = float((m(wp_[None]) - m(wm[None]))[0]) / (2 * h)
    assert fd == pytest.approx(float(gt[-3:, 0].sum()), rel=1e-5, abs=1e-9)


def test_loop_data_is_the_pipeline_closed_loop():
    """The batched recorder (batched exo + float32 Warp controller, one pipeline per episode) reproduces the
    samples that scenarios.run_closed_loop's pipeline pushes into its anomaly window (numpy controller)."""
    from atp_warp.config import load_config
    from atp_warp.control import scenarios as S
    from atp_warp.control.anomaly.loop_data import LoopBatch
    from atp_warp.control.pipeline import ZeroScorer

    cfg = dict(load_config("pipeline"))
    _, qh = S.collision_path(cfg["collision"], 0.4)
    pipe = S.build_pipeline(cfg, guidance=False, scorer=ZeroScorer())
    ref = S.run_closed_loop(cfg, qh, 100.0, pipe)["features"]
    got = LoopBatch(cfg, [qh, qh[::-1].copy()]).run()[0]["features"]
    assert got.shape == ref.shape == (40, 21)
    scale = np.abs(ref).max(0) + 1e-3
    assert (np.abs(got - ref) / scale).max() < 0.02
    assert np.abs(ref[20:, 16:21]).max() > 0.1  # the cuff torque is not trivially zero


def test_cli_help_and_bad_input():
    r = subprocess.run([sys.executable, "-m", "atp_warp.control.anomaly.train", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "--out" in r.stdout
    r = subprocess.run([sys.executable, "-m", "atp_warp.control.anomaly.train", "--out", "x", "--config", "nope"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
