"""Interaction data recorded from the ATP pipeline's own closed loop: what the anomaly score sees in operation.

The transparent-mode generator (:mod:`.sim`, :mod:`.data`) drives the exo with a stand-in law (gravity
compensation + SEA spring PD). Inside the pipeline (:mod:`atp_warp.control.scenarios`) the exo is driven by the
passivity controller with its energy tanks, tracking the refined assistance −τ_d (MyoArm + policy τ_h, intention
predictor, refiner); its windows differ in every channel group (J5 motor chatter of the SEA sliding law, the
assistance in τ_e while the wearer holds still, tank-limited tracking while the arm moves), so a model trained on
the stand-in scored the pipeline's normal motion at s ≈ 2.2 (training-normal median 0.86). This module records
the training data with the pipeline's own loop instead:

* **the loop** (:class:`LoopBatch`) — the same pieces and order as :func:`atp_warp.control.scenarios.
  run_closed_loop`: wearer q_w = f(q_h) linearly interpolated to 1 kHz, cuff τ_e = K_c(q_w − q) + D_c(q̇_w − q̇),
  one :class:`~atp_warp.control.pipeline.ATPPipeline` per episode at the IMU rate (``configs/pipeline.yaml``:
  policy τ_h, refiner, intention predictor; anomaly guidance off, the score is what is being learned), the
  robot-side −τ_d ramped over each refiner period, the passivity controller and the exo dynamics. Several
  episodes run together: the exo (:class:`~atp_warp.sim.exo.dynamics_warp.ExoBatch`) and the controller
  (:class:`~atp_warp.control.passivity.controller_warp.PassivityController`, the batched float32 twin of the
  numpy controller the scenarios use) are batched; the pipelines, which dominate the cost (the kinematic map),
  run one per episode. The recorded sample is exactly the one the pipeline pushes into its anomaly window at each
  refiner step (100 Hz), noise-free like the pipeline's simulated sensors.
* **normal motion** — segments of the training clips replayed at ``train_speeds`` (slow / as is / fast, cycled
  per clip) plus still holds at random training poses; held-out: one segment per held-out clip, speeds cycled.
  Segments that pass the exo's own gimbal lock (wearer rate above ``max_wearer_speed_rad_s``) are redrawn.
* **collision** — as the transparent generator: an obstacle on the fastest exo joint appears while the wearer
  moves (:class:`~atp_warp.control.scenarios.Obstacle`, not seen by the cuff sensors), the wearer keeps pushing
  for a reaction time and then reverses abruptly (:func:`.data.reversal_warp` on the clip's q_h).
* **reversal** — the same without the obstacle (the pipeline's collision scenario, fig:anom_coli).
* **singularity** — :func:`.data.singularity_paths`; anomalous while the pipeline's σ_min(E_h) < threshold.
"""

from __future__ import annotations

import numpy as np

from atp_warp.config import BadInput, load_config

from . import data as D

DIVERGED_RAD_S = 50.0  # a joint rate above this (or a non-finite state) ends the episode; it is dropped

LOOP_DEFAULTS = {
    "config": "pipeline", "segment_s": 7.0, "train_segments_per_clip": 2, "heldout_segments_per_clip": 1,
    "still_segments": 3, "still_s": 5.0, "batch": 16, "collision_episodes": 32, "reversal_episodes": 16,
    "singularity_episodes": 16, "pose_fps": 25.0,
}


def loop_cfg(cfg: D.DataConfig) -> dict:
    out = {**LOOP_DEFAULTS, **(cfg.loop or {})}
    if set(out) - set(LOOP_DEFAULTS):
        raise BadInput(f"anomaly config: unknown data.loop keys {sorted(set(out) - set(LOOP_DEFAULTS))}")
    return out


# ------------------------------------------------------------------------------------------------- the loop
class LoopBatch:
    """N closed-loop episodes of the ATP pipeline run together (module doc). ``q_h`` [T_i, 4] wearer paths at
    ``rate_hz``; ``obstacles`` one :class:`~atp_warp.control.scenarios.Obstacle` or None per episode;
    ``policy_path``: the τ_h policy of every pipeline (default: the shipped policy)."""

    def __init__(self, pcfg: dict, q_h: list[np.ndarray], rate_hz: float = 100.0, obstacles=None,
                 wearers=None, transparent: bool = False, policy_path=None):
        from atp_warp.control.pipeline import ZeroScorer
        from atp_warp.control.scenarios import build_pipeline

        self.cfg, self.rate = pcfg, float(rate_hz)
        self.n = len(q_h)
        self.q_h = [np.asarray(q, float) for q in q_h]
        self.obstacles = list(obstacles) if obstacles is not None else [None] * self.n
        self.wearers = wearers if wearers is not None else [D.wearer_from_qh(q, self.rate) for q in self.q_h]
        self.transparent = bool(transparent)  # τ_d = 0: no pipeline, the controller tracks zero interaction torque
        self.pipes = [] if transparent else [build_pipeline(pcfg, guidance=False, scorer=ZeroScorer(),
                                                            policy_path=policy_path) for _ in range(self.n)]

    def run(self) -> list[dict]:
        """Per episode: ``features`` [S, 21] (the pipeline's anomaly-window samples), ``t``, ``conditioning``,
        ``tau_d``, ``tau_wall`` at the refiner rate."""
        import warp as wp

        from atp_warp.control.passivity.controller_warp import PassivityController
        from atp_warp.control.passivity.gains import load_gains, load_tanks
        from atp_warp.hw.stack import TauSchedule
        from atp_warp.sim.exo.dynamics import friction_torque
        from atp_warp.sim.exo.dynamics_warp import ExoBatch, exo_eval_kernel, vec5
        from atp_warp.sim.exo.model import default_params

        cfg, N = self.cfg, self.n
        params = default_params()
        dt = params.dt
        lens = np.array([len(q) / self.rate for q in self.q_h])
        steps = np.round(lens / dt).astype(int)
        self.diverged = np.zeros(N, bool)
        nmax = int(steps.max())
        tk = np.arange(nmax) * dt
        qw_k = np.zeros((N, nmax, 5))
        qdw_k = np.zeros((N, nmax, 5))
        for i, (qw, qdw) in enumerate(self.wearers):
            tt = np.arange(len(qw)) / self.rate
            for j in range(5):  # held past its end (the world is no longer recorded)
                qw_k[i, :, j] = np.interp(tk, tt, qw[:, j])
                qdw_k[i, :, j] = np.interp(tk, tt, qdw[:, j])
        K_c = np.asarray(cfg["cuff_stiffness_nm_rad"], float)
        D_c = np.asarray(cfg["cuff_damping_nms_rad"], float)
        plant = ExoBatch(params, N, "cpu")
        q0 = np.stack([w[0][0] for w in self.wearers])
        plant.set_state(q0, np.zeros((N, 5)), q0[:, 2:], np.zeros((N, 3)))
        ctrl = PassivityController(load_gains(str(cfg.get("controller_set", "exo"))), load_tanks(), N, device="cpu")
        X, Y = ctrl.input(), ctrl.output()
        X.q, X.qd, X.theta, X.theta_dot = plant.q, plant.qd, plant.theta, plant.theta_d  # live ports
        plant.u = Y.u
        bias = wp.zeros(0, dtype=vec5, device="cpu")  # empty: exo_eval_kernel skips C q̇ + g
        eval_cmd = wp.launch(exo_eval_kernel, dim=N, inputs=[plant.p, plant.q, plant.qd, X.mass_matrix,
                                                              X.coriolis_matrix, X.gravity, bias],
                             device="cpu", record_cmd=True)
        q_v, qd_v, th_v, thd_v = (a.numpy() for a in (plant.q, plant.qd, plant.theta, plant.theta_d))
        te_x, td_x, tf_x, te_p = X.tau_e.numpy(), X.tau_d.numpy(), X.tau_f_hat.numpy(), plant.tau_e.numpy()
        imu_every = max(1, int(round(1.0 / (float(cfg.get("imu_hz", 200.0)) * dt))))
        from atp_warp.control.refiner import RefinerConfig

        period = RefinerConfig.load().dt  # the refiner period: the pipeline's score rate
        rec_every = int(round(period / dt))
        sched = TauSchedule(period)  # one ramp for all worlds: they refine in step ([N, 5] targets)
        mf = bool(cfg.get("model_friction", True))
        logs = [{"features": [], "tau_wall": []} for _ in range(N)]
        q_wall = [None] * N
        tau_w = np.zeros(N)
        with np.errstate(invalid="ignore", over="ignore"):  # a diverged world's NaNs stay in that world
            for k in range(nmax):
                t = k * dt
                q, qd = q_v.astype(float), qd_v.astype(float)
                tau_e = K_c * (qw_k[:, k] - q) + D_c * (qdw_k[:, k] - qd)
                if self.transparent and k % rec_every == 0:
                    th, thd = th_v.astype(float), thd_v.astype(float)
                    for i in np.flatnonzero(k < steps):
                        logs[i]["features"].append(np.concatenate([q[i], qd[i], th[i], thd[i], tau_e[i]]))
                        logs[i]["tau_wall"].append(tau_w[i])
                elif not self.transparent and k % imu_every == 0:
                    th, thd = th_v.astype(float), thd_v.astype(float)
                    new_target, fresh = np.broadcast_to(sched.target, (N, 5)).copy(), False
                    for i, pipe in enumerate(self.pipes):
                        if k >= steps[i]:
                            continue
                        n_rec = pipe.refined
                        pipe.step(t, q[i], qd[i], th[i], thd[i], tau_e[i])
                        if pipe.refined > n_rec:
                            fresh = True
                            logs[i]["features"].append(np.concatenate([q[i], qd[i], th[i], thd[i], tau_e[i]]))
                            logs[i]["tau_wall"].append(tau_w[i])
                            new_target[i] = -pipe.tau_d
                    if fresh:
                        sched.set(t, new_target)
                td_x[:] = sched.value(t)
                te_x[:] = tau_e
                tf_x[:] = friction_torque(params, qd[:, 2:])
                eval_cmd.launch()
                ctrl.step(inputs=X, outputs=Y, dt=dt)
                te_p[:] = tau_e
                for i, ob in enumerate(self.obstacles):
                    if ob is not None and t + 1e-9 >= ob.t_on_s:
                        j = ob.joint
                        if q_wall[i] is None:
                            q_wall[i] = q[i, j]
                        tau_w[i] = ob.torque(q[i, j], qd[i, j], q_wall[i])
                        te_p[i, j] += tau_w[i]
                plant.step(model_friction=mf)
                bad = (k < steps) & ~(np.isfinite(q_v).all(1) & (np.abs(qd_v).max(1) < DIVERGED_RAD_S))
                if bad.any():  # that world stops here; its episode is dropped (``diverged``)
                    steps[bad] = k
                    self.diverged |= bad
        out = []
        for i in range(N):
            x = np.asarray(logs[i]["features"], np.float32).reshape(-1, D.NFEAT)
            rec = self.pipes[i].record() if self.pipes else {"t": np.arange(len(x)) * period,
                                                             "conditioning": np.full(len(x), np.nan),
                                                             "tau_d": np.zeros((len(x), 5))}
            out.append({"features": x, "t": rec["t"], "conditioning": rec["conditioning"], "tau_d": rec["tau_d"],
                        "tau_wall": np.asarray(logs[i]["tau_wall"]), "diverged": bool(self.diverged[i])})
        return out


def run_episodes(pcfg: dict, q_h: list[np.ndarray], batch: int, obstacles=None, wearers=None, log=None,
                 rate_hz: float = 100.0, transparent: bool = False) -> list[dict]:
    """:class:`LoopBatch` over ``q_h`` in batches of ``batch`` (similar lengths together)."""
    order = np.argsort([len(q) for q in q_h], kind="stable")
    obstacles = list(obstacles) if obstacles is not None else [None] * len(q_h)
    out: list[dict | None] = [None] * len(q_h)
    for b in range(0, len(order), batch):
        idx = order[b:b + batch]
        lb = LoopBatch(pcfg, [q_h[i] for i in idx], rate_hz, [obstacles[i] for i in idx],
                       None if wearers is None else [wearers[i] for i in idx], transparent)
        for i, r in zip(idx, lb.run()):
            out[i] = r
        if log is not None:
            log(f"  closed loop: {min(b + batch, len(order))}/{len(order)} episodes, "
                f"{sum(r['diverged'] for r in out if r is not None)} diverged (dropped)")
    return out


# ------------------------------------------------------------------------------------------------- episodes
def _spline(q_h: np.ndarray, s: np.ndarray) -> np.ndarray:
    """q_h [T, 4] (one sample per unit of s) at fractional sample positions s (clamped), cubic spline."""
    from scipy.interpolate import CubicSpline

    lo = max(int(np.floor(s.min())) - 3, 0)
    hi = min(int(np.ceil(s.max())) + 4, len(q_h))
    return CubicSpline(np.arange(lo, hi), q_h[lo:hi], axis=0)(np.clip(s, 0, len(q_h) - 1))


def _ok(qdw: np.ndarray, cfg: D.DataConfig) -> bool:
    return bool(np.abs(qdw[:, :4]).max() <= cfg.max_wearer_speed_rad_s)


def normal_paths(spec: str, cfg: D.DataConfig, per_clip: int, speeds, seed: int, still: int = 0,
                 still_s: float = 5.0) -> tuple[list, list, list]:
    """(q_h paths, wearers, names): ``per_clip`` segments of every clip of ``spec`` at speeds cycled through
    ``speeds`` (clip index + segment index), random feasible offsets; plus ``still`` holds at random poses."""
    from atp_warp.tasks.motions import resolve_motions

    lc = loop_cfg(cfg)
    rate = cfg.rate_hz
    n_out = int(round(float(lc["segment_s"]) * rate))
    rng = np.random.default_rng([cfg.seed, 11, seed])
    paths, wearers, names = [], [], []
    clips = resolve_motions(spec, fps=rate)
    for ci, clip in enumerate(clips):
        q = np.asarray(clip.qpos, float)
        for si in range(per_clip):
            alpha = float(speeds[(ci + si) % len(speeds)])
            span = (n_out - 1) * alpha
            if len(q) - 1 <= span:
                alpha = (len(q) - 2) / (n_out - 1)
                span = (n_out - 1) * alpha
            for _ in range(20):
                a = rng.uniform(0, len(q) - 1 - span)
                seg = _spline(q, a + alpha * np.arange(n_out))
                w = D.wearer_from_qh(seg, rate)
                if _ok(w[1], cfg):
                    paths.append(seg)
                    wearers.append(w)
                    names.append(f"{clip.name}@{alpha:g}")
                    break
    n_still = int(round(float(still_s) * rate))
    for k in range(still):
        clip = clips[int(rng.integers(len(clips)))]
        pose = np.asarray(clip.qpos, float)[int(rng.integers(len(clip.qpos)))]
        seg = np.repeat(pose[None], n_still, 0)
        paths.append(seg)
        wearers.append(D.wearer_from_qh(seg, rate))
        names.append(f"still{k}:{clip.name}")
    return paths, wearers, names


def collision_paths(spec: str, cfg: D.DataConfig, n_episodes: int, obstacle: bool = True):
    """(q_h paths, wearers, obstacles, label spans [a, b] in samples) of collision / reversal episodes."""
    from atp_warp.control.scenarios import Obstacle
    from atp_warp.tasks.motions import resolve_motions

    c = cfg.collision
    rate, h = cfg.rate_hz, 1.0 / cfg.rate_hz
    rng = np.random.default_rng([cfg.seed, 12, int(obstacle)])
    clips = [np.asarray(cl.qpos, float) for cl in resolve_motions(spec, fps=rate)]
    before, after = int(round(c["before_s"] * rate)), int(round(c["after_s"] * rate))
    t = np.arange(before + after) * h
    paths, wearers, obstacles, spans = [], [], [], []
    tries = 0
    while len(paths) < n_episodes:
        tries += 1
        if tries > 200 * n_episodes:
            raise BadInput(f"{spec}: no feasible collision start faster than {c['min_speed_rad_s']} rad/s")
        q = clips[int(rng.integers(len(clips)))]
        if len(q) <= before + after:
            continue
        k = int(rng.integers(before, len(q) - after))
        P = q[k - before:k + after]
        _, qdw = D.wearer_from_qh(P, rate)
        if not _ok(qdw, cfg) or np.abs(qdw[before, :4]).max() < c["min_speed_rad_s"]:
            continue
        ev = D.collision_event(c, rng, qdw[before], before, rate, t)
        p = _spline(P, ev.s * rate)
        w = D.wearer_from_qh(p, rate)
        if not _ok(w[1], cfg):
            continue
        paths.append(p)
        wearers.append(w)
        obstacles.append(Obstacle(ev.joint, ev.direction, before * h, float(c["wall_stiffness_nm_rad"]),
                                  float(c["wall_damping_nms_rad"])) if obstacle else None)
        spans.append((*ev.span, before))
    return paths, wearers, obstacles, spans


def library_poses(spec: str, cfg: D.DataConfig) -> D.Recording:
    """The exo poses q_w = f(q_h) of every clip of ``spec`` (whole clips, ``pose_fps``), without the samples
    near the exo's gimbal lock (:func:`.data.feasible`), as a one-episode recording (q in x[..., 0:5], the other
    channels 0). The pose term depends on the newest q only, and the exo follows the wearer within the cuff
    deflection (~0.02 rad), so its training poses need no closed loop: all 22 min of the training clips instead
    of the 6 min of closed-loop segments."""
    from atp_warp.tasks.motions import resolve_motions

    fps = float(loop_cfg(cfg)["pose_fps"])
    qs = []
    for clip in resolve_motions(spec, fps=fps):
        qw, qdw = D.wearer_from_qh(np.asarray(clip.qpos, float), fps)
        qs.append(qw[np.abs(qdw[:, :4]).max(1) <= cfg.max_wearer_speed_rad_s])
    q = np.concatenate(qs)
    x = np.zeros((1, len(q), D.NFEAT), np.float32)
    x[0, :, D.Q] = q
    return D.Recording(x, np.array([len(q)]), np.zeros((1, len(q)), bool), np.ones((1, len(q)), bool))


# ------------------------------------------------------------------------------------------------- recordings
def _recording(runs: list[dict], cfg: D.DataConfig, info: dict | None = None) -> D.Recording:
    x, n = D._pad([r["features"] for r in runs])
    S = x.shape[1]
    return D.Recording(x, n, np.zeros((len(runs), S), bool), D._valid(n, S, cfg), info or {})


def normal_loop_recording(spec: str, cfg: D.DataConfig, heldout: bool = False, log=None) -> D.Recording:
    lc = loop_cfg(cfg)
    pcfg = dict(load_config(lc["config"]))
    if heldout:
        paths, wearers, names = normal_paths(spec, cfg, int(lc["heldout_segments_per_clip"]), (1.0,) +
                                             tuple(s for s in cfg.train_speeds if s != 1.0), 1)
    else:
        paths, wearers, names = normal_paths(spec, cfg, int(lc["train_segments_per_clip"]), cfg.train_speeds, 0,
                                             int(lc["still_segments"]), float(lc["still_s"]))
    runs = run_episodes(pcfg, paths, int(lc["batch"]), wearers=wearers, log=log)
    keep = [i for i, r in enumerate(runs) if not r["diverged"]]
    return _recording([runs[i] for i in keep], cfg, {"segments": [names[i] for i in keep]})


def collision_loop_recording(spec: str, cfg: D.DataConfig, obstacle: bool = True, log=None) -> D.Recording:
    lc = loop_cfg(cfg)
    pcfg = dict(load_config(lc["config"]))
    n_ep = int(lc["collision_episodes" if obstacle else "reversal_episodes"])
    paths, wearers, obstacles, spans = collision_paths(spec, cfg, n_ep, obstacle)
    runs = run_episodes(pcfg, paths, int(lc["batch"]), obstacles, wearers, log=log)
    keep = [i for i, r in enumerate(runs) if not r["diverged"]]
    rec = _recording([runs[i] for i in keep], cfg)
    k = np.arange(rec.x.shape[1])[None, :]
    a, b, before = (np.array([spans[i][m] for i in keep])[:, None] for m in range(3))
    rec.label = (k >= a) & (k <= b)
    rec.valid &= rec.label | (k < before)  # pre-contact samples are normal; after the event: unused
    rec.info = {"joint": np.array([obstacles[i].joint if obstacles[i] else -1 for i in keep]),
                "contact": int(before[0, 0])}
    return rec


def singularity_loop_recording(cfg: D.DataConfig, log=None) -> D.Recording:
    lc = loop_cfg(cfg)
    pcfg = dict(load_config(lc["config"]))
    paths = D.singularity_paths(cfg, int(lc["singularity_episodes"]))
    runs = [r for r in run_episodes(pcfg, paths, int(lc["batch"]), log=log) if not r["diverged"]]
    rec = _recording(runs, cfg)
    cond, _ = D._pad([r["conditioning"][:, None] for r in runs])
    rec.label = cond[..., 0] < cfg.singularity["threshold"]
    rec.info = {"conditioning": cond[..., 0]}
    return rec
