"""Normal and anomalous interaction data of the simulated exoskeleton in transparent mode (paper eq. anomaly_score).

Since the anomaly score runs inside the ATP pipeline, its shipped model is trained on the pipeline's own closed
loop instead (:mod:`.loop_data`, ``data.generator: pipeline``: this stand-in's windows scored e ~ 2 there). This
module keeps the transparent stand-in (the intention predictor's data, ``generator: transparent``), the wearer,
episode and window helpers both generators share, and the configuration.

The paper trains its detector on healthy subjects moving the exoskeleton in transparent mode "rapidly, slowly,
or in a stationary position". Here the subjects are the synthetic motion library (``synthetic:train``; its
families cover fast, slow and still motion) and everything below is produced by the same simulator
(:mod:`.sim`, the batched Warp exo dynamics at 1 kHz, recorded at ``rate_hz``):

* **Wearer** — a motion source: the clip's q_h mapped through the kinematic map, q_w = f(q_h) (q_w5 = 0), with
  rates by 4th-order central differences; coupled to the exo by the cuffs, τ_e = K_c(q_w − q) + D_c(q̇_w − q̇).
  Where a clip passes the exo's own singularity (J2 = ±π/2, humerus along the J1 axis: forward raises through
  90°), f flips J1 and J3 by ~π within one sample, and close to it J1/J3 whirl at several times the clip's rate;
  no wearer drives an exo through its gimbal lock. Samples whose wearer rate exceeds ``max_wearer_speed_rad_s``
  on J1..J4 (5 rad/s: the library caps q̇_h at 4 rad/s outside its shakes, whose q_m rates stay ≤ 3.2 rad/s),
  dilated by ``burn_in_s``, are cut out and the clip is simulated as its remaining runs.
* **Speeds** — the training clips are replayed at ``train_speeds`` (0.5×, 1×, 1.5×): the same paths slower and
  faster, so that "rapidly, slowly, or in a stationary position" covers more than the library's own tempo.
  Held-out normal data (the evaluation) are the held-out clips at their own speed.
* **Transparent mode** (τ_d = 0, the robot follows the human) — our own documented law, not the passivity
  controller (its batched Warp twin did not exist when this data set was made, and the numpy one runs at
  ~500 steps/s): gravity compensation of the exo on the direct drives and a spring-torque PD on the SEAs with a
  fraction ``friction_compensation`` of the friction model (:mod:`.sim` gives the formulas).
* **Sensors** — seeded Gaussian noise on q, q̇, θ, θ̇ and τ_e, added after the simulation.

Anomalies (held-out motions only, never used for training), both physically generated:

* **collision** — while a joint of the exo moves at ≥ ``min_speed_rad_s``, a stiff one-sided obstacle appears
  on that joint at its current angle (the arm hits something). The wearer, unaware, keeps following the clip for
  a reaction time (pushing into the cuff while the exo is stopped: τ_e spikes) and then abruptly reverses
  (the clip is replayed backwards at ρ times its speed after a smooth velocity reversal), retreats and holds
  still. Anomalous windows end between ``label_start_s`` after contact and ``label_end_s`` after the reversal.
* **singularity** — the wearer lowers the arm towards MyoArm's singular pose (shoulder_elv → 0, exo
  J1 = J2 = 0, where the map's σ_min(E_h) → 0), sweeps the plane of elevation there, and raises it again.
  Anomalous windows end where σ_min(E_h(q_h)) < ``threshold``. The library keeps shoulder_elv ≥ 0.1 rad
  (its range margin), so normal data never visit this region: for the detector it is a novel pose region with
  the interaction pattern that the gravity load and the wearer's motion there produce.

Features (one sample, :data:`FEATURES`): q [5], q̇ [5], θ [3], θ̇ [3], τ_e [5] = 21 channels, the inputs of
f_a(q, q̇, θ, θ̇, τ_e). A window is the last ``window`` samples, oldest first.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from atp_warp.config import BadInput, load_config

FEATURES: tuple[str, ...] = (tuple(f"q{j}" for j in range(1, 6)) + tuple(f"qd{j}" for j in range(1, 6))
                             + tuple(f"theta{j}" for j in range(3, 6)) + tuple(f"theta_d{j}" for j in range(3, 6))
                             + tuple(f"tau_e{j}" for j in range(1, 6)))
NFEAT = len(FEATURES)
Q, QD, TH, THD, TAU_E = slice(0, 5), slice(5, 10), slice(10, 13), slice(13, 16), slice(16, 21)
NOISE_KEYS = ("q_rad", "qd_rad_s", "theta_rad", "theta_d_rad_s", "tau_e_nm")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """The ``data`` block of ``configs/anomaly.yaml`` (see its comments)."""

    rate_hz: float = 100.0
    motions_train: str = "synthetic:train"
    motions_heldout: str = "synthetic:heldout"
    max_clip_s: float = 120.0
    max_wearer_speed_rad_s: float = 5.0
    train_speeds: tuple = (0.5, 1.0, 1.5)
    segment_s: float = 20.0
    burn_in_s: float = 0.5
    cuff_stiffness_nm_rad: tuple = (600.0, 600.0, 150.0, 150.0, 10.0)
    cuff_damping_nms_rad: tuple = (15.0, 15.0, 2.5, 2.5, 0.15)
    friction_compensation: float = 0.8
    sea_kp_nm_rad: tuple = (300.0, 300.0, 100.0)
    sea_kd_nms_rad: tuple = (13.0, 13.0, 5.0)
    noise: dict = dataclasses.field(default_factory=lambda: dict.fromkeys(NOISE_KEYS, 0.0))
    seed: int = 0
    collision: dict = dataclasses.field(default_factory=dict)
    singularity: dict = dataclasses.field(default_factory=dict)
    generator: str = "pipeline"  # pipeline: the ATP pipeline's closed loop (.loop_data); transparent: .sim
    loop: dict = dataclasses.field(default_factory=dict)  # .loop_data.LOOP_DEFAULTS

    @classmethod
    def load(cls, cfg: dict | str = "anomaly") -> "DataConfig":
        """From a config name (``configs/<name>.yaml``) or a parsed mapping (its ``data`` block or the block)."""
        raw = load_config(cfg) if isinstance(cfg, str) else cfg
        raw = raw.get("data", raw)
        names = {f.name for f in dataclasses.fields(cls)}
        extra = set(raw) - names
        if extra:
            raise BadInput(f"anomaly config: unknown data keys {sorted(extra)}")
        out = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})
        for key, n in (("cuff_stiffness_nm_rad", 5), ("cuff_damping_nms_rad", 5), ("sea_kp_nm_rad", 3),
                       ("sea_kd_nms_rad", 3)):
            v = np.asarray(getattr(out, key), float)
            if v.shape != (n,) or np.any(~np.isfinite(v)) or np.any(v < 0):
                raise BadInput(f"anomaly config: data.{key} must be {n} numbers >= 0, got {getattr(out, key)!r}")
        if out.generator not in ("pipeline", "transparent"):
            raise BadInput(f"anomaly config: data.generator must be pipeline or transparent, got {out.generator!r}")
        if not out.rate_hz > 0 or set(out.noise) != set(NOISE_KEYS):
            raise BadInput(f"anomaly config: data.rate_hz must be > 0 and data.noise must have {NOISE_KEYS}")
        return out


@dataclasses.dataclass
class Recording:
    """Simulated episodes: ``x`` [N, S, 21] features (noisy), ``length`` [N], ``label`` [N, S] anomalous samples,
    ``valid`` [N, S] samples allowed as window ends (after burn-in, inside the length, outside ambiguous spans)."""

    x: np.ndarray
    length: np.ndarray
    label: np.ndarray
    valid: np.ndarray
    info: dict = dataclasses.field(default_factory=dict)


# ------------------------------------------------------------------------------------------------- wearer
def rates(q: np.ndarray, h: float) -> np.ndarray:
    """d/dt of uniformly sampled q [T, n]: 4th-order central differences inside, 2nd order at the ends."""
    q = np.asarray(q, float)
    if len(q) < 5:
        return np.gradient(q, h, axis=0)
    d = np.gradient(q, h, axis=0, edge_order=2)
    d[2:-2] = (q[:-4] - 8 * q[1:-3] + 8 * q[3:-1] - q[4:]) / (12 * h)
    return d


def wearer_from_qh(q_h: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Wearer pose in exo coordinates q_w = f(q_h) [T, 5] and its rate [T, 5] at rate_hz.

    f wraps angles to (−π, π], which contains every exo joint range, so q_w needs no unwrapping; the ~π flips at
    the exo's own singularity show up as rates far above any wearer's (:func:`feasible`)."""
    from atp_warp.sim.exo.kinmap import default_kinmap

    km = default_kinmap()
    qw = np.array([km.forward(q) for q in np.asarray(q_h, float)])
    return qw, rates(qw, 1.0 / rate_hz)


@functools.lru_cache(maxsize=64)
def _clip_wearer(spec: str, name: str, rate_hz: float, max_s: float):
    from atp_warp.tasks.motions import resolve_motions

    clip = next(c for c in resolve_motions(spec, fps=rate_hz) if c.name == name)
    q_h = clip.qpos[: int(round(max_s * rate_hz)) + 1]
    qw, qdw = wearer_from_qh(q_h, rate_hz)
    return q_h, qw, qdw


def feasible(qdw: np.ndarray, cfg: DataConfig) -> np.ndarray:
    """[T] bool: the wearer's rates stay within ``max_wearer_speed_rad_s`` (dilated by ``burn_in_s``)."""
    from scipy.ndimage import binary_dilation

    bad = np.abs(qdw[:, :4]).max(1) > cfg.max_wearer_speed_rad_s
    it = int(round(cfg.burn_in_s * cfg.rate_hz))
    return ~binary_dilation(bad, iterations=it) if bad.any() else ~bad


def clip_wearers(spec: str, cfg: DataConfig) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, q_h, q_w, q̇_w, feasible) of every clip of a motion spec, cut to ``max_clip_s`` (cached)."""
    from atp_warp.tasks.motions import resolve_motions

    names = [c.name for c in resolve_motions(spec, fps=cfg.rate_hz)]
    out = []
    for n in names:
        q_h, qw, qdw = _clip_wearer(spec, n, cfg.rate_hz, cfg.max_clip_s)
        out.append((n, q_h, qw, qdw, feasible(qdw, cfg)))
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[a, b) index ranges of the True runs of a 1-D mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


# ------------------------------------------------------------------------------------------------ episodes
def _pad(seqs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Stack [T_i, n] sequences into [N, max T, n] by holding each last sample; returns (array, lengths)."""
    S = max(len(s) for s in seqs)
    out = np.stack([np.concatenate([s, np.repeat(s[-1:], S - len(s), 0)]) for s in seqs])
    return out, np.array([len(s) for s in seqs])


def _run(cfg: DataConfig, wq: list[np.ndarray], wqd: list[np.ndarray], rng: np.random.Generator, walls=None,
         wall_k: float = 0.0, wall_d: float = 0.0, device: str = "cpu") -> tuple[np.ndarray, np.ndarray, dict]:
    """Simulate wearer sequences (:func:`.sim.simulate`), add sensor noise; features [N, S, 21], lengths."""
    from atp_warp.sim.exo.model import default_params

    from . import sim

    q, n = _pad(wq)
    qd, _ = _pad([np.asarray(v) for v in wqd])
    vel = np.zeros_like(qd)  # held padding: the wearer stands still there
    for i, L in enumerate(n):
        vel[i, :L] = qd[i, :L]
    wj, wdir, won = (None, None, None) if walls is None else walls
    out = sim.simulate(default_params(), q, vel, n, cfg.rate_hz, cfg.cuff_stiffness_nm_rad,
                       cfg.cuff_damping_nms_rad, cfg.friction_compensation, cfg.sea_kp_nm_rad, cfg.sea_kd_nms_rad,
                       wj, wdir, won, wall_k, wall_d, device)
    x = np.concatenate([out["q"], out["qd"], out["theta"], out["theta_d"], out["tau_e"]], axis=-1)
    sd = np.concatenate([np.full(w, cfg.noise[k]) for k, w in zip(NOISE_KEYS, (5, 5, 3, 3, 5))])
    x = (x + rng.standard_normal(x.shape) * sd).astype(np.float32)
    if not np.all(np.isfinite(x)):
        raise RuntimeError("simulation produced non-finite samples (check the gains in configs/anomaly.yaml)")
    return x, n, out


def _valid(n: np.ndarray, S: int, cfg: DataConfig) -> np.ndarray:
    k = np.arange(S)[None, :]
    return (k >= int(round(cfg.burn_in_s * cfg.rate_hz))) & (k < n[:, None])


def normal_recording(spec: str, cfg: DataConfig, seed_offset: int = 0, speeds=(1.0,), device: str = "cpu"
                     ) -> Recording:
    """Transparent-mode data of every clip of ``spec`` played at each speed factor (``speeds``: 0.5 = half as
    fast), cut into ``segment_s`` segments (one world each).

    A speed factor α replays the wearer as q_w(α t) (Hermite interpolation of the mapped samples, rates α q̇_w):
    the same paths, slower or faster. Feasibility (:func:`feasible`) is judged on the clip at its own speed.
    Segments overlap by ``burn_in_s`` so that every sample after the first burn-in is a valid window end once.
    """
    h = 1.0 / cfg.rate_hz
    seg = int(round(cfg.segment_s * cfg.rate_hz))
    burn = int(round(cfg.burn_in_s * cfg.rate_hz))
    wq, wqd, names = [], [], []
    for name, _, qw, qdw, ok in clip_wearers(spec, cfg):
        for r0, r1 in _runs(ok):
            for alpha in speeds:
                n_s = int(np.floor((r1 - 1 - r0) / alpha)) + 1
                P, V = _hermite_np(qw[r0:r1], qdw[r0:r1], h, np.arange(n_s) * h * alpha)
                V = V * alpha
                for a in range(0, max(1, n_s - burn), seg - burn):
                    if n_s - a > 2 * burn:
                        wq.append(P[a:a + seg])
                        wqd.append(V[a:a + seg])
                        names.append(f"{name}@{alpha:g}")
    rng = np.random.default_rng([cfg.seed, 1, seed_offset])
    x, n, _ = _run(cfg, wq, wqd, rng, device=device)
    return Recording(x, n, np.zeros(x.shape[:2], bool), _valid(n, x.shape[1], cfg), {"segments": names})


def _hermite_np(P: np.ndarray, V: np.ndarray, h: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation of samples (P, V) [T, n] at times s [M] (clamped to the samples' span)."""
    s = np.clip(s, 0.0, (len(P) - 1) * h)
    k = np.minimum((s / h).astype(int), len(P) - 2)
    u = (s / h - k)[:, None]
    p = ((2 * u**3 - 3 * u**2 + 1) * P[k] + (u**3 - 2 * u**2 + u) * h * V[k] + (3 * u**2 - 2 * u**3) * P[k + 1]
         + (u**3 - u**2) * h * V[k + 1])
    v = ((6 * u**2 - 6 * u) * P[k] + (3 * u**2 - 4 * u + 1) * h * V[k] + (6 * u - 6 * u**2) * P[k + 1]
         + (3 * u**2 - 2 * u) * h * V[k + 1]) / h
    return p, v


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


def reversal_warp(t: np.ndarray, t_rev: float, dur: float, rho: float, retreat: float) -> np.ndarray:
    """Clip time s(t) of a wearer who reverses at t_rev: ṡ = 1 before, then −ρ (smooth over ``dur``), held for
    ``retreat``, then eased to 0 (stands still) over ``dur``; integrated on a 1 ms grid, s ≥ 0."""
    fine = np.arange(0.0, t[-1] + 1e-3, 1e-3)
    sdot = (1.0 - (1.0 + rho) * _smoothstep((fine - t_rev) / dur)
            + rho * _smoothstep((fine - t_rev - dur - retreat) / dur))
    s = np.concatenate([[0.0], np.cumsum(0.5 * (sdot[1:] + sdot[:-1]) * 1e-3)]) + t[0]
    return np.maximum(np.interp(t, fine + t[0], s), 0.0)


def fastest_joint(qd_w: np.ndarray) -> tuple[int, float]:
    """(j, direction): the exo joint among J1..J4 that moves fastest at this sample and the sign of its motion
    (+1 when it stands still): where a collision's obstacle goes."""
    j = int(np.argmax(np.abs(qd_w[:4])))
    return j, float(np.sign(qd_w[j]) or 1.0)


@dataclasses.dataclass(frozen=True)
class CollisionEvent:
    """One drawn collision (module doc): the obstacle's joint and direction at contact, the wearer's time warp
    s(t) (:func:`reversal_warp`: pushing on for a reaction time, then the abrupt reversal) and the labelled span
    [first, last] in samples."""

    joint: int
    direction: float
    s: np.ndarray
    span: tuple[int, int]


def collision_event(c: dict, rng: np.random.Generator, qd_contact: np.ndarray, before: int, rate: float,
                    t: np.ndarray) -> CollisionEvent:
    """Draw the reaction time, the reversal's duration, gain and retreat (``data.collision``, in this order) for a
    contact at sample ``before`` of an episode sampled at ``t`` [S] where the wearer moves at ``qd_contact``."""
    j, direction = fastest_joint(qd_contact)
    t_rev = before * (1.0 / rate) + rng.uniform(*c["reaction_s"])  # the contact time, then the reaction
    dur = rng.uniform(*c["reversal_s"])
    s = reversal_warp(t, t_rev, dur, rng.uniform(*c["reversal_gain"]), rng.uniform(*c["retreat_s"]))
    span = (before + int(round(c["label_start_s"] * rate)), int(round((t_rev + dur + c["label_end_s"]) * rate)))
    return CollisionEvent(j, direction, s, span)


def collision_recording(spec: str, cfg: DataConfig, n_episodes: int | None = None, obstacle: bool = True,
                        device: str = "cpu") -> Recording:
    """Collision episodes on the clips of ``spec`` (see the module doc); ``obstacle=False`` keeps only the
    wearer's abrupt reversal (no wall), a harder variant that is reported but not a target."""
    c = cfg.collision
    rate, h = cfg.rate_hz, 1.0 / cfg.rate_hz
    n_ep = int(c["episodes"] if n_episodes is None else n_episodes)
    rng = np.random.default_rng([cfg.seed, 2, int(obstacle)])
    clips = clip_wearers(spec, cfg)
    before, after = int(round(c["before_s"] * rate)), int(round(c["after_s"] * rate))
    cands = []
    for ci, (_, _, qw, qdw, feas) in enumerate(clips):
        speed = np.abs(qdw[:, :4])
        ok = np.flatnonzero(speed.max(1) >= c["min_speed_rad_s"])
        ok = ok[(ok >= before) & (ok + after < len(qw))]
        ok = ok[[bool(feas[k - before:k + after].all()) for k in ok]]
        cands += [(ci, k) for k in ok]
    if not cands:
        raise BadInput(f"{spec}: no sample moves faster than {c['min_speed_rad_s']} rad/s for a collision")
    pick = rng.choice(len(cands), size=n_ep, replace=len(cands) < n_ep)
    wq, wqd, joints, dirs, label_span = [], [], [], [], []
    t = np.arange(before + after) * h
    for ci, k in (cands[i] for i in pick):
        _, _, qw, qdw, _ = clips[ci]
        P, V = qw[k - before:k + after], qdw[k - before:k + after]
        ev = collision_event(c, rng, V[before], before, rate, t)
        p, _ = _hermite_np(P, V, h, ev.s)
        wq.append(p)
        wqd.append(rates(p, h))
        joints.append(ev.joint)
        dirs.append(ev.direction)
        label_span.append(ev.span)
    walls = (np.array(joints), np.array(dirs), np.full(n_ep, before)) if obstacle else None
    x, n, out = _run(cfg, wq, wqd, rng, walls, c["wall_stiffness_nm_rad"], c["wall_damping_nms_rad"], device)
    S = x.shape[1]
    k = np.arange(S)[None, :]
    a, b = np.array(label_span).T
    label = (k >= a[:, None]) & (k <= b[:, None])
    valid = _valid(n, S, cfg) & (label | (k < before))  # pre-contact samples are normal; after the event: unused
    return Recording(x, n, label, valid, {"joint": np.array(joints), "contact": before, "tau_wall": out["tau_wall"]})


def _minjerk(q0: np.ndarray, q1: np.ndarray, n: int) -> np.ndarray:
    return q0 + (q1 - q0) * _smoothstep(np.linspace(0.0, 1.0, n))[:, None]


def singularity_paths(cfg: DataConfig, n_episodes: int | None = None, seed_offset: int = 0) -> list[np.ndarray]:
    """Wearer paths q_h [T, 4] at ``rate_hz`` towards MyoArm's singular pose (module doc): start at a random
    normal pose, descend to shoulder_elv ∈ ``elevation_rad`` with min-jerk, sweep elv_angle while swaying there,
    return."""
    c = cfg.singularity
    rate = cfg.rate_hz
    n_ep = int(c["episodes"] if n_episodes is None else n_episodes)
    rng = np.random.default_rng([cfg.seed, 3] + ([seed_offset] if seed_offset else []))
    hold = int(round(cfg.burn_in_s * rate)) + 20
    out = []
    for _ in range(n_ep):
        start = np.array([rng.uniform(-0.2, 1.7), rng.uniform(0.4, 1.2), rng.uniform(-0.3, 0.8), rng.uniform(0.2, 1.6)])
        low = start.copy()
        low[1] = rng.uniform(*c["elevation_rad"])
        low[3] = rng.uniform(0.2, 1.2)
        sweep = low + np.array([rng.choice([-1, 1]) * rng.uniform(*c["plane_sweep_rad"]), 0.0,
                                rng.uniform(-0.3, 0.3), rng.uniform(-0.15, 0.15)])
        nd = int(round(rng.uniform(*c["descent_s"]) * rate))
        nw = int(round(rng.uniform(*c["dwell_s"]) * rate))
        q_h = np.concatenate([np.repeat(start[None], hold, 0), _minjerk(start, low, nd), _minjerk(low, sweep, nw),
                              _minjerk(sweep, start, nd), np.repeat(start[None], 30, 0)])
        sway = np.abs(rng.uniform(0.005, 0.03) * np.sin(2 * np.pi * rng.uniform(0.3, 1.0) * np.arange(len(q_h)) / rate))
        q_h[:, 1] = np.clip(q_h[:, 1] + sway * (q_h[:, 1] < 0.1), 0.0, None)
        out.append(q_h)
    return out


def singularity_recording(cfg: DataConfig, n_episodes: int | None = None, device: str = "cpu") -> Recording:
    """Transparent-mode episodes along :func:`singularity_paths`; anomalous where σ_min(E_h(q_h)) < threshold."""
    from atp_warp.sim.exo.kinmap import default_kinmap

    c = cfg.singularity
    rng = np.random.default_rng([cfg.seed, 3, 1])
    km = default_kinmap()
    wq, wqd, conds = [], [], []
    for q_h in singularity_paths(cfg, n_episodes):
        qw, qdw = wearer_from_qh(q_h, cfg.rate_hz)
        wq.append(qw)
        wqd.append(qdw)
        conds.append(np.array([km.conditioning(q) for q in q_h]))
    x, n, _ = _run(cfg, wq, wqd, rng, device=device)
    cond, _ = _pad([v[:, None] for v in conds])
    label = cond[..., 0] < c["threshold"]
    return Recording(x, n, label, _valid(n, x.shape[1], cfg), {"conditioning": cond[..., 0]})


# ------------------------------------------------------------------------------------------------- windows
def window_ends(rec: Recording, window: int, stride: int = 1, anomalous: bool | None = None) -> np.ndarray:
    """(world, sample) pairs [M, 2] of valid window ends (every ``stride``-th; optionally only (non-)anomalous)."""
    ok = rec.valid.copy()
    ok[:, : window - 1] = False
    if anomalous is not None:
        ok &= rec.label == anomalous
    w, k = np.nonzero(ok)
    sel = (k % stride) == 0
    return np.stack([w[sel], k[sel]], axis=1)


def windows(rec: Recording, ends: np.ndarray, window: int) -> np.ndarray:
    """[M, window, 21] windows ending (inclusive) at the given (world, sample) pairs, oldest sample first."""
    idx = ends[:, 1:2] + np.arange(1 - window, 1)[None, :]
    return rec.x[ends[:, :1], idx]
