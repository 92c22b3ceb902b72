"""rsl-rl 5.5 ``VecEnv`` over the imitation task: TensorDict observations (group ``policy``, used by both the
actor and the critic through ``obs_groups``), ``extras["time_outs"]`` for bootstrapping, and per-iteration
tracking statistics (RMSE per independent coordinate over every sample of the rollout)."""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from atp_warp.sim import myoarm
from atp_warp.tasks.imitation import ImitationTask


class MyoArmVecEnv(VecEnv):
    def __init__(self, task: ImitationTask):
        self.task = task
        self.num_envs = task.N
        self.num_actions = myoarm.NU
        self.max_episode_length = task.max_episode_length
        self.device = task.device
        self.cfg = {"task": vars(task.cfg).copy(), "clips": list(task.motions.names)}
        self._obs = task.observations()
        self.reset_stats()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.task.episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.task.episode_length[:] = value

    def _td(self, obs: torch.Tensor) -> TensorDict:
        return TensorDict({"policy": obs}, batch_size=[self.num_envs], device=self.device)

    def get_observations(self) -> TensorDict:
        return self._td(self._obs)

    def step(self, actions: torch.Tensor):
        obs, reward, terminated, time_out, info = self.task.step(actions)
        self._obs = obs
        extras = {"time_outs": time_out,  # log: tensors that exist anyway (no extra launches per step)
                  "log": {"/reward/sigma_p": self.task.sigma_p, "/reward/sigma_v": self.task.sigma_v}}
        return self._td(obs), reward, terminated | time_out, extras

    # ------------------------------------------------------------------------------------------ statistics
    def reset_stats(self) -> None:
        self.task.stats.zero_()

    @property
    def terminations(self) -> torch.Tensor:
        """Terminations since the last :meth:`reset_stats`."""
        return self.task.stats[5]

    def rmse_per_joint(self) -> torch.Tensor:
        """RMSE [4] in rad of q_h over all samples of finite worlds since the last :meth:`reset_stats` (the task's
        statistics, accumulated in its step)."""
        return (self.task.stats[:4] / self.task.stats[4].clamp(min=1)).sqrt()
