"""Intention predictor: the exoskeleton pose q_m 10 … 70 ms ahead from the last window of (q_m, q̇_m).

The paper predicts the wearer's motion intention over 70 ms to build the future τ_r sequence of the refinement
QP (opt_all). Here: a small MLP on the last ``window`` samples (100 Hz, 150 ms) of the measured q_m [5] and
q̇_m [5], predicting q_m at every step of the refiner horizon (``horizons`` = 1 … 7 samples, 10 … 70 ms) as a
learned correction of the constant-velocity extrapolation, joint by joint with weights shared by the joints,

    q̂_j(t + h) = q_j(t) + h q̇_j(t) + c_h · MLP([(q_j(t−k) − q_j(t)) / s_q, q̇_j(t−k) / s_v]_{k=W−1..0})_h,

with s_q, s_v the training std of the relative positions and rates and c_h the std of the constant-velocity
residual at horizon h (so the MLP's output is O(1)); with MLP ≡ 0 it is exactly the baseline. Sharing the
weights across joints (and leaving the absolute pose out) is what makes it generalise to held-out motions: a
pose- and joint-specific MLP reached 0.1× the constant-velocity MSE on the training clips and was 1.2× worse than
it (RMSE, 70 ms) on the held-out ones (a shoulder shake the training clips only have at the elbow). Trained
(MSE) on the normal transparent-mode recordings of the training clips (:mod:`atp_warp.control.anomaly.data`),
evaluated on the held-out clips against the constant-velocity baseline. Exported as TorchScript for the CPU;
evaluated at 100 Hz like the anomaly score.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from atp_warp.config import BadInput, load_config

NJ = 5


@dataclasses.dataclass(frozen=True)
class IntentionConfig:
    """``configs/intention.yaml``."""

    data: str = "anomaly"
    window: int = 16
    horizons: tuple = (1, 2, 3, 4, 5, 6, 7)
    hidden: int = 64
    layers: int = 2
    steps: int = 4000
    batch: int = 512
    lr: float = 2e-3
    weight_decay: float = 1e-5
    seed: int = 0
    stride: int = 1

    @classmethod
    def load(cls, cfg: dict | str = "intention") -> "IntentionConfig":
        raw = dict(load_config(cfg) if isinstance(cfg, str) else cfg)
        tr = dict(raw.pop("train", {}) or {})
        names = {f.name for f in dataclasses.fields(cls)}
        bad = (set(raw) | set(tr)) - names
        if bad:
            raise BadInput(f"intention config: unknown keys {sorted(bad)}")
        raw.update(tr)
        if "horizons" in raw:
            raw["horizons"] = tuple(int(h) for h in raw["horizons"])
        out = cls(**raw)
        if out.window < 2 or not out.horizons or min(out.horizons) < 1 or list(out.horizons) != sorted(out.horizons):
            raise BadInput(f"intention config: need window >= 2 and increasing horizons >= 1, got {out}")
        return out


class IntentionNet(nn.Module):
    """The predictor as one TorchScript-able module: window [B, W, 10] (q, q̇) → q̂ [B, H, 5] (module doc).

    One MLP, shared by the joints, maps a joint's own history [(q_j(t−k) − q_j(t)) / s_q, q̇_j(t−k) / s_v]
    (k = W−1 … 0) to its residuals over constant velocity at the H horizons, in units c_h."""

    def __init__(self, cfg: IntentionConfig, rate_hz: float, rel_scale: float = 1.0, vel_scale: float = 1.0,
                 res_scale=None):
        super().__init__()
        W, H = int(cfg.window), len(cfg.horizons)
        self.window, self.nh, self.nj = W, H, NJ
        self.register_buffer("h_s", torch.tensor(cfg.horizons, dtype=torch.float32) / rate_hz)
        self.register_buffer("rel_scale", torch.tensor(float(rel_scale)))
        self.register_buffer("vel_scale", torch.tensor(float(vel_scale)))
        self.register_buffer("res_scale", torch.ones(H) if res_scale is None
                             else torch.as_tensor(res_scale, dtype=torch.float32).reshape(H))
        layers: list[nn.Module] = []
        d = 2 * W
        for _ in range(cfg.layers):
            layers += [nn.Linear(d, cfg.hidden), nn.SiLU()]
            d = cfg.hidden
        layers.append(nn.Linear(d, H))
        self.mlp = nn.Sequential(*layers)
        nn.init.zeros_(layers[-1].weight)
        nn.init.zeros_(layers[-1].bias)

    def constant_velocity(self, w: torch.Tensor) -> torch.Tensor:
        """The baseline q(t) + h q̇(t) [B, H, 5]."""
        return w[:, -1, None, :self.nj] + self.h_s[None, :, None] * w[:, -1, None, self.nj:]

    def forward(self, w: torch.Tensor) -> torch.Tensor:
        B = w.shape[0]
        q = w[:, :, :self.nj]
        rel = ((q - q[:, -1:, :]) / self.rel_scale).transpose(1, 2)  # [B, 5, W]
        vel = (w[:, :, self.nj:] / self.vel_scale).transpose(1, 2)
        res = self.mlp(torch.cat([rel, vel], dim=2).reshape(B * self.nj, 2 * self.window))
        return self.constant_velocity(w) + res.reshape(B, self.nj, self.nh).transpose(1, 2) * self.res_scale[:, None]


def dataset(x: np.ndarray, valid: np.ndarray, window: int, horizons, stride: int = 1):
    """(inputs [M, W, 10], targets [M, H, 5]) from recordings x [N, S, ≥10] (q, q̇ first) whose window and
    future samples are all valid."""
    H = max(horizons)
    ok = valid.copy()
    ok[:, : window - 1] = False
    for k in range(1, H + 1):
        ok[:, :-k] &= valid[:, k:]
    ok[:, -H:] = False
    w, k = np.nonzero(ok)
    w, k = w[k % stride == 0], k[k % stride == 0]
    inp = x[w[:, None], k[:, None] + np.arange(1 - window, 1)[None, :], : 2 * NJ]
    tgt = x[w[:, None], k[:, None] + np.asarray(horizons)[None, :], :NJ]
    return inp.astype(np.float32), tgt.astype(np.float32)


def rmse(pred: np.ndarray, tgt: np.ndarray, joints=slice(0, 4)) -> dict:
    """RMSE (rad) per horizon over J1..J4 (``joints``) and per joint at the last horizon."""
    e = (np.asarray(pred) - np.asarray(tgt))
    return {"per_horizon": np.sqrt((e[..., joints] ** 2).mean(axis=(0, 2))).tolist(),
            "last_horizon_per_joint": np.sqrt((e[:, -1] ** 2).mean(axis=0)).tolist(),
            "last_horizon": float(np.sqrt((e[:, -1, joints] ** 2).mean()))}


def fit(cfg: IntentionConfig, rate_hz: float, inp: np.ndarray, tgt: np.ndarray, steps: int | None = None,
        log=None) -> IntentionNet:
    """Train an :class:`IntentionNet` (AdamW, one-cycle LR, MSE in units of the baseline residual std c_h)."""
    torch.manual_seed(cfg.seed)
    X, Y = torch.from_numpy(inp), torch.from_numpy(tgt)
    q = X[:, :, :NJ]
    probe = IntentionNet(cfg, rate_hz)
    res = Y - probe.constant_velocity(X)
    net = IntentionNet(cfg, rate_hz, float((q - q[:, -1:]).std().clamp_min(1e-4)),
                       float(X[:, :, NJ:].std().clamp_min(1e-3)), res.std(dim=(0, 2)).clamp_min(1e-5))
    steps = cfg.steps if steps is None else steps
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=max(steps, 1), pct_start=0.05)
    g = torch.Generator().manual_seed(cfg.seed)
    t0 = time.perf_counter()
    for it in range(steps):
        idx = torch.randint(len(X), (cfg.batch,), generator=g)
        loss = (((net(X[idx]) - Y[idx]) / net.res_scale[:, None]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if log is not None and (it % 1000 == 0 or it == steps - 1):
            log(f"intention step {it} loss {loss.item():.4f} ({time.perf_counter() - t0:.0f} s)")
    return net.eval()


def predict(net: nn.Module, inp: np.ndarray, batch: int = 8192) -> np.ndarray:
    """Predictions [M, H, 5] of a model (eager or TorchScript) for windows [M, W, 10]."""
    X = torch.from_numpy(np.asarray(inp, np.float32))
    with torch.no_grad():
        return torch.cat([net(X[i:i + batch]) for i in range(0, len(X), batch)]).numpy()


def export(net: IntentionNet, path: str | Path) -> torch.jit.ScriptModule:
    """Script and save (atomically) the predictor; returns the scripted module."""
    from atp_warp.control.anomaly.model import save_script

    return save_script(net, path)


class IntentionPredictor:
    """CPU runtime wrapper of the exported predictor (``assets/intention/intention.pt``).

    ``predict(q_window [W, 5], qd_window [W, 5]) -> q̂ [H, 5]`` at the times :attr:`horizons_s` ahead of the
    newest sample; call it at 100 Hz (the window's sample rate) with the oldest sample first.
    """

    def __init__(self, path: str | Path | None = None):
        from atp_warp.config import ASSETS
        from atp_warp.control.anomaly.model import load_script

        torch.set_num_threads(1)
        self.module = load_script(ASSETS / "intention" / "intention.pt" if path is None else path)
        self.window = int(self.module.window)
        self.horizons_s = self.module.h_s.numpy().copy()

    def predict(self, q_window: np.ndarray, qd_window: np.ndarray) -> np.ndarray:
        w = np.concatenate([np.asarray(q_window, np.float32), np.asarray(qd_window, np.float32)], axis=1)
        if w.shape != (self.window, 2 * NJ) or not np.all(np.isfinite(w)):
            raise BadInput(f"intention window must be finite [{self.window}, 5] + [{self.window}, 5], got {w.shape}")
        with torch.no_grad():
            return self.module(torch.from_numpy(w)[None])[0].numpy()
