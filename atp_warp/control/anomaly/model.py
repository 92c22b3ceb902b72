"""The anomaly detector f_a (paper eq. anomaly_score): denoising diffusion models over interaction windows.

Input: a window of the last ``window`` samples (100 Hz, 150 ms, oldest first) of the 21 features of
:data:`.data.FEATURES` — q [5], q̇ [5], θ [3], θ̇ [3], τ_e [5] (τ_e = the interaction torque on the robot as the
cuff sensors measure it, N m), exactly as the ATP pipeline pushes them at each refiner step. Two DDPM terms (Ho
et al. 2020; cosine schedule ᾱ_t of Nichol & Dhariwal 2021, T steps; ε-prediction trained with
‖ε̂(√ᾱ_t z + √(1−ᾱ_t) ε, t) − ε‖² on normal windows only — the pipeline's own closed loop, :mod:`.loop_data`):

* **window term** — z_w ∈ R^{21·W}: the window as q − q(t) (relative to the newest sample), q̇, θ − S₂q (spring
  deflection), θ̇, τ_e, each channel standardised with the training mean / std (std floored, :data:`STD_FLOOR`).
  It models how the interaction evolves: a collision (τ_e rising while the motion stops) breaks it.
* **pose term** — z_p ∈ R⁴: the newest sample's q of J1..J4 minus the training mean, in units of
  ``pose_scale_rad`` (0.1 rad), trained on the exo poses of the whole training clips. It models where the arm
  is: a pose the normal data never visit (the arm-down singularity) breaks it. It is a separate model because,
  inside the 336-D window model, a 0.1 rad pose offset drowns in the other channels.

Denoiser (``skip``): ε̂(z_t, t) = √(1−ᾱ_t) z_t + MLP(z_t, t), the optimal denoiser of standardised Gaussian data
plus a learned residual (a residual MLP with LayerNorm, sinusoidal t embedding). Without the linear path the
bounded MLP output makes the error saturate off the normal data, and ∂s/∂τ_e vanishes exactly in the anomalies
that the refiner must react to (pipeline collision at 60 N m cuff load: ∂s/∂τ_e ~ 1e-3 N m⁻¹).

Error and score: for each term, K fixed (step t_k, noise draw ε_k) pairs (``*_levels`` × ``*_draws``; ε_k =
torch.randn with ``seed``, stored in the model),

    r(z) = (1/K) Σ_k (1/dim) ‖ε̂(√ᾱ_{t_k} z + √(1−ᾱ_{t_k}) ε_k, t_k) − ε_k‖²,
    e = √(½ ((r_w / ref_w)² + (r_p / ref_p)²))                      (:meth:`AnomalyModel.error`),
    s = G softplus(β (e − 1)) / β   [N m]                           (``forward``, ``gain_nm`` G, ``sharpness`` β),

where ref is each term's ``reference_quantile`` (0.99) on the normal training windows: e ≲ 1 on normal
interaction, e ≫ 1 on anomalies (the root mean square lets either term raise e alone). The refinement QP
(opt_all) weighs s² like ‖τ_d − τ_r‖²_Q with Q = 1 N m⁻², so s is expressed in N m: ≈ 0 while e is at the normal
level (no guidance in normal motion), G N m per unit of excess error above it. Lower is more comfortable
(paper). AUROC is computed on e (s is a monotone function of it).

Sensitivity: s is a deterministic, smooth function of the window, so its gradients come from autograd
(:meth:`AnomalyModel.score_and_grad`: w.r.t. τ_e and q of every sample, per N m and per rad). The refiner's
∂f_a/∂τ_e (:meth:`AnomalyModel.sensitivity`) is the sensitivity to a robot-side torque change held over the
refiner horizon (the newest ``grad_rows`` = N_p samples), directly and through the pose the wearer's arm reaches
under it: mask · Σ_rows (∂s/∂τ_e − C_h ∂s/∂q), C_h = ``pose_response_rad_nm`` (T²/2I); the pose path is what
lets the pose term (the singularity) act on the torque at all. The TorchScript export carries the
normalisation, the schedule, the fixed draws, the references, G, β, C_h and the mask, so the file is the whole f_a.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Tuple

import numpy as np
import torch
from torch import nn

from atp_warp.config import BadInput, load_config

from .data import NFEAT, Q, TAU_E


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """``model`` + ``score`` blocks of ``configs/anomaly.yaml``."""

    window: int = 16
    hidden: int = 128
    blocks: int = 2
    pose_hidden: int = 96
    pose_blocks: int = 3
    time_embedding: int = 32
    diffusion_steps: int = 100
    window_levels: tuple = (2, 5, 10, 20)
    window_draws: int = 2
    pose_levels: tuple = (3, 5, 8)
    pose_draws: int = 16
    pose_scale_rad: float = 0.1
    seed: int = 1234
    reference_quantile: float = 0.99
    skip: bool = True
    gain_nm: float = 1.0
    sharpness: float = 20.0
    grad_rows: int = 7
    pose_response_rad_nm: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    sensitivity_joints: tuple = (1, 1, 1, 1, 1)

    @classmethod
    def load(cls, cfg: dict | str = "anomaly") -> "ModelConfig":
        raw = load_config(cfg) if isinstance(cfg, str) else cfg
        kw = {**(raw.get("model", {}) or {}), **(raw.get("score", {}) or {})}
        names = {f.name for f in dataclasses.fields(cls)}
        if set(kw) - names:
            raise BadInput(f"anomaly config: unknown model/score keys {sorted(set(kw) - names)}")
        out = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()})
        lv = out.window_levels + out.pose_levels
        if out.window < 2 or not out.window_levels or not out.pose_levels or min(lv) < 1 \
                or max(lv) > out.diffusion_steps or min(out.window_draws, out.pose_draws) < 1 \
                or not 0.5 <= out.reference_quantile < 1 or not 1 <= out.grad_rows <= out.window \
                or len(out.pose_response_rad_nm) != 5 or min(out.pose_response_rad_nm) < 0 \
                or len(out.sensitivity_joints) != 5 or not out.gain_nm > 0 or not out.sharpness > 0:
            raise BadInput(f"anomaly config: need window >= 2, levels in [1, diffusion_steps], draws >= 1, "
                           f"reference_quantile in [0.5, 1), grad_rows in [1, window], 5 pose_response_rad_nm >= 0, "
                           f"5 sensitivity_joints, gain_nm > 0 and sharpness > 0, got {out}")
        return out


POSE_JOINTS = 4  # the pose term models J1..J4 (J5, forearm rotation, has no MyoArm counterpart and is held at 0)

# Standard-deviation floors of the window-term channels (q − q(t), q̇, θ − S₂q, θ̇, τ_e): below these a channel
# counts as constant, so that near-constant channels (J5) do not amplify sensor noise.
STD_FLOOR = (0.005,) * 5 + (0.05,) * 5 + (0.002,) * 3 + (0.05,) * 3 + (0.2,) * 5


def window_features(w: torch.Tensor) -> torch.Tensor:
    """The window term's channels of windows [B, W, 21]: q − q(newest), q̇, θ − S₂q (spring deflection), θ̇, τ_e.

    The absolute pose is left to the pose term; the window term sees how the interaction evolves."""
    q = w[:, :, 0:5]  # the layout of data.FEATURES: q 0:5, q̇ 5:10, θ 10:13, θ̇ 13:16, τ_e 16:21
    return torch.cat([q - q[:, -1:, :], w[:, :, 5:10], w[:, :, 10:13] - q[:, :, 2:5], w[:, :, 13:21]], dim=2)


def cosine_alpha_bar(steps: int, s: float = 0.008) -> torch.Tensor:
    """ᾱ_t for t = 1..steps (index t − 1), cosine schedule, clipped to [1e-4, 0.9999]."""
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return (f[1:] / f[0]).clamp(1e-4, 0.9999).float()


class Denoiser(nn.Module):
    """ε_θ(z_t, t): residual MLP with a sinusoidal embedding of t/T added in every block."""

    def __init__(self, dim: int, hidden: int, blocks: int, temb: int):
        super().__init__()
        self.temb_dim = temb
        self.inp = nn.Linear(dim, hidden)
        self.temb = nn.Sequential(nn.Linear(temb, hidden), nn.SiLU())
        self.blocks = nn.ModuleList([nn.Sequential(nn.LayerNorm(hidden), nn.SiLU(), nn.Linear(hidden, hidden))
                                     for _ in range(blocks)])
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.SiLU(), nn.Linear(hidden, dim))
        half = temb // 2
        self.register_buffer("freqs", torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half))

    def forward(self, z: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """z [B, D], tau = t/T [B] → ε̂ [B, D]."""
        a = tau[:, None] * 1000.0 * self.freqs[None, :]
        e = self.temb(torch.cat([torch.sin(a), torch.cos(a)], dim=1))
        h = self.inp(z)
        for blk in self.blocks:
            h = h + blk(h + e)
        return self.out(h)


class _ErrorTerm(nn.Module):
    """One denoising-error term: a DDPM denoiser over z ∈ R^dim and its fixed (level, draw) pairs."""

    def __init__(self, dim: int, hidden: int, blocks: int, temb: int, alpha_bar: torch.Tensor, levels, draws: int,
                 gen: torch.Generator, skip: bool = True):
        super().__init__()
        self.dim = dim
        self.steps = int(alpha_bar.shape[0])
        self.denoiser = Denoiser(dim, hidden, blocks, temb)
        self.register_buffer("alpha_bar", alpha_bar.clone())
        lv = torch.tensor(levels, dtype=torch.long).repeat_interleave(draws)
        self.register_buffer("levels", lv)
        self.register_buffer("lv_a", alpha_bar[lv - 1].sqrt()[:, None])
        self.register_buffer("lv_b", (1 - alpha_bar[lv - 1]).sqrt()[:, None])
        self.register_buffer("lv_tau", lv.float() / self.steps)
        self.register_buffer("eps", torch.randn(len(lv), dim, generator=gen))
        self.register_buffer("ref", torch.ones(()))
        self.skip = float(skip)

    def raw(self, z: torch.Tensor) -> torch.Tensor:
        """(1/K) Σ_k (1/dim) ‖ε_θ(√ᾱ_k z + √(1−ᾱ_k) ε_k, t_k) − ε_k‖² for z [B, dim] → [B]."""
        B, K = z.shape[0], self.eps.shape[0]
        zt = self.lv_a[None] * z[:, None, :] + self.lv_b[None] * self.eps[None]
        pred = self.denoiser(zt.reshape(B * K, self.dim), self.lv_tau.repeat(B)).reshape(B, K, self.dim)
        pred = pred + self.skip * self.lv_b[None] * zt
        return ((pred - self.eps[None]) ** 2).mean(dim=2).mean(dim=1)

    def loss(self, z: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """DDPM ε-loss at steps t [B] (1..T) with noise [B, dim]."""
        ab = self.alpha_bar[t - 1][:, None]
        zt = ab.sqrt() * z + (1 - ab).sqrt() * noise
        pred = self.denoiser(zt, t.float() / self.steps) + self.skip * (1 - ab).sqrt() * zt
        return ((pred - noise) ** 2).mean()


class AnomalyModel(nn.Module):
    """f_a as one module: normalisation + the window and pose DDPM terms + the calibrated score (module doc)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.window = int(cfg.window)
        self.nfeat = NFEAT
        self.dim = self.window * NFEAT
        self.tau_lo, self.tau_hi = TAU_E.start, TAU_E.stop
        self.q_lo, self.q_hi = Q.start, Q.stop
        self.npose = POSE_JOINTS
        self.grad_rows = int(cfg.grad_rows)
        self.register_buffer("pose_response", torch.tensor(cfg.pose_response_rad_nm, dtype=torch.float32))
        self.register_buffer("sens_mask", torch.tensor([float(bool(j)) for j in cfg.sensitivity_joints]))
        self.gain = float(cfg.gain_nm)
        self.sharpness = float(cfg.sharpness)
        self.register_buffer("win_mean", torch.zeros(NFEAT))
        self.register_buffer("win_std", torch.tensor(STD_FLOOR))
        self.register_buffer("pose_mean", torch.zeros(POSE_JOINTS))
        self.register_buffer("pose_scale", torch.tensor(float(cfg.pose_scale_rad)))
        ab = cosine_alpha_bar(int(cfg.diffusion_steps))
        gen = torch.Generator().manual_seed(int(cfg.seed))
        self.win = _ErrorTerm(self.dim, cfg.hidden, cfg.blocks, cfg.time_embedding, ab, cfg.window_levels,
                              cfg.window_draws, gen, cfg.skip)
        self.pose = _ErrorTerm(self.npose, cfg.pose_hidden, cfg.pose_blocks, cfg.time_embedding, ab,
                               cfg.pose_levels, cfg.pose_draws, gen, cfg.skip)

    @torch.jit.ignore
    def set_normalisation(self, windows: torch.Tensor, poses: torch.Tensor | None = None) -> None:
        """Window-term mean / std (floored) per channel from normal windows [M, W, 21]; the pose mean from
        ``poses`` [P, >=4] (q of J1..J4 first) if given, else from the windows' newest samples."""
        f = window_features(windows).reshape(-1, NFEAT)
        self.win_mean.copy_(f.mean(0))
        self.win_std.copy_(torch.maximum(f.std(0), torch.tensor(STD_FLOOR)))
        q = windows[:, -1, self.q_lo:self.q_lo + self.npose] if poses is None else poses[:, :self.npose]
        self.pose_mean.copy_(q.mean(0))

    def pose_z(self, q: torch.Tensor) -> torch.Tensor:
        """The pose term's input from q [B, >=4] (J1..J4 first): (q − mean) / pose_scale_rad."""
        return (q[:, :self.npose] - self.pose_mean) / self.pose_scale

    def inputs(self, w: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Windows [B, W, 21] (physical units) → (window-term z [B, D], pose-term z [B, 4])."""
        zw = (window_features(w) - self.win_mean) / self.win_std
        zp = self.pose_z(w[:, -1, self.q_lo:self.q_hi])
        return zw.reshape(w.shape[0], self.dim), zp

    def raw_terms(self, w: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Uncalibrated (window error [B], pose error [B]) of windows [B, W, 21]."""
        zw, zp = self.inputs(w)
        return self.win.raw(zw), self.pose.raw(zp)

    @torch.jit.export
    def error(self, w: torch.Tensor) -> torch.Tensor:
        """Calibrated denoising error e [B] of windows [B, W, 21]: √(½ ((r_win / ref_win)² + (r_pose / ref_pose)²))
        (1 = the ``reference_quantile`` of normal training windows)."""
        rw, rp = self.raw_terms(w)
        return torch.sqrt(0.5 * ((rw / self.win.ref) ** 2 + (rp / self.pose.ref) ** 2))

    def forward(self, w: torch.Tensor) -> torch.Tensor:
        """Anomaly score s [B] (N m) of windows [B, W, 21]: s = G softplus(β (e − 1)) / β (module doc)."""
        b = self.sharpness
        return self.gain * torch.nn.functional.softplus(b * (self.error(w) - 1.0)) / b

    @torch.jit.export
    def score_and_grad(self, w: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(s [], ∂s/∂τ_e [W, 5], ∂s/∂q [W, 5]) of one window [W, 21] (N m⁻¹ and rad⁻¹, per sample; the newest
        row of ∂s/∂τ_e is ∂f_a/∂τ_e at the current sample)."""
        x = w.detach().clone().requires_grad_(True)
        s = self.forward(x[None])[0]
        g = torch.autograd.grad([s], [x])[0]
        assert g is not None
        return s.detach(), g[:, self.tau_lo:self.tau_hi], g[:, self.q_lo:self.q_hi]

    @torch.jit.export
    def sensitivity(self, w: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """(s [], ∂f_a/∂τ_e [5]) of one window [W, 21]: the refiner's linearised score sensitivity to the
        robot-side interaction torque (module doc): over the newest ``grad_rows`` samples (a torque change the
        refiner holds over its horizon), directly and through the pose the wearer's arm takes under it,
        Σ_rows (∂s/∂τ_e − C_h ∂s/∂q) with C_h = ``pose_response`` (rad per N m of wearer-side torque)."""
        s, g_tau, g_q = self.score_and_grad(w)
        r = self.grad_rows
        return s, self.sens_mask * (g_tau[-r:].sum(0) - self.pose_response * g_q[-r:].sum(0))


def auroc(normal: "torch.Tensor | list | object", anomalous) -> float:
    """Area under the ROC curve of scores (anomalous should score higher), Mann–Whitney U with tied ranks."""
    import numpy as np
    from scipy.stats import rankdata

    a, b = np.asarray(normal, float).ravel(), np.asarray(anomalous, float).ravel()
    r = rankdata(np.concatenate([a, b]))
    return float((r[len(a):].sum() - len(b) * (len(b) + 1) / 2) / (len(a) * len(b)))


# ---------------------------------------------------------------------------------------------- TorchScript
def save_script(module: nn.Module, path: str | Path) -> torch.jit.ScriptModule:
    """``torch.jit.script`` the module (eval mode) and write it atomically; returns the scripted module.

    TorchScript is deprecated in torch 2.13 but still the only format that keeps the autograd-based
    :meth:`AnomalyModel.score_and_grad` in one CPU file loadable without this package; its warnings are muted."""
    import io
    import warnings

    from atp_warp.config import atomic_write

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.script(module.eval())
        buf = io.BytesIO()
        torch.jit.save(scripted, buf)
    atomic_write(path, buf.getvalue())
    return scripted


def load_script(path: str | Path) -> torch.jit.ScriptModule:
    """Load a TorchScript file on the CPU (missing file ⇒ BadInput)."""
    import warnings

    p = Path(path)
    if not p.is_file():
        raise BadInput(f"{p}: model file not found (train one: python -m atp_warp.control.anomaly.train --out DIR)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            return torch.jit.load(str(p), map_location="cpu").eval()
        except RuntimeError:
            raise BadInput(f"{p}: not a TorchScript model file") from None


class FeatureWindow:
    """Ring buffer of the last ``window`` feature samples (push one every 10 ms, i.e. at the score rate)."""

    def __init__(self, window: int):
        self.buf = np.zeros((window, NFEAT), np.float32)
        self.count = 0

    def push(self, q, qd, theta, theta_d, tau_e) -> None:
        """Append one sample: q, q̇ [5], θ, θ̇ [3] (SEA motors J3..J5), τ_e [5] (robot side, N m)."""
        self.buf[:-1] = self.buf[1:]
        self.buf[-1] = np.concatenate([q, qd, theta, theta_d, tau_e])
        self.count += 1

    @property
    def full(self) -> bool:
        return self.count >= len(self.buf)

    def array(self) -> np.ndarray:
        """The window [W, 21], oldest sample first (a copy)."""
        return self.buf.copy()


class AnomalyScorer:
    """CPU runtime of the exported f_a (``assets/anomaly/anomaly.pt``), for the refiner at ``rate_hz``.

    ``score(window) -> s`` and ``score_and_grad(window) -> (s, ds_dtau_e [5])``: window [W, 21] in physical
    units (:data:`.data.FEATURES`, oldest first, sampled at 100 Hz), ∂s/∂τ_e w.r.t. the newest sample's τ_e, the
    robot-side interaction torque (N m⁻¹). The refiner's τ_d is wearer side (τ_e ≈ −τ_d under tracking), so it
    takes this gradient with ``grad_sign: -1``. ``score_and_grads`` returns the per-sample gradients w.r.t. τ_e
    and q [W, 5] each; their column sum is the sensitivity to an offset held over the whole window, which on the
    held-out collisions points along τ_e more often than the newest row does (85 % against 65 % of windows).
    A window of the wrong shape or with a non-finite value gives ``BadInput``.
    """

    rate_hz = 100.0

    def __init__(self, path: str | Path | None = None):
        from atp_warp.config import ASSETS

        torch.set_num_threads(1)
        self.module = load_script(ASSETS / "anomaly" / "anomaly.pt" if path is None else path)
        self.window = int(self.module.window)

    def _tensor(self, window) -> torch.Tensor:
        w = np.asarray(window, np.float32)
        if w.shape != (self.window, NFEAT) or not np.all(np.isfinite(w)):
            raise BadInput(f"anomaly window must be finite [{self.window}, {NFEAT}], got shape {w.shape}")
        return torch.from_numpy(w)

    def score(self, window) -> float:
        with torch.no_grad():
            return float(self.module(self._tensor(window)[None])[0])

    def score_and_grads(self, window) -> tuple[float, np.ndarray, np.ndarray]:
        """(s, ∂s/∂τ_e [W, 5], ∂s/∂q [W, 5]) of one window."""
        s, g_tau, g_q = self.module.score_and_grad(self._tensor(window))
        return float(s), g_tau.numpy().astype(float), g_q.numpy().astype(float)

    def score_and_grad(self, window) -> tuple[float, np.ndarray]:
        """(s, ∂f_a/∂τ_e [5]): what the refiner's linearised score needs (:meth:`AnomalyModel.sensitivity`; a
        model file without it: ∂s/∂τ_e of the newest sample)."""
        if hasattr(self.module, "sensitivity"):
            s, g = self.module.sensitivity(self._tensor(window))
            return float(s), g.numpy().astype(float)
        s, g_tau, _ = self.score_and_grads(window)
        return s, g_tau[-1]
