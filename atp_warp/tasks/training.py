"""PPO training of the muscle controller (rsl-rl 5.5) with atomic checkpoints and TorchScript/ONNX export.

The loop is rsl-rl's ``OnPolicyRunner.learn`` written out so that every iteration prints one progress line with
the dataset RMSE per coordinate (rad, over every sample of the iteration's rollout across all worlds: with
reference-state initialisation at random phases of random clips this samples the whole library), and so that
checkpoints are written atomically.
"""

from __future__ import annotations

import copy
import json
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from atp_warp.config import BadInput, atomic_write, load_config
from atp_warp.dist import rank_info, rank_seed
from atp_warp.sim import myoarm
from atp_warp.sim.backends import BackendConfig, make_backend
from atp_warp.tasks.imitation import OBS_DIM, ImitationTask, TaskConfig
from atp_warp.tasks.policy_io import deterministic_jit, mean_activation_head
from atp_warp.tasks.vecenv import MyoArmVecEnv


@dataclasses.dataclass
class TrainArgs:
    motions: list  # Clip objects
    num_envs: int = 64
    device: str = "cpu"
    physics: str | None = None  # "batched" (mujoco-warp) or "loop" (mujoco C); default: batched on cuda, loop on cpu
    max_iterations: int = 100
    seed: int = 0
    resume: str | None = None
    init_policy: str | None = None  # warm start: the actor of an exported policy.pt or of a checkpoint
    critic_warmup: int = 0  # first iterations that train only the critic (after a warm start)
    critic_warmup_lr: float | None = None  # its learning rate (None: the configured one)
    log_dir: str = "runs/muscle"
    task_overrides: dict = dataclasses.field(default_factory=dict)
    ppo_overrides: dict = dataclasses.field(default_factory=dict)
    quiet: bool = False
    max_minutes: float | None = None  # stop (checkpoint + export) after this much wall time


def make_env(clips, num_envs: int, device: str, physics: str | None, seed: int, task_cfg: TaskConfig) -> MyoArmVecEnv:
    physics = physics or ("batched" if device.startswith("cuda") else "loop")
    warp_device = "cuda:0" if device == "cuda" else device
    bcfg = BackendConfig(nworld=num_envs, nsubsteps=task_cfg.nsubsteps, timestep=task_cfg.physics_dt,
                         device=warp_device if physics == "batched" else None)
    backend = make_backend(physics, bcfg)
    return MyoArmVecEnv(ImitationTask(backend, clips, task_cfg, seed=seed))


def ppo_config(overrides: dict | None = None) -> dict:
    cfg = copy.deepcopy(load_config("ppo"))
    for key, value in (overrides or {}).items():
        node = cfg
        *path, last = key.split(".")
        for p in path:
            node = node.get(p) if isinstance(node, dict) else None
        if not isinstance(node, dict) or last not in node:
            raise BadInput(f"--set {key}: no such key in configs/ppo.yaml")
        if isinstance(node[last], (int, float)) and not isinstance(node[last], bool) and (
                isinstance(value, bool) or not isinstance(value, (int, float))):
            raise BadInput(f"--set {key}={value!r}: expected a number like {node[last]!r}")
        if last in PPO_POSITIVE_INTS and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise BadInput(f"--set {key}={value!r}: expected an integer >= 1")
        node[last] = value
    return cfg


PPO_POSITIVE_INTS = ("num_learning_epochs", "num_mini_batches", "num_steps_per_env", "save_interval")


def _atomic_torch_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


OPTIMIZER_KEYS = ("optimizer_state_dict", "rnd_optimizer_state_dict")


def slim_state(ckpt: dict) -> dict:
    """A checkpoint without the optimizer state (actor, critic, normalisers, iteration, σ, task, clips): about
    half the size, and what ``--resume`` needs to continue a run with a fresh Adam (``train_state.pt``)."""
    return {k: v for k, v in ckpt.items() if k not in OPTIMIZER_KEYS}


def export_policy(actor, out_dir: Path, state: dict | None = None) -> dict[str, Path]:
    """TorchScript ``policy.pt`` and single-file ONNX ``policy.onnx`` of the deterministic actor (an rsl-rl
    ``MLPModel``; its observation normaliser and the :class:`~atp_warp.tasks.policy_io.MeanActivation` head of its
    action std and the squash of ``state``'s run are included), and with ``state`` (a checkpoint dict) its
    :func:`slim_state` as ``train_state.pt``. Written to a temp folder, then moved."""
    import onnx

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir, prefix=".export."))
    try:
        deterministic_jit(actor, state).save(str(tmp / "policy.pt"))  # as_jit/as_onnx copy the weights
        onnx_model = actor.as_onnx(verbose=False)
        onnx_model.deterministic_output = mean_activation_head(actor, state)
        onnx_model = onnx_model.to("cpu").eval()
        torch.onnx.export(onnx_model, onnx_model.get_dummy_inputs(), str(tmp / "raw.onnx"), export_params=True,
                          opset_version=18, input_names=onnx_model.input_names,
                          output_names=onnx_model.output_names)
        # the exporter may put the weights in a side file: fold them into one self-contained file
        onnx.save_model(onnx.load(str(tmp / "raw.onnx")), str(tmp / "policy.onnx"), save_as_external_data=False)
        names = ["policy.pt", "policy.onnx"]
        if state is not None:
            torch.save(slim_state(state), tmp / "train_state.pt")
            names.append("train_state.pt")
        paths = {}
        for name in names:
            os.replace(tmp / name, out_dir / name)
            paths[name] = out_dir / name
        return paths
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def load_checkpoint(path: str | Path, device: str = "cpu") -> dict:
    """A ``train.py`` checkpoint (``model_latest.pt`` or ``train_state.pt``) as its dict; a file that is not one,
    or one of another observation size, is :class:`BadInput`."""
    try:
        ckpt = torch.load(str(path), map_location=device, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file is bad input here
        raise BadInput(f"{path}: not a training checkpoint ({type(e).__name__})") from None
    if not isinstance(ckpt, dict) or "actor_state_dict" not in ckpt:
        raise BadInput(f"{path}: not a training checkpoint (no actor_state_dict)")
    if ckpt.get("obs_dim") not in (None, OBS_DIM):
        raise BadInput(f"{path}: checkpoint observation size {ckpt.get('obs_dim')} != {OBS_DIM}")
    return ckpt


def actor_from_checkpoint(path: str | Path, device: str = "cpu", ckpt: dict | None = None):
    """The rsl-rl actor (``MLPModel``) of a ``train.py`` checkpoint (``ckpt``: its dict, already loaded); wrong
    shapes are :class:`BadInput`."""
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    ckpt = load_checkpoint(path, device) if ckpt is None else ckpt
    cfg = ppo_config()["actor"]
    cfg.pop("class_name")
    obs = TensorDict({"policy": torch.zeros(1, OBS_DIM)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", myoarm.NU, **cfg)
    try:
        actor.load_state_dict(ckpt["actor_state_dict"])
    except RuntimeError as e:
        raise BadInput(f"{path}: checkpoint of the wrong shape ({str(e).splitlines()[-1].strip()})") from None
    return actor.to(device)


def _policy_state_dict(path: str | Path) -> dict:
    """The actor's weights, observation normaliser and action std of an exported TorchScript ``policy.pt`` (the
    std from its :class:`~atp_warp.tasks.policy_io.MeanActivation` head; exports without one have none) or of a
    ``train.py`` checkpoint."""
    try:
        sd = {k: v.detach().cpu() for k, v in torch.jit.load(str(path), map_location="cpu").state_dict().items()}
    except (RuntimeError, ValueError):
        return load_checkpoint(path)["actor_state_dict"]
    std = sd.pop("deterministic_output.std", None)  # the MeanActivation head keeps the actor's action std; its
    sd.pop("deterministic_output.offset", None)      # squash is the run's task setting, not an actor weight
    sd.pop("deterministic_output.scale", None)
    if std is not None:
        sd["distribution.std_param"] = std
    return sd


def warm_start(alg, path: str | Path) -> list[str]:
    """Load the actor of ``path`` into PPO's actor (every MLP weight and the observation normaliser must fit;
    :class:`BadInput` otherwise) and give the fresh critic the same normaliser statistics (same observations);
    the critic's weights stay fresh. The action std is the checkpoint's, or that of an export's MeanActivation
    head (either wins over ``actor.distribution_cfg.init_std``), else ``init_std``. Returns the actor keys left at
    their initial values."""
    sd = _policy_state_dict(path)
    own = alg.actor.state_dict()
    if "distribution.std_param" in sd and "distribution.log_std_param" in own:  # std_type: log
        sd["distribution.log_std_param"] = sd.pop("distribution.std_param").log()
    bad = [k for k, v in sd.items() if k not in own or own[k].shape != v.shape]
    if bad or not any(k.startswith("mlp.") for k in sd):
        raise BadInput(f"{path}: not an actor of this policy's shape ({', '.join(bad[:3]) or 'no MLP weights'})")
    own.update({k: v.to(own[k].device) for k, v in sd.items()})
    alg.actor.load_state_dict(own)
    norm = {k.removeprefix("obs_normalizer."): v for k, v in sd.items() if k.startswith("obs_normalizer.")}
    if norm and getattr(alg.critic, "obs_normalization", False):
        alg.critic.obs_normalizer.load_state_dict({k: v.to(alg.device) for k, v in norm.items()})
    return sorted(set(own) - set(sd))


def _set_lr(alg, lr: float) -> None:
    alg.learning_rate = lr
    for group in alg.optimizer.param_groups:
        group["lr"] = lr


def _freeze_actor(alg, frozen: bool) -> None:
    for prm in alg.actor.parameters():
        prm.requires_grad_(not frozen)


def train(args: TrainArgs, log=print) -> dict:
    """Train; returns a summary with the per-iteration history and the paths written."""
    from rsl_rl.runners import OnPolicyRunner

    rank = rank_info()
    if rank.distributed:  # torchrun: one process per GPU, each with its own worlds and seed (rsl-rl's multi-GPU)
        args = dataclasses.replace(args, device=rank.device, seed=rank_seed(args.seed, rank.rank),
                                   quiet=args.quiet or rank.rank != 0)
    if args.resume and args.init_policy:
        raise BadInput("--resume and --init-policy: give one (a checkpoint to continue, or a policy to start from)")
    for path in (args.resume, args.init_policy):
        if path and not Path(path).is_file():
            raise BadInput(f"{path}: file not found")
    torch.manual_seed(args.seed)
    task_cfg = TaskConfig.from_yaml(**args.task_overrides)
    env = make_env(args.motions, args.num_envs, args.device, args.physics, args.seed, task_cfg)
    cfg = ppo_config(args.ppo_overrides)
    log_dir = Path(args.log_dir)
    devnull = open(os.devnull, "w")
    stdout, sys.stdout = sys.stdout, devnull  # rsl-rl prints the model architecture
    try:
        runner = OnPolicyRunner(env, cfg, log_dir=None, device=str(env.device))
    finally:
        sys.stdout = stdout
        devnull.close()
    start_it = 0
    if args.init_policy:
        kept = warm_start(runner.alg, args.init_policy)
        if not args.quiet:
            log(f"warm start from {args.init_policy}" + (f" (fresh: {', '.join(kept)})" if kept else ""))
    if args.resume:
        ckpt = load_checkpoint(args.resume, str(env.device))
        fresh_adam = "optimizer_state_dict" not in ckpt  # a train_state.pt (slim_state): fresh Adam moments
        try:
            runner.alg.load(ckpt, {"actor": True, "critic": True, "optimizer": not fresh_adam}, True)
        except (RuntimeError, KeyError) as e:
            raise BadInput(f"{args.resume}: checkpoint does not fit this policy ({str(e).splitlines()[0]})") from None
        start_it = int(ckpt.get("iter", 0)) + 1
        if fresh_adam and not args.quiet:
            log(f"resuming {args.resume} at iteration {start_it} without optimizer state (fresh Adam)")
        if cfg["algorithm"]["schedule"] == "fixed":  # the checkpoint's optimizer brings its adapted lr: a fixed
            _set_lr(runner.alg, float(cfg["algorithm"]["learning_rate"]))  # schedule means the configured one
        env.task.sigma_p.fill_(ckpt.get("sigma_p", task_cfg.sigma_p0))
        env.task.sigma_v.fill_(ckpt.get("sigma_v", task_cfg.sigma_v0))
    alg = runner.alg
    obs = env.get_observations().to(runner.device)
    alg.train_mode()
    if rank.distributed:
        alg.broadcast_parameters()  # every rank starts from rank 0's weights; update() all-reduces gradients
    history = []
    n_steps = cfg["num_steps_per_env"]
    t_train = time.perf_counter()
    saved = None  # the last checkpoint written (the export reuses it)
    for it in range(start_it, start_it + args.max_iterations):
        t0 = time.perf_counter()
        env.reset_stats()
        rew_sum = torch.zeros((), device=env.device)
        with torch.inference_mode():
            for _ in range(n_steps):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
                rew_sum += rewards.mean()
            alg.compute_returns(obs)
        t1 = time.perf_counter()
        warmup = it < start_it + args.critic_warmup  # actor frozen: only the value function learns, and the lr
        if warmup:  # stays (a frozen actor's KL of 0 would make the adaptive schedule raise it); the value loss
            lr, clipped = alg.learning_rate, alg.use_clipped_value_loss  # is not clipped, or a fresh critic far
            _freeze_actor(alg, True)  # from returns of ~100 could move only clip_param per step
            alg.use_clipped_value_loss = False
            _set_lr(alg, args.critic_warmup_lr or lr)
        losses = alg.update()
        if warmup:
            _freeze_actor(alg, False)
            alg.use_clipped_value_loss = clipped
            _set_lr(alg, lr)
        t2 = time.perf_counter()
        rmse = env.rmse_per_joint().cpu().tolist()
        rec = {
            "iter": it, "rmse_rad": rmse, "rmse_mean_rad": sum(rmse) / 4, "reward": float(rew_sum) / n_steps,
            "steps_per_s": n_steps * env.num_envs / (t2 - t0), "collect_s": t1 - t0, "learn_s": t2 - t1,
            "sigma_p": float(env.task.sigma_p), "sigma_v": float(env.task.sigma_v),
            "terminated": float(env.terminations), "nan_resets": int(env.task.nan_resets),
            "lr": alg.learning_rate, "std": float(alg.get_policy().output_std.detach().mean()),
            "critic_warmup": warmup, "wall_s": time.perf_counter() - t_train,
            "losses": {k: float(v) for k, v in losses.items()},
        }
        history.append(rec)
        if not args.quiet:
            log(
                f"it {it:5d} | rmse rad " + " ".join(f"{l}={r:.3f}" for l, r in zip(myoarm.PAPER_LABELS, rmse))
                + f" mean={rec['rmse_mean_rad']:.3f} | reward {rec['reward']:.3f} | {rec['steps_per_s']:.0f} steps/s"
                f" | σp {rec['sigma_p']:.4f} σv {rec['sigma_v']:.2f} | std {rec['std']:.3f} | nan {rec['nan_resets']}"
            )
        out_of_time = args.max_minutes is not None and rec["wall_s"] > 60 * args.max_minutes
        if rank.rank == 0 and ((it + 1) % cfg["save_interval"] == 0 or it == start_it + args.max_iterations - 1
                               or out_of_time):
            saved = _checkpoint(runner, env, it)
            _atomic_torch_save(saved, log_dir / "model_latest.pt")
            atomic_write(log_dir / "history.json", json.dumps(history) + "\n")
        if out_of_time:
            break
    last_it = history[-1]["iter"] if history else start_it - 1
    if rank.rank == 0 and (saved is None or saved["iter"] != last_it):  # the loop saves its last iteration
        saved = _checkpoint(runner, env, last_it)
    paths = export_policy(runner.alg.get_policy(), log_dir / "exported", saved) if rank.rank == 0 else {}
    return {"history": history, "log_dir": str(log_dir), "checkpoint": str(log_dir / "model_latest.pt"),
            "exported": {k: str(v) for k, v in paths.items()}, "env": env, "runner": runner, "rank": rank.rank}


def _checkpoint(runner, env: MyoArmVecEnv, it: int) -> dict:
    d = runner.alg.save()
    d.update(iter=it, obs_dim=OBS_DIM, num_actions=myoarm.NU, sigma_p=float(env.task.sigma_p),
             sigma_v=float(env.task.sigma_v), task=env.cfg["task"], clips=env.cfg["clips"])
    return d


def evaluate_policy(policy, clips, num_envs: int = 32, steps: int = 50, seed: int = 0, task_cfg=None,
                    physics: str = "loop", device: str = "cpu") -> torch.Tensor:
    """RMSE [4] (rad) of the deterministic ``policy`` over ``num_envs`` episodes of ``steps`` control steps,
    each started by reference-state initialisation at a random phase of a random clip (seeded), without early
    termination: the tracking quality on the horizon the policy is trained on."""
    cfg = (task_cfg or TaskConfig.from_yaml()).without_resets()
    env = make_env(clips, num_envs, device, physics, seed, cfg)
    task = env.task
    room = (task.motions.length[task.clip] - 1 - task.frame).min()
    if int(room) < steps:  # keep every episode inside its clip: restart near the beginning
        u = torch.rand(num_envs, generator=task.gen, device=task.device)
        frame = (u * (task.motions.length[task.clip] - 1 - steps).clamp(min=0).float()).long()
        task.reset_worlds(torch.ones(num_envs, dtype=torch.bool, device=task.device), clip=task.clip, frame=frame)
    obs = task.observations()
    env.reset_stats()
    with torch.inference_mode():
        for _ in range(steps):
            obs, *_ = env.step(policy(obs))
            obs = obs["policy"]
    return env.rmse_per_joint()
