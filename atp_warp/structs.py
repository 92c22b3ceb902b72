"""Warp struct arrays built on the host in one go."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import warp as wp


def struct_array(struct: Any, rows: Sequence[dict[str, Any]], device: Any = None) -> wp.array:
    """A ``wp.array`` of the Warp struct type ``struct`` with one element per row {field: value}, through one
    numpy structured array of ``struct.numpy_dtype()`` (a list of Warp struct instances costs ~0.2 ms a row in
    attribute conversions: 10⁵ sweep pairs took half a minute). Every row must name exactly the struct's fields."""
    dtype = np.dtype(struct.numpy_dtype())
    names = set(dtype.names)
    for i, r in enumerate(rows):
        if set(r) != names:
            raise ValueError(f"struct_array: row {i} has fields {sorted(set(r) ^ names)} wrong for {struct.key}")
    a = np.zeros(len(rows), dtype=dtype)
    for name in dtype.names:
        a[name] = [r[name] for r in rows]
    return wp.array(a, dtype=struct, device=device)
