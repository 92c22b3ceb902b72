"""The paper's anatomical-assistance scenarios on the whole ATP pipeline, closed loop in simulation.

``python -m atp_warp.control.scenarios --scenario collision|singularity|refinement|all --out DIR --seconds S
[--policy P]`` writes ``DIR/scenarios.json`` (with a policy τ_h source, as configs/pipeline.yaml has, the policy's
repo-relative path and sha256) and one PNG per scenario (atomic writes); parameters in ``configs/pipeline.yaml``.

Loop (:func:`run_closed_loop`, 1 kHz): the simulated exoskeleton (:class:`~atp_warp.sim.exo.dynamics_warp.
ExoBatch`, one world on Warp's CPU) is coupled to a wearer by the cuffs, τ_e = K_c (q_w − q) + D_c (q̇_w − q̇)
(robot side; the wearer is a motion source q_w = f(q_h(t)), :func:`~atp_warp.control.anomaly.data.
wearer_from_qh`); the passivity controller (:class:`~atp_warp.hw.stack.FastController`) tracks the robot-side
−τ_d ramped by :class:`~atp_warp.hw.stack.TauSchedule`; :class:`~atp_warp.control.pipeline.ATPPipeline` is fed
(q, q̇, θ, θ̇, τ_e) at the IMU rate.

* **collision** (fig:anom_coli) — the wearer raises the arm and abruptly reverses against the cuff
  (:func:`~atp_warp.control.anomaly.data.reversal_warp`), optionally (``obstacle_at_s``) the retreating arm hits
  an obstacle (:func:`collision_obstacle`); the same run with and without anomaly guidance; metric: mean ‖τ_d‖
  (J1..J4) over the window after the reversal against the unguided refiner replayed along the same motion
  (``drop_ratio_same_motion``, :func:`replay_unguided`) and against a second, unguided closed-loop run
  (``drop_ratio``: the policy-driven loop is chaotic, so this one mixes the guidance with trajectory divergence),
  the score's peak, and per joint (:func:`collision_per_joint`) mean |τ_d|, the score's gradient and the obstacle
  joint's ratio.
* **singularity** (fig:anom_sing) — the arm is lowered towards J1 = J2 = 0 (shoulder_elv → 0), swept there and
  raised; with and without guidance; metric: the corrective bias Δτ_d = τ_d,guided − τ_d,unguided inside the
  singular region (σ_min(E_h) < threshold) and its projection on ∂σ_min/∂q_m (> 0: towards better conditioning),
  against the second run and (``*_same_motion``) against the unguided refiner along the same motion.
* **refinement** (fig:refinement) — a three-joint compound movement: raw τ_r vs the gravity compensation at the
  measured pose vs τ_d, on J1, J2, J4: total variation per second Σ|Δτ|/T and the power fraction above
  ``hf_cutoff_hz`` (FFT of the mean-removed 100 Hz signal).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
from dataclasses import dataclass

import numpy as np

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput, atomic_write, file_sha256, load_config, repo_relative
from atp_warp.control.exo_loop import ExoLoop

SCENARIOS = ("collision", "singularity", "refinement")


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


def build_pipeline(cfg: dict, guidance: bool = True, scorer=None, predictor=None, source=None, policy_path=None):
    """The ATP pipeline of ``configs/pipeline.yaml`` (τ_h ``source``: policy | gravity | zero, ``predict_points``)
    through the hardware stack's builder (:func:`atp_warp.hw.stack.build_pipeline`); ``policy_path``: the policy
    source's file (default: the shipped policy)."""
    from atp_warp.hw.stack import AssistSpec, StackSpec
    from atp_warp.hw.stack import build_pipeline as build

    kind = str(cfg.get("source", "policy"))
    if policy_path is not None and (source is not None or kind != "policy"):
        raise ValueError(f"build_pipeline: policy_path is the policy source's file; it would be ignored with "
                         f"{'source=' if source is not None else 'source: ' + kind}")
    spec = StackSpec(assist=AssistSpec(kind=kind, policy_path=None if policy_path is None else str(policy_path),
                                       qd_window_s=cfg.get("qd_window_s")),  # this config's window (None: the file's)
                     guidance=guidance,
                     predict_points=int(cfg.get("predict_points", 3)))
    return build(spec, source=source, scorer=scorer, predictor=predictor)


@dataclass(frozen=True)
class Obstacle:
    """A one-sided stiff wall on exo joint ``joint`` that appears at ``t_on_s`` where that joint is then (the arm
    hits something): τ_w = −dir · max(0, k p + d dir q̇_j), p = dir (q_j − q_wall) > 0. It acts on the exo (added to
    the external torque) but is not part of the measured τ_e (the cuff sensors do not see it); the same law as the
    transparent-mode data generator (:mod:`atp_warp.control.anomaly.sim`)."""

    joint: int
    direction: float
    t_on_s: float
    stiffness_nm_rad: float = 3000.0
    damping_nms_rad: float = 30.0

    def torque(self, q_j: float, qd_j: float, q_wall: float) -> float:
        pen = self.direction * (q_j - q_wall)
        if pen <= 0.0:
            return 0.0
        return -self.direction * max(0.0, self.stiffness_nm_rad * pen + self.damping_nms_rad * self.direction * qd_j)


def run_closed_loop(cfg: dict, q_h_traj: np.ndarray, rate_hz: float, pipeline, seconds: float | None = None,
                    obstacle: Obstacle | None = None) -> dict:
    """Simulate exo + wearer + controller + pipeline (:class:`~atp_warp.control.exo_loop.ExoLoop`) along the
    wearer's q_h(t) [T, 4] sampled at rate_hz; the wearer is a motion source q_w = f(q_h), linearly interpolated
    to the 1 kHz loop.

    Returns the refiner-rate log of the pipeline plus, at the same instants, the plant's q and τ_e, the wearer's
    q_w, the obstacle torque ``tau_wall`` (of the sample before) and ``features`` [n, 21]: the sample (q, q̇, θ,
    θ̇, τ_e) that the pipeline pushed into its anomaly window at that refiner step (the training data of the
    anomaly score, :mod:`atp_warp.control.anomaly.loop_data`)."""
    from atp_warp.control.anomaly.data import wearer_from_qh

    qw, qdw = wearer_from_qh(q_h_traj, rate_hz)
    loop = ExoLoop(cfg, pipeline, qw[0])
    T = len(q_h_traj) / rate_hz if seconds is None else min(float(seconds), len(q_h_traj) / rate_hz)
    n = int(round(T / loop.dt))
    tt = np.arange(len(qw)) / rate_hz
    tk = np.arange(n) * loop.dt  # the wearer at the 1 kHz loop times (linear interpolation of the samples)
    qw_k = np.stack([np.interp(tk, tt, qw[:, j]) for j in range(5)], axis=1)
    qdw_k = np.stack([np.interp(tk, tt, qdw[:, j]) for j in range(5)], axis=1)
    log_q, log_te, log_qw, log_x, log_tw = [], [], [], [], []
    q_wall, tau_w = None, 0.0
    for k in range(n):
        t = k * loop.dt
        q_w = qw_k[k]
        tau_e = loop.cuff_torque(q_w, qdw_k[k])
        tau_ext, tau_w_prev = None, tau_w
        if obstacle is not None and t + 1e-9 >= obstacle.t_on_s:
            j, q, qd = obstacle.joint, loop.q, loop.qd
            if q_wall is None:
                q_wall = q[j]
            tau_w = obstacle.torque(q[j], qd[j], q_wall)
            tau_ext = np.zeros(5)
            tau_ext[j] = tau_w
        st = loop.step(tau_e, tau_ext=tau_ext)
        if st is not None:
            log_q.append(st.q)
            log_te.append(st.tau_e)
            log_qw.append(q_w.copy())
            log_x.append(st.features())
            log_tw.append(tau_w_prev)
    out = pipeline.record()
    out.update(q=np.array(log_q), tau_e=np.array(log_te), q_w=np.array(log_qw),
               features=np.array(log_x).reshape(-1, 21), tau_wall=np.array(log_tw),
               tau_r_seq=np.array([r.tau_r_seq for r in pipeline.records]).reshape(-1, pipeline.N, 5))
    return out


def replay_unguided(pipeline, run: dict) -> np.ndarray:
    """τ_d [n, 5] of a fresh refiner of the pipeline's configuration without the anomaly term (s = 0,
    ∂f_a/∂τ_e = 0) along a run's own τ_r sequences: the refinement without guidance for the *same* measured
    motion. Two closed-loop runs cannot give this: the loop (policy τ_h, tanks) is chaotic, and a 1e-6 N m change
    of τ_d grows to ~4 N m within 0.75 s (docs/anomaly.md), so their difference is mostly trajectory divergence."""
    from atp_warp.control.refiner import SafeRefiner

    ref = SafeRefiner(pipeline.refiner.cfg)
    zero = np.zeros(5)
    return np.array([ref.step(seq, 0.0, zero) for seq in run["tau_r_seq"]]).reshape(-1, 5)


# ------------------------------------------------------------------------------------------ metrics
def total_variation(x: np.ndarray, duration_s: float) -> np.ndarray:
    """Σ |Δx| / duration per column (N m/s)."""
    return np.abs(np.diff(np.asarray(x, float), axis=0)).sum(axis=0) / duration_s


def hf_fraction(x: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Fraction of the (mean-removed) signal power above cutoff_hz, per column."""
    x = np.asarray(x, float)
    X = np.abs(np.fft.rfft(x - x.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(len(x), 1.0 / rate_hz)
    tot = X.sum(axis=0)
    return np.where(tot > 0, X[f > cutoff_hz].sum(axis=0) / np.maximum(tot, 1e-300), 0.0)


# ------------------------------------------------------------------------------------------ scenarios
def collision_path(c: dict, seconds: float, rate: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    from atp_warp.control.anomaly.data import reversal_warp

    t = np.arange(int(round(seconds * rate))) / rate
    s = reversal_warp(t, float(c["reversal_at_s"]), float(c["reversal_dur_s"]), float(c["reversal_gain"]),
                      float(c["retreat_s"]))
    a, b = np.asarray(c["start_qh"], float), np.asarray(c["end_qh"], float)
    return t, a + (b - a) * _smoothstep(s / float(c["raise_s"]))[:, None]


def singularity_path(c: dict, seconds: float, rate: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(round(seconds * rate))) / rate
    a = np.asarray(c["start_qh"], float)
    low = a.copy()
    low[1] = float(c["low_elevation_rad"])
    sweep = low.copy()
    sweep[0] += float(c["plane_sweep_rad"])
    d, w = float(c["descent_s"]), float(c["dwell_s"])
    x1, x2, x3 = _smoothstep(t / d), _smoothstep((t - d) / w), _smoothstep((t - d - w) / d)
    q = a + (low - a) * x1[:, None] + (sweep - low) * x2[:, None] + (a - sweep) * x3[:, None]
    return t, q


def _norm4(x):
    return np.linalg.norm(np.asarray(x)[:, :4], axis=1)


def guided_pair(cfg: dict, qh: np.ndarray, seconds: float, scorer=None, source=None,
                obstacle: Obstacle | None = None, policy_path=None) -> dict:
    """The same closed-loop run with (key True) and without (key False) anomaly guidance."""
    runs = {}
    for g in (True, False):
        pipe = build_pipeline(cfg, guidance=g, scorer=scorer, source=source, policy_path=policy_path)
        runs[g] = run_closed_loop(cfg, qh, 100.0, pipe, seconds, obstacle=obstacle)
        runs[g]["scorer"] = getattr(pipe.scorer, "name", type(pipe.scorer).__name__)
        if g:
            runs[g]["tau_d_unguided_same_motion"] = replay_unguided(pipe, runs[g])
    return runs


def collision_obstacle(c: dict, qh: np.ndarray, rate: float = 100.0) -> Obstacle | None:
    """The obstacle of the collision scenario, on the exo joint that moves fastest when it appears, in its
    direction of motion; stiffness and damping of the anomaly data's obstacle (``configs/anomaly.yaml``
    data.collision), so the scenario's collision is of the kind the anomaly score was evaluated on.

    ``collision.obstacle_at_s``: when it appears (fig:anom_coli: 1.36 s, the arm retreating after the abrupt
    reversal hits an obstacle, docs/anomaly.md); absent or null: never, the wearer's reversal alone, which in this
    simulation stays a normal interaction (the exo and the policy's τ_d follow it)."""
    at = c.get("obstacle_at_s")
    if at is None:
        return None
    from atp_warp.control.anomaly.data import fastest_joint, wearer_from_qh

    at = float(at)
    k = int(round(at * rate))
    if not 0 <= k < len(qh):
        raise BadInput(f"collision: obstacle_at_s {at} lies outside the simulated {len(qh) / rate} s")
    _, qdw = wearer_from_qh(qh[max(k - 3, 0):k + 4], rate)
    j, direction = fastest_joint(qdw[min(k, 3)])
    wall = load_config("anomaly")["data"]["collision"]
    return Obstacle(j, direction, at, float(wall["wall_stiffness_nm_rad"]), float(wall["wall_damping_nms_rad"]))


COLLISION_SECONDS = 1.8  # the collision scenario's length for the test and bench/score_policy.py
GUIDANCE_MAX_RATIO = 0.99  # fig:anom_coli: guided / unguided ‖τ_d‖ on the same motion over the window must be below


def scenario_collision(cfg: dict, seconds: float, scorer=None, source=None, policy_path=None) -> tuple[dict, dict]:
    c = cfg["collision"]
    _, qh = collision_path(c, seconds)
    obstacle = collision_obstacle(c, qh)
    runs = guided_pair(cfg, qh, seconds, scorer, source, obstacle, policy_path)
    t = runs[True]["t"]
    t0 = float(c["reversal_at_s"])
    win = (t >= t0) & (t <= t0 + float(c["window_s"]))
    if not win.any():
        raise BadInput(f"collision: --seconds {seconds} ends before the reversal at {t0} s")
    ng, nu = _norm4(runs[True]["tau_d"])[win].mean(), _norm4(runs[False]["tau_d"])[win].mean()
    ns = _norm4(runs[True]["tau_d_unguided_same_motion"])[win].mean()
    res = {"scorer": runs[True]["scorer"], "window_s": [t0, t0 + float(c["window_s"])],
           "obstacle": None if obstacle is None else {"joint": f"J{obstacle.joint + 1}", "at_s": obstacle.t_on_s},
           "mean_tau_d_norm_guided_nm": float(ng), "mean_tau_d_norm_unguided_nm": float(nu),
           "drop_ratio": float(ng / nu) if nu > 0 else None,
           "mean_tau_d_norm_unguided_same_motion_nm": float(ns),
           "drop_ratio_same_motion": float(ng / ns) if ns > 0 else None,
           "peak_s": float(runs[True]["s"].max()), "mean_s_before": float(runs[True]["s"][t < t0].mean()),
           "mean_tau_e_norm_guided_nm": float(_norm4(runs[True]["tau_e"])[win].mean()),
           "mean_tau_e_norm_unguided_nm": float(_norm4(runs[False]["tau_e"])[win].mean()),
           **collision_per_joint(runs[True], win, obstacle)}
    return res, runs


def collision_per_joint(guided: dict, win: np.ndarray, obstacle: Obstacle | None) -> dict:
    """Where the guidance moves τ_d over the window, J1..J4: mean |τ_d| guided and unguided along the same motion,
    the mean shift τ_d,guided − τ_d,unguided, the scorer's mean ∂s/∂τ_e (robot side; the guided refiner moves the
    wearer-side τ_d along it, grad_sign −1), and the guided / unguided mean |τ_d| on the obstacle's joint (None
    without an obstacle on J1..J4). The 4-joint norm of ``drop_ratio_same_motion`` can rise while the obstacle joint's torque drops: the
    learned gradient also has components on joints the obstacle does not touch (docs/anomaly.md)."""
    tg, tu = guided["tau_d"][win, :4], guided["tau_d_unguided_same_motion"][win, :4]
    g, u = np.abs(tg).mean(axis=0), np.abs(tu).mean(axis=0)
    out = {"mean_abs_tau_d_guided_nm": g.tolist(), "mean_abs_tau_d_unguided_same_motion_nm": u.tolist(),
           "mean_tau_d_shift_nm": (tg - tu).mean(axis=0).tolist(),
           "mean_grad_s": guided["grad_s"][win, :4].mean(axis=0).tolist()}
    j = None if obstacle is None or obstacle.joint >= 4 else obstacle.joint
    out["drop_ratio_obstacle_joint_same_motion"] = float(g[j] / u[j]) if j is not None and u[j] > 0 else None
    return out


SINGULARITY_SECONDS = 4.0  # the singularity scenario's length for the test and bench/score_policy.py
SINGULARITY_MIN_BIAS = 1.0  # fig:anom_sing: guided − unguided τ_d along the conditioning gradient must exceed this


def scenario_singularity(cfg: dict, seconds: float, scorer=None, source=None, policy_path=None) -> tuple[dict, dict]:
    from atp_warp.sim.exo.kinmap import default_kinmap

    c = cfg["singularity"]
    _, qh = singularity_path(c, seconds)
    runs = guided_pair(cfg, qh, seconds, scorer, source, policy_path=policy_path)
    cond = runs[True]["conditioning"]
    region = cond < float(c["threshold"])
    km = default_kinmap()
    idx = np.flatnonzero(region)[::5]
    gcs = []
    for i in idx:
        q = runs[True]["q"][i]
        gc = np.zeros(5)
        for j in (0, 1):
            e = np.zeros(5)
            e[j] = 1e-3
            gc[j] = (km.conditioning(km.inverse(q + e)) - km.conditioning(km.inverse(q - e))) / 2e-3
        gcs.append(gc)
    res = {"scorer": runs[True]["scorer"], "min_conditioning": float(np.nanmin(cond)),
           "time_in_region_s": float(region.sum() * (runs[True]["t"][1] - runs[True]["t"][0])) if len(cond) > 1 else 0.0,
           "peak_s": float(runs[True]["s"].max()),
           "mean_s_in_region": float(runs[True]["s"][region].mean()) if region.any() else None,
           "mean_s_outside": float(runs[True]["s"][~region].mean()) if (~region).any() else None}
    for key, other in (("", runs[False]["tau_d"]), ("_same_motion", runs[True]["tau_d_unguided_same_motion"])):
        bias = runs[True]["tau_d"] - other
        res["mean_bias_in_region_nm" + key] = bias[region].mean(axis=0).tolist() if region.any() else None
        res["mean_bias_along_conditioning_gradient" + key] = (
            float(np.mean([bias[i] @ gc for i, gc in zip(idx, gcs)])) if gcs else None)
    return res, runs


def scenario_refinement(cfg: dict, seconds: float, scorer=None, source=None, policy_path=None) -> tuple[dict, dict]:
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.tasks.motions import resolve_motions

    c = cfg["refinement"]
    clip = resolve_motions(str(c["motion"]))[0]
    from atp_warp.tasks.motions.clip import resample

    clip = resample(clip, 100.0) if float(clip.fps) != 100.0 else clip
    qh = np.asarray(clip.qpos, float)[: int(round(seconds * 100.0)) + 1]
    pipe = build_pipeline(cfg, guidance=True, scorer=scorer, source=source, policy_path=policy_path)
    run = run_closed_loop(cfg, qh, 100.0, pipe, seconds)
    grav = MyoArmGravity()
    run["tau_g"] = np.array([grav.compensation_exo(q) for q in run["q"]])
    js = list(c["joints"])
    T = float(run["t"][-1] - run["t"][0])
    rate = 1.0 / pipe.dt
    res = {"motion": clip.name, "joints": [f"J{j + 1}" for j in js], "seconds": T,
           "scorer": getattr(pipe.scorer, "name", "?")}
    for key, name in (("tau_r", "raw_tau_r"), ("tau_g", "gravity"), ("tau_d", "refined_tau_d")):
        x = run[key][:, js]
        res[name] = {"total_variation_nm_s": total_variation(x, T).tolist(),
                     "hf_power_fraction": hf_fraction(x, rate, float(c["hf_cutoff_hz"])).tolist(),
                     "rms_nm": np.sqrt((x**2).mean(axis=0)).tolist()}
    tv_r = np.sum(res["raw_tau_r"]["total_variation_nm_s"])
    res["tv_ratio_refined_over_raw"] = float(np.sum(res["refined_tau_d"]["total_variation_nm_s"]) / tv_r) if tv_r else None
    return res, {"run": run}


# ------------------------------------------------------------------------------------------ plots
def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def plot(name: str, res: dict, runs: dict, cfg: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if name == "refinement":
        r = runs["run"]
        js = list(cfg["refinement"]["joints"])
        fig, ax = plt.subplots(len(js), 1, figsize=(9, 2.4 * len(js)), sharex=True)
        for a, j in zip(np.atleast_1d(ax), js):
            a.plot(r["t"], r["tau_r"][:, j], lw=0.7, color="0.6", label="raw τ_r")
            a.plot(r["t"], r["tau_g"][:, j], lw=1.0, color="tab:green", label="gravity comp.")
            a.plot(r["t"], r["tau_d"][:, j], lw=1.2, color="tab:red", label="refined τ_d")
            a.set_ylabel(f"J{j + 1} [N m]")
        np.atleast_1d(ax)[0].legend(loc="upper right", fontsize=8)
        np.atleast_1d(ax)[-1].set_xlabel("t [s]")
        fig.suptitle(f"torque refinement ablation ({res['motion']})")
    else:
        g, u = runs[True], runs[False]
        fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        ax[0].plot(g["t"], _norm4(g["tau_d"]), color="tab:red", label="τ_d with guidance")
        if "tau_d_unguided_same_motion" in g:
            ax[0].plot(g["t"], _norm4(g["tau_d_unguided_same_motion"]), color="k", ls="--", lw=1.0,
                       label="τ_d without guidance, same motion")
        ax[0].plot(u["t"], _norm4(u["tau_d"]), color="tab:blue", lw=0.8, alpha=0.7,
                   label="τ_d without guidance (own run)")
        ax[0].plot(u["t"], _norm4(u["tau_r"]), color="0.7", lw=0.7, label="raw τ_r")
        ax[0].set_ylabel("‖τ‖ J1..J4 [N m]")
        ax[0].legend(fontsize=8)
        ax[1].plot(g["t"], g["s"], color="k")
        ax[1].set_ylabel("anomaly score s")
        if name == "collision":
            c = cfg["collision"]
            for a in ax:
                a.axvspan(float(c["reversal_at_s"]), float(c["reversal_at_s"]) + float(c["window_s"]), color="r", alpha=0.12)
            ax[2].plot(g["t"], _norm4(g["tau_e"]), color="tab:red", label="‖τ_e‖ guided")
            ax[2].plot(u["t"], _norm4(u["tau_e"]), color="tab:blue", label="‖τ_e‖ unguided")
            ax[2].set_ylabel("cuff load [N m]")
            ax[2].legend(fontsize=8)
        else:
            thr = float(cfg["singularity"]["threshold"])
            reg = g["conditioning"] < thr
            for a in ax:
                a.fill_between(g["t"], 0, 1, where=reg, color="r", alpha=0.12, transform=a.get_xaxis_transform())
            ax[2].plot(g["t"], g["conditioning"], color="k", label="σ_min(E_h)")
            ax[2].axhline(thr, color="r", ls="--", lw=0.8)
            ax2 = ax[2].twinx()
            ref = g.get("tau_d_unguided_same_motion", u["tau_d"])
            ax2.plot(g["t"], g["tau_d"][:, 1] - ref[:, 1], color="tab:purple", label="bias Δτ_d J2")
            ax2.set_ylabel("Δτ_d J2 [N m]")
            ax[2].set_ylabel("conditioning")
        ax[-1].set_xlabel("t [s]")
        fig.suptitle(f"{name} (scorer: {res['scorer']})")
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


# ------------------------------------------------------------------------------------------ CLI
RUNNERS = {"collision": scenario_collision, "singularity": scenario_singularity, "refinement": scenario_refinement}


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m atp_warp.control.scenarios",
                description="The ATP pipeline's paper scenarios (collision, singularity, refinement ablation) in "
                            "closed-loop simulation; writes scenarios.json and PNG plots.")
    p.add_argument("--scenario", default="all", choices=SCENARIOS + ("all",))
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds per scenario (default: collision 3, singularity 5.5, refinement 8)")
    p.add_argument("--config", default="pipeline", help="config name under configs/ (default pipeline)")
    p.add_argument("--policy", default=None,
                   help="the τ_h source's policy file (TorchScript or train.py checkpoint; default: the shipped "
                        "assets/policy/policy.pt); needs the config's source: policy")
    return p


DEFAULT_S = {"collision": 3.0, "singularity": 5.5, "refinement": 8.0}


@guarded
def main(argv: list[str] | None = None) -> int:
    import torch

    torch.set_num_threads(1)
    a = build_parser().parse_args(argv)
    if a.seconds is not None and not (math.isfinite(a.seconds) and 0.5 <= a.seconds <= 600):
        raise BadInput(f"--seconds must lie in [0.5, 600], got {a.seconds}")
    try:
        cfg = load_config(a.config)
    except (OSError, ValueError) as e:
        raise BadInput(f"config {a.config!r}: {e}".splitlines()[0]) from None
    from pathlib import Path

    prov = {}
    if a.policy is not None and not a.policy.strip():
        raise BadInput("--policy is empty: give a policy file")
    if str(cfg.get("source", "policy")) == "policy":  # checked before any loop runs: a bad file is one line
        from atp_warp.tasks.policy_io import SHIPPED_POLICY, load_policy

        path = a.policy or SHIPPED_POLICY
        load_policy(path)
        prov = {"policy": repo_relative(path), "policy_sha256": file_sha256(path)}
    elif a.policy is not None:
        raise BadInput(f"--policy needs a config whose source is policy; {a.config} has source: {cfg.get('source')}")
    out = Path(a.out)
    names = SCENARIOS if a.scenario == "all" else (a.scenario,)
    results = {}
    for name in names:
        sec = DEFAULT_S[name] if a.seconds is None else a.seconds
        res, runs = RUNNERS[name](cfg, sec, policy_path=a.policy)
        atomic_write(out / f"{name}.png", plot(name, res, runs, cfg))
        results[name] = {**res, **prov}
        print(f"{name}: done", file=sys.stderr)
    atomic_write(out / "scenarios.json", json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
