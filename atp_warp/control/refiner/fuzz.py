"""Fuzzing the safe refiner (issue 6.5): random inputs with NaN, Inf and huge values; every output must be
finite, inside T, and within Δt·U of the torque it starts from.

    python -m atp_warp.control.refiner.fuzz --n 1000000 --out runs/fuzz.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from tqdm import tqdm

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput, atomic_write

from .qp import RefinerConfig
from .safe import SafeRefiner

_SPECIAL = np.array([np.nan, np.inf, -np.inf, 1e30, -1e30, 1e300, -1e300, 0.0])


def _corrupt(rng: np.random.Generator, x: np.ndarray, p: float) -> np.ndarray:
    x = np.array(x, dtype=np.float64)
    mask = rng.random(x.shape) < p
    x[mask] = rng.choice(_SPECIAL, size=int(mask.sum()))
    return x


def fuzz(n: int, seed: int = 0, p_bad: float = 0.02, progress: bool = False) -> dict:
    """Run ``n`` refiner steps on random inputs; returns the counts and the worst violations (all must be 0)."""
    cfg = RefinerConfig.load()
    ref = SafeRefiner(cfg)
    rng = np.random.default_rng(seed)
    N, nj = cfg.horizon, cfg.n_joints
    scale = np.maximum(np.abs(cfg.tau_min), np.abs(cfg.tau_max))
    worst = {"nonfinite_out": 0, "t_violation_nm": 0.0, "u_violation_nm_s": 0.0}
    t0 = time.perf_counter()
    for _ in tqdm(range(n), disable=not progress, mininterval=1.0, desc="fuzz"):
        tau_r = rng.normal(0, 1, (N, nj)) * scale * rng.choice([0.1, 1.0, 5.0])
        s, grad = rng.normal(0, 1) * rng.choice([0.1, 10.0]), rng.normal(0, 1, nj) * rng.choice([0.01, 1.0, 100.0])
        closed_loop = rng.random() < 0.9
        tau_prev = ref.tau_safe.copy() if closed_loop else rng.normal(0, 1, nj) * scale * 2
        tau_r, tau_prev, grad = _corrupt(rng, tau_r, p_bad / 10), _corrupt(rng, tau_prev, p_bad), _corrupt(rng, grad, p_bad)
        if rng.random() < p_bad:
            s = float(rng.choice(_SPECIAL))
        start = np.clip(tau_prev, cfg.tau_min, cfg.tau_max) if np.isfinite(tau_prev).all() else ref.tau_safe.copy()
        out = ref.step(tau_r, s, grad, tau_prev)
        if not np.isfinite(out).all():
            worst["nonfinite_out"] += 1
            continue
        worst["t_violation_nm"] = max(worst["t_violation_nm"], float(np.max(np.maximum(out - cfg.tau_max, cfg.tau_min - out))))
        du = (out - start) / cfg.dt
        worst["u_violation_nm_s"] = max(worst["u_violation_nm_s"], float(np.max(np.maximum(du - cfg.u_max, cfg.u_min - du))))
    wall = time.perf_counter() - t0
    worst["t_violation_nm"] = max(worst["t_violation_nm"], 0.0)
    worst["u_violation_nm_s"] = max(worst["u_violation_nm_s"], 0.0)
    return {"n": n, "seed": seed, "p_bad": p_bad, "counts": dict(ref.counts), **worst, "wall_s": wall,
            "us_per_step": 1e6 * wall / n}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--p-bad", type=float, default=0.02, help="probability of a corrupted entry")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.n < 1 or not 0 <= args.p_bad <= 1:
        raise BadInput("--n must be >= 1 and --p-bad in [0, 1]")
    res = fuzz(args.n, args.seed, args.p_bad, progress=True)
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        atomic_write(args.out, text + "\n")
    ok = res["nonfinite_out"] == 0 and res["t_violation_nm"] <= 1e-9 and res["u_violation_nm_s"] <= 1e-6
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
