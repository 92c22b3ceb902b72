"""Warp kernels of :class:`~atp_warp.sim.backends.BatchedBackend`'s masked reset: the state reset of the worlds
in the mask, the choice of the output path on the device (no host sync), the gather / scatter of the compact side
batch (the reset worlds' rows) and the restore of the other worlds' outputs on the full path (see its ``reset``)."""

from __future__ import annotations

import warp as wp
from mujoco_warp._src.types import vec10


@wp.kernel(enable_backward=False)
def set_state(mask: wp.array(dtype=bool), qpos_in: wp.array2d(dtype=float), qvel_in: wp.array2d(dtype=float),
              act_in: wp.array2d(dtype=float), time: wp.array(dtype=float), qpos: wp.array2d(dtype=float),
              qvel: wp.array2d(dtype=float), act: wp.array2d(dtype=float), ctrl: wp.array2d(dtype=float),
              qacc_warmstart: wp.array2d(dtype=float), qacc: wp.array2d(dtype=float),
              act_dot: wp.array2d(dtype=float), qfrc_applied: wp.array2d(dtype=float)):
    """The integrated state of each masked world: qpos, qvel, act from the staging arrays; time, ctrl, the solver's
    warm start, qacc, act_dot and qfrc_applied zeroed."""
    w = wp.tid()
    if not mask[w]:
        return
    time[w] = 0.0
    for i in range(qpos.shape[1]):
        qpos[w, i] = qpos_in[w, i]
    for i in range(qvel.shape[1]):
        qvel[w, i] = qvel_in[w, i]
        qacc_warmstart[w, i] = 0.0
        qacc[w, i] = 0.0
        qfrc_applied[w, i] = 0.0
    for i in range(act.shape[1]):
        act[w, i] = act_in[w, i]
        act_dot[w, i] = 0.0
    for i in range(ctrl.shape[1]):
        ctrl[w, i] = 0.0


@wp.kernel(enable_backward=False)
def gather_rows(idx: wp.array(dtype=int), src: wp.array2d(dtype=float), dst: wp.array2d(dtype=float)):
    """dst[r] = src[idx[r]]: a world's row into the side batch."""
    r, i = wp.tid()
    dst[r, i] = src[idx[r], i]


@wp.kernel(enable_backward=False)
def gather_prm(idx: wp.array(dtype=int), src: wp.array2d(dtype=vec10), dst: wp.array2d(dtype=vec10)):
    """The same for a per-world actuator parameter (gainprm / biasprm rows)."""
    r, i = wp.tid()
    dst[r, i] = src[idx[r], i]


@wp.kernel(enable_backward=False)
def scatter_rows(idx: wp.array(dtype=int), count: wp.array(dtype=int), src: wp.array2d(dtype=float),
                 dst: wp.array2d(dtype=float)):
    """dst[idx[r]] = src[r] for the side-batch rows that hold a reset world, r < count[0] (the other rows are
    padding; the compact path runs only when count[0] ≤ the batch size)."""
    r, i = wp.tid()
    if r < count[0]:
        dst[idx[r], i] = src[r, i]


@wp.kernel(enable_backward=False)
def claim_rows(mask: wp.array(dtype=bool), batch: int, count: wp.array(dtype=int), idx: wp.array(dtype=int)):
    """count[0] += the number of worlds in the mask (count zeroed before); each of them claims a row of the side
    batch, idx[row] = world, while rows are left (row < batch). Rows come in any order: the side batch computes
    each world's outputs on their own, so the result does not depend on it."""
    w = wp.tid()
    if mask[w]:
        row = wp.atomic_add(count, 0, 1)
        if row < batch:
            idx[row] = w


@wp.kernel(enable_backward=False)
def reset_branches(count: wp.array(dtype=int), batch: int, compact: wp.array(dtype=int),
                   full: wp.array(dtype=int)):
    """Which output path a masked reset of count[0] worlds takes, as the conditions of its two branches: the
    side batch when 0 < count ≤ batch, every world when count > batch (neither when no world resets)."""
    n = count[0]
    compact[0] = 0
    full[0] = 0
    if n > 0 and n <= batch:
        compact[0] = 1
    if n > batch:
        full[0] = 1


@wp.kernel(enable_backward=False)
def copy_rows(src: wp.array2d(dtype=float), dst: wp.array2d(dtype=float)):
    """dst = src (a kernel, not a memcpy: it runs inside a conditional graph branch)."""
    w, i = wp.tid()
    dst[w, i] = src[w, i]


@wp.kernel(enable_backward=False)
def restore_rows(mask: wp.array(dtype=bool), keep: wp.array2d(dtype=float), dst: wp.array2d(dtype=float)):
    """dst[w] = keep[w] for the worlds not in the mask: after the outputs of every world were recomputed, the
    worlds that did not reset get back the outputs of their last step."""
    w, i = wp.tid()
    if not mask[w]:
        dst[w, i] = keep[w, i]
