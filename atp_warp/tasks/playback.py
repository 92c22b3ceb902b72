"""Tracking one motion with a muscle-controller policy, and the anatomical torque reference (equ:tau_ref).

``track`` runs a clip from its first frame to its last with the deterministic policy, no early termination,
and returns the CONTRACTS §2 numbers. ``rollout`` is its clip loop on mujoco C, shared with the benches and the
DAgger episodes that start elsewhere, drive other controllers or stop early. The CPU path (``backend="cpu"``) is one MuJoCo instance on one core
with the exported policy; the CUDA path is mujoco-warp with one world.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from atp_warp.sim import myoarm
from atp_warp.sim.backends import BackendConfig, BatchedBackend
from atp_warp.control.torque_ref import TorqueReference
from atp_warp.tasks.imitation import ImitationTask, TaskConfig


def rollout(ctl, q, qd, n: int, k0: int = 0, q0=None, step=None, after=None) -> int:
    """Drive ``ctl`` (a :class:`TorqueReference`, or anything with ``reset(q_h, qd_h)``) along the reference
    (q, qd) [frames, 4] at the control rate: start at frame ``k0`` at pose ``q0`` (default ``q[k0]``) with the
    reference's velocity and zero activation, then at most ``n`` control steps (fewer where the clip ends).
    Step i (frame k = k0 + i → k + 1) calls ``step(k)``, by default ``ctl.control_step(q[k + 1], qd[k + 1])``
    (``play.py``'s path), then ``after(i, k)``; a true return of ``after`` stops the loop. Returns the number of
    steps taken."""
    ctl.reset(q[k0] if q0 is None else q0, qd[k0])
    m = min(n, len(q) - 1 - k0)
    for i in range(m):
        k = k0 + i
        if step is None:
            ctl.control_step(q[k + 1], qd[k + 1])
        else:
            step(k)
        if after is not None and after(i, k):
            return i + 1
    return m


def _cuda_eval_task(clip, cfg: TaskConfig) -> ImitationTask:
    """One mujoco-warp world on the GPU tracking ``clip`` from its first frame without resets."""
    cfg = cfg.without_resets()
    be = BatchedBackend(BackendConfig(nworld=1, nsubsteps=cfg.nsubsteps, timestep=cfg.physics_dt, device="cuda:0"))
    return ImitationTask(be, [clip], cfg, rsi=False)


def track(clip, policy, backend: str = "cpu", seconds: float | None = None, logger=None,
          task_cfg: TaskConfig | None = None) -> dict:
    """Track ``clip`` from its first frame; returns the CONTRACTS §2 dict plus ``_series`` (q_h, q_ref, τ_h).

    ``policy``: the TorchScript policy. On ``cpu`` it runs as :class:`NumpyPolicy` inside the single-core
    :class:`TorqueReference` (mujoco C); on ``cuda`` through the batched task with one world.
    """
    cfg = task_cfg or TaskConfig.from_yaml()
    rate = 1.0 / cfg.control_dt
    c = clip.resample(rate)
    q_all, qd_all = c.qpos, c.qvel
    n_steps = len(q_all) - 1
    if seconds is not None:
        n_steps = min(n_steps, max(1, int(round(seconds * rate))))
    q_ref = q_all[1 : n_steps + 1]
    q_h, tau_h = np.empty((n_steps, 4)), np.empty((n_steps, 4))
    if backend == "cpu":
        tr = TorqueReference(policy, cfg)

        def record(k: int, _):
            q_h[k], tau_h[k] = tr.q_h, tr.tau_h
            if logger is not None:
                logger.frame((k + 1) * cfg.control_dt, tr.sim.mjd, q_ref=q_ref[k],
                             scalars={f"tau_h/{n}": tau_h[k, j] for j, n in enumerate(myoarm.INDEPENDENT)})

        t0 = time.perf_counter()
        rollout(tr, q_all, qd_all, n_steps, after=record)
        wall = time.perf_counter() - t0
    else:
        task = _cuda_eval_task(clip, cfg)
        G = torch.as_tensor(myoarm.info().G, dtype=torch.float64, device=task.device)
        obs = task.observations()
        t0 = time.perf_counter()
        with torch.inference_mode():
            for k in range(n_steps):
                obs, *_ = task.step(policy(obs))
                q_h[k] = task.backend.qpos[0, task.ind].cpu().numpy()
                tau_h[k] = (task.backend.qfrc_actuator[0].double() @ G).cpu().numpy()
        wall = time.perf_counter() - t0
    rmse = np.sqrt(((q_h - q_ref) ** 2).mean(0))
    sim_s = n_steps * cfg.control_dt
    return {
        "motion": getattr(clip, "name", "?"),
        "backend": backend,
        "seconds": sim_s,
        "control_dt": cfg.control_dt,
        "rmse_rad": dict(zip(myoarm.INDEPENDENT, map(float, rmse))),
        "rmse_mean_rad": float(rmse.mean()),
        "realtime_factor": sim_s / wall,
        "torque_ref_nm": {"rms": np.sqrt((tau_h**2).mean(0)).tolist(), "max_abs": np.abs(tau_h).max(0).tolist()},
        "_series": {"q_h": q_h, "q_ref": q_ref, "tau_h": tau_h},
    }


def rmse_table(rows: list[dict]) -> str:
    """Per-joint RMSE table in the paper's shape (Sh1, Sh2, Sh3, Elb)."""
    head = f"{'motion':32s} {'s':>7s} " + " ".join(f"{l:>7s}" for l in myoarm.PAPER_LABELS) + f" {'mean':>7s} {'RTF':>7s}"
    lines = [head, "-" * len(head)]
    for r in rows:
        v = [r["rmse_rad"][n] for n in myoarm.INDEPENDENT]
        lines.append(f"{r['motion'][:32]:32s} {r['seconds']:7.1f} " + " ".join(f"{x:7.3f}" for x in v)
                     + f" {r['rmse_mean_rad']:7.3f} {r['realtime_factor']:7.1f}")
    return "\n".join(lines)
