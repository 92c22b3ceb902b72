"""The muscle controller's imitation MDP (paper: eqn:RLstate, the reward after it, table:rl_params).

State (eqn:RLstate), per world, in this order (162 numbers):
    p [15], ṗ [15]            MyoArm-24 pose and joint velocities
    p_r [15], ṗ_r [15]        reference pose of the *next* control instant (the target the action is graded on)
    e_p = p − p_r, e_ṗ = ṗ − ṗ_r [15 each]
    l [24], l̇ [24], f [24]    muscle tendon length, velocity, force (force / peak isometric force F_max)
Fixed scales from ``configs/task.yaml`` (``obs_scale``) bring them to O(1); rsl-rl's empirical normaliser runs on top.

Action: 24 muscle excitations in [0, 1]. The Gaussian policy's sample x is squashed by
``a = clip(offset + scale·x, 0, 1)`` with offset = scale = 0.5 (``configs/task.yaml``): x ∈ [−1, 1] spans the
excitation range, x = 0 (the untrained mean) is half excitation, an exact zero (relaxed muscle) and an exact one
are reachable, the PPO log-probability stays that of x, and MuJoCo's muscle activation dynamics
(τ_act 10 ms, τ_deact 40 ms) smooth the clipped signal.

Reward (paper): r = r_track + r_energy,
    r_track  = exp(−mean(e_p²)/σ_p) + exp(−mean(e_ṗ²)/σ_ṗ)
    r_energy = −λ_a ‖a‖          (‖a‖ as rms = ‖a‖₂/√24 by default, or l2; ``reward.energy_norm``)
with the adaptive weights, updated once per control step after the reward is computed:
    ē ← (1−α) ē + α · mean(e²),   σ ← min(σ, ē).
ē and σ are *global* (one pair for all worlds): mean(e²) is averaged over the finite worlds of the batch. The
paper's σ is a curriculum on the reward scale; keeping it global gives every sample of one PPO batch the same
reward function (per-world σ would reward the same error differently depending on a world's history and reset
time, which PPO's shared value function cannot see), and the batch mean is the natural estimate of the paper's
single-environment running average.

Episodes start by reference-state initialisation at a uniformly random phase of a uniformly random clip; they
end by early termination (max |q_h − q_h,ref| > ``terminate_err_rad``, not bootstrapped), by time-out at the
clip's end or after ``max_episode_s`` (flagged in ``extras["time_outs"]`` for bootstrapping), or when a world
produces NaN/Inf (reset, counted in ``nan_resets``, reward 0, treated as terminated).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from atp_warp.config import BadInput, load_config, yaml_choice
from atp_warp.sim import myoarm


RSI_CLIP_WEIGHTS = ("uniform", "duration")
ENERGY_NORMS = ("rms", "l2")
CHOICES = {"rsi_clip_weight": RSI_CLIP_WEIGHTS, "energy_norm": ENERGY_NORMS}  # TaskConfig's string fields


def energy_divisor(energy_norm: str, n: int) -> float:
    """‖a‖ = ‖a‖₂ / this: √n for ``rms``, 1 for ``l2`` (``reward.energy_norm``)."""
    if energy_norm not in ENERGY_NORMS:
        raise ValueError(f"energy_norm {energy_norm!r}: expected rms or l2")
    return math.sqrt(n) if energy_norm == "rms" else 1.0


@dataclasses.dataclass
class TaskConfig:
    control_dt: float = 0.01
    physics_dt: float = 0.002
    max_episode_s: float = 10.0
    terminate_err_rad: float = 0.5
    sigma_p0: float = 0.3
    sigma_v0: float = 30.0
    sigma_p_min: float = 0.0  # floor on σ_p (0: the paper's σ ← min(σ, ē) without a floor)
    sigma_v_min: float = 0.0  # floor on σ_ṗ
    lambda_a: float = 1.5
    alpha_p: float = 0.001
    alpha_v: float = 0.001
    energy_norm: str = "rms"
    action_offset: float = 0.0  # a = clip(action_offset + action_scale * x, 0, 1)
    action_scale: float = 1.0
    rsi_noise_rad: float = 0.0  # reference-state initialisation off the reference: q_h,0 = q_h,ref + U(±this)
    rsi_clip_weight: str = "uniform"  # RSI clip choice: uniform over clips (the paper) or by duration (frames)
    scale_qvel: float = 0.1
    scale_ten_length: float = 5.0
    scale_ten_velocity: float = 2.0
    scale_force: float = 1.0

    @property
    def nsubsteps(self) -> int:
        n = round(self.control_dt / self.physics_dt)
        if n < 1 or abs(n * self.physics_dt - self.control_dt) > 1e-9:
            raise ValueError(f"control_dt {self.control_dt} is not a multiple of physics_dt {self.physics_dt}")
        return n

    def without_resets(self) -> "TaskConfig":
        """The same task for evaluation: no early termination, no time-out (a clip is tracked to its end), starts
        on the reference."""
        return dataclasses.replace(self, terminate_err_rad=math.inf, max_episode_s=math.inf, rsi_noise_rad=0.0)

    @classmethod
    def from_yaml(cls, name: str = "task", **overrides) -> "TaskConfig":
        c = load_config(name)
        r, s = c.get("reward", {}), c.get("obs_scale", {})
        cfg = cls(
            control_dt=c["control_dt"], physics_dt=c["physics_dt"], max_episode_s=c["max_episode_s"],
            terminate_err_rad=c["terminate_err_rad"], rsi_noise_rad=c.get("rsi_noise_rad", 0.0),
            rsi_clip_weight=yaml_choice(c, "rsi_clip_weight", RSI_CLIP_WEIGHTS, "configs/task.yaml", "uniform"),
            sigma_p0=r["sigma_p0"], sigma_v0=r["sigma_v0"],
            sigma_p_min=r.get("sigma_p_min", 0.0), sigma_v_min=r.get("sigma_v_min", 0.0),
            lambda_a=r["lambda_a"], alpha_p=r["alpha_p"], alpha_v=r["alpha_v"],
            energy_norm=yaml_choice(r, "energy_norm", ENERGY_NORMS, "configs/task.yaml", prefix="reward."),
            scale_qvel=s["qvel"], scale_ten_length=s["ten_length"], scale_ten_velocity=s["ten_velocity"],
            scale_force=s["force"], action_offset=c.get("action", {}).get("offset", 0.0),
            action_scale=c.get("action", {}).get("scale", 1.0),
        )
        fields = {f.name: f.type for f in dataclasses.fields(cls)}
        for key, value in overrides.items():
            if key not in fields:
                raise BadInput(f"--task-set {key}: no such task field (one of {', '.join(fields)})")
            if fields[key] == "float" and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise BadInput(f"--task-set {key}={value!r}: expected a number")
            if key in CHOICES:
                yaml_choice(overrides, key, CHOICES[key], "--task-set")
        return dataclasses.replace(cfg, **overrides)


OBS_DIM = 6 * myoarm.NQ + 3 * myoarm.NU  # 162
RSI_DRAWS = 6  # uniforms per world and control step for a reset: clip, phase, 4 × start noise
RSI_BLOCK = 64  # control steps of uniforms drawn at once (one generator call per block, on every path)


class MotionBuffer:
    """All clips resampled to the control rate and concatenated on the task's device.

    ``q_h`` [F, 4] and ``qd_h`` [F, 4] hold the frames, ``p_r``/``pd_r`` [F, 15] their expansion G q_h
    (``Clip.reference``); clip c occupies frames ``start[c] : start[c] + length[c]``.
    """

    def __init__(self, clips, control_dt: float, device):
        qs, qds, prs, pdrs, starts, lengths, self.names = [], [], [], [], [], [], []
        offset = 0
        for clip in clips:
            c = clip.resample(1.0 / control_dt)
            if c.num_frames < 3:
                raise BadInput(f"clip {c.name or '?'}: shorter than 3 control steps of {control_dt:g} s")
            p_r, pd_r = c.reference()
            qs.append(c.qpos), qds.append(c.qvel), prs.append(p_r), pdrs.append(pd_r)
            starts.append(offset), lengths.append(c.num_frames), self.names.append(c.name)
            offset += c.num_frames
        t = lambda a: torch.as_tensor(np.concatenate(a), dtype=torch.float32, device=device)  # noqa: E731
        self.q_h, self.qd_h, self.p_r, self.pd_r = t(qs), t(qds), t(prs), t(pdrs)
        self.start = torch.as_tensor(starts, device=device)
        self.length = torch.as_tensor(lengths, device=device)
        self.num_clips = len(starts)
        self.seconds = float(sum(lengths) * control_dt)


def fill_observation(out, c: TaskConfig, p, pd, p_r, pd_r, ten_l, ten_v, force_rel) -> None:
    """Write the state of eqn:RLstate into ``out`` [N, 162] (numpy or torch: one layout for every path)."""
    n = myoarm.NQ
    out[:, 0:n] = p
    out[:, n : 2 * n] = pd * c.scale_qvel
    out[:, 2 * n : 3 * n] = p_r
    out[:, 3 * n : 4 * n] = pd_r * c.scale_qvel
    out[:, 4 * n : 5 * n] = p - p_r
    out[:, 5 * n : 6 * n] = (pd - pd_r) * c.scale_qvel
    k = 6 * n
    out[:, k : k + myoarm.NU] = ten_l * c.scale_ten_length
    out[:, k + myoarm.NU : k + 2 * myoarm.NU] = ten_v * c.scale_ten_velocity
    out[:, k + 2 * myoarm.NU : k + 3 * myoarm.NU] = force_rel * c.scale_force


def imitation_reward(mse_p, mse_v, a, sigma_p, sigma_v, lambda_a: float, energy_norm: str = "rms"):
    """r = exp(−mean(e_p²)/σ_p) + exp(−mean(e_ṗ²)/σ_ṗ) − λ_a ‖a‖  (paper, after eqn:RLstate); returns (r, ‖a‖)."""
    a_norm = a.norm(dim=1) / energy_divisor(energy_norm, a.shape[1])
    return torch.exp(-mse_p / sigma_p) + torch.exp(-mse_v / sigma_v) - lambda_a * a_norm, a_norm


class ImitationTask:
    """Batched imitation task over a MyoArm-24 backend (``BatchedBackend`` or ``SingleBackend``).

    ``step(actions)`` returns ``(obs [N,162], reward [N], terminated [N], time_out [N], info)``; done worlds are
    already reset (their obs is the first observation of the new episode).
    """

    def __init__(self, backend, clips, cfg: TaskConfig, seed: int = 0, rsi: bool = True):
        self.backend, self.cfg = backend, cfg
        self.N = backend.nworld
        self.device = backend.qpos.device
        self.motions = MotionBuffer(clips, cfg.control_dt, self.device)
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.rsi = rsi
        if cfg.rsi_noise_rad < 0.0 or (cfg.rsi_noise_rad > 0.0 and cfg.rsi_noise_rad >= cfg.terminate_err_rad):
            raise BadInput(f"task: rsi_noise_rad {cfg.rsi_noise_rad} must lie in [0, terminate_err_rad = "
                           f"{cfg.terminate_err_rad}) (a start beyond the bound terminates at once)")
        info = myoarm.info()
        dev = self.device
        self.ind = torch.as_tensor(info.independent_idx, device=dev)
        self.G = torch.as_tensor(info.G, dtype=torch.float32, device=dev)
        self.range_h = torch.as_tensor(info.range_h, dtype=torch.float32, device=dev)
        self.mus_ten = torch.as_tensor(info.muscle_tendon_idx, device=dev)
        self.f_max = torch.as_tensor(backend.mjm.actuator_gainprm[:, 2], dtype=torch.float32, device=dev)
        m = self.motions
        self.max_episode_length = (int(round(cfg.max_episode_s / cfg.control_dt)) if math.isfinite(cfg.max_episode_s)
                                   else torch.iinfo(torch.int64).max)
        self.clip = torch.zeros(self.N, dtype=torch.long, device=dev)
        self.frame = torch.zeros(self.N, dtype=torch.long, device=dev)  # frame of the current state in its clip
        self.episode_length = torch.zeros(self.N, dtype=torch.long, device=dev)
        # adaptive reward weights (global)
        scalar = lambda x: torch.tensor(float(x), device=dev)  # noqa: E731
        self.sigma_p, self.sigma_v = scalar(cfg.sigma_p0), scalar(cfg.sigma_v0)
        self.ebar_p, self.ebar_v = scalar(cfg.sigma_p0), scalar(cfg.sigma_v0)
        self._nan = torch.zeros(1, dtype=torch.int32, device=dev)  # NaN/Inf worlds reset so far (nan_resets)
        weights = (m.length - 2) if cfg.rsi_clip_weight == "duration" else torch.ones_like(m.length)
        self._cdf = torch.cumsum(weights, 0).float()  # cumulative RSI clip weights (sample_clips)
        self._u_buf, self._u_next = torch.empty(0, self.N, RSI_DRAWS, device=dev), 0
        self.stats = torch.zeros(6, device=dev)  # since reset_stats: Σ|e_h|² [4] and count over finite worlds,
        # terminations (read by the VecEnv; on mujoco-warp accumulated by the evaluation kernel)
        self._wp_fixed = None  # on the mujoco-warp backend: the fixed inputs of the Warp kernels (imitation_warp)
        if getattr(backend, "warp_views", None) is not None:
            import warp as wp

            from atp_warp.tasks import imitation_warp

            self._wp, self._kernels = wp, imitation_warp
            self._wp_keep = {"p_r": m.p_r, "pd_r": m.pd_r, "q_h": m.q_h, "start": m.start.long(),
                             "length": m.length.long(), "mus_ten": self.mus_ten.long(), "f_max": self.f_max,
                             "ind": self.ind.long(), "cdf": self._cdf, "G": self.G.contiguous(),
                             "range_h": self.range_h.contiguous()}  # the tensors behind the views
            self._wp_fixed = {k: wp.from_torch(t) for k, t in self._wp_keep.items()}
            # the task's persistent state, wrapped once (every writer updates these tensors in place)
            self._wp_state = {k: wp.from_torch(getattr(self, k)) for k in ("clip", "frame", "episode_length", "stats")}
            self._wp_state.update({k: wp.from_torch(getattr(self, k).view(1))
                                   for k in ("sigma_p", "sigma_v", "ebar_p", "ebar_v")})
            self._sigma_sums = wp.zeros(3, dtype=wp.float32, device=backend.device)  # Σ mse_p, Σ mse_v, count
            self._nan_count = wp.zeros(1, dtype=wp.int32, device=backend.device)
            self._nan = wp.to_torch(self._nan_count)  # counted by the evaluation kernel
            self._wp_refs = imitation_warp.MotionRefs()
            for k in ("p_r", "pd_r", "q_h", "start", "length"):
                setattr(self._wp_refs, k, self._wp_fixed[k])
        self.reset_worlds(torch.ones(self.N, dtype=torch.bool, device=dev))

    @property
    def nan_resets(self) -> int:
        """Worlds reset because their physics produced NaN/Inf, since construction (reads the device: a sync)."""
        return int(self._nan.sum())

    # ----------------------------------------------------------------------------------------------- reset
    def _uniforms(self) -> torch.Tensor:
        """This control step's RSI uniforms [N, RSI_DRAWS] (clip, phase, 4 × noise), drawn ``RSI_BLOCK`` steps at
        a time from the task's generator. Every path takes one slab per step, reset or not, so a seed gives the
        same starts on mujoco C and on mujoco-warp (on one device)."""
        if self._u_next >= self._u_buf.shape[0]:
            self._u_buf = torch.rand(RSI_BLOCK, self.N, RSI_DRAWS, generator=self.gen, device=self.device)
            self._u_next = 0
        self._u_next += 1
        return self._u_buf[self._u_next - 1]

    def reset_worlds(self, mask: torch.Tensor, clip: torch.Tensor | None = None, frame: torch.Tensor | None = None,
                     u: torch.Tensor | None = None):
        """Reference-state initialisation of the worlds in ``mask`` [N] (random clip and phase unless given [N]),
        from the uniforms ``u`` [N, RSI_DRAWS] (default: the next slab, :meth:`_uniforms`).

        Works on full [N] tensors with ``torch.where``, without a host sync on a GPU; on the CPU a step without
        resets returns at once. The control step's reset on the mujoco-warp backend is :meth:`reset_done`'s
        one kernel instead (its twin, equal: tests/test_myoarm.py)."""
        u = self._uniforms() if u is None else u
        if mask.device.type == "cpu" and not bool(mask.any()):
            return
        m, N, dev = self.motions, self.N, self.device
        if clip is None:
            clip = self.sample_clips(N, u[:, 0])
        if frame is None:
            if self.rsi:
                frame = (u[:, 1] * (m.length[clip] - 2).float()).long()
            else:
                frame = torch.zeros(N, dtype=torch.long, device=dev)
        self.clip.copy_(torch.where(mask, clip, self.clip))  # in place: the Warp kernels hold views of these
        self.frame.copy_(torch.where(mask, frame, self.frame))
        self.episode_length.masked_fill_(mask, 0)
        g = m.start[self.clip] + self.frame
        qpos = m.p_r[g]
        if self.cfg.rsi_noise_rad > 0:  # start off the reference (inside q_h's range), so recovery is learned
            noise = self.cfg.rsi_noise_rad * (2.0 * u[:, 2:6] - 1.0)
            q_h = (m.q_h[g] + noise).clamp(self.range_h[:, 0], self.range_h[:, 1])
            qpos = q_h @ self.G.T
        self.backend.reset(mask, qpos=qpos, qvel=m.pd_r[g])  # act: relaxed (zeros)

    def reset_done(self, done: torch.Tensor | None = None) -> None:
        """The reset after a control step on the mujoco-warp backend: :func:`~atp_warp.tasks.imitation_warp.
        rsi_kernel` stages the starts of the worlds in the backend's reset mask (``done`` [N], or as the
        evaluation kernel left it) from this step's uniforms, then the backend's captured reset runs: two
        launches instead of ~25 torch ops per step. On the other backends: :meth:`reset_worlds` (``done``
        required)."""
        if self._wp_fixed is None:
            if done is None:
                raise ValueError("reset_done: the mask is required on a mujoco C backend")
            return self.reset_worlds(done)
        wp, b, c, f, ws, wt = self._wp, self.backend, self.cfg, self._wp_fixed, self._wp_state, self._wp.from_torch
        st = b.staging
        if done is not None:
            wp.to_torch(st["mask"]).copy_(done)
        wp.launch(self._kernels.rsi_kernel, dim=self.N, device=b.device,
                  inputs=[st["mask"], wt(self._uniforms()), self._wp_refs, f["cdf"], f["G"], f["range_h"],
                          c.rsi_noise_rad, int(self.rsi)],
                  outputs=[ws["clip"], ws["frame"], ws["episode_length"], st["qpos"], st["qvel"], st["act"]])
        b.reset_staged()

    def sample_clips(self, n: int, u: torch.Tensor | None = None) -> torch.Tensor:
        """[n] clip indices for RSI from uniforms ``u`` [n] (default: fresh draws) by the cumulative weights:
        uniform over clips (the paper), or by duration (``rsi_clip_weight: duration``: every frame equally
        likely, so a 4-min clip gets its share of the library's poses)."""
        u = torch.rand(n, generator=self.gen, device=self.device) if u is None else u
        i = torch.searchsorted(self._cdf, u * self._cdf[-1], right=True)
        return i.clamp(max=self.motions.num_clips - 1)

    # ----------------------------------------------------------------------------------------------- step
    def _target_index(self) -> torch.Tensor:
        """Global motion-buffer index of the next control instant's reference (clamped at the clip end)."""
        m = self.motions
        nxt = torch.minimum(self.frame + 1, m.length[self.clip] - 1)
        return m.start[self.clip] + nxt

    def observations(self) -> torch.Tensor:
        """The state of eqn:RLstate [N, 162] (a new tensor); on the mujoco-warp backend one Warp kernel
        (:func:`observation_kernel`), else :func:`fill_observation` on torch."""
        obs = torch.empty(self.N, OBS_DIM, device=self.device)
        if self._wp_fixed is None:
            return self._observations_torch(obs)
        wp = self._wp
        b, c, v, f, ws = self.backend, self.cfg, self.backend.warp_views, self._wp_fixed, self._wp_state
        wp.launch(self._kernels.observation_kernel, dim=self.N, device=b.device,
                  inputs=[v["qpos"], v["qvel"], v["ten_length"], v["ten_velocity"], v["actuator_force"],
                          self._wp_refs, ws["clip"], ws["frame"], f["mus_ten"],
                          f["f_max"], c.scale_qvel, c.scale_ten_length, c.scale_ten_velocity, c.scale_force],
                  outputs=[wp.from_torch(obs)])
        return obs

    def _observations_torch(self, obs: torch.Tensor) -> torch.Tensor:
        b, m = self.backend, self.motions
        g = self._target_index()
        fill_observation(obs, self.cfg, b.qpos, b.qvel, m.p_r[g], m.pd_r[g], b.ten_length[:, self.mus_ten],
                         b.ten_velocity[:, self.mus_ten], b.actuator_force / self.f_max)
        return torch.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)

    def step(self, actions: torch.Tensor):
        c, b = self.cfg, self.backend
        if self._wp_fixed is None:
            a = (c.action_offset + c.action_scale * actions.to(self.device)).clamp(0.0, 1.0)
            b.step(a)
            self.frame += 1
            self.episode_length += 1
        else:  # the same in one kernel, straight into the backend's ctrl
            ws = self._wp_state
            self._wp.launch(self._kernels.pre_step_kernel, dim=self.N, device=b.device,
                            inputs=[self._wp.from_torch(actions.detach().to(self.device, torch.float32).contiguous()),
                                    c.action_offset, c.action_scale],
                            outputs=[b.warp_views["ctrl"], ws["frame"], ws["episode_length"]])
            b.step()
            a = b.ctrl
        ev = self._evaluate(a)
        mse_p, mse_v, nan, reward, a_norm, sq_err_h, terminated, time_out = ev
        info = {"sq_err_h": sq_err_h, "valid": ~nan, "nan": nan, "a_norm": a_norm}
        if self._wp_fixed is None:
            self._adapt_sigma(mse_p, mse_v, ~nan)
            self._nan += nan.sum()
            valid = info["valid"].float()
            self.stats[:4] += (sq_err_h * valid[:, None]).sum(0)
            self.stats[4] += valid.sum()
            self.stats[5] += terminated.float().sum()
            self.reset_worlds(terminated | time_out)
        else:  # the evaluation kernel counted the NaN worlds and the statistics, left terminated | time_out in the
            # reset mask
            self._adapt_sigma_warp()
            self.reset_done()
        return self.observations(), reward, terminated, time_out, info

    def _evaluate(self, a: torch.Tensor) -> tuple:
        """After the physics of a control step: (mse_p, mse_v, nan, reward, ‖a‖, |e_h|², terminated, time_out) per
        world; on the mujoco-warp backend one Warp kernel (:func:`evaluation_kernel`), else torch."""
        if self._wp_fixed is None:
            return self._evaluate_torch(a)
        wp = self._wp
        b, c, v, f, ws = self.backend, self.cfg, self.backend.warp_views, self._wp_fixed, self._wp_state
        wt = wp.from_torch
        N, dev = self.N, self.device
        f32 = lambda: torch.empty(N, device=dev)  # noqa: E731
        flag = lambda: torch.empty(N, dtype=torch.bool, device=dev)  # noqa: E731
        out = (f32(), f32(), flag(), f32(), f32(), torch.empty(N, 4, device=dev), flag(), flag())
        self._sigma_sums.zero_()
        wp.launch(self._kernels.evaluation_kernel, dim=N, device=b.device,
                  inputs=[v["qpos"], v["qvel"], v["act"], wt(a.detach().float().contiguous()), self._wp_refs,
                          ws["clip"], ws["frame"], ws["episode_length"],
                          f["ind"], ws["sigma_p"], ws["sigma_v"], c.lambda_a,
                          energy_divisor(c.energy_norm, a.shape[1]), c.terminate_err_rad, self.max_episode_length],
                  outputs=[*(wt(x) for x in out), b.staging["mask"], self._sigma_sums, self._nan_count,
                           ws["stats"]])
        return out

    def _adapt_sigma_warp(self) -> None:
        """:meth:`_adapt_sigma` on the mujoco-warp backend: one thread over the sums of the evaluation kernel, the
        σ and ē tensors updated in place (one launch instead of ~25 small torch ops per control step)."""
        c, ws = self.cfg, self._wp_state
        self._wp.launch(self._kernels.adapt_sigma_kernel, dim=1, device=self.backend.device,
                        inputs=[self._sigma_sums, c.alpha_p, c.alpha_v, c.sigma_p_min, c.sigma_v_min],
                        outputs=[ws[k] for k in ("ebar_p", "ebar_v", "sigma_p", "sigma_v")])

    def _evaluate_torch(self, a: torch.Tensor) -> tuple:
        c, m, b = self.cfg, self.motions, self.backend
        g = m.start[self.clip] + self.frame
        p, pd = b.qpos.float(), b.qvel.float()
        e_p, e_v = p - m.p_r[g], pd - m.pd_r[g]
        mse_p, mse_v = (e_p**2).mean(1), (e_v**2).mean(1)
        nan = ~(torch.isfinite(p).all(1) & torch.isfinite(pd).all(1) & torch.isfinite(b.act).all(1))
        reward, a_norm = imitation_reward(mse_p, mse_v, a, self.sigma_p, self.sigma_v, c.lambda_a, c.energy_norm)
        reward = torch.where(nan, torch.zeros_like(reward), reward)
        err_h = (p[:, self.ind] - m.q_h[g]).abs()
        err_h = torch.where(nan[:, None], torch.zeros_like(err_h), err_h)
        terminated = nan | (err_h.max(1).values > c.terminate_err_rad)
        time_out = ~terminated & ((self.frame >= m.length[self.clip] - 1) | (self.episode_length >= self.max_episode_length))
        return mse_p, mse_v, nan, reward, a_norm, err_h**2, terminated, time_out

    def _adapt_sigma(self, mse_p: torch.Tensor, mse_v: torch.Tensor, valid: torch.Tensor) -> None:
        """ē ← (1−α)ē + α·mean(e²) with the batch mean over finite worlds; σ ← max(σ_min, min(σ, ē)) (no host
        sync; σ_min = 0 is the paper's rule)."""
        c, v = self.cfg, valid.float()
        n = v.sum()
        has = n > 0
        mp = torch.where(has, (torch.where(valid, mse_p, 0.0) * v).sum() / n.clamp(min=1), self.ebar_p)
        mv = torch.where(has, (torch.where(valid, mse_v, 0.0) * v).sum() / n.clamp(min=1), self.ebar_v)
        self.ebar_p.copy_((1 - c.alpha_p) * self.ebar_p + c.alpha_p * mp)  # in place, as on the Warp path
        self.ebar_v.copy_((1 - c.alpha_v) * self.ebar_v + c.alpha_v * mv)
        self.sigma_p.copy_(torch.minimum(self.sigma_p, self.ebar_p).clamp(min=c.sigma_p_min))
        self.sigma_v.copy_(torch.minimum(self.sigma_v, self.ebar_v).clamp(min=c.sigma_v_min))
