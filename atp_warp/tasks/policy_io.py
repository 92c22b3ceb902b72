"""Loading muscle-controller policies: exported TorchScript (``policy.pt``), ONNX is for other runtimes, or a
training checkpoint of ``train.py`` (``model_*.pt``). Wrong shapes are :class:`BadInput` (exit 2)."""

from __future__ import annotations

from pathlib import Path

import torch

from atp_warp.config import ASSETS, BadInput
from atp_warp.sim import myoarm
from atp_warp.tasks.imitation import OBS_DIM

SHIPPED_POLICY = ASSETS / "policy" / "policy.pt"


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
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    from atp_warp.tasks.training import ppo_config

    try:
        ckpt = torch.load(str(p), map_location=device, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file is bad input here
        raise BadInput(f"{p}: not a TorchScript policy nor a training checkpoint ({type(e).__name__})") from None
    if not isinstance(ckpt, dict) or "actor_state_dict" not in ckpt:
        raise BadInput(f"{p}: not a training checkpoint (no actor_state_dict)")
    if ckpt.get("obs_dim") not in (None, OBS_DIM):
        raise BadInput(f"{p}: checkpoint observation size {ckpt.get('obs_dim')} != {OBS_DIM}")
    cfg = ppo_config()["actor"]
    cfg.pop("class_name")
    obs = TensorDict({"policy": torch.zeros(1, OBS_DIM)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", myoarm.NU, **cfg)
    try:
        actor.load_state_dict(ckpt["actor_state_dict"])
    except RuntimeError as e:
        raise BadInput(f"{p}: checkpoint of the wrong shape ({str(e).splitlines()[1].strip()})") from None
    return actor.as_jit().to(device)
