"""Helpers shared by the benchmarks (``sys.path`` holds ``bench/`` when a bench runs as a script)."""

from __future__ import annotations

import json
import platform

import numpy as np


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (or ``platform.processor()``)."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "cpu"


def save(result: dict, out: str | None) -> str:
    """The result as JSON text, written to ``out`` atomically when given (CONTRACTS §4)."""
    text = json.dumps(result, indent=2)
    if out:
        from atp_warp.config import atomic_write

        atomic_write(out, text + "\n")
    return text


def emit(result: dict, out: str | None) -> None:
    """Print the result as JSON and, with ``out``, write it there (:func:`save`)."""
    print(save(result, out))


def worst_window(err: np.ndarray, n: int, mean_over_coordinates: bool = False) -> float:
    """Largest per-coordinate RMSE (rad) over consecutive n-step windows of a tracking error series [steps, 4]
    (the whole series if shorter): where a controller loses a long clip for seconds, which its mean RMSE hides.
    ``mean_over_coordinates``: each window's RMSE averaged over the coordinates instead (bench/mean_activation)."""
    e = np.asarray(err) ** 2
    k = len(e) // n
    w = np.sqrt((e[: k * n].reshape(k, n, -1) if k else e[None]).mean(1))  # [windows, coordinates]
    return float((w.mean(1) if mean_over_coordinates else w).max())
