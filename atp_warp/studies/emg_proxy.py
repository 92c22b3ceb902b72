"""Muscle activation as the EMG proxy, its normalisation, and the % change statistics of the EMG study.

Signal. Surface EMG, rectified and low-pass filtered, tracks the neural drive of the muscles under the electrode;
MuJoCo's muscle activation ``act`` (first-order excitation→activation dynamics, τ_act 10 ms / τ_deact 40 ms) is
that quantity in the model (``signal: ctrl`` takes the excitation instead).

Grouping (``configs/emg.yaml`` ``emg.groups``; the paper's electrodes): BB = BIClong + BICshort,
TB = TRIlong + TRIlat + TRImed, DELT = DELT1 + DELT2 + DELT3. A group's signal at time t is the weighted mean of
its muscles' activations, e_g(t) = Σ_m w_m a_m(t) / Σ_m w_m, with w_m = 1 (``weighting: equal``) or the peak
isometric force F_max,m (``weighting: fmax``).

Normalisation (the paper's MVC). A Hill-type muscle at maximal voluntary contraction is fully activated, so the
MVC level of every group is ``mvc`` = 1 and %MVC = 100 e_g / mvc. A trial's level is the time mean of %MVC over
the trial's EMG window (:func:`trial_levels`). Any per-group normalisation constant (this one, or the maximum of a
maximal-effort reference task) cancels in the % change against no exoskeleton, which is what the study reports.

% change. Trials are paired: the same (seed, repetition) draws the same motion in every condition, so
Δ = 100 (E_cond / E_no_exo − 1) per pair; :func:`pct_change` summarises the pairs (mean, std, min, max, n) and
also gives the change of the means, 100 (mean E_cond / mean E_no_exo − 1). A pair whose no-exo level is below
``baseline_floor_mvc_pct`` has no % change (the muscle is silent; the ratio would be noise) and is counted.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atp_warp.config import BadInput

SIGNALS = ("act", "ctrl")
WEIGHTINGS = ("equal", "fmax")


@dataclasses.dataclass(frozen=True)
class EMGProxy:
    """Group weights [n_groups, 24]: e = W a gives the group signals of an activation vector a [24]."""

    groups: tuple[str, ...]
    W: np.ndarray  # rows sum to 1
    signal: str = "act"
    mvc: float = 1.0
    floor_pct: float = 1.0

    @classmethod
    def from_config(cls, emg_cfg: dict, muscle_names: tuple[str, ...], fmax: np.ndarray | None = None) -> EMGProxy:
        groups = emg_cfg.get("groups")
        if not isinstance(groups, dict) or not groups:
            raise BadInput("emg config: emg.groups must be a non-empty mapping of group -> muscle names")
        weighting = emg_cfg.get("weighting", "equal")
        if weighting not in WEIGHTINGS:
            raise BadInput(f"emg config: emg.weighting {weighting!r} is not one of {', '.join(WEIGHTINGS)}")
        signal = emg_cfg.get("signal", "act")
        if signal not in SIGNALS:
            raise BadInput(f"emg config: emg.signal {signal!r} is not one of {', '.join(SIGNALS)}")
        if weighting == "fmax" and fmax is None:
            raise BadInput("emg config: weighting fmax needs the muscles' peak forces")
        W = np.zeros((len(groups), len(muscle_names)))
        for i, (g, names) in enumerate(groups.items()):
            if not names:
                raise BadInput(f"emg config: emg.groups.{g} is empty")
            for n in names:
                if n not in muscle_names:
                    raise BadInput(f"emg config: emg.groups.{g}: {n!r} is not a MyoArm-24 muscle "
                                   f"({', '.join(muscle_names)})")
                k = muscle_names.index(n)
                W[i, k] = 1.0 if weighting == "equal" else float(fmax[k])
            W[i] /= W[i].sum()
        mvc = float(emg_cfg.get("mvc", 1.0))
        floor = float(emg_cfg.get("baseline_floor_mvc_pct", 1.0))
        if not mvc > 0 or floor < 0:
            raise BadInput("emg config: emg.mvc must be > 0 and baseline_floor_mvc_pct >= 0")
        return cls(tuple(groups), W, signal, mvc, floor)

    def mvc_pct(self, act: np.ndarray) -> np.ndarray:
        """%MVC of every group: act [..., 24] → [..., n_groups]."""
        return 100.0 * (np.asarray(act, float) @ self.W.T) / self.mvc


def trial_levels(proxy: EMGProxy, act: np.ndarray, t: np.ndarray, window_s: tuple[float, float]) -> np.ndarray:
    """Mean %MVC per group [n_groups] of one trial: act [T, 24] sampled at times t [T], mean over t0 ≤ t ≤ t1."""
    t = np.asarray(t, float)
    sel = (t >= window_s[0] - 1e-9) & (t <= window_s[1] + 1e-9)
    if not sel.any():
        raise ValueError(f"EMG window {window_s} holds no sample of the trial")
    return proxy.mvc_pct(np.asarray(act, float)[sel]).mean(axis=0)


def _summary(x: np.ndarray) -> dict:
    x = np.asarray(x, float)
    if len(x) == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(x.mean()), "std": float(x.std(ddof=1)) if len(x) > 1 else 0.0,
            "min": float(x.min()), "max": float(x.max()), "n": len(x)}


def level_summary(levels: np.ndarray) -> dict:
    """Mean, std (n − 1), min, max, n of trial levels (%MVC)."""
    return _summary(levels)


def pct_change(cond: np.ndarray, base: np.ndarray, floor_pct: float) -> dict:
    """Paired % change of trial levels ``cond`` against ``base`` (same order of trials); module docstring."""
    cond, base = np.asarray(cond, float), np.asarray(base, float)
    ok = base >= floor_pct
    d = 100.0 * (cond[ok] / base[ok] - 1.0)
    out = _summary(d)
    out["per_trial"] = [float(v) if k else None for k, v in zip(ok, np.where(ok, 100.0 * (cond / np.where(ok, base, 1.0) - 1.0), 0.0))]
    out["below_floor"] = int((~ok).sum())
    out["change_of_means"] = float(100.0 * (cond.mean() / base.mean() - 1.0)) if base.mean() >= floor_pct else None
    return out
