"""The simulated wearer of a controller/human pair: a rigid arm scaled from body mass and height, an intention
from the clip library, randomisable impedance and disturbances (numpy; the Warp twin is :mod:`.pairs_warp`).

**Arm.** Three rigid segments on the exoskeleton's joint axes (the exo is fitted to the wearer, so the joints
coincide; the kinematic map aligns the elbow axis): the upper arm moves with link 3 (after J3, humeral rotation),
the forearm with link 4 (after J4, the elbow), the hand with link 5 (after J5, forearm rotation); links 1–2 carry
no wearer mass. Segment parameters are de Leva's adjustments of Zatsiorsky–Seluyanov's data (males):

    P. de Leva, "Adjustments to Zatsiorsky–Seluyanov's segment inertia parameters", J. Biomech. 29(9),
    1223–1230, 1996, Table 4 (lengths for the mean stature of 1.741 m; com from the proximal joint centre;
    radii of gyration about the com, sagittal / transverse / longitudinal, in % of the segment length).

    segment     mass % body   length / stature   com % length   r_sag   r_trans   r_long
    upper arm        2.71          281.7/1741        57.72        28.5     26.9      15.8
    forearm          1.62          268.9/1741        45.74        27.6     26.5      12.1
    hand             0.61           86.2/1741        79.00        62.8     51.3      40.1

Like Winter's (2009) tables, every mass is a fraction of body mass M and every length a fraction of stature H,
so a wearer is the reference arm (``assist.reference_mass_kg``, ``assist.reference_height_m``) scaled
uniformly: with s_m = M/M_ref and s_l = H/H_ref its mass matrix and Coriolis terms are s_m s_l² times the
reference arm's and its gravity torque s_m s_l times (all positions scale by s_l, rotations are unchanged), which
is exact and lets one reference :class:`~atp_warp.sim.exo.model.ExoParams` serve every wearer (the exo's CRBA /
RNEA of :mod:`atp_warp.sim.exo.dynamics` and its Warp twin evaluate it). A small joint-space armature
(``wearer.armature_kgm2``) keeps that mass matrix regular where the exo coordinates lock (J2 = ±π/2).

**Intention.** A clip of the library, q_h → q_m = f(q_h) through the kinematic map (precomputed on the host per
clip, rates by differentiation; J5 is not mapped and stays 0), over a window where the mapped rates stay below
``motion.max_speed_rad_s`` (f flips J1/J3 by ~π at the exo's gimbal lock: no wearer moves like that). Tables are
sampled at the clip rate and linearly interpolated.

**Muscles** (per joint, exo coordinates), at time t with intention (q_i, q̇_i, q̈_i):

    τ_m = s_m s_l² [ID_ref(q_i, q̇_i, q̈_i) − g_ref(q_i)] + s_m s_l g_ref(q_i)        own inverse dynamics
          − reliance · τ_a,expected(t)                                              leaves the assistance
          + [K_h (q_i − q_w)](t − delay)                                            reflex stiffness, late
          + D_h (q̇_i − q̇_w)                                                         intrinsic damping
          + τ_collision(t)

and the arm moves by M_w q̈_w = τ_m − τ_e − (C_w q̇_w + g_w), semi-implicit Euler at the control rate. Only
the stiffness waits for the reaction delay: muscle viscosity acts at once, and a fully delayed impedance makes
the light joints (J3, J5) oscillate on their own (K_h·delay > D_h roughly destabilises the arm by itself).

**Assistance.** The anatomical torque τ_r is the inverse dynamics of the *reference* arm along the intention
(the musculoskeletal model's role in ATP: one standard arm; the intention predictor is exact here, or lags by
``assist.latency_s``); τ_r5 = 0 as in the kinematic map. The wearer-side assistance is
τ_a = S(t/ramp) · level · (M/M_ref) · τ_r (the paper scales 30 % for 70 kg in proportion to body weight), and
the robot-side desired interaction torque is τ_d = −τ_a (or the refiner's answer for τ_r, see :mod:`.pairs_warp`).

**Disturbances** (``time_s`` null = off): *collision* — a half-sine torque pulse on the arm (the forearm hits
something; it reaches the robot through the cuffs); *reversal* — the intention's clip time runs backwards from
``time_s`` (s = 2 t_r − t, velocities negated); *fight* — from ``time_s`` the wearer shakes the arm about the
intention, A sin(2π f (t − t_f)) (the anatomical torque follows the shaking, as ATP's would).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from atp_warp.config import BadInput, load_config
from atp_warp.sim.exo import dynamics as ed
from atp_warp.sim.exo.model import ExoParams, default_params

NJ = 5
# de Leva (1996) Table 4, males: mass fraction, length / stature, com fraction, (r_sag, r_trans, r_long) fractions
DE_LEVA_STATURE_M = 1.741
SEGMENTS = {
    "upper_arm": (0.0271, 0.2817 / DE_LEVA_STATURE_M, 0.5772, (0.285, 0.269, 0.158)),
    "forearm": (0.0162, 0.2689 / DE_LEVA_STATURE_M, 0.4574, (0.276, 0.265, 0.121)),
    "hand": (0.0061, 0.0862 / DE_LEVA_STATURE_M, 0.7900, (0.628, 0.513, 0.401)),
}


def segment_parameters(body_mass_kg: float, height_m: float) -> dict[str, dict[str, Any]]:
    """Mass [kg], length [m], com distance from the proximal joint [m] and principal inertias about the com
    (sagittal, transverse, longitudinal) [kg m²] of each arm segment (de Leva 1996, see the module docstring)."""
    out = {}
    for name, (mf, lf, cf, r) in SEGMENTS.items():
        m, L = mf * body_mass_kg, lf * height_m
        out[name] = {"mass": m, "length": L, "com": cf * L, "inertia": tuple(m * (ri * L) ** 2 for ri in r)}
    return out


@functools.lru_cache(maxsize=4)
def reference_arm(body_mass_kg: float, height_m: float, armature: tuple[float, ...]) -> ExoParams:
    """The reference wearer arm as an :class:`ExoParams` on the exo's joint geometry (see the module docstring).

    Frames are the exo's link frames: the upper arm points from the shoulder to the exo's elbow origin (link-3
    frame), the forearm and hand hang along −z of links 4 and 5 at q = 0 (the arm down). Sagittal/transverse
    inertias are about x/y, the longitudinal one about the segment axis."""
    exo = default_params()
    seg = segment_parameters(body_mass_kg, height_m)
    ua, fa, hd = seg["upper_arm"], seg["forearm"], seg["hand"]
    u3 = exo.p0[3] / np.linalg.norm(exo.p0[3])  # shoulder → elbow in the link-3 frame
    p0 = exo.p0.copy()
    p0[3] = ua["length"] * u3  # the exo's elbow offset, fitted to this arm's upper arm
    wrist_in_5 = np.array([0.0, 0.0, -fa["length"]]) - p0[4]  # link 5's origin sits p0[4] below the elbow
    mass = np.array([0.0, 0.0, ua["mass"], fa["mass"], hd["mass"]])
    com = np.zeros((NJ, 3))
    com[2] = ua["com"] * u3
    com[3] = np.array([0.0, 0.0, -fa["com"]])
    com[4] = wrist_in_5 + np.array([0.0, 0.0, -hd["com"]])
    inertia = np.zeros((NJ, 3, 3))
    R3 = _frame_along(u3)
    inertia[2] = R3 @ np.diag(ua["inertia"]) @ R3.T
    inertia[3] = np.diag(fa["inertia"])
    inertia[4] = np.diag(hd["inertia"])
    return dataclasses.replace(exo, mass=mass, com=com, inertia=inertia, p0=p0, armature=np.asarray(armature, float),
                               total_mass=float(mass.sum()))


def _frame_along(u: np.ndarray) -> np.ndarray:
    """Rotation whose third column is −u (the segment's longitudinal axis, pointing distally along −z)."""
    z = -np.asarray(u, float)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


# ----------------------------------------------------------------------------------------------- parameters
@dataclasses.dataclass(frozen=True, eq=False)
class Wearer:
    """Every non-controller parameter of one pair (configs/wearer.yaml; arrays J1..J5). NaN time = off."""

    body_mass_kg: float
    height_m: float
    stiffness: np.ndarray  # K_h [Nm/rad]
    damping: np.ndarray  # D_h [Nm s/rad]
    delay_s: float
    reliance: float
    cuff_k: np.ndarray  # K_c [Nm/rad]
    cuff_d: np.ndarray  # D_c [Nm s/rad]
    assist_level: float
    latency_s: float
    ramp_s: float
    friction_scale: float
    col_time: float
    col_dur: float
    col_torque: np.ndarray
    rev_time: float
    fight_time: float
    fight_amp: np.ndarray
    fight_hz: float
    clip: int  # index into the motion table (resolved by the caller)
    ref_mass_kg: float
    ref_height_m: float

    @property
    def inertia_scale(self) -> float:
        """s_m s_l²: mass matrix and Coriolis terms relative to the reference arm."""
        return self.body_mass_kg / self.ref_mass_kg * (self.height_m / self.ref_height_m) ** 2

    @property
    def gravity_scale(self) -> float:
        """s_m s_l: gravity torque relative to the reference arm."""
        return self.body_mass_kg / self.ref_mass_kg * (self.height_m / self.ref_height_m)

    @property
    def assist_gain(self) -> float:
        """level · M / M_ref: the paper's body-weight scaling of the assistance (:func:`body_weight_gain`)."""
        return body_weight_gain(self.assist_level, self.body_mass_kg, self.ref_mass_kg)

    def delay_steps(self, dt: float) -> int:
        return int(round(self.delay_s / dt))


def body_weight_gain(level: float, body_mass_kg: float, ref_mass_kg: float):
    """level · M / M_ref (paper: "a participant weighing 70 kg was assigned 30 % of τ_d, others proportionally");
    M_ref is ``assist.reference_mass_kg`` of configs/wearer.yaml, the one reference arm."""
    return level * body_mass_kg / ref_mass_kg


@functools.lru_cache(maxsize=1)
def model_constants() -> dict[str, Any]:
    """The wearer model's constants (not pair parameters): reference arm mass, height, armature (cached)."""
    cfg = load_config("wearer")
    a = cfg.get("assist", {}) or {}
    arm = np.broadcast_to(np.asarray(cfg.get("wearer", {}).get("armature_kgm2", 0.0), float), (NJ,))
    if not (a.get("reference_mass_kg", 0) > 0 and a.get("reference_height_m", 0) > 0 and np.all(arm > 0)):
        raise BadInput("configs/wearer.yaml: assist.reference_mass_kg, assist.reference_height_m and "
                       "wearer.armature_kgm2 must be > 0")
    return {"ref_mass_kg": float(a["reference_mass_kg"]), "ref_height_m": float(a["reference_height_m"]),
            "armature": tuple(float(x) for x in arm)}


def ref_arm_for(w: Wearer) -> ExoParams:
    return reference_arm(w.ref_mass_kg, w.ref_height_m, model_constants()["armature"])


# ---------------------------------------------------------------------------------------------- intentions
@dataclasses.dataclass(frozen=True, eq=False)
class MotionTable:
    """Intentions in exo coordinates, all clips concatenated: ``q``, ``qd``, ``qdd`` [F, 5] at ``fps``; clip c
    occupies frames ``start[c] : start[c] + length[c]`` (a feasible window of its clip, from ``offset_s[c]``)."""

    fps: float
    names: tuple[str, ...]
    start: np.ndarray
    length: np.ndarray
    offset_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    skipped: tuple[str, ...] = ()  # clips of the spec without a feasible window


def _feasible_window(clip, need: int, max_speed: float, km) -> tuple[int, np.ndarray] | None:
    """(first frame, q_m [need, 5]) of the first window of ``need`` frames whose mapped rates stay ≤ max_speed."""
    from atp_warp.control.anomaly.data import rates

    h = 1.0 / clip.fps
    T = clip.num_frames
    a = 0
    while a + need <= T:
        qm = np.array([km.forward(q) for q in clip.qpos[a:a + need]])
        bad = np.flatnonzero(np.abs(rates(qm, h)[:, :4]).max(1) > max_speed)
        if bad.size == 0:
            return a, qm
        a += int(bad[-1]) + 1
    return None


@functools.lru_cache(maxsize=8)
def motion_table(spec: str, seconds: float, max_speed_rad_s: float) -> MotionTable:
    """The intention table of a motion spec: per clip the first feasible window of ``seconds`` (cached)."""
    from atp_warp.control.anomaly.data import rates
    from atp_warp.sim.exo.kinmap import default_kinmap
    from atp_warp.tasks.motions import resolve_motions

    clips = resolve_motions(spec)
    km = default_kinmap()
    names, starts, lengths, offs, qs, qds, qdds, skipped = [], [], [], [], [], [], [], []
    fps = None
    n0 = 0
    for c in clips:
        if fps is None:
            fps = c.fps
        if c.fps != fps:
            c = c.resample(fps)
        need = int(np.ceil(seconds * fps)) + 2
        win = _feasible_window(c, need, max_speed_rad_s, km)
        if win is None:
            skipped.append(c.name)
            continue
        a, qm = win
        qd = rates(qm, 1.0 / fps)
        names.append(c.name)
        starts.append(n0)
        lengths.append(need)
        offs.append(a / fps)
        qs.append(qm)
        qds.append(qd)
        qdds.append(rates(qd, 1.0 / fps))
        n0 += need
    if not names:
        raise BadInput(f"motion {spec!r}: no clip has a {seconds:g} s window with mapped rates <= "
                       f"{max_speed_rad_s:g} rad/s")
    cat = lambda xs: np.concatenate(xs).astype(np.float64)  # noqa: E731
    return MotionTable(float(fps), tuple(names), np.array(starts), np.array(lengths), np.array(offs),
                       cat(qs), cat(qds), cat(qdds), tuple(skipped))


def table_sample(tab: MotionTable, clip: int, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, q̈) of clip ``clip`` at clip time s ≥ 0 (linear interpolation, held at the window's end)."""
    f = max(s, 0.0) * tab.fps
    n = int(tab.length[clip])
    i = min(int(np.floor(f)), n - 2)
    w = min(max(f - i, 0.0), 1.0)
    k = int(tab.start[clip]) + i
    return tuple((1.0 - w) * a[k] + w * a[k + 1] for a in (tab.q, tab.qd, tab.qdd))  # type: ignore[return-value]


def intention(tab: MotionTable, w: Wearer, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wearer's intended (q_i, q̇_i, q̈_i) at time t: the clip, reversed after ``rev_time``, plus the
    fight oscillation after ``fight_time`` (module docstring)."""
    s, sign = t, 1.0
    if np.isfinite(w.rev_time) and t >= w.rev_time:
        s, sign = max(2.0 * w.rev_time - t, 0.0), -1.0
    q, qd, qdd = table_sample(tab, w.clip, s)
    qd = sign * qd
    if np.isfinite(w.fight_time) and t >= w.fight_time:
        om = 2.0 * np.pi * w.fight_hz
        ph = om * (t - w.fight_time)
        q = q + w.fight_amp * np.sin(ph)
        qd = qd + w.fight_amp * om * np.cos(ph)
        qdd = qdd - w.fight_amp * om * om * np.sin(ph)
    return q, qd, qdd


def ramp(t: float, ramp_s: float) -> float:
    """Smoothstep fade-in S(t/ramp) of the assistance (1 when ramp_s ≤ 0)."""
    if ramp_s <= 0:
        return 1.0
    x = min(max(t / ramp_s, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def collision_torque(w: Wearer, t: float) -> np.ndarray:
    """Half-sine torque pulse on the arm during [time_s, time_s + duration_s)."""
    if np.isfinite(w.col_time) and w.col_time <= t < w.col_time + w.col_dur:
        return w.col_torque * np.sin(np.pi * (t - w.col_time) / w.col_dur)
    return np.zeros(NJ)


def anatomical_torque(ref: ExoParams, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """τ_r: the reference arm's inverse dynamics (J5 zeroed, as the kinematic map gives τ_r5 = 0)."""
    tau = ed.inverse_dynamics(ref, q, qd, qdd)
    tau[4] = 0.0
    return tau


# -------------------------------------------------------------------------------------------- arm dynamics
def arm_feedforward(ref: ExoParams, w: Wearer, q, qd, qdd) -> np.ndarray:
    """s_I [ID_ref − g_ref] + s_g g_ref at the intention: the arm's own inverse dynamics (scaled)."""
    sI, sg = w.inertia_scale, w.gravity_scale
    return sI * ed.inverse_dynamics(ref, q, qd, qdd, gravity_scale=sg / sI)


def arm_acceleration(ref: ExoParams, w: Wearer, q, qd, tau: np.ndarray) -> np.ndarray:
    """q̈_w = M_w⁻¹ (τ − C_w q̇_w − g_w) with M_w = s_I M_ref, C_w = s_I C_ref, g_w = s_g g_ref."""
    sI, sg = w.inertia_scale, w.gravity_scale
    bias = sI * ed.inverse_dynamics(ref, q, qd, np.zeros(NJ), gravity_scale=sg / sI)
    return np.linalg.solve(sI * ed.mass_matrix(ref, q), tau - bias)
