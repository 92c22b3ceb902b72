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
    from atp_warp.tasks.training import actor_from_checkpoint

    return torch.jit.script(actor_from_checkpoint(p, device).as_jit()).to(device)
