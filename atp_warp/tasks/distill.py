"""DAgger (Ross et al. 2011): the muscle-controller policy learns from computed muscle control
(:mod:`atp_warp.tasks.cmc`) on the CPU, where PPO's millions of samples are out of reach.

Round 0 rolls CMC itself out; round r ≥ 1 rolls out the student of round r − 1 (a share ``expert_share`` of the
episodes still CMC's); every visited state is labelled with CMC's excitation u* at that state. Episodes start as
training's do with ``rsi_clip_weight: duration`` (a clip picked by duration, a uniform frame, q_h,ref +
U(±``rsi_noise_rad``), the reference's velocity, zero activation), run ``horizon_s`` seconds on mujoco C (``TorqueReference``'s single core: the
observation ``play.py`` builds) and end early where an error passes ``terminate_rad`` (larger than training's
``terminate_err_rad``, so that the labels cover coming back from a lost clip). With ``action_noise`` σ > 0 the
executed excitations (student's and CMC's) get N(0, σ²) added, clipped to [0, 1], while the labels stay CMC's
clean u* (DART, Laskey et al. 2017): the states visited include the drift of a perturbed policy, and the labels
say how to come back from it. With ``support_share`` > 0 that share of the episodes (its own random stream) has an
external joint torque β·τ_grav(q_h) on the arm, β ~ U(``support_lo``, ``support_hi``) per episode (β > 0 carries
part of the weight, as the EMG study's support does; β < 0 adds load), put on through the cuffs' force map
(:class:`~atp_warp.studies.wearer.JointForceMap`) and held over each control period; CMC does not see it (its
inverse dynamics has no applied force), so its labels stay a function of the state and say how a feedback
controller settles under a load it cannot measure. With ``ref_vel_noise`` σ_v > 0 the student's observation of the
reference velocity q̇_ref gets N(0, σ_v²) per step and coordinate (its own stream), as the ATP pipeline's
``TorqueReference.update`` feeds it a 200-Hz difference of the measured pose (std 0.02–0.15 rad/s in the EMG
study's holds), while CMC labels with the clean reference: the student learns E[u* | noisy observation], a lower gain
on that noise.
After each round the student, an rsl-rl ``MLPModel`` of configs/ppo.yaml's actor shape, is fitted to every label
so far: minimise mean (ū(obs) − u*)², ū the excitation its exported deterministic output gives (the
:class:`~atp_warp.tasks.policy_io.MeanActivation` head of a fixed σ = ``std``). Its observation normaliser holds
round 0's statistics. The export (``policy.pt``, ``policy.onnx``) is what ``play.py --checkpoint`` and ``train.py
--init-policy`` take; ``history.json`` holds every round's numbers;
both are written after every round (``finished`` true after the last), so a run stopped early keeps its last round
(the policy first: a stop between the two writes leaves the history one round behind the policy).

    python -m atp_warp.tasks.distill --motions synthetic:train --out DIR     # student C, ~15 min on 2 cores
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from atp_warp.config import BadInput, atomic_write
from atp_warp.sim import myoarm
from atp_warp.tasks.imitation import OBS_DIM, TaskConfig
from atp_warp.tasks.playback import rollout


@dataclass
class DistillArgs:
    out: str
    motions: str = "synthetic:train"
    rounds: int = 6               # DAgger rounds (round 0: CMC's own rollouts); the defaults are student C of
    steps_per_round: int = 50_000  # docs/design.md ("Computed muscle control"), ~15 min on 2 cores
    horizon_s: float = 8.0        # episode length, s
    rsi_noise_rad: float = 0.2    # start offset per coordinate, rad
    expert_share: float = 0.2     # share of CMC-driven episodes in rounds ≥ 1
    terminate_rad: float = 2.0    # an episode ends where an error passes this (training's 0.5 rad kept the
    #                               student from ever seeing how to come back from a lost clip)
    omega: float = 20.0           # CMC error bandwidth, rad/s
    omega_per_coordinate: str = ""  # "w1,w2,w3,w4": one bandwidth per coordinate instead (overrides omega)
    invert_lag: int = 0           # CMC's step 3: 0 = static optimisation, smooth labels (1: the lag inverted)
    weight: str = "torque"        # CMC's residual: "torque" (N m) or "energy" (the coordinates' inertia metric)
    action_noise: float = 0.0     # σ of the Gaussian noise on the executed excitations (DART); labels stay clean
    support_share: float = 0.0    # share of episodes with an external β·τ_grav on the arm (module docstring)
    support_lo: float = -0.3      # β's range, U(lo, hi) per such episode
    support_hi: float = 1.0
    ref_vel_noise: float = 0.0    # σ_v of the noise on the observed reference velocity, rad/s (module docstring)
    smooth: float = 0.0           # σ_s of fit's smoothness term, in the normaliser's std (0: none)
    epochs: int = 15              # passes over the aggregated labels per round
    batch: int = 2048
    lr: float = 1e-3
    lr_decay: float = 1.0         # each round's fit: lr falls on a cosine from lr to lr · this (1: constant)
    metric_weight: float = 0.0    # κ of fit's term in CMC's residual metric (fit's docstring; 0: plain MSE only)
    std: float = 0.05             # σ of the exported MeanActivation head (and of PPO's start after --init-policy)
    workers: int = 2
    seed: int = 0
    device: str = "cpu"           # torch device of the fit (rollouts and labels stay on the CPU workers)


# ---------------------------------------------------------------------------------------------------------- rollouts
_W: dict = {}


def _worker_init(motions: str, omega, invert_lag: bool = False, weight: str = "torque",
                 record_metric: bool = True) -> None:
    """One rollout process's clips, simulation and CMC; ``record_metric``: keep CMC's metric at each label (only
    the fit's metric term uses it: 15 MB a 40 000-label round)."""
    torch.set_num_threads(1)
    from atp_warp.control.torque_ref import TorqueReference
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.studies.wearer import JointForceMap
    from atp_warp.tasks.cmc import CMC, CMCConfig, reference_acceleration
    from atp_warp.tasks.motions import resolve_motions

    cfg = TaskConfig.from_yaml()
    clips = [c.resample(1.0 / cfg.control_dt) for c in resolve_motions(motions)]
    tr = TorqueReference(None, cfg)  # its policy is each round's student (collect); round 0 has none
    _W.update(record_metric=record_metric, cfg=cfg, clips=clips, tr=tr, cmc=CMC(CMCConfig(omega=omega, invert_lag=invert_lag, weight=weight), cfg,
                                                             sim=tr.sim),
              qdd=[reference_acceleration(c, cfg.control_dt) for c in clips],
              weights=np.array([len(c.qpos) - 1 for c in clips], dtype=float),
              grav=MyoArmGravity(tr.sim.mjm), fmap=JointForceMap(tr.sim.mjm))


def _load_student(blob: bytes | None):
    from atp_warp.control.torque_ref import NumpyPolicy

    return None if blob is None else NumpyPolicy(torch.jit.load(io.BytesIO(blob)))


def support_force(d, beta: float) -> np.ndarray:
    """The joint forces [15] of an external β·τ_grav(q_h) on the arm at the state in ``d`` (a worker's map)."""
    q_h = d.qpos[myoarm.info().independent_idx]
    return _W["fmap"](d, beta * _W["grav"].torque_h(q_h))


def episode(tr, cmc, by_student: bool, q, qd, qdd, k0: int, q0, n: int, terminate: float,
            action_noise: float = 0.0, rng: np.random.Generator | None = None, support: float = 0.0,
            ref_vel_noise: float = 0.0, ref_rng: np.random.Generator | None = None, record_metric: bool = True):
    """One episode from frame k0 at pose q0 (the reference's velocity, zero activation), at most n control steps:
    (obs [m, 162], u* [m, 24], q_h − q_ref [m, 4], terminated, CMC's residual metric B at each label [m, 4, 24],
    or None without ``record_metric``).
    Driven by ``tr``'s policy through ``TorqueReference.control_step`` (``play.py``'s path) when ``by_student``, else by CMC's own excitations;
    every state is labelled with CMC's u* before the step (``cmc`` drives ``tr``'s simulation). ``action_noise``
    σ > 0: the executed excitations get N(0, σ²) from ``rng`` added (clipped to [0, 1]), the labels do not.
    ``support`` β ≠ 0: β·τ_grav(q_h) on the arm (:func:`support_force`, recomputed each control period; needs
    :func:`_worker_init`'s maps). ``ref_vel_noise`` σ_v > 0: the observed q̇_ref gets N(0, σ_v²) from ``ref_rng``
    (CMC's label uses the clean one)."""
    m = min(n, len(q) - 1 - k0)
    obs, lab, err = np.empty((m, OBS_DIM), np.float32), np.empty((m, myoarm.NU), np.float32), np.empty((m, 4))
    met = np.empty((m, 4, myoarm.NU), np.float32) if record_metric else None

    def step(k: int):
        lab[k - k0] = u_star = cmc.excitation(q[k], qd[k], qdd[k])  # reads the state, steps nothing
        if record_metric:
            met[k - k0] = cmc.metric
        if support:
            tr.sim.mjd.qfrc_applied[:] = support_force(tr.sim.mjd, support)  # the reset clears it
        qd_obs = qd[k + 1] + ref_rng.normal(0.0, ref_vel_noise, 4) if ref_vel_noise else qd[k + 1]
        if by_student and not action_noise:
            tr.control_step(q[k + 1], qd_obs)
            return
        if by_student:
            u = tr.action(q[k + 1], qd_obs)  # the observation, the student's excitations
        else:
            tr.observation(q[k + 1], qd_obs)
            u = u_star
        if action_noise:
            u = np.clip(u + rng.normal(0.0, action_noise, u.shape), 0.0, 1.0)
        tr.sim.step(u[None])

    ended = []  # the step whose error passed ``terminate`` (the rollout stops after it)

    def record(i: int, k: int) -> bool:
        obs[i], err[i] = tr.obs[0], tr.q_h - q[k + 1]
        if np.abs(err[i]).max() > terminate:
            ended.append(i)
        return bool(ended)

    done = rollout(tr, q, qd, m, k0, q0, step=step, after=record)
    return obs[:done], lab[:done], err[:done], bool(ended), None if met is None else met[:done]


def collect(job: tuple) -> dict:
    """Labelled states of one worker: job = (seed, steps, student TorchScript bytes or None, expert share,
    horizon_s, rsi_noise_rad, terminate_rad, action_noise, (support_share, support_lo, support_hi), ref_vel_noise).
    Returns
    obs [n, 162], u* [n, 24], CMC's metric [n, 4, 24] (float32; None unless the worker records it) and the student
    episodes' numbers."""
    seed, steps, blob, expert_share, horizon_s, noise, terminate, action_noise, (s_share, s_lo, s_hi), ref_v = job
    cfg, clips, tr, cmc, qdds = _W["cfg"], _W["clips"], _W["tr"], _W["cmc"], _W["qdd"]
    student = _load_student(blob)
    if student is not None:
        tr.policy = student
    rng = np.random.default_rng(seed)
    noise_rng = np.random.default_rng([seed, 1])  # DART's own stream: σ > 0 leaves the starts as they are
    support_rng = np.random.default_rng([seed, 2])  # and the support's
    ref_rng = np.random.default_rng([seed, 3])  # and the reference velocity noise's
    lo, hi = myoarm.info().range_h[:, 0], myoarm.info().range_h[:, 1]
    horizon = max(1, int(round(horizon_s / cfg.control_dt)))
    obs, lab, met, n = [], [], [], 0
    ep_student, ep_terminated, sq_err, n_err = 0, 0, 0.0, 0
    p = _W["weights"] / _W["weights"].sum()
    while n < steps:
        ci = rng.choice(len(clips), p=p)
        q, qd, qdd = clips[ci].qpos, clips[ci].qvel, qdds[ci]
        k0 = int(rng.integers(0, len(q) - 1))
        q0 = np.clip(q[k0] + rng.uniform(-noise, noise, 4), lo, hi)
        by_student = student is not None and rng.random() >= expert_share
        beta = support_rng.uniform(s_lo, s_hi) if s_share and support_rng.random() < s_share else 0.0
        o, u, e, term, b = episode(tr, cmc, by_student, q, qd, qdd, k0, q0, min(horizon, steps - n), terminate,
                                action_noise, noise_rng, beta, ref_v, ref_rng, _W["record_metric"])
        obs.append(o)
        lab.append(u)
        met.append(b)
        n += len(o)
        if by_student:
            ep_student, ep_terminated = ep_student + 1, ep_terminated + term
            sq_err, n_err = sq_err + float((e**2).mean(1).sum()), n_err + len(e)
    return {"obs": np.concatenate(obs), "u": np.concatenate(lab),
            "metric": np.concatenate(met) if _W["record_metric"] else None,
            "student_episodes": ep_student, "student_terminated": ep_terminated, "student_sq_err": sq_err,
            "student_steps": n_err}


# ----------------------------------------------------------------------------------------------------------- student
def make_student(std: float):
    """An rsl-rl actor of configs/ppo.yaml's shape with a fixed action std ``std``."""
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    from atp_warp.tasks.training import ppo_config

    cfg = ppo_config()["actor"]
    cfg.pop("class_name")
    cfg["distribution_cfg"] = dict(cfg["distribution_cfg"], init_std=std, learn_std=False)
    actor = MLPModel(TensorDict({"policy": torch.zeros(1, OBS_DIM)}, batch_size=[1]), {"actor": ["policy"]},
                     "actor", myoarm.NU, **cfg)
    return actor


def student_excitation(actor, head, obs: torch.Tensor) -> torch.Tensor:
    """ū [N, 24]: the excitation of the exported deterministic output, clip(o + s·x') with x' = head(μ)."""
    mu = actor.distribution.deterministic_output(actor.mlp(actor.get_latent({"policy": obs})))
    return head.offset + head.scale * head(mu)


def fit(actor, head, obs: np.ndarray, u: np.ndarray, epochs: int, batch: int, lr: float, seed: int,
        smooth: float = 0.0, lr_decay: float = 1.0, metric: np.ndarray | None = None,
        metric_weight: float = 0.0, device: str = "cpu") -> list[float]:
    """Adam on mean (ū − u*)² over ``epochs`` shuffled passes; returns each pass's mean loss. The rate falls on a
    cosine from ``lr`` at the first minibatch to ``lr · lr_decay`` at the last (1: constant). ``metric`` [n, 4, 24]
    (CMC's residual metric B at each label, :meth:`CMC.allocate`) with κ = ``metric_weight`` > 0 adds
    κ · mean ‖B (ū − u*)‖² / s, s = mean ‖B‖_F² / 24: the residual torque (energy weight: the acceleration error in
    the coordinates' kinetic-energy metric) that a miss causes, scaled so that with κ = 1 an isotropic miss costs
    as much as the plain term summed over the 24 muscles (24× its per-muscle mean); the plain term keeps the
    muscles' redundant directions, which B does not see. B is per unit mean activation ā: with static
    optimisation (``invert_lag`` 0) that is the label's unit. ``smooth`` σ_s > 0
    adds mean (ū(o) − ū(o + ε))² with ε ~ N(0, (σ_s · the normaliser's std)²) per observation (the spatial
    smoothness term of CAPS, Mysore et al. 2021; the normaliser divides by std + its ε, so low-variance features get
    a little less than σ_s after normalisation): a lower gain on small observation changes. The losses returned
    include that term. ``device``: where the fit runs (actor and head move there and back to the CPU; the minibatch
    order and the smoothness noise are drawn on the CPU, so only the arithmetic differs between devices)."""
    if metric_weight and (metric is None or metric.shape != (len(obs), 4, u.shape[1])):
        raise ValueError(f"fit: metric_weight > 0 needs metric [{len(obs)}, 4, {u.shape[1]}]")
    dev = torch.device(device)
    actor.to(dev)
    head.to(dev)
    try:
        x, y = torch.from_numpy(obs).to(dev), torch.from_numpy(u).to(dev)
        B = torch.from_numpy(metric).to(dev) if metric_weight else None
        b_scale = metric_weight * 24.0 / float((B**2).sum((1, 2)).mean()) if metric_weight else 0.0
        scale = smooth * actor.obs_normalizer._std.detach().clone() if smooth else None
        noise = torch.Generator().manual_seed(seed + 1)  # its own stream: the minibatch order stays the same
        params = [p for p in actor.mlp.parameters()]
        opt = torch.optim.Adam(params, lr=lr)
        gen = torch.Generator().manual_seed(seed)
        steps = epochs * -(-len(x) // batch)  # minibatches in all; the rate is lr · lr_decay at the last one
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps - 1, 1), eta_min=lr * lr_decay)
        losses = []
        actor.train()
        for _ in range(epochs):
            perm, total = torch.randperm(len(x), generator=gen), torch.zeros((), dtype=torch.float64, device=dev)
            for i in range(0, len(x), batch):
                idx = perm[i : i + batch].to(dev)
                u_hat = student_excitation(actor, head, x[idx])
                miss = u_hat - y[idx]
                loss = (miss**2).mean()
                if metric_weight:
                    loss = loss + b_scale * (torch.einsum("nij,nj->ni", B[idx], miss) ** 2).sum(1).mean()
                if smooth:
                    eps = torch.randn(x[idx].shape, generator=noise).to(dev) * scale
                    loss = loss + ((student_excitation(actor, head, x[idx] + eps) - u_hat) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
                sched.step()
                total += loss.detach().double() * len(idx)  # on the device: no sync per minibatch
            losses.append(float(total) / len(x))
        return losses
    finally:  # back on the CPU, for the export and the rollouts, also after an error (e.g. out of GPU memory)
        actor.eval()
        actor.to("cpu")
        head.to("cpu")


def set_normaliser(actor, obs: np.ndarray) -> None:
    """The observation normaliser's statistics from ``obs`` (held fixed afterwards)."""
    norm = actor.obs_normalizer
    x = torch.from_numpy(obs).double()
    norm._mean.copy_(x.mean(0, keepdim=True).float())
    norm._var.copy_(x.var(0, unbiased=False, keepdim=True).float())
    norm._std.copy_(norm._var.sqrt())
    norm.count.fill_(len(x))


def jit_bytes(actor) -> bytes:
    from atp_warp.tasks.policy_io import deterministic_jit

    buf = io.BytesIO()
    torch.jit.save(deterministic_jit(actor), buf)
    return buf.getvalue()


# -------------------------------------------------------------------------------------------------------------- run
def distill(args: DistillArgs, log=print) -> dict:
    from concurrent.futures import ProcessPoolExecutor

    from atp_warp.tasks.policy_io import mean_activation_head
    from atp_warp.tasks.training import export_policy

    torch.manual_seed(args.seed)
    out = Path(args.out)
    actor = make_student(args.std)
    head = mean_activation_head(actor)
    data_obs, data_u, data_b, history = [], [], [], []
    t_start = time.perf_counter()
    per_worker = -(-args.steps_per_round // args.workers)
    with ProcessPoolExecutor(args.workers, initializer=_worker_init,
                             initargs=(args.motions, bandwidth(args), bool(args.invert_lag), args.weight,
                                       bool(args.metric_weight))) as pool:
        for r in range(args.rounds):
            t0 = time.perf_counter()
            blob = None if r == 0 else jit_bytes(actor)
            jobs = [(args.seed * 10_007 + 1000 * r + w, per_worker, blob, args.expert_share, args.horizon_s,
                     args.rsi_noise_rad, args.terminate_rad, args.action_noise,
                     (args.support_share, args.support_lo, args.support_hi), args.ref_vel_noise)
                    for w in range(args.workers)]
            parts = list(pool.map(collect, jobs))
            data_obs += [p["obs"] for p in parts]
            data_u += [p["u"] for p in parts]
            data_b += [p["metric"] for p in parts] if args.metric_weight else []
            t_collect = time.perf_counter() - t0
            obs, u = np.concatenate(data_obs), np.concatenate(data_u)
            metric = np.concatenate(data_b) if args.metric_weight else None
            if r == 0:
                set_normaliser(actor, obs)
            losses = fit(actor, head, obs, u, args.epochs, args.batch, args.lr, args.seed + r, args.smooth,
                          args.lr_decay, metric, args.metric_weight, args.device)
            steps = sum(p["student_steps"] for p in parts)
            eps = sum(p["student_episodes"] for p in parts)
            row = {"round": r, "labels": int(len(obs)), "collect_s": t_collect,
                   "fit_s": time.perf_counter() - t0 - t_collect, "loss_first": losses[0], "loss_last": losses[-1],
                   "student_rmse_rad": float(np.sqrt(sum(p["student_sq_err"] for p in parts) / steps))
                   if steps else None,
                   "student_terminated_share": sum(p["student_terminated"] for p in parts) / eps if eps else None}
            history.append(row)
            paths = export_policy(actor, out)  # every round: a run stopped early keeps its last finished round
            summary = {"args": asdict(args), "rounds": history, "wall_s": time.perf_counter() - t_start,
                       "finished": r == args.rounds - 1, "files": {k: str(v) for k, v in paths.items()}}
            atomic_write(out / "history.json", json.dumps(summary, indent=2) + "\n")
            log(f"round {r}: {row['labels']} labels, collect {t_collect:.0f} s, fit {row['fit_s']:.0f} s, "
                f"loss {losses[0]:.4f} -> {losses[-1]:.4f}, rolled-out student rmse {row['student_rmse_rad']}, "
                f"terminated {row['student_terminated_share']}")
    return summary


HELP = {
    "motions": "clips to learn from (a motion spec, see play.py)",
    "rounds": "DAgger rounds; round 0 rolls out CMC itself",
    "steps_per_round": "labelled control steps per round, over all workers",
    "horizon_s": "episode length, s",
    "rsi_noise_rad": "start offset per coordinate, U(±this), rad",
    "expert_share": "share of CMC-driven episodes in rounds >= 1",
    "terminate_rad": "an episode ends where a coordinate is this far off, rad",
    "omega": "CMC's error bandwidth, rad/s",
    "omega_per_coordinate": "CMC's bandwidths of the 4 coordinates, comma-separated rad/s (overrides --omega)",
    "invert_lag": "CMC's step 3: 0 static optimisation (smooth labels), 1 the activation lag inverted",
    "weight": "CMC's residual: torque (N m) or energy (rᵀ M_r⁻¹ r, the coordinates' inertia metric)",
    "action_noise": "sigma of the Gaussian noise on the executed excitations (DART; the labels stay CMC's)",
    "support_share": "share of episodes with an external beta * gravity torque on the arm, unseen by CMC",
    "support_lo": "beta's lower end (U(lo, hi) per such episode; < 0 adds load)",
    "support_hi": "beta's upper end (1: the whole weight carried)",
    "ref_vel_noise": "sigma of the noise on the student's observed reference velocity, rad/s (labels: clean)",
    "smooth": "sigma of the fit's smoothness term (CAPS), in units of the observation normaliser's std (0: none)",
    "epochs": "passes over all labels per round",
    "batch": "minibatch size",
    "lr": "Adam learning rate",
    "lr_decay": "each round's fit lowers the rate on a cosine to lr times this at its last minibatch (1: constant)",
    "metric_weight": "weight of the fit's term in CMC's residual metric (the torque or acceleration error a miss "
                     "of the label causes; 1: an isotropic miss costs the plain MSE summed over the 24 muscles; "
                     "0: none; needs --invert-lag 0)",
    "std": "sigma of the exported MeanActivation head",
    "workers": "rollout processes",
    "seed": "seed of the starts and of the fit",
    "device": "torch device of the fit, e.g. cuda (the rollouts run on the CPU workers)",
}


def bandwidth(a: DistillArgs):
    """CMC's ω: ``omega``, or the 4 values of ``omega_per_coordinate`` as an array (BadInput if not 4 finite > 0)."""
    import math

    if not a.omega_per_coordinate:
        return a.omega
    try:
        w = [float(x) for x in a.omega_per_coordinate.split(",")]
    except ValueError:
        w = []
    if len(w) != 4 or not all(math.isfinite(x) and x > 0 for x in w):
        raise BadInput(f"distill: --omega-per-coordinate needs 4 finite values > 0, got {a.omega_per_coordinate!r}")
    return np.array(w)


def _check(a: DistillArgs) -> None:
    """Bad arguments are BadInput before anything runs or is written."""
    import math
    import os

    if min(a.rounds, a.steps_per_round, a.epochs, a.batch, a.workers) < 1:
        raise BadInput("distill: --rounds, --steps-per-round, --epochs, --batch and --workers must be >= 1")
    for name in ("horizon_s", "omega", "lr", "std", "terminate_rad"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            raise BadInput(f"distill: --{name.replace('_', '-')} must be a finite number > 0, got {v}")
    if a.weight not in ("torque", "energy") or a.invert_lag not in (0, 1):
        raise BadInput(f"distill: --weight torque|energy and --invert-lag 0|1, got {a.weight!r} / {a.invert_lag!r}")
    if not 0.0 <= a.expert_share <= 1.0 or not 0.0 <= a.rsi_noise_rad < a.terminate_rad:
        raise BadInput("distill: --expert-share in [0, 1] and --rsi-noise-rad in [0, --terminate-rad)")
    bandwidth(a)
    if not 0.0 <= a.metric_weight <= 1e3:  # also refuses nan
        raise BadInput(f"distill: --metric-weight must be in [0, 1000], got {a.metric_weight}")
    if a.metric_weight and a.invert_lag:  # CMC's metric is per unit mean activation, the label then an excitation
        raise BadInput("distill: --metric-weight needs --invert-lag 0 (its metric is per unit mean activation)")
    if not 0.0 < a.lr_decay <= 1.0:  # also refuses nan
        raise BadInput(f"distill: --lr-decay must be in (0, 1], got {a.lr_decay}")
    if not 0.0 <= a.smooth <= 10.0:
        raise BadInput(f"distill: --smooth must be in [0, 10], got {a.smooth}")
    if not 0.0 <= a.ref_vel_noise <= 10.0:
        raise BadInput(f"distill: --ref-vel-noise must be in [0, 10] rad/s, got {a.ref_vel_noise}")
    if not 0.0 <= a.action_noise <= 1.0:  # also refuses nan
        raise BadInput(f"distill: --action-noise must be in [0, 1], got {a.action_noise}")
    if not 0.0 <= a.support_share <= 1.0 or not -2.0 <= a.support_lo <= a.support_hi <= 2.0:
        raise BadInput(f"distill: --support-share in [0, 1] and -2 <= --support-lo <= --support-hi <= 2, got "
                       f"{a.support_share}, {a.support_lo}, {a.support_hi}")
    try:
        dev = torch.device(a.device)
    except RuntimeError:
        raise BadInput(f"distill: --device {a.device!r} is not a torch device (cpu, cuda, cuda:1)") from None
    if dev.type not in ("cpu", "cuda"):
        raise BadInput(f"distill: --device {a.device}: cpu or cuda[:N]")
    if dev.type == "cuda" and (not torch.cuda.is_available() or (dev.index or 0) >= torch.cuda.device_count()):
        raise BadInput(f"distill: --device {a.device}: no such CUDA device here")
    out = Path(a.out)
    parent = next(p for p in (out, *out.parents) if p.exists())
    if (out.exists() and not out.is_dir()) or not parent.is_dir() or not os.access(parent, os.W_OK):
        raise BadInput(f"distill: --out {a.out}: not a writable folder")


def main(argv=None) -> int:
    from atp_warp.cli import Parser

    d = DistillArgs(out="")
    ap = Parser(prog="python -m atp_warp.tasks.distill", description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for policy.pt, policy.onnx, history.json")
    for name, text in HELP.items():
        v = getattr(d, name)
        kw = {"invert_lag": {"choices": (0, 1)}, "weight": {"choices": ("torque", "energy")}}.get(name, {})
        ap.add_argument("--" + name.replace("_", "-"), type=type(v), default=v, help=f"{text} (default {v})", **kw)
    a = DistillArgs(**vars(ap.parse_args(argv)))
    _check(a)
    from atp_warp.tasks.motions import resolve_motions

    resolve_motions(a.motions)  # a bad spec fails here, before the workers start
    distill(a, log=lambda s: print(s, file=sys.stderr, flush=True))
    return 0


if __name__ == "__main__":
    from atp_warp.cli import guarded

    sys.exit(guarded(main)())
