"""Loading muscle-controller policies: exported TorchScript (``policy.pt``), ONNX is for other runtimes, or a
training checkpoint of ``train.py`` (``model_*.pt``). Wrong shapes are :class:`BadInput` (exit 2).

The deterministic policy is the *mean activation* of the stochastic one PPO trains (:class:`MeanActivation`):
the exported output x' is the raw action whose squash clip(o + s·x', 0, 1) equals E[clip(o + s·(μ + σε), 0, 1)],
ε ~ N(0, 1), with μ the actor MLP's output and σ its learned action std (docs/design.md, "mean activation").
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from scipy.special import ndtr

from atp_warp.config import ASSETS, BadInput
from atp_warp.sim import myoarm
from atp_warp.tasks.imitation import OBS_DIM, TaskConfig

SHIPPED_POLICY = ASSETS / "policy" / "policy.pt"


class MeanActivation(torch.nn.Module):
    """Deterministic output head μ -> x' [N, NU] with clip(o + s·x', 0, 1) = E[clip(o + s·(μ + σε), 0, 1)]:
    the mean muscle excitation the stochastic policy delivers (the activation dynamics filter its noise).
    With u = o + s·x ~ N(m, d²), m = o + s·μ, d = s·σ: E[clip(u, 0, 1)] = e(0) − e(1),
    e(c) = E[max(u − c, 0)] = (m − c)·Φ((m − c)/d) + d·φ((m − c)/d). Buffers ``std`` [NU] (σ), ``offset``
    (o) and ``scale`` (s) travel with the exported file; :func:`mean_activation_np` is its numpy twin.
    Exported to ONNX via Erf/Exp."""

    __constants__ = ["min_d"]
    min_d = 1e-6  # floor on s·σ (rsl-rl clamps σ at 1e-6 too)

    def __init__(self, std: torch.Tensor, offset: float, scale: float):
        super().__init__()
        self.register_buffer("std", std.detach().float().cpu().clone().reshape(-1))
        self.register_buffer("offset", torch.tensor(float(offset)))
        self.register_buffer("scale", torch.tensor(float(scale)))

    def forward(self, mu: torch.Tensor) -> torch.Tensor:
        d = (self.scale * self.std).clamp(min=self.min_d)
        # beyond 10 d of a bound E[clip] is the bound to float precision; the clamp also keeps ±inf and
        # float32's m == m - 1 (|m| > 2^24) out of the formula
        m = torch.minimum(torch.maximum(self.offset + self.scale * mu, -10.0 * d), 1.0 + 10.0 * d)
        return (_relu_mean(m, d) - _relu_mean(m - 1.0, d) - self.offset) / self.scale


def _relu_mean(m: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """E[max(u, 0)] for u ~ N(m, d²) = m·Φ(m/d) + d·φ(m/d)."""
    z = m / d
    return m * 0.5 * (1.0 + torch.erf(z / math.sqrt(2.0))) + d * torch.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def mean_activation_np(mu: np.ndarray, std: np.ndarray, offset: float, scale: float) -> np.ndarray:
    """:class:`MeanActivation` in numpy (float64), for the single-core
    :class:`~atp_warp.control.torque_ref.NumpyPolicy`."""
    d = np.maximum(scale * std, MeanActivation.min_d)
    m = np.minimum(np.maximum(offset + scale * mu, -10.0 * d), 1.0 + 10.0 * d)

    def relu_mean(x):
        z = x / d
        return x * ndtr(z) + d * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)

    return (relu_mean(m) - relu_mean(m - 1.0) - offset) / scale


def squash_of(state: dict | None) -> tuple[float, float]:
    """(offset, scale) of the action squash a = clip(offset + scale·x, 0, 1) a run trained with: a checkpoint's
    ``task`` settings (``--task-set`` included), else ``configs/task.yaml``."""
    task = (state or {}).get("task") or {}
    if "action_offset" in task and "action_scale" in task:
        return float(task["action_offset"]), float(task["action_scale"])
    cfg = TaskConfig.from_yaml()
    return cfg.action_offset, cfg.action_scale


def action_std(actor) -> torch.Tensor:
    """The learned action std σ [NU] of an rsl-rl ``MLPModel`` with a Gaussian distribution (scalar or log
    parameterisation, clamped to its range as in sampling)."""
    dist = actor.distribution
    if hasattr(dist, "std_param"):
        return dist.std_param.detach().clamp(*dist.std_range)
    return dist.log_std_param.detach().clamp(*dist.log_std_range).exp()


def mean_activation_head(actor, state: dict | None = None) -> MeanActivation:
    """The :class:`MeanActivation` of ``actor`` (its learned σ) and the squash of its run (:func:`squash_of`)."""
    return MeanActivation(action_std(actor), *squash_of(state))


def deterministic_jit(actor, state: dict | None = None) -> torch.nn.Module:
    """rsl-rl's TorchScript copy of ``actor`` with the :class:`MeanActivation` head (scripted, on the CPU);
    ``state``: the run's checkpoint dict, for its squash."""
    m = actor.as_jit()
    m.deterministic_output = mean_activation_head(actor, state)
    return torch.jit.script(m.to("cpu"))


def load_policy(path: str | Path | None = None, device: str = "cpu") -> torch.nn.Module:
    """Deterministic policy obs [N, 162] -> raw action [N, 24] (squash with clip(·, 0, 1) afterwards)."""
    p = Path(path) if path is not None else SHIPPED_POLICY
    if not p.is_file():
        raise BadInput(f"{p}: policy file not found")
    try:
        policy = torch.jit.load(str(p), map_location=device)
    except RuntimeError:
        policy = _from_checkpoint(p, device)
    policy.eval()
    with torch.inference_mode():
        try:
            out = policy(torch.zeros(1, OBS_DIM, device=device))
        except RuntimeError as e:
            raise BadInput(f"{p}: policy does not take {OBS_DIM} observations ({str(e).splitlines()[0]})") from None
    if tuple(out.shape) != (1, myoarm.NU):
        raise BadInput(f"{p}: policy gives {tuple(out.shape[1:])} actions, expected {myoarm.NU}")
    return policy


def _from_checkpoint(p: Path, device: str) -> torch.nn.Module:
    from atp_warp.tasks.training import actor_from_checkpoint, load_checkpoint

    ckpt = load_checkpoint(p, device)
    return deterministic_jit(actor_from_checkpoint(p, device, ckpt=ckpt), ckpt).to(device)
