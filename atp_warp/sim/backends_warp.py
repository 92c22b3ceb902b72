"""Warp kernels of :class:`~atp_warp.sim.backends.BatchedBackend`'s masked reset: the state reset of the worlds
in the mask, and the gather / scatter of the compact side batch (the reset worlds' rows, see its ``reset``)."""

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
def scatter_rows(idx: wp.array(dtype=int), mask: wp.array(dtype=bool), src: wp.array2d(dtype=float),
                 dst: wp.array2d(dtype=float)):
    """dst[idx[r]] = src[r] for the side-batch rows of worlds in the mask (the other rows are padding)."""
    r, i = wp.tid()
    w = idx[r]
    if mask[w]:
        dst[w, i] = src[r, i]
