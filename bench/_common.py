"""Helpers shared by the benchmarks (``sys.path`` holds ``bench/`` when a bench runs as a script)."""

from __future__ import annotations

import json
import platform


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
