"""Run a sweep plan in chunks and write the CONTRACTS §3 outputs (results.csv, summary.json), plots and rerun logs.

Chunks: pairs are grouped by refiner configuration (the batched refiner bakes its weights) in pair order and
cut into batches of at most ``chunk`` pairs. After every finished chunk ``results.csv`` (the rows so far, by
pair id) and ``summary.json`` (``complete: false``, ``chunks_done``) are rewritten atomically, so a run that
fails or is stopped leaves the finished chunks' rows and says so (``complete``, ``stopped``, ``error``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from atp_warp.config import BadInput, atomic_write

from .plan import Plan

METRICS = ("torque_rmse_nm", "port_energy_j", "storage_initial_j", "tank_min_j", "tank_depleted_s",
           "passivity_margin_j", "passive", "nan")
MAX_STDERR_REJECTS = 20


def fmt(v: Any) -> str:
    """A swept value or metric as a CSV cell (floats to 9 significant digits, lists joined by ';')."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "nan" if not math.isfinite(v) else f"{float(v):.9g}"
    if isinstance(v, (list, tuple)):
        return ";".join(fmt(x) for x in v)
    return str(v)


def chunks(plan: Plan, chunk: int) -> list[list[int]]:
    """Indices into ``plan.pairs``: same refiner configuration per chunk, at most ``chunk`` pairs each."""
    groups: dict[tuple, list[int]] = {}
    for j, (_, _, pr) in enumerate(plan.pairs):
        groups.setdefault(pr.refiner_key(), []).append(j)
    out = []
    for idx in groups.values():
        out += [idx[a:a + chunk] for a in range(0, len(idx), chunk)]
    return out


def rows_of(plan: Plan, idx: Sequence[int], res, tol: float) -> list[dict[str, Any]]:
    """One CSV row per simulated pair of a chunk (the pair id, its swept values, the metrics)."""
    rows = []
    for k, j in enumerate(idx):
        pid, assign, _ = plan.pairs[j]
        nan = bool(res.nonfinite[k] or not np.isfinite(res.passivity_margin_j[k]))
        flagged = bool(res.flags[k] != 0)  # safe torque off at least once (bad input or a diverging loop)
        m = float(res.passivity_margin_j[k])
        row = {"pair": pid, **{name: assign[name] for name in plan.cfg.swept}}
        row.update(torque_rmse_nm=float(res.torque_rmse_nm[k]), port_energy_j=float(res.port_energy_j[k]),
                   storage_initial_j=float(res.storage_initial_j[k]), tank_min_j=float(res.tank_min_j[k]),
                   tank_depleted_s=float(res.tank_depleted_s[k]), passivity_margin_j=m,
                   passive=bool(not nan and not flagged and m >= -tol), nan=nan, flagged=flagged)
        rows.append(row)
    return rows


def write_csv(path: Path, columns: Sequence[str], rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in sorted(rows, key=lambda r: r["pair"]):
        w.writerow([fmt(r[c]) for c in columns])
    atomic_write(path, buf.getvalue())


def summarize(plan: Plan, rows: list[dict[str, Any]], info: dict[str, Any]) -> dict[str, Any]:
    """summary.json: the CONTRACTS §3 counts plus the run's description (``info``)."""
    return {
        "pairs": len(rows), "passive_pairs": sum(r["passive"] for r in rows), "nan_pairs": sum(r["nan"] for r in rows),
        "flagged_pairs": sum(r.get("flagged", False) for r in rows),
        "rejected_pairs": len(plan.rejected), **info, "rejected": plan.rejected,
    }


def run(plan: Plan, tab, out: Path, device: str, chunk: int, rrd_dir: Path | None = None,
        rrd_pairs: Sequence[int] = (), progress: bool = True, log: Callable[[str], None] | None = None,
        t_start: float | None = None) -> dict:
    """Simulate every planned pair, write the outputs, return the summary (see the module docstring).

    ``wall_s`` counts from ``t_start`` (``time.perf_counter()``; default: now), ``sim_wall_s`` only the batches,
    ``pair_steps_per_s`` = simulated pair-steps / ``sim_wall_s``."""
    import warp as wp

    from .pairs_warp import PairBatch

    log = log or (lambda s: print(s, file=sys.stderr))
    cfg = plan.cfg
    t_start = time.perf_counter() if t_start is None else t_start
    dev = wp.get_device(device)
    from atp_warp.control.passivity.gains import control_dt

    dt = control_dt()
    steps = int(round(cfg.seconds / dt))
    parts = chunks(plan, chunk)
    columns = ["pair", *cfg.swept, *METRICS]
    info: dict[str, Any] = {
        "config": cfg.path, "name": cfg.name, "device": str(dev), "device_name": _device_name(dev),
        "mode": cfg.mode, "swept": cfg.swept, "columns": columns, "seconds": cfg.seconds, "control_dt_s": dt,
        "seed": cfg.seed, "tolerance_j": cfg.tolerance_j, "motions": cfg.motions, "clips": list(tab.names),
        "clips_skipped": list(tab.skipped), "chunk": chunk, "chunks": len(parts), "chunks_done": 0,
        "complete": False, "wall_s": 0.0, "sim_wall_s": 0.0, "pair_steps": 0, "pair_steps_per_s": 0.0,
    }
    rows: list[dict[str, Any]] = []
    traces: dict[int, np.ndarray] = {}
    bar = _bar(len(plan.pairs) * steps, progress)
    sim_s = 0.0
    try:
        for c, idx in enumerate(parts):
            want = [k for k, j in enumerate(idx) if plan.pairs[j][0] in rrd_pairs]
            t0 = time.perf_counter()
            batch = PairBatch([plan.pairs[j][2] for j in idx], tab, device=dev, log=want)
            res = batch.run(steps, progress=bar.update if bar else None)
            sim_s += time.perf_counter() - t0
            rows += rows_of(plan, idx, res, cfg.tolerance_j)
            for k in want:
                traces[plan.pairs[idx[k]][0]] = res.traces[k]
            info.update(chunks_done=c + 1, pair_steps=len(rows) * res.steps, sim_wall_s=sim_s,
                        pair_steps_per_s=len(rows) * res.steps / max(sim_s, 1e-9),
                        wall_s=time.perf_counter() - t_start)
            _write(out, columns, plan, rows, info)
    except BaseException as e:  # a failed or stopped chunk: keep the finished rows, say so
        stopped = "interrupted" if isinstance(e, KeyboardInterrupt) else "error"
        info.update(stopped=stopped, error=f"{type(e).__name__}: {e}"[:500], wall_s=time.perf_counter() - t_start)
        _write(out, columns, plan, rows, info)
        log(f"sweep stopped ({stopped}) after {info['chunks_done']} of {len(parts)} chunks; "
            f"{len(rows)} rows kept in {out / 'results.csv'}")
        raise
    finally:
        if bar:
            bar.close()
    info["plots"] = plot(out, cfg.swept, rows, cfg.tolerance_j)
    if rrd_dir is not None and rrd_pairs:
        from .rrd import write_rrds

        info["rrd"] = write_rrds(rrd_dir, traces, dt)
    info.update(complete=True, wall_s=time.perf_counter() - t_start)
    return _write(out, columns, plan, rows, info)


def _write(out: Path, columns, plan: Plan, rows, info) -> dict:
    summary = summarize(plan, rows, info)
    write_csv(out / "results.csv", columns, rows)
    atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _bar(total: int, on: bool):
    if not on:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="pair-step", unit_scale=True, file=sys.stderr, dynamic_ncols=True,
                desc="sweep")


def _device_name(dev) -> str:
    if dev.is_cuda:
        return dev.name
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    try:
        from _common import cpu_name

        return cpu_name()
    except ImportError:  # pragma: no cover - the bench folder travels with the package (editable install)
        return "cpu"
    finally:
        sys.path.pop(0)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")


def plot(out: Path, swept: Sequence[str], rows: list[dict[str, Any]], tol: float) -> list[str]:
    """One PNG per swept parameter: torque RMSE and passivity margin against it (passive pairs in blue)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    if not rows:
        return files
    rmse = np.array([r["torque_rmse_nm"] for r in rows])
    margin = np.array([r["passivity_margin_j"] for r in rows])
    passive = np.array([r["passive"] for r in rows])
    for name in swept:
        vals = [r[name] for r in rows]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)
        if numeric:
            x = np.array(vals, float)
            ticks = None
        else:
            cats = sorted({fmt(v) for v in vals})
            x = np.array([cats.index(fmt(v)) for v in vals], float)
            ticks = cats
        fig, ax = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
        for a, y, lab in ((ax[0], rmse, "torque RMSE [N m]"), (ax[1], margin, "passivity margin [J]")):
            a.scatter(x[passive], y[passive], s=12, c="tab:blue", label="passive")
            a.scatter(x[~passive], y[~passive], s=12, c="tab:red", marker="x", label="not passive / NaN")
            a.set_ylabel(lab)
            a.grid(alpha=0.3)
        ax[1].axhline(-tol, color="k", lw=0.8, ls="--", label=f"-tolerance ({tol:g} J)")
        ax[1].legend(fontsize=8, loc="best")
        ax[1].set_xlabel(name)
        if ticks is not None:
            ax[1].set_xticks(range(len(ticks)), ticks, rotation=30, fontsize=8)
        fig.suptitle(f"{len(rows)} pairs: torque RMSE and passivity margin vs {name}", fontsize=10)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        fname = f"plot_{_safe(name)}.png"
        atomic_write(out / fname, buf.getvalue())
        files.append(fname)
    return files


def check_rrd_pairs(plan: Plan, pairs: Sequence[int]) -> None:
    """Every --rrd-pairs id must be a simulated pair of the plan."""
    ok = {pid for pid, _, _ in plan.pairs}
    rej = {r["pair"] for r in plan.rejected}
    for p in pairs:
        if p in rej:
            raise BadInput(f"--rrd-pairs: pair {p} is rejected by the gain conditions (not simulated)")
        if p not in ok:
            raise BadInput(f"--rrd-pairs: no pair {p} (the sweep has pairs 0..{len(ok) + len(rej) - 1})")
