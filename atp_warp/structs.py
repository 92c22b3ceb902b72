"""Warp struct arrays built on the host in one go (:func:`struct_array`), and the slow reference path."""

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
        col, want = np.asarray([r[name] for r in rows]), dtype[name]
        if col.shape != (len(rows),) + want.shape:  # no silent broadcast of a scalar or a short vector
            raise ValueError(f"struct_array: {struct.key}.{name} takes shape {want.shape} a row, got {col.shape[1:]}")
        if want.base.kind in "iu" and col.dtype.kind not in "iub":  # no silent truncation of 1.9 to 1
            raise ValueError(f"struct_array: {struct.key}.{name} is an integer field, got {col.dtype}")
        a[name] = col
    return wp.array(a, dtype=struct, device=device)


def struct_instances(struct: Any, rows: Sequence[dict[str, Any]], device: Any = None) -> wp.array:
    """The same array through one Warp struct instance per row, set field by field (Warp's own conversion): the
    reference of :func:`struct_array` (tests/test_sweep.py) and the baseline of bench/sweep_setup.py."""
    insts = []
    for r in rows:
        s = struct()
        for k, v in r.items():
            cur = getattr(s, k)
            setattr(s, k, type(cur)(*np.asarray(v).tolist()) if hasattr(cur, "__len__") else v)
        insts.append(s)
    return wp.array(insts, dtype=struct, device=device)
