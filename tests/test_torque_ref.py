"""Single-core torque reference: numpy policy == TorchScript, same observation as the training task, τ_h = Gᵀ qfrc,
and the streaming update at the IMU rate."""


import numpy as np
import pytest
import torch
from tensordict import TensorDict

from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.sim import myoarm
from atp_warp.tasks.motions import Clip
from atp_warp.sim.backends import BackendConfig, LoopBackend
from atp_warp.tasks.imitation import OBS_DIM, ImitationTask, TaskConfig


@pytest.fixture(scope="module")
def actor():
    from rsl_rl.models import MLPModel

    from atp_warp.tasks.training import ppo_config

    torch.manual_seed(0)
    cfg = ppo_config()["actor"]
    cfg.pop("class_name")
    obs = TensorDict({"policy": torch.zeros(1, OBS_DIM)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", myoarm.NU, **cfg)
    actor.obs_normalizer._mean.uniform_(-0.5, 0.5)  # a non-trivial normaliser
    actor.obs_normalizer._std.uniform_(0.5, 2.0)
    return actor


@pytest.fixture(scope="module")
def jit_policy(actor):
    return torch.jit.script(actor.as_jit())


def test_export_torchscript_and_onnx_agree(actor, tmp_path):
    """The exported files give the actor's deterministic output; a checkpoint of the wrong shape is BadInput."""
    import onnx
    from onnx.reference import ReferenceEvaluator

    from atp_warp.config import BadInput
    from atp_warp.tasks.policy_io import load_policy
    from atp_warp.tasks.training import export_policy

    paths = export_policy(actor, tmp_path / "exported")
    assert sorted(p.name for p in (tmp_path / "exported").iterdir()) == ["policy.onnx", "policy.pt"]
    x = torch.randn(3, OBS_DIM)
    with torch.no_grad():
        ref = actor.as_jit()(x).numpy()
    np.testing.assert_allclose(load_policy(paths["policy.pt"])(x).detach().numpy(), ref, rtol=1e-5, atol=1e-5)
    model = onnx.load(str(paths["policy.onnx"]))  # self-contained: no external data file
    out = ReferenceEvaluator(model).run(None, {model.graph.input[0].name: x.numpy()})[0]
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-5)
    bad = {"actor_state_dict": {"mlp.0.weight": torch.zeros(3, 3)}, "obs_dim": OBS_DIM}
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(BadInput, match="wrong shape"):
        load_policy(tmp_path / "bad.pt")




def test_numpy_policy_matches_torchscript(jit_policy):
    x = torch.randn(5, OBS_DIM, dtype=torch.float64)
    with torch.no_grad():
        ref = jit_policy(x.float()).double().numpy()
    np.testing.assert_allclose(NumpyPolicy(jit_policy)(x.numpy()), ref, rtol=1e-4, atol=1e-5)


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
