"""Imitation MDP: reward and observation against hand computations, σ adaptation, termination, time-outs, NaN
resets, and the rsl-rl wrapper's shapes. Physics: the mujoco C loop backend (fast, no Warp compile)."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from atp_warp.sim import myoarm
from atp_warp.tasks.motions import Clip
from atp_warp.sim.backends import BackendConfig, LoopBackend
from atp_warp.tasks.imitation import OBS_DIM, ImitationTask, TaskConfig, imitation_reward
from atp_warp.tasks.vecenv import MyoArmVecEnv




def elbow_clip(seconds=3.0, fps=100.0):
    t = np.arange(0, seconds, 1 / fps)
    q = np.zeros((len(t), 4))
    q[:, 1], q[:, 3] = 0.4, 1.0 + 0.5 * np.sin(np.pi * t)
    qd = np.zeros_like(q)
    qd[:, 3] = 0.5 * np.pi * np.cos(np.pi * t)
    return Clip(fps, q, qd, name="elbow")


def make_task(n=3, clips=None, **over):
    cfg = dataclasses.replace(TaskConfig.from_yaml(), **over)
    be = LoopBackend(BackendConfig(nworld=n, nsubsteps=cfg.nsubsteps, timestep=cfg.physics_dt))
    return ImitationTask(be, clips or [elbow_clip()], cfg, seed=0)


def test_reward_hand_computation():
    mse_p, mse_v = torch.tensor([0.01, 0.2]), torch.tensor([3.0, 0.0])
    a = torch.zeros(2, 24)
    a[0, :6] = 1.0  # ‖a‖₂ = √6, rms = √(6/24) = 0.5
    r, n = imitation_reward(mse_p, mse_v, a, 0.3, 30.0, 1.5, "rms")
    expect = [math.exp(-0.01 / 0.3) + math.exp(-3.0 / 30.0) - 1.5 * 0.5, math.exp(-0.2 / 0.3) + 1.0]
    np.testing.assert_allclose(r.numpy(), expect, rtol=1e-6)
    r2, n2 = imitation_reward(mse_p, mse_v, a, 0.3, 30.0, 1.5, "l2")
    np.testing.assert_allclose(n2[0].item(), math.sqrt(6), rtol=1e-6)
    with pytest.raises(ValueError):
        imitation_reward(mse_p, mse_v, a, 0.3, 30.0, 1.5, "l1")


def test_step_reward_and_observation_match_numpy():
    """One step: the returned reward and the next observation recomputed from MjData and G by hand."""
    task = make_task(n=2, terminate_err_rad=10.0)
    G = myoarm.info().G
    q_ref = task.motions.q_h.numpy().astype(np.float64)
    qd_ref = task.motions.qd_h.numpy().astype(np.float64)
    frame0 = task.frame.clone()
    a = torch.rand(2, 24, generator=torch.Generator().manual_seed(1)) * 3.0 - 1.5  # some outside [0, 1] after squashing
    sig_p, sig_v = float(task.sigma_p), float(task.sigma_v)
    obs, reward, term, tout, _ = task.step(a)
    c = task.cfg
    ac = np.clip(c.action_offset + c.action_scale * a.numpy().astype(np.float64), 0, 1)
    for w in range(2):
        d = task.backend.worlds[w].mjd
        np.testing.assert_allclose(d.ctrl, ac[w], atol=1e-7)  # squash = clip(offset + scale x, 0, 1)
        f = int(frame0[w]) + 1
        e_p = d.qpos - G @ q_ref[f]
        e_v = d.qvel - G @ qd_ref[f]
        r = math.exp(-np.mean(e_p**2) / sig_p) + math.exp(-np.mean(e_v**2) / sig_v) - 1.5 * np.linalg.norm(ac[w]) / math.sqrt(24)
        assert reward[w].item() == pytest.approx(r, rel=1e-5, abs=1e-5)
        # observation of the next step: reference of frame f + 1
        c = task.cfg
        p_r, pd_r = G @ q_ref[f + 1], G @ qd_ref[f + 1]
        ten = task.backend.mjm.actuator_trnid[:, 0]
        expect = np.concatenate([
            d.qpos, d.qvel * c.scale_qvel, p_r, pd_r * c.scale_qvel, d.qpos - p_r, (d.qvel - pd_r) * c.scale_qvel,
            d.ten_length[ten] * c.scale_ten_length, d.ten_velocity[ten] * c.scale_ten_velocity,
            d.actuator_force / task.backend.mjm.actuator_gainprm[:, 2] * c.scale_force,
        ])
        assert obs.shape == (2, OBS_DIM) == (2, 162)
        np.testing.assert_allclose(obs[w].numpy(), expect, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("floor", [(0.0, 0.0), (0.299, 29.9)])
def test_sigma_adaptation_follows_the_recursion(floor):
    # floor (σ_p,min, σ_ṗ,min): (0, 0) is the paper's rule; the second one binds after the first step
    task = make_task(n=2, terminate_err_rad=10.0, sigma_p_min=floor[0], sigma_v_min=floor[1])
    ebar_p, ebar_v, sig_p, sig_v = 0.3, 30.0, 0.3, 30.0
    G, q_ref, qd_ref = myoarm.info().G, task.motions.q_h.numpy(), task.motions.qd_h.numpy()
    for _ in range(5):
        frame = task.frame.clone()
        task.step(torch.full((2, 24), 0.2))
        mp = np.mean([np.mean((task.backend.worlds[w].mjd.qpos - G @ q_ref[int(frame[w]) + 1]) ** 2) for w in range(2)])
        mv = np.mean([np.mean((task.backend.worlds[w].mjd.qvel - G @ qd_ref[int(frame[w]) + 1]) ** 2) for w in range(2)])
        ebar_p, ebar_v = 0.999 * ebar_p + 0.001 * mp, 0.999 * ebar_v + 0.001 * mv
        sig_p, sig_v = max(floor[0], min(sig_p, ebar_p)), max(floor[1], min(sig_v, ebar_v))
    assert float(task.ebar_p) == pytest.approx(ebar_p, rel=1e-4)
    assert float(task.sigma_p) == pytest.approx(sig_p, rel=1e-4) and sig_p < 0.3
    assert (sig_p == floor[0]) == (floor[0] > 0) and (ebar_p < floor[0]) == (floor[0] > 0)
    assert float(task.sigma_v) == pytest.approx(sig_v, rel=1e-4)


def test_early_termination_and_time_out():
    # a bound of 0 rad terminates at once; terminated worlds are not time-outs
    task = make_task(n=2, terminate_err_rad=0.0)
    _, _, term, tout, _ = task.step(torch.zeros(2, 24))
    assert term.all() and not tout.any()
    assert (task.episode_length == 0).all()  # reset happened
    # a 4-frame clip started at frame 0 times out after 3 steps (the last frame is reached)
    short = Clip(100.0, np.tile([0.0, 0.4, 0.0, 1.0], (4, 1)), np.zeros((4, 4)), name="short")
    task = make_task(n=2, clips=[short], terminate_err_rad=10.0)
    task.reset_worlds(torch.ones(2, dtype=torch.bool), frame=torch.zeros(2, dtype=torch.long))
    outs = [task.step(torch.zeros(2, 24))[3].clone() for _ in range(3)]
    assert [bool(o.all()) for o in outs] == [False, False, True]
    # max episode length also times out
    task = make_task(n=1, max_episode_s=0.02, terminate_err_rad=10.0)
    assert [bool(task.step(torch.zeros(1, 24))[3]) for _ in range(2)] == [False, True]


def test_nan_world_is_reset_and_counted():
    task = make_task(n=3, terminate_err_rad=10.0)
    orig = task.backend.step

    def poisoned(ctrl=None):
        orig(ctrl)
        task.backend.qvel[1, 3] = float("nan")

    task.backend.step = poisoned
    obs, reward, term, tout, info = task.step(torch.zeros(3, 24))
    assert term.tolist() == [False, True, False] and reward[1] == 0 and int(task.nan_resets) == 1
    assert torch.isfinite(obs).all()


def test_vecenv_shapes_and_time_outs():
    env = MyoArmVecEnv(make_task(n=3))
    td = env.get_observations()
    assert set(td.keys()) == {"policy"} and td["policy"].shape == (3, 162)
    obs, rew, dones, extras = env.step(torch.zeros(3, 24))
    assert obs["policy"].shape == (3, 162) and rew.shape == (3,) and dones.shape == (3,)
    assert extras["time_outs"].shape == (3,) and extras["time_outs"].dtype == torch.bool
    assert env.num_actions == 24 and env.max_episode_length == 1000
    assert env.rmse_per_joint().shape == (4,) and (env.rmse_per_joint() > 0).all()


def test_rsi_noise_starts_off_the_reference_inside_the_range():
    from atp_warp.config import BadInput
    from atp_warp.sim import myoarm

    info = myoarm.info()
    task = make_task(n=16, rsi_noise_rad=0.2, terminate_err_rad=0.5)
    g = task.motions.start[task.clip] + task.frame
    q_h = task.backend.qpos[:, task.ind].float()
    off = (q_h - task.motions.q_h[g]).abs()
    assert off.max() <= 0.2 + 1e-5 and off.max() > 0.1  # off the reference by up to the bound
    lo, hi = torch.as_tensor(info.range_h[:, 0]).float(), torch.as_tensor(info.range_h[:, 1]).float()
    assert ((q_h >= lo - 1e-5) & (q_h <= hi + 1e-5)).all()
    torch.testing.assert_close(task.backend.qpos.float(), q_h @ torch.as_tensor(info.G).float().T, atol=1e-5, rtol=0)
    assert make_task(n=2).backend.qpos.abs().sum() > 0 and task.cfg.without_resets().rsi_noise_rad == 0.0
    with pytest.raises(BadInput, match="rsi_noise_rad"):
        make_task(n=2, rsi_noise_rad=0.6, terminate_err_rad=0.5)


@pytest.mark.parametrize("weight, expect_long", [("uniform", 0.5), ("duration", (900 - 2) / (900 - 2 + 100 - 2))])
def test_rsi_clip_choice_uniform_or_by_duration(weight, expect_long):
    task = make_task(n=2, clips=[elbow_clip(seconds=1.0), elbow_clip(seconds=9.0)], rsi_clip_weight=weight)
    clips = task.sample_clips(20000)
    assert set(clips.tolist()) == {0, 1}
    assert float((clips == 1).float().mean()) == pytest.approx(expect_long, abs=0.01)


def test_bad_task_overrides_are_bad_input():
    from atp_warp.config import BadInput

    for over in ({"rsi_clip_weight": "often"}, {"energy_norm": "l1"}, {"no_such": 1}, {"lambda_a": "x"}):
        with pytest.raises(BadInput):
            TaskConfig.from_yaml(**over)
    assert TaskConfig.from_yaml(energy_norm="l2").energy_norm == "l2"
