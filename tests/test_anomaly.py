"""Anomaly score f_a (issue 6 item 2): data generator physics, determinism, autograd gradient, export, AUROC."""

import collections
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
    singularity approach, simulated together in one batch (~30 s).

    The collision and singularity recordings (labels, valid window ends) are made by loop_data's own recorders,
    :func:`~atp_warp.control.anomaly.loop_data.collision_loop_recording` and ``singularity_loop_recording``, fed
    the runs of that batch (their ``run_episodes`` replays it; the singularity path is the held-out draw
    ``seed_offset=7``): the labelling is the module's, checked against hand-made episodes in
    :func:`test_loop_recordings_label_by_definition`. ``runs`` and ``spans`` are kept for the physical checks."""
    from unittest import mock

    from atp_warp.config import load_config
    from atp_warp.control.anomaly import loop_data as L

    base = D.DataConfig.load()
    cfg = dataclasses.replace(base, loop={**base.loop, "segment_s": 4.0, "collision_episodes": 3,
                                          "singularity_episodes": 1},
                              singularity={**base.singularity, "dwell_s": [1.5, 1.5], "descent_s": [1.0, 1.0]})
    normal, nw, _ = L.normal_paths("synthetic/reach_01", cfg, 1, (1.0,), 5)
    n2, nw2, _ = L.normal_paths("synthetic/circles_02", cfg, 1, (0.5,), 5)
    coll, cw, obs, spans = L.collision_paths(cfg.motions_heldout, cfg, 3)
    sing = D.singularity_paths(cfg, 1, seed_offset=7)
    paths = normal + n2 + coll + sing
    runs = L.run_episodes(dict(load_config("pipeline")), paths, 8, [None, None] + obs + [None],
                          nw + nw2 + cw + [D.wearer_from_qh(sing[0], cfg.rate_hz)])
    assert not any(r["diverged"] for r in runs)

    def replay(pcfg, q_h, batch, obstacles=None, wearers=None, log=None, **kw):
        """run_episodes for paths of the batch above: their runs (found by equal paths, in the order asked)."""
        out = []
        for q in q_h:
            i = [i for i, p in enumerate(paths) if p.shape == np.shape(q) and np.array_equal(p, q)]
            assert len(i) == 1, "the recorder asked for a path the batch did not run"
            out.append(runs[i[0]])
        return out

    with mock.patch.object(L, "run_episodes", replay), \
            mock.patch.object(D, "singularity_paths", lambda cfg, n_episodes=None, seed_offset=0: sing):
        c = L.collision_loop_recording(cfg.motions_heldout, cfg)
        sg = L.singularity_loop_recording(cfg)
    return {"normal": L._recording(runs[:2], cfg), "collision": c, "singularity": sg, "runs": runs,
            "spans": spans, "cfg": cfg}


def _fake_run(n: int, cond=None, diverged=False, tag=0.0) -> dict:
    """A LoopBatch result of n samples whose features carry (episode tag, sample index) in q1, q2."""
    x = np.zeros((n, D.NFEAT), np.float32)
    x[:, 0], x[:, 1] = tag, np.arange(n)
    c = np.full(n, np.nan) if cond is None else np.asarray(cond, float)
    return {"features": x, "t": np.arange(n) * 0.01, "conditioning": c, "tau_d": np.zeros((n, 5)),
            "tau_wall": np.zeros(n), "diverged": diverged}


def _mask(S: int, *ranges) -> np.ndarray:
    """[S] bool, True on the given half-open index ranges."""
    out = np.zeros(S, bool)
    for a, b in ranges:
        out[a:b] = True
    return out


def test_loop_recordings_label_by_definition(monkeypatch):
    """loop_data's recorders label hand-made episodes as the definitions say (module docs, docs/anomaly.md):

    * collision — anomalous windows end in the span [contact + label_start_s, reversal end + label_end_s] (both
      ends included); window ends must lie after the burn-in (0.5 s = 50 samples), inside the episode, and either
      in that span or before the contact (pre-contact samples are normal, the rest of the event is unused); a
      diverged episode is dropped and the others keep their own spans and obstacle joints;
    * singularity — anomalous while the pipeline's σ_min(E_h) < threshold (0.1), strictly.

    The expected masks below are written out by hand from those sentences, not computed by the module's rule."""
    from atp_warp.control.anomaly import loop_data as L

    cfg = D.DataConfig.load()
    assert cfg.burn_in_s * cfg.rate_hz == 50 and cfg.singularity["threshold"] == 0.1
    Ob = collections.namedtuple("Ob", "joint")
    #          (length, label span a..b, contact sample, obstacle joint)
    episodes = [(120, (73, 90), 70, 1), (100, (60, 110), 57, 0), (130, (80, 95), 77, 3)]
    fake = [_fake_run(n, tag=i) for i, (n, *_rest) in enumerate(episodes)]
    fake[1]["diverged"] = True
    paths = [np.full((n, 4), float(i)) for i, (n, *_rest) in enumerate(episodes)]
    asked = {}

    def collision_paths(spec, cfg_, n_ep, obstacle=True):
        asked["collision"] = (spec, n_ep, obstacle)
        return (paths, [None] * 3, [Ob(j) for *_r, j in episodes], [(a, b, c) for _n, (a, b), c, _j in episodes])

    def run_episodes(pcfg, q_h, batch, obstacles=None, wearers=None, log=None, **kw):
        assert [float(q[0, 0]) for q in q_h] == [float(p[0, 0]) for p in paths[:len(q_h)]]
        return [fake[int(q[0, 0])] for q in q_h]

    monkeypatch.setattr(L, "collision_paths", collision_paths)
    monkeypatch.setattr(L, "run_episodes", run_episodes)
    rec = L.collision_loop_recording("synthetic:heldout", cfg)
    assert asked["collision"] == ("synthetic:heldout", L.loop_cfg(cfg)["collision_episodes"], True)
    S = 130
    assert rec.x.shape == (2, S, D.NFEAT) and rec.length.tolist() == [120, 130]
    assert rec.x[:, 0, 0].tolist() == [0.0, 2.0]  # episode 1 (diverged) dropped, order kept
    np.testing.assert_array_equal(rec.x[0, :120, 1], np.arange(120))  # samples not shifted
    want_label = [_mask(S, (73, 91)), _mask(S, (80, 96))]
    want_valid = [_mask(S, (50, 70), (73, 91)), _mask(S, (50, 77), (80, 96))]
    for i in range(2):
        np.testing.assert_array_equal(rec.label[i], want_label[i], err_msg=f"label, kept episode {i}")
        np.testing.assert_array_equal(rec.valid[i], want_valid[i], err_msg=f"valid, kept episode {i}")
    assert rec.info["joint"].tolist() == [1, 3]
    # what the training / evaluation then takes: anomalous window ends only in the spans, normal ones only before
    W = 16
    ends = D.window_ends(rec, W, 1, True)
    assert {tuple(e) for e in ends} == {(0, k) for k in range(73, 91)} | {(1, k) for k in range(80, 96)}
    ends = D.window_ends(rec, W, 1, False)
    assert {tuple(e) for e in ends} == {(0, k) for k in range(50, 70)} | {(1, k) for k in range(50, 77)}

    # singularity: σ_min per recorded sample, by hand around the threshold 0.1 (the last sample is held in padding)
    c0 = np.r_[np.full(52, 0.6), [0.2, 0.11, 0.1, 0.0999, 0.05, 0.0, 0.03, 0.1, 0.1001, 0.099], np.full(8, 0.4)]
    c2 = np.r_[np.full(55, 0.5), [0.09, 0.08], np.full(3, 0.3), [0.07]]
    fake = [_fake_run(len(c0), c0, tag=0), _fake_run(50, np.zeros(50), diverged=True, tag=1),
            _fake_run(len(c2), c2, tag=2)]
    paths = [np.full((len(r["features"]), 4), float(i)) for i, r in enumerate(fake)]
    monkeypatch.setattr(D, "singularity_paths", lambda cfg_, n_episodes=None, seed_offset=0: paths)
    rec = L.singularity_loop_recording(cfg)
    S = 70
    assert rec.x.shape == (2, S, D.NFEAT) and rec.length.tolist() == [70, 61]
    assert rec.x[:, 0, 0].tolist() == [0.0, 2.0]
    np.testing.assert_array_equal(rec.label[0], _mask(S, (55, 56), (56, 59), (61, 62)))  # 0.0999 … 0.03, 0.099
    np.testing.assert_array_equal(rec.label[1, :61], _mask(61, (55, 57), (60, 61)))
    np.testing.assert_array_equal(rec.valid[0], _mask(S, (50, 70)))
    np.testing.assert_array_equal(rec.valid[1], _mask(S, (50, 61)))
    np.testing.assert_allclose(rec.info["conditioning"][0], c0)


def test_loop_labels_match_the_physical_events():
    """The closed-loop recordings' sample k is the pipeline's refiner step k (t = k / rate_hz, the time base of the
    label spans), and the labels sit on the physical events: the collision label starts label_start_s after the
    obstacle appears and the wall first pushes back inside [contact, label end]; the singularity label covers the
    sample of smallest σ_min and none of the normal start and end holds."""
    recs = small_loop()
    cfg, runs, spans = recs["cfg"], recs["runs"], recs["spans"]
    rate = cfg.rate_hz
    for r in runs:
        n = len(r["features"])
        assert len(r["conditioning"]) == len(r["tau_wall"]) == n
        np.testing.assert_allclose(r["t"], np.arange(n) / rate, atol=1e-9)
    c = recs["collision"]
    start = int(round(cfg.collision["label_start_s"] * rate))
    contact = int(round(cfg.collision["before_s"] * rate))
    for i, (r, (a, b, before)) in enumerate(zip(runs[2:5], spans)):
        assert before == contact and a == contact + start
        lab = np.flatnonzero(c.label[i, :c.length[i]])
        assert lab[0] == a and lab[-1] == min(b, c.length[i] - 1) and len(lab) == lab[-1] - a + 1
        pushed = np.flatnonzero(np.abs(r["tau_wall"]) > 1e-6)
        assert pushed.size and contact <= pushed[0] <= a, (pushed[:3], contact, a)  # wall acts, then the label
    sg = recs["singularity"]
    cond = runs[5]["conditioning"]
    n = len(cond)
    assert sg.label[0, int(np.argmin(cond))] and np.nanmin(cond) < 0.05
    hold = int(round(cfg.burn_in_s * rate)) + 20  # the path's start hold (data.singularity_paths), and its end hold
    assert not sg.label[0, :hold].any() and not sg.label[0, n - 30:n].any()
    assert sg.label[0, :n].sum() >= 50  # ≥ 0.5 s of the 1.5 s dwell near the singular pose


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
    md = load_script(SHIPPED).double()  # a float64 copy of the shipped f_a: its g against its own score's differences
    wd = torch.from_numpy(win.astype(np.float64))
    np.testing.assert_allclose(md.sensitivity(wd)[1].numpy(), g, rtol=1e-3, atol=1e-5)
    _check_sensitivity_by_finite_differences(md, wd)
    fw = FeatureWindow(W)
    for row in win:
        fw.push(row[:5], row[5:10], row[10:13], row[13:16], row[16:21])
    assert fw.full and sc.score(fw.array()) == s
    bad = win.copy()
    bad[3, 2] = np.nan
    with pytest.raises(BadInput):
        sc.score_and_grad(bad)


def _check_sensitivity_by_finite_differences(m, w: torch.Tensor, h: float = 1e-5) -> None:
    """The refiner's sensitivity g = m.sensitivity(w) [5] against central differences of the score s = m(w) itself
    (float64 module and window), joint by joint over the newest ``grad_rows`` rows (docs/anomaly.md):

    * the pose path alone: moving q_j by δ over those rows changes s by δ Σ_rows ∂s/∂q_j (what C_h multiplies);
    * g_j: the refiner's direction, a robot-side torque change τ_e,j + δ held over those rows together with the
      pose the arm takes under it, q_j − C_h,j δ (Δq = −C_h Δτ_e), changes s by δ g_j; masked joints give g_j = 0.

    Asserts that the pose path carries a real share of g, so that a wrong ∂s/∂q cannot hide behind ∂s/∂τ_e."""
    r = int(m.grad_rows)
    C = m.pose_response.double()
    mask = m.sens_mask
    _, g = m.sensitivity(w)
    _, _, g_q = m.score_and_grad(w)

    def fd(d: torch.Tensor) -> float:
        with torch.no_grad():
            return float(m((w + h * d)[None])[0] - m((w - h * d)[None])[0]) / (2 * h)

    pose_share = 0.0
    for j in range(5):
        dq = torch.zeros_like(w)
        dq[-r:, D.Q.start + j] = 1.0
        ds_dq = fd(dq)
        assert float(g_q[-r:, j].sum()) == pytest.approx(ds_dq, rel=1e-5, abs=1e-6), ("∂s/∂q", j)
        d = torch.zeros_like(w)
        d[-r:, D.TAU_E.start + j] = 1.0
        d[-r:, D.Q.start + j] = -float(C[j])
        want = fd(d) if mask[j] else 0.0
        assert float(g[j]) == pytest.approx(want, rel=1e-5, abs=1e-6), ("g", j)
        pose_share = max(pose_share, float(mask[j] * C[j]) * abs(ds_dq))
    assert pose_share > 0.1 * float(g.abs().max()) > 0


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
    _check_sensitivity_by_finite_differences(m, w)  # the pose path C_h ∂s/∂q and the whole g, independently


def test_loop_data_is_the_pipeline_closed_loop():
    """The batched recorder (batched exo + float32 Warp controller, one pipeline per episode) reproduces the
    samples that scenarios.run_closed_loop's pipeline pushes into its anomaly window (numpy controller). τ_h comes
    from the PPO-trained wearer policy, for which the two integrations agree through the 0.4 s. With DAgger students
    they part within it: H (session 14) where SEA 3's motor velocity reverses under load at 0.37 s and float32 and
    float64 take different friction branches; the shipped student M by 16 % of a channel's range (not examined)."""
    from pathlib import Path

    from atp_warp.config import load_config
    from atp_warp.control import scenarios as S
    from atp_warp.control.anomaly.loop_data import LoopBatch
    from atp_warp.control.pipeline import ZeroScorer

    ppo = Path(__file__).parents[1] / "assets" / "wearer" / "policy.pt"
    cfg = dict(load_config("pipeline"))
    _, qh = S.collision_path(cfg["collision"], 0.4)
    pipe = S.build_pipeline(cfg, guidance=False, scorer=ZeroScorer(), policy_path=ppo)
    ref = S.run_closed_loop(cfg, qh, 100.0, pipe)["features"]
    got = LoopBatch(cfg, [qh, qh[::-1].copy()], policy_path=ppo).run()[0]["features"]
    assert got.shape == ref.shape == (40, 21)
    scale = np.abs(ref).max(0) + 1e-3
    assert (np.abs(got - ref) / scale).max() < 0.02
    assert np.abs(ref[20:, 16:21]).max() > 0.1  # the cuff torque is not trivially zero


def test_cli_help_and_bad_input(tmp_path):
    r = subprocess.run([sys.executable, "-m", "atp_warp.control.anomaly.train", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "--out" in r.stdout
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    junk = tmp_path / "in" / "junk.pt"
    junk.parent.mkdir()
    junk.write_bytes(b"not a TorchScript file")
    run = tmp_path / "run"
    run.mkdir()
    cases = {("--out", "x", "--config", "nope"): "nope", (): "--evaluate",
             ("--out", "x", "--evaluate", str(root / "assets/anomaly/anomaly.pt")): "one of the two",
             ("--evaluate", "no/such/model.pt"): "not found", ("--evaluate", str(junk)): "not a TorchScript",
             ("--evaluate", str(root / "assets/policy/policy.pt")): "not an anomaly model",  # TorchScript, no window
             ("--evaluate", str(root / "assets/anomaly/anomaly.pt"), "--only", "anomaly"): "trains nothing"}
    for bad, says in cases.items():
        r = subprocess.run([sys.executable, "-m", "atp_warp.control.anomaly.train", *bad],
                           capture_output=True, text=True, timeout=60, cwd=run)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and says in r.stderr, (bad, r.stderr)
    assert not any(run.iterdir())  # nothing written, not even --out x's folder
