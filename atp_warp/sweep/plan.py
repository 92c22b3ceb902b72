"""Sweep configs (``configs/sweeps/*.yaml``): which pairs to run, checked completely before anything runs.

Schema (unknown keys are errors)::

    name: paper_tanks            # optional label
    seconds: 5.0                 # simulated seconds per pair (CLI --seconds overrides)
    seed: 0                      # random sampling seed (--seed)
    chunk: 4096                  # pairs per batch at most (--chunk): device memory
    tolerance_j: 0.05            # passive ⇔ passivity margin ≥ −tolerance (CONTRACTS §3)
    motions: "synthetic:train"   # the wearers' clip library (default: configs/wearer.yaml motion.spec)
    base: {name: value, ...}     # fixed values for every pair (any parameter of params.py)
    grid: {name: [v1, v2, ...], ...}            # either: the Cartesian product, in the order given
    random:                                     # or: n independent draws per parameter
      n: 10000
      params: {name: {uniform: [lo, hi]} | {loguniform: [lo, hi]} | {integer: [lo, hi]} | {choice: [...]}}

Pair i is the i-th point of the grid (last name fastest) or the i-th draw. Every pair is built
(:func:`.params.build_pair`: out-of-range values ⇒ :class:`BadInput` naming the pair and key); pairs whose
gains break the conditions of the passivity proof are *rejected* (listed, not simulated).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from atp_warp.config import BadInput, load_config, load_yaml
from atp_warp.control.passivity.gains import control_dt

from .params import Pair, build_pair, check_name, gain_violations

TOP_KEYS = {"name", "seconds", "seed", "chunk", "tolerance_j", "motions", "base", "grid", "random"}
DISTS = ("uniform", "loguniform", "integer", "choice")


@dataclasses.dataclass
class SweepConfig:
    path: str
    name: str
    seconds: float
    seed: int
    chunk: int
    tolerance_j: float
    motions: str
    base: dict[str, Any]
    mode: str  # grid | random
    params: dict[str, Any]  # grid: name → values; random: name → {dist: args}
    n: int  # number of pairs (before --limit)

    @property
    def swept(self) -> list[str]:
        return list(self.params)


def _pos(v: Any, key: str, src: str, kind=float, positive: bool = True) -> Any:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
    if kind is int:
        ok = ok and float(v).is_integer()
    if not ok or (positive and v <= 0) or (not positive and v < 0):
        raise BadInput(f"{src}: {key} must be a {'positive ' if positive else 'non-negative '}"
                       f"{'integer' if kind is int else 'number'}, got {v!r}")
    return kind(v)


def _check_dist(name: str, spec: Any, src: str) -> None:
    where = f"{src}: random.params.{name}"
    if isinstance(spec, list):
        spec = {"choice": spec}
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTS:
        raise BadInput(f"{where}: expected one of {{{', '.join(DISTS)}: ...}}, got {spec!r}")
    (dist, arg), = spec.items()
    if dist == "choice":
        if not isinstance(arg, list) or not arg:
            raise BadInput(f"{where}: choice needs a non-empty list")
        return
    if (not isinstance(arg, list) or len(arg) != 2
            or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and np.isfinite(a) for a in arg)
            or arg[0] > arg[1]):
        raise BadInput(f"{where}: {dist} needs [lo, hi] with finite lo <= hi, got {arg!r}")
    if dist == "loguniform" and arg[0] <= 0:
        raise BadInput(f"{where}: loguniform needs 0 < lo, got {arg!r}")
    if dist == "integer" and not all(float(a).is_integer() for a in arg):
        raise BadInput(f"{where}: integer needs whole-number bounds, got {arg!r}")


def load_sweep(path: str | Path, seconds: float | None = None, seed: int | None = None,
               chunk: int | None = None) -> SweepConfig:
    """Parse and check a sweep config (names, value lists, distributions); CLI values override the file's."""
    p = Path(path)
    cfg = load_yaml(p)
    src = str(p)
    unknown = sorted(set(cfg) - TOP_KEYS)
    if unknown:
        raise BadInput(f"{src}: unknown key(s) {unknown} (allowed: {sorted(TOP_KEYS)})")
    if ("grid" in cfg) == ("random" in cfg):
        raise BadInput(f"{src}: give exactly one of 'grid' or 'random'")
    base = cfg.get("base") or {}
    if not isinstance(base, dict):
        raise BadInput(f"{src}: base must be a mapping of parameter: value")
    for k in base:
        check_name(k, f"{src}: base")
    if "grid" in cfg:
        mode, params = "grid", cfg["grid"]
        if not isinstance(params, dict) or not params:
            raise BadInput(f"{src}: grid is empty (give parameter: [values, ...])")
        n = 1
        for k, vals in params.items():
            check_name(k, f"{src}: grid")
            if not isinstance(vals, list):
                raise BadInput(f"{src}: grid.{k} must be a list of values, got {vals!r}")
            if not vals:
                raise BadInput(f"{src}: grid.{k} is empty")
            n *= len(vals)
    else:
        mode, r = "random", cfg["random"]
        if not isinstance(r, dict) or set(r) - {"n", "params"}:
            raise BadInput(f"{src}: random must be a mapping with n and params")
        n = _pos(r.get("n"), "random.n", src, int)
        params = r.get("params")
        if not isinstance(params, dict) or not params:
            raise BadInput(f"{src}: random.params is empty (give parameter: {{uniform: [lo, hi]}}, ...)")
        for k, spec in params.items():
            check_name(k, f"{src}: random.params")
            _check_dist(k, spec, src)
    clash = sorted(set(base) & set(params))
    if clash:
        raise BadInput(f"{src}: {clash} both in base and swept")
    motions = cfg.get("motions", load_config("wearer").get("motion", {}).get("spec", "synthetic:train"))
    if not isinstance(motions, str) or not motions:
        raise BadInput(f"{src}: motions must be a motion spec string, got {motions!r}")
    return SweepConfig(
        path=src, name=str(cfg.get("name", p.stem)),
        seconds=_pos(cfg.get("seconds", 5.0) if seconds is None else seconds, "seconds", src),
        seed=_pos(cfg.get("seed", 0) if seed is None else seed, "seed", src, int, positive=False),
        chunk=_pos(cfg.get("chunk", 4096) if chunk is None else chunk, "chunk", src, int),
        tolerance_j=_pos(cfg.get("tolerance_j", 0.05), "tolerance_j", src, positive=False),
        motions=motions, base=dict(base), mode=mode, params=dict(params), n=n)


def assignments(cfg: SweepConfig, limit: int | None = None) -> list[dict[str, Any]]:
    """The swept values of pairs 0..n−1 (or the first ``limit``), without the base values."""
    n = cfg.n if limit is None else min(cfg.n, limit)
    names = cfg.swept
    if cfg.mode == "grid":
        pts = itertools.islice(itertools.product(*(cfg.params[k] for k in names)), n)
        return [dict(zip(names, pt)) for pt in pts]
    rng = np.random.default_rng(cfg.seed)
    cols = {}
    for k in names:  # one stream per parameter, in config order: pair i's draw does not depend on the limit
        spec = cfg.params[k]
        (dist, arg), = ({"choice": spec} if isinstance(spec, list) else spec).items()
        if dist == "uniform":
            v = rng.uniform(arg[0], arg[1], cfg.n)
        elif dist == "loguniform":
            v = np.exp(rng.uniform(np.log(arg[0]), np.log(arg[1]), cfg.n))
        elif dist == "integer":
            v = rng.integers(int(arg[0]), int(arg[1]) + 1, cfg.n)
        else:
            v = [arg[j] for j in rng.integers(0, len(arg), cfg.n)]
        cols[k] = [x.item() if isinstance(x, np.generic) else x for x in v[:n]]
    return [{k: cols[k][i] for k in names} for i in range(n)]


@dataclasses.dataclass
class Plan:
    """The checked pairs of a sweep: ``pairs`` (id, swept values, :class:`Pair`) to simulate and ``rejected``
    (id, swept values, violated conditions) that break the gain or tank conditions."""

    cfg: SweepConfig
    pairs: list[tuple[int, dict[str, Any], Pair]]
    rejected: list[dict[str, Any]]


def make_plan(cfg: SweepConfig, clips: Sequence[str], limit: int | None = None) -> Plan:
    """Build every pair (BadInput on the first out-of-range value) and sort out the gain/tank-condition rejects."""
    pairs, rejected, dt = [], [], control_dt()
    for i, a in enumerate(assignments(cfg, limit)):
        pr = build_pair({**cfg.base, **a}, clips, i, where=f"{cfg.path}: pair {i}")
        bad = gain_violations(pr.gains, pr.tanks, dt)
        if bad:
            rejected.append({"pair": i, "params": a, "violated": bad})
        else:
            pairs.append((i, a, pr))
    return Plan(cfg, pairs, rejected)
