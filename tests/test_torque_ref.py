"""Single-core torque reference: numpy policy == TorchScript, same observation as the training task, τ_h = Gᵀ qfrc,
and the streaming update at the IMU rate."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.sim import myoarm
from atp_warp.tasks.motions import Clip
from atp_warp.sim.backends import BackendConfig, LoopBackend
from atp_warp.tasks.imitation import OBS_DIM, ImitationTask, TaskConfig


def _mlp_actor(init_std: float | None = None):
    from rsl_rl.models import MLPModel

    from atp_warp.tasks.training import ppo_config

    cfg = ppo_config()["actor"]
    cfg.pop("class_name")
    if init_std is not None:
        cfg["distribution_cfg"]["init_std"] = init_std
    obs = TensorDict({"policy": torch.zeros(1, OBS_DIM)}, batch_size=[1])
    return MLPModel(obs, {"actor": ["policy"]}, "actor", myoarm.NU, **cfg)


@pytest.fixture(scope="module")
def actor():
    torch.manual_seed(0)
    actor = _mlp_actor()
    with torch.no_grad():
        actor.distribution.std_param.uniform_(0.3, 1.5)  # a learned std that differs per muscle
    actor.obs_normalizer._mean.uniform_(-0.5, 0.5)  # a non-trivial normaliser
    actor.obs_normalizer._std.uniform_(0.5, 2.0)
    return actor


@pytest.fixture(scope="module")
def jit_policy(actor):
    from atp_warp.tasks.policy_io import deterministic_jit

    return deterministic_jit(actor)


def test_mean_activation_is_the_mean_of_the_squashed_gaussian():
    """MeanActivation against Monte Carlo of the stochastic policy's squashed action, its numpy twin, and its
    limit σ → 0 (the plain clip of the mean)."""
    from atp_warp.tasks.policy_io import MeanActivation, mean_activation_np

    g = torch.Generator().manual_seed(1)
    mu = torch.linspace(-4.0, 4.0, 41, dtype=torch.float64)[:, None].expand(41, 3)
    std = torch.tensor([0.05, 0.5, 1.5], dtype=torch.float64)
    head = MeanActivation(std, 0.5, 0.5).double()
    u = (0.5 + 0.5 * head(mu)).numpy()  # the squash of the head's output (its inverse map, so inside [0, 1])
    eps = torch.randn(200_000, 1, 1, generator=g, dtype=torch.float64)
    samples = (0.5 + 0.5 * (mu + std * eps)).clamp(0.0, 1.0)
    se = samples.std(0).numpy() / np.sqrt(len(eps))
    assert (np.abs(u - samples.mean(0).numpy()) < 5 * se + 1e-6).all()
    assert ((u >= 0) & (u <= 1)).all()
    # not the clip of the mean where the noise reaches a bound: at μ = -1 (clip of the mean: 0) with σ = 0.5,
    # u ~ N(0, 0.25²): E[clip(u, 0, 1)] = 0.25·φ(0) − (0.25·φ(4) − Φ(−4)) = 0.0997 by hand (math.erfc)
    phi = lambda z: math.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)  # noqa: E731
    hand = 0.25 * phi(0.0) - (0.25 * phi(4.0) - 0.5 * math.erfc(4 / math.sqrt(2)))
    assert float(mu[15, 1]) == pytest.approx(-1.0) and u[15, 1] == pytest.approx(hand, rel=1e-9)
    np.testing.assert_allclose(mean_activation_np(mu.numpy(), std.numpy(), 0.5, 0.5), head(mu).numpy(), atol=1e-12)
    tiny = MeanActivation(torch.full((3,), 1e-8), 0.5, 0.5).double()
    np.testing.assert_allclose(0.5 + 0.5 * tiny(mu).numpy(), (0.5 + 0.5 * mu).clamp(0, 1).numpy(), atol=1e-6)
    # far outside the bounds (float32's m == m - 1 beyond 2^24, ±inf): the bound itself; NaN stays NaN
    big = torch.tensor([[-np.inf, -1e9, 1e9, np.inf, np.nan]]).T.expand(5, 3)
    want = np.array([0.0, 0.0, 1.0, 1.0, np.nan])[:, None].repeat(3, 1)
    np.testing.assert_allclose(0.5 + 0.5 * MeanActivation(std, 0.5, 0.5)(big).numpy(), want, atol=1e-6)
    np.testing.assert_allclose(0.5 + 0.5 * mean_activation_np(big.numpy().astype(float), std.numpy(), 0.5, 0.5), want,
                               atol=1e-12)


def test_export_torchscript_and_onnx_agree(actor, tmp_path):
    """The exported files give the actor's deterministic output; a checkpoint of the wrong shape is BadInput."""
    import onnx
    from onnx.reference import ReferenceEvaluator

    from atp_warp.config import BadInput
    from atp_warp.tasks.policy_io import load_policy, mean_activation_head
    from atp_warp.tasks.training import _policy_state_dict, export_policy

    paths = export_policy(actor, tmp_path / "exported")
    assert sorted(p.name for p in (tmp_path / "exported").iterdir()) == ["policy.onnx", "policy.pt"]
    x = torch.randn(3, OBS_DIM)
    with torch.no_grad():
        mu = actor.as_jit()(x)
        ref = mean_activation_head(actor)(mu).numpy()  # the deterministic output: the mean activation of μ
    assert np.abs(ref - mu.numpy()).max() > 0.01  # the head is there (the fixture's std is 0.3-1.5)
    np.testing.assert_allclose(load_policy(paths["policy.pt"])(x).detach().numpy(), ref, rtol=1e-5, atol=1e-5)
    model = onnx.load(str(paths["policy.onnx"]))  # self-contained: no external data file
    out = ReferenceEvaluator(model).run(None, {model.graph.input[0].name: x.numpy()})[0]
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-5)
    # a warm start (--init-policy) from the export gets every actor tensor back, the action std from the head
    sd = _policy_state_dict(paths["policy.pt"])
    assert sorted(sd) == sorted(actor.state_dict())
    torch.testing.assert_close(sd["distribution.std_param"], actor.distribution.std_param.detach())
    # warm_start itself: a fresh actor of another init_std takes the export's weights and std
    from types import SimpleNamespace

    from atp_warp.tasks.training import warm_start
    fresh = _mlp_actor(init_std=0.2)
    warm_start(SimpleNamespace(actor=fresh, critic=SimpleNamespace(obs_normalization=False), device="cpu"),
               paths["policy.pt"])
    for k, v in actor.state_dict().items():
        torch.testing.assert_close(fresh.state_dict()[k], v)
    # the squash of the run's own task settings (a checkpoint's ``task``), not configs/task.yaml's
    other = export_policy(actor, tmp_path / "other", {"task": {"action_offset": 0.3, "action_scale": 0.7},
                                                      "actor_state_dict": actor.state_dict()})
    head = dict(torch.jit.load(str(other["policy.pt"])).state_dict())
    assert float(head["deterministic_output.offset"]) == pytest.approx(0.3)
    assert float(head["deterministic_output.scale"]) == pytest.approx(0.7)
    bad = {"actor_state_dict": {"mlp.0.weight": torch.zeros(3, 3)}, "obs_dim": OBS_DIM}
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(BadInput, match="wrong shape"):
        load_policy(tmp_path / "bad.pt")




def test_numpy_policy_matches_torchscript(actor, jit_policy):
    """With the MeanActivation head (exports since session 9) and without it (the plain MLP mean: earlier exports
    such as the shipped policy)."""
    x = torch.randn(5, OBS_DIM, dtype=torch.float64)
    plain = torch.jit.script(actor.as_jit())
    for pol in (jit_policy, plain):
        with torch.no_grad():
            ref = pol(x.float()).double().numpy()
        np.testing.assert_allclose(NumpyPolicy(pol)(x.numpy()), ref, rtol=1e-4, atol=1e-5)
    assert NumpyPolicy(jit_policy).head is not None and NumpyPolicy(plain).head is None


def test_same_observation_and_torque_as_task(jit_policy):
    cfg = TaskConfig.from_yaml()
    q = np.tile([0.3, 0.6, 0.2, 1.2], (50, 1))
    clip = Clip(100.0, q, np.zeros_like(q), name="hold")
    task = ImitationTask(LoopBackend(BackendConfig(nworld=1, nsubsteps=cfg.nsubsteps)), [clip], cfg, rsi=False)
    tr = TorqueReference(jit_policy, cfg)
    tr.reset(q[0])
    for _ in range(3):
        obs_task = task.observations()
        with torch.no_grad():
            task.step(jit_policy(obs_task.float()))
        a_tr = tr.control_step(q[0], np.zeros(4))
        np.testing.assert_allclose(tr.obs, obs_task.numpy(), rtol=1e-5, atol=1e-6)
    d = task.backend.worlds[0].mjd
    np.testing.assert_allclose(tr.sim.mjd.qpos, d.qpos, atol=1e-6)
    np.testing.assert_allclose(tr.tau_h, myoarm.muscle_torque(d.qfrc_actuator), rtol=1e-5, atol=1e-6)
    assert np.abs(tr.tau_h).max() > 0.1 and a_tr.min() >= 0 and a_tr.max() <= 1


def test_streaming_update_runs_whole_control_periods(jit_policy):
    tr = TorqueReference(jit_policy)
    q = np.array([0.0, 0.5, 0.0, 1.0])
    tr.update(q, 0.0)
    steps = []
    orig = tr.control_step
    tr.control_step = lambda *a: steps.append(a) or orig(*a)
    for k in range(1, 9):  # 200 Hz samples over 40 ms -> 4 control steps of 10 ms
        tr.update(q + 0.01 * k, k * 0.005)
    assert len(steps) == 4
    np.testing.assert_allclose(steps[0][1], np.full(4, 0.01 / 0.005))  # q̇ by first-order difference
    assert tr.t_sim == pytest.approx(0.04)


def test_without_a_policy_observes_but_refuses_to_act():
    tr = TorqueReference(None)
    tr.reset(np.array([0.1, 0.2, 0.0, 0.8]))
    assert np.isfinite(tr.observation(np.zeros(4), np.zeros(4))).all()
    with pytest.raises(RuntimeError, match="without a policy"):
        tr.control_step(np.zeros(4), np.zeros(4))


def _stream_qd(tr, t, q):
    """tr.update over the samples (t [n], q [n, 4]); the q̇_h estimate after each sample after the first."""
    tr.update(q[0], t[0])
    out = []
    for tk, qk in zip(t[1:], q[1:]):
        tr.update(qk, tk)
        out.append(tr.qd_h.copy())
    return np.array(out)


def test_qd_estimate_is_the_least_squares_line_of_the_window(jit_policy):
    """q̇_h against numpy's polyfit of the samples within the window (a second implementation), on jittered
    sample times with a dropped sample and a gap longer than the window; a ramp's slope is exact."""
    rng = np.random.default_rng(3)
    dt = np.full(60, 0.005) + rng.uniform(-0.001, 0.001, 60)
    dt[20] = 0.010  # a dropped IMU sample
    dt[40] = 0.100  # a gap longer than the window: the backward difference of the two samples
    t = np.concatenate([[0.0], np.cumsum(dt)])
    q = np.array([0.2, 0.6, 0.1, 1.0]) + 0.05 * rng.standard_normal((len(t), 4))
    window = 0.04
    got = _stream_qd(TorqueReference(jit_policy, qd_window=window), t, q)
    for k in range(1, len(t)):
        inside = [i for i in range(k + 1) if t[i] >= t[k] - window - 1e-9]
        inside = inside if len(inside) >= 2 else [k - 1, k]
        ref = np.polyfit(t[inside], q[inside], 1)[0]
        np.testing.assert_allclose(got[k - 1], ref, rtol=1e-9, atol=1e-9)
    assert len([i for i in range(41) if t[i] >= t[40] - window - 1e-9]) >= 8  # the window did hold 8+ samples
    slope = np.array([0.3, -0.5, 1.0, 2.0])
    ramp = _stream_qd(TorqueReference(jit_policy, qd_window=window), t, q[0] + np.outer(t, slope))
    np.testing.assert_allclose(ramp, np.tile(slope, (len(t) - 1, 1)), rtol=1e-9, atol=1e-9)


def test_qd_window_zero_is_the_backward_difference_and_time_going_back_restarts(jit_policy):
    t = np.arange(12) * 0.005
    q = np.array([0.2, 0.6, 0.1, 1.0]) + np.random.default_rng(0).standard_normal((12, 4)) * 0.01
    got = _stream_qd(TorqueReference(jit_policy, qd_window=0.0), t, q)
    assert np.array_equal(got, (q[1:] - q[:-1]) / (t[1:] - t[:-1]).reshape(-1, 1))  # bit for bit: the old estimator
    tr = TorqueReference(jit_policy, qd_window=0.04)
    _stream_qd(tr, t, q)
    tr.update(q[0], t[-1])  # the same time again: q̇_h = 0, and the history restarts at this sample
    assert np.array_equal(tr.qd_h, np.zeros(4))
    tr.update(q[1], t[-1] + 0.005)
    np.testing.assert_allclose(tr.qd_h, (q[1] - q[0]) / 0.005, rtol=1e-12)


def test_qd_window_cuts_white_noise_as_the_regression_formula_says(jit_policy):
    """On a still pose with N(0, σ²) noise at 200 Hz, the slope over n = 9 samples has std σ / (dt √Σk²), Σk² = 60
    (k = −4 … 4), against σ √2 / dt for the backward difference."""
    sigma, dt, n = 1e-3, 0.005, 1200
    t = np.arange(n) * dt
    q = np.array([0.2, 0.6, 0.1, 1.0]) + sigma * np.random.default_rng(7).standard_normal((n, 4))
    est = _stream_qd(TorqueReference(jit_policy, qd_window=0.04), t, q)[20:]
    np.testing.assert_allclose(est.std(0), sigma / (dt * math.sqrt(60.0)), rtol=0.1)
    raw = _stream_qd(TorqueReference(jit_policy, qd_window=0.0), t, q)[20:]
    np.testing.assert_allclose(raw.std(0), sigma * math.sqrt(2.0) / dt, rtol=0.1)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), "forty ms", 40.0, None])
def test_bad_qd_window_is_one_clear_error(bad, jit_policy, monkeypatch):
    from atp_warp.config import BadInput
    from atp_warp.control import torque_ref

    if bad is None:  # a bad value in configs/pipeline.yaml
        monkeypatch.setattr(torque_ref, "load_config", lambda name: {"qd_window_s": -1})
    with pytest.raises(BadInput, match=r"qd_window_s must be a number of seconds in \[0, 0.2\]"):
        TorqueReference(jit_policy, qd_window=bad)


def test_qd_window_default_is_the_pipeline_config(jit_policy):
    from atp_warp.config import load_config

    assert TorqueReference(jit_policy).qd_window == float(load_config("pipeline")["qd_window_s"])
