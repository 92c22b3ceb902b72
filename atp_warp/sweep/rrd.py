"""rerun logs of chosen sweep pairs: ``DIR/pair_<id>.rrd`` (``sweep.py --rrd DIR --rrd-pairs 0,5``).

Timeline ``sim_time`` (one sample per control step). Entities: ``torque/J<k>/tau_d`` and ``torque/J<k>/tau_e``
(robot side, N m), ``tank/H_f``, ``tank/H_o`` (J), ``tank/lambda_f``, ``tank/lambda_o``, ``port/power_w``
(q̇ᵀτ_e into the robot), ``port/passivity_margin_j`` (running W + S₀ + T₀ − S − T), ``joint/J<k>/q`` and
``joint/J<k>/q_intention``; ``anomaly/score`` (the trained f_a at 100 Hz) when ``assets/anomaly/anomaly.pt``
exists. Each file is written under a temp name and renamed when complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .pairs_warp import TRACE_FIELDS

_I = {n: i for i, n in enumerate(TRACE_FIELDS)}
_SERIES = ([(f"torque/J{j}/tau_d", f"tau_d{j}") for j in range(1, 6)]
           + [(f"torque/J{j}/tau_e", f"tau_e{j}") for j in range(1, 6)]
           + [("tank/H_f", "H_f"), ("tank/H_o", "H_o"), ("tank/lambda_f", "lam_f"), ("tank/lambda_o", "lam_o"),
              ("port/power_w", "port_power"), ("port/passivity_margin_j", "margin")]
           + [(f"joint/J{j}/q", f"q{j}") for j in range(1, 6)]
           + [(f"joint/J{j}/q_intention", f"q_int{j}") for j in range(1, 6)])


def anomaly_scores(tr: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(times, scores) of the trained anomaly score f_a over the trace at its 100 Hz rate, or None when no
    trained model is shipped (``assets/anomaly/anomaly.pt``)."""
    from atp_warp.config import ASSETS

    if not (ASSETS / "anomaly" / "anomaly.pt").is_file():
        return None
    from atp_warp.control.anomaly.model import AnomalyScorer

    sc = AnomalyScorer()
    every = int(round(1.0 / (sc.rate_hz * dt)))
    cols = ([_I[f"q{j}"] for j in range(1, 6)] + [_I[f"qd{j}"] for j in range(1, 6)]
            + [_I[f"theta{j}"] for j in range(3, 6)] + [_I[f"theta_d{j}"] for j in range(3, 6)]
            + [_I[f"tau_e{j}"] for j in range(1, 6)])
    feat = tr[::every][:, cols]
    W = sc.window
    times, scores = [], []
    for e in range(W, len(feat) + 1):
        win = feat[e - W:e]
        if np.all(np.isfinite(win)):
            times.append((e - 1) * every * dt)
            scores.append(sc.score(win))
    return np.array(times), np.array(scores)


def write_rrd(path: Path, tr: np.ndarray, dt: float, app_id: str = "atp_warp_sweep") -> dict:
    """One pair's trace [steps, NTRACE] to ``path``; returns what was logged."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    rec = rr.RecordingStream(app_id, recording_id=path.stem)
    rec.save(str(tmp))
    t = np.arange(len(tr)) * dt
    rec.set_time("sim_time", duration=0.0)
    for entity, field in _SERIES:
        rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=t)],
                         columns=rr.Scalars.columns(scalars=tr[:, _I[field]].astype(np.float64)))
    info = {"file": str(path), "samples": int(len(tr)), "entities": [e for e, _ in _SERIES]}
    an = anomaly_scores(tr, dt)
    if an is None:
        info["anomaly"] = "not logged: no trained anomaly model (assets/anomaly/anomaly.pt)"
    elif len(an[0]):
        rec.send_columns("anomaly/score", indexes=[rr.TimeColumn("sim_time", duration=an[0])],
                         columns=rr.Scalars.columns(scalars=an[1]))
        info["entities"].append("anomaly/score")
    rec.flush()
    if hasattr(rr, "disconnect"):
        rr.disconnect(rec)
    os.replace(tmp, path)
    return info


def write_rrds(out: Path, traces: dict[int, np.ndarray], dt: float) -> list[dict]:
    """``out/pair_<id>.rrd`` for every traced pair."""
    return [{"pair": p, **write_rrd(Path(out) / f"pair_{p}.rrd", tr, dt)} for p, tr in sorted(traces.items())]
