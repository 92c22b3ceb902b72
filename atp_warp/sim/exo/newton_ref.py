"""The exo description imported into a replicated multi-world Newton model: an independent reference for
M(q), g(q) and C(q, q̇) q̇ (Newton's own MJCF importer, CRBA and inverse dynamics, float32 on Warp).

Used by the tests and ``bench/exo.py --newton``; the dynamics themselves stay in :mod:`.dynamics_warp` because
the controller needs them as ``@wp.func`` inside its own kernels, and Newton has no SEA motor side
(docs/design.md, "Newton", has the measurements).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


class NewtonExoReference:
    """``nworld`` copies of the description (``ModelBuilder.add_mjcf`` + ``replicate`` + ``finalize``)."""

    def __init__(self, description: str | Path, nworld: int, device=None):
        import newton
        import warp as wp

        self._newton, self._wp = newton, wp
        t0 = time.perf_counter()
        one = newton.ModelBuilder()
        one.add_mjcf(str(description))
        builder = newton.ModelBuilder()
        builder.replicate(one, int(nworld))
        self.model = builder.finalize(device=device)
        self.build_s = time.perf_counter() - t0
        self.state = self.model.state()
        self.nworld = int(nworld)
        self.ndof = self.model.max_dofs_per_articulation
        if self.model.articulation_count != self.nworld or self.model.joint_dof_count != self.nworld * self.ndof:
            raise RuntimeError(f"newton import of {description}: {self.model.articulation_count} articulations, "
                               f"{self.model.joint_dof_count} dofs")
        dev = self.model.device
        self.M = wp.zeros((self.nworld, self.ndof, self.ndof), dtype=wp.float32, device=dev)
        self.g = wp.zeros(self.model.joint_dof_count, dtype=wp.float32, device=dev)
        self.c = wp.zeros(self.model.joint_dof_count, dtype=wp.float32, device=dev)

    def evaluate(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M [N,5,5], g [N,5], C q̇ [N,5]) at q, q̇ [N,5] (numpy)."""
        self.compute(q, qd)
        n = self.nworld
        return self.M.numpy(), self.g.numpy().reshape(n, -1), self.c.numpy().reshape(n, -1)

    def compute(self, q: np.ndarray | None = None, qd: np.ndarray | None = None) -> None:
        """Forward kinematics + M, g, C q̇ on the device (q, q̇ optional: keep the current state)."""
        newton, wp = self._newton, self._wp
        if q is not None:
            self.state.joint_q.assign(np.asarray(q, np.float32).reshape(-1))
        if qd is not None:
            self.state.joint_qd.assign(np.asarray(qd, np.float32).reshape(-1))
        newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state)
        newton.eval_inverse_dynamics_passive(self.model, self.state, mass_matrix=self.M, gravity_force=self.g,
                                             coriolis_force=self.c)
        wp.synchronize_device(self.model.device)
