"""Intention predictor (issue 6 item 3): data alignment, the constant-velocity identity, export, beats CV."""

import dataclasses
import functools

import numpy as np
import pytest
import torch

from atp_warp.config import ASSETS, BadInput
from atp_warp.control import intention as I
from atp_warp.control.anomaly import data as D

torch.set_num_threads(1)
SHIPPED = ASSETS / "intention" / "intention.pt"
RATE = 100.0


@functools.lru_cache(maxsize=2)
def recording(spec: str, max_s: float):
    cfg = dataclasses.replace(D.DataConfig.load(), max_clip_s=max_s, segment_s=max_s)
    return D.normal_recording(spec, cfg, 1 if "heldout" in spec else 0)


def test_dataset_alignment_and_rmse():
    x = np.zeros((1, 40, 21), np.float32)
    x[0, :, 0] = np.arange(40)  # q1 = sample index
    x[0, :, 5] = 7.0
    valid = np.ones((1, 40), bool)
    valid[0, 30] = False  # a gap: no window may use sample 30 as input or target
    inp, tgt = I.dataset(x, valid, window=4, horizons=(1, 3), stride=1)
    ends = inp[:, -1, 0].astype(int)
    assert np.all(tgt[:, 0, 0] == ends + 1) and np.all(tgt[:, 1, 0] == ends + 3)
    assert np.all(inp[:, 0, 0] == ends - 3) and np.all(inp[:, :, 5] == 7.0)
    assert not np.any((ends <= 30) & (ends + 3 >= 30)) and ends.min() == 3 and ends.max() == 36
    r = I.rmse(np.ones((2, 2, 5)), np.zeros((2, 2, 5)))
    assert r["last_horizon"] == 1.0 and r["per_horizon"] == [1.0, 1.0]


def test_untrained_net_is_constant_velocity_and_export_equal(tmp_path):
    cfg = I.IntentionConfig.load()
    rng = np.random.default_rng(0)
    w = rng.normal(size=(6, cfg.window, 10)).astype(np.float32)
    net = I.IntentionNet(cfg, RATE).eval()
    out = I.predict(net, w)
    h = np.asarray(cfg.horizons) / RATE
    cv = w[:, -1, None, :5] + h[None, :, None] * w[:, -1, None, 5:]
    assert np.allclose(out, cv, atol=1e-6)  # zero-initialised last layer: exactly the baseline
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    scripted = I.export(net, tmp_path / "i.pt")
    assert np.allclose(I.predict(scripted, w), I.predict(net, w), atol=1e-6)
    assert not np.allclose(I.predict(net, w), cv, atol=1e-3)


def test_config_rejects_bad_input():
    with pytest.raises(BadInput, match="unknown keys"):
        I.IntentionConfig.load({"bogus": 1})
    with pytest.raises(BadInput, match="horizons"):
        I.IntentionConfig.load({"horizons": [3, 1]})


def test_tiny_fit_beats_constant_velocity_on_heldout():
    """A few hundred steps on 16 s of two training families already beat constant velocity on held-out clips."""
    cfg = dataclasses.replace(I.IntentionConfig.load(), hidden=32, steps=600, batch=256)
    parts = [I.dataset(r.x, r.valid, cfg.window, cfg.horizons, 2)
             for r in (recording("synthetic/reach:train", 16.0), recording("synthetic/shake:train", 16.0))]
    net = I.fit(cfg, RATE, *(np.concatenate(a) for a in zip(*parts)))
    he = recording("synthetic:heldout", 16.0)
    hin, htgt = I.dataset(he.x, he.valid, cfg.window, cfg.horizons, 3)
    learned = I.rmse(I.predict(net, hin), htgt)["last_horizon"]
    base = I.rmse(net.constant_velocity(torch.from_numpy(hin)).numpy(), htgt)["last_horizon"]
    assert learned < 0.9 * base


def test_shipped_predictor_beats_constant_velocity():
    assert SHIPPED.is_file(), "assets/intention/intention.pt is shipped (python -m atp_warp.control.anomaly.train)"
    ip = I.IntentionPredictor()
    he = recording("synthetic:heldout", 16.0)
    hin, htgt = I.dataset(he.x, he.valid, ip.window, range(1, len(ip.horizons_s) + 1), 2)
    pred = I.predict(ip.module, hin)
    cv = ip.module.constant_velocity(torch.from_numpy(hin)).numpy()
    learned, base = I.rmse(pred, htgt), I.rmse(cv, htgt)
    assert learned["last_horizon"] < 0.7 * base["last_horizon"]
    assert all(a < b for a, b in zip(learned["per_horizon"][1:], base["per_horizon"][1:]))
    one = ip.predict(hin[0, :, :5], hin[0, :, 5:])
    assert one.shape == (len(ip.horizons_s), 5) and np.allclose(one, pred[0], atol=1e-6)
    assert np.allclose(ip.horizons_s[-1], 0.07)
    with pytest.raises(BadInput):
        ip.predict(np.full((ip.window, 5), np.nan), hin[0, :, 5:])
