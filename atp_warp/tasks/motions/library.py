"""The shipped synthetic motion library ``synthetic``: deterministic, seeded upper-limb clips made by code.

Why code and not files: every clip is a closed-form function of time drawn from a seed (zlib.crc32 of its name),
so the library costs nothing on disk, can be sampled at any rate (exactly, no resampling), and its velocities are
the analytic derivatives. Clips are built once per (name, fps) and cached in memory; ``atp-motions export``
writes them out as CONTRACTS §1 files for other tools.

Families (``synthetic/<family>``; clips ``<family>_NN``, stable names):

=============== ===== =================================================================================
arm_raise        5    forward flexion in the sagittal plane (elv_angle ≈ π/2), up/down with holds
lateral_raise    5    abduction in the frontal plane (elv_angle ≈ 0), up/down with holds
elbow_flexion    5    elbow curls at varied speed, upper arm hanging in front
reach            5    point-to-point reaches to random 4-D targets with holds and returns home
circles          4    elliptical loops of the elbow in (elv_angle, shoulder_elv), alternating direction
compound         4    simultaneous shoulder elevation, axial rotation and elbow flexion (and plane)
static_hold      4    holds at fixed poses with ≤ 0.016 rad physiological sway
shake            3    bursts of fast small oscillations (3–6 Hz, ≤ 0.12 rad) around a pose
free_motion      4    long free motion (5 min, then 4 min each): smoothed noise through a tanh squashing
=============== ===== =================================================================================

Extra clips (``extra/<family>/<n>``; clips ``extra_<family>_NN``): n more draws of a family's generator, as if the
family had n more clips (index count + NN, so ``extra/free_motion/16`` gives sixteen 4-min free motions). They are
never part of ``synthetic``, so they never change its train / held-out split: training data, not test data
(e.g. ``train.py --motions synthetic:train+extra/free_motion/16``). Seeds are crc32 of their names, as above.

Smoothness: point-to-point moves are minimum-jerk quintics (velocity and acceleration zero at both ends), and
oscillations are sinusoids under quintic smooth-step envelopes, so every clip is C2. Ranges: every clip stays
at least :data:`MARGIN` inside ``info().range_h``. Velocities: ≤ :data:`V_MAX` rad/s per joint, shakes
≤ :data:`V_MAX_SHAKE` (the test suite checks all three).
"""

from __future__ import annotations

import dataclasses
import functools
import re
import zlib
from typing import Callable

import numpy as np

from atp_warp.config import BadInput
from atp_warp.tasks.motions.clip import Clip

LIBRARY = "synthetic"
EXTRA = "extra"  # extra/<family>/<n>: n more clips of a family, outside the library (see the module doc)
MAX_EXTRA = 100  # clips per extra spec
DEFAULT_FPS = 100.0
BASE_SEED = 20240611
MARGIN = 0.1  # rad kept from every joint-range bound
V_MAX = 4.0  # rad/s, every family but shake
V_MAX_SHAKE = 8.0  # rad/s
HOME = np.array([0.9, 0.25, 0.3, 0.35])  # arm hanging slightly forward in the scapular plane, elbow bent a little

Trajectory = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # t [T] -> (q [T,4], qd [T,4])


# ------------------------------------------------------------------------------------------ building blocks
def _smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quintic smooth step S(x) = 10x³ − 15x⁴ + 6x⁵ on [0, 1] (clamped) and dS/dx; S', S'' vanish at 0 and 1."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x ** 2), 30 * x ** 2 * (1 - x) ** 2


def _envelope(t: np.ndarray, t0: float, t1: float, ramp: float) -> tuple[np.ndarray, np.ndarray]:
    """C2 window: 0 before t0, smooth rise over ``ramp`` s, 1, smooth fall ending at t1, 0 after; and its rate."""
    up, dup = _smoothstep((t - t0) / ramp)
    down, ddown = _smoothstep((t1 - t) / ramp)
    return up * down, (dup * down - up * ddown) / ramp


def minjerk(knot_t: np.ndarray, knot_q: np.ndarray) -> Trajectory:
    """Piecewise minimum-jerk path through knots (times [K], values [K, 4]); equal values make a hold."""

    def traj(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.clip(np.searchsorted(knot_t, t, side="right") - 1, 0, len(knot_t) - 2)
        dur = knot_t[k + 1] - knot_t[k]
        s, ds = _smoothstep((t - knot_t[k]) / dur)
        dq = knot_q[k + 1] - knot_q[k]
        return knot_q[k] + s[:, None] * dq, (ds / dur)[:, None] * dq

    return traj


def _waypoints(targets: np.ndarray, holds: np.ndarray, speeds: np.ndarray, min_move: float = 0.6
               ) -> tuple[float, Trajectory]:
    """Hold targets[0], move to targets[1], hold, …; each move's peak joint speed is speeds[i] (rad/s).

    A minimum-jerk move of amplitude Δ over D seconds peaks at 1.875 Δ / D, so D = max(min_move, 1.875 |Δ|∞ / v).
    """
    times, values, t = [0.0], [targets[0]], 0.0
    for i in range(len(targets)):
        if holds[i] > 0:
            t += holds[i]
            times.append(t)
            values.append(targets[i])
        if i + 1 < len(targets):
            t += max(min_move, 1.875 * np.abs(targets[i + 1] - targets[i]).max() / speeds[i])
            times.append(t)
            values.append(targets[i + 1])
    return t, minjerk(np.array(times), np.array(values))


def _sines(amp: np.ndarray, freq: np.ndarray, phase: np.ndarray) -> Trajectory:
    """Σ_k amp[k, j] sin(2π freq[k, j] t + phase[k, j]) per joint j (arrays [K, 4]), with its derivative."""
    w = 2 * np.pi * freq

    def traj(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        arg = w[None] * t[:, None, None] + phase[None]
        return (amp * np.sin(arg)).sum(1), (amp * w * np.cos(arg)).sum(1)

    return traj


def _enveloped(center: np.ndarray, osc: Trajectory, windows: list[tuple[float, float, float, float]]
               ) -> Trajectory:
    """center + Σ_w sign_w · env_w(t) · osc(t − t0_w) over windows (t0, t1, ramp, sign)."""

    def traj(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = np.broadcast_to(center, (len(t), 4)).copy()
        qd = np.zeros((len(t), 4))
        for t0, t1, ramp, sign in windows:
            e, de = _envelope(t, t0, t1, ramp)
            o, do = osc(sign * (t - t0))
            q += e[:, None] * o
            qd += de[:, None] * o + e[:, None] * sign * do
        return q, qd

    return traj


def _u(rng: np.random.Generator, lo, hi, size=None) -> np.ndarray:
    return rng.uniform(lo, hi, size)


# --------------------------------------------------------------------------------------------- families
def _raise(rng: np.random.Generator, plane: tuple[float, float], peak: tuple[float, float]) -> tuple[float, Trajectory]:
    low = np.array([_u(rng, *plane), _u(rng, 0.15, 0.35), _u(rng, -0.1, 0.5), _u(rng, 0.15, 0.45)])
    reps = int(rng.integers(6, 10))
    targets, holds, speeds = [low], [_u(rng, 0.5, 1.5)], []
    for _ in range(reps):
        top = low + np.array([_u(rng, -0.12, 0.12), 0.0, _u(rng, -0.25, 0.25), _u(rng, 0.0, 0.15)])
        top[1] = _u(rng, *peak)
        targets += [top, low]
        holds += [_u(rng, 0.3, 2.0), _u(rng, 0.4, 1.8)]
        speeds += [_u(rng, 0.8, 2.2)] * 2
    return _waypoints(np.array(targets), np.array(holds), np.array(speeds))


def arm_raise(rng):
    return _raise(rng, plane=(1.4, 1.75), peak=(1.0, 2.7))


def lateral_raise(rng):
    return _raise(rng, plane=(-0.15, 0.25), peak=(0.9, 2.5))


def elbow_flexion(rng):
    base = np.array([_u(rng, 0.6, 1.5), _u(rng, 0.2, 0.6), _u(rng, -0.1, 0.6), 0.0])
    targets, holds, speeds = [], [], []
    for _ in range(int(rng.integers(8, 13))):
        down = base + np.array([0.0, 0.0, 0.0, _u(rng, 0.15, 0.5)])
        up = base + np.array([0.0, _u(rng, -0.05, 0.1), _u(rng, -0.1, 0.1), _u(rng, 1.4, 2.1)])
        v = _u(rng, 1.0, 3.5)
        targets += [down, up]
        holds += [_u(rng, 0.2, 1.5), _u(rng, 0.1, 1.2)]
        speeds += [v, v]
    targets.append(targets[0])
    holds.append(1.0)
    return _waypoints(np.array(targets), np.array(holds), np.array(speeds))


REACH_BOX = np.array([[-0.3, 1.9], [0.4, 2.2], [-0.5, 1.2], [0.2, 2.0]])


def reach(rng):
    targets, holds = [HOME], [1.0]
    for i in range(int(rng.integers(12, 18))):
        targets.append(_u(rng, REACH_BOX[:, 0], REACH_BOX[:, 1]))
        holds.append(_u(rng, 0.2, 1.2))
        if i % 4 == 3:
            targets.append(HOME)
            holds.append(_u(rng, 0.5, 1.5))
    targets.append(HOME)
    holds.append(1.0)
    return _waypoints(np.array(targets), np.array(holds), _u(rng, 1.0, 2.5, len(targets)))


def circles(rng):
    center = np.array([_u(rng, 0.4, 1.2), _u(rng, 1.0, 1.6), _u(rng, 0.0, 0.6), _u(rng, 0.3, 1.2)])
    f = _u(rng, 0.25, 0.55)
    amp = np.zeros((2, 4))
    amp[0, 0], amp[1, 1] = _u(rng, 0.3, 0.7), _u(rng, 0.3, 0.65)
    amp[0, 2], amp[1, 3] = _u(rng, 0.0, 0.15), _u(rng, 0.0, 0.15)
    phase = np.array([[np.pi / 2] * 4, [0.0] * 4])  # cos on elv_angle, sin on shoulder_elv: a loop
    osc = _sines(amp, np.full((2, 4), f), phase)
    windows, t = [], 1.0
    for k in range(int(rng.integers(3, 5))):
        n_loops = int(rng.integers(3, 6))
        length = n_loops / f + 3.0
        windows.append((t, t + length, 1.5, 1.0 if k % 2 == 0 else -1.0))
        t += length + _u(rng, 0.5, 1.5)
    return t + 0.5, _enveloped(center, osc, windows)


def compound(rng):
    center = np.array([_u(rng, 0.6, 1.1), _u(rng, 1.2, 1.4), _u(rng, 0.2, 0.5), _u(rng, 1.1, 1.2)])
    amp = np.array([[_u(rng, 0.3, 0.6), _u(rng, 0.5, 0.8), _u(rng, 0.4, 0.7), _u(rng, 0.6, 0.8)],
                    [_u(rng, 0.0, 0.2), _u(rng, 0.0, 0.15), _u(rng, 0.0, 0.2), _u(rng, 0.0, 0.1)]])
    freq = np.array([_u(rng, 0.1, 0.4, 4), _u(rng, 0.3, 0.6, 4)])
    osc = _sines(amp, freq, _u(rng, 0, 2 * np.pi, (2, 4)))
    length = _u(rng, 35.0, 45.0)
    return length + 2.0, _enveloped(center, osc, [(1.0, 1.0 + length, 2.0, 1.0)])


HOLD_BOX = np.array([[-0.2, 1.8], [0.2, 2.0], [-0.3, 1.0], [0.2, 1.9]])


def static_hold(rng):
    pose = _u(rng, HOLD_BOX[:, 0], HOLD_BOX[:, 1])
    sway = _sines(_u(rng, 0.001, 0.004, (4, 4)), _u(rng, 0.1, 1.2, (4, 4)), _u(rng, 0, 2 * np.pi, (4, 4)))
    length = _u(rng, 20.0, 30.0)

    def traj(t):
        q, qd = sway(t)
        return pose + q, qd

    return length, traj


def shake(rng):
    pose = np.array([_u(rng, 0.5, 1.4), _u(rng, 0.4, 1.4), _u(rng, 0.0, 0.8), _u(rng, 0.5, 1.5)])
    f = _u(rng, 3.0, 6.0)
    amp = np.zeros((1, 4))
    joints = rng.choice(4, size=int(rng.integers(1, 3)), replace=False)
    amp[0, joints] = np.minimum(_u(rng, 0.04, 0.12, len(joints)), 5.0 / (2 * np.pi * f))
    osc = _sines(amp, np.full((1, 4), f), np.zeros((1, 4)))
    windows, t = [], 1.0
    for _ in range(int(rng.integers(4, 7))):
        length = _u(rng, 2.0, 4.0)
        windows.append((t, t + length, 0.3, 1.0))
        t += length + _u(rng, 1.0, 2.5)
    return t, _enveloped(pose, osc, windows)


FREE_BOX = np.array([[-0.5, 2.0], [0.15, 2.6], [-0.8, 1.5], [0.15, 2.1]])
FREE_V_TARGET = 3.0  # rad/s: the free motion is slowed until its fastest joint stays below this


def _free(rng, length: float) -> tuple[float, Trajectory]:
    K = 8
    c, h = FREE_BOX.mean(axis=1), np.ptp(FREE_BOX, axis=1) / 2
    freq = np.exp(_u(rng, np.log(0.04), np.log(0.35), (K, 4)))
    amp = np.sqrt(2.0 / K) * _u(rng, 0.6, 1.4, (K, 4))
    phase = _u(rng, 0, 2 * np.pi, (K, 4))
    probe = np.arange(0.0, length, 0.005)
    for _ in range(2):  # slow the whole motion down until its peak speed is FREE_V_TARGET at most
        z, dz = _sines(amp, freq, phase)(probe)
        vmax = np.abs(h * dz / np.cosh(z) ** 2).max()
        freq = freq * min(1.0, FREE_V_TARGET / vmax)
    noise = _sines(amp, freq, phase)

    def traj(t):
        z, dz = noise(t)
        return c + h * np.tanh(z), h * dz / np.cosh(z) ** 2

    return length, traj


FREE_FIRST_S, FREE_OTHER_S = 300.0, 240.0  # s: free_motion_00 (held out, play.py's clip) and the others


def free_motion(rng, index: int):
    return _free(rng, FREE_FIRST_S if index == 0 else FREE_OTHER_S)


@dataclasses.dataclass(frozen=True)
class Family:
    name: str
    count: int
    make: Callable[..., tuple[float, Trajectory]]
    v_max: float = V_MAX
    per_index: bool = False  # make(rng, index) instead of make(rng)


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("arm_raise", 5, arm_raise),
    Family("lateral_raise", 5, lateral_raise),
    Family("elbow_flexion", 5, elbow_flexion),
    Family("reach", 5, reach),
    Family("circles", 4, circles),
    Family("compound", 4, compound),
    Family("static_hold", 4, static_hold),
    Family("shake", 3, shake, v_max=V_MAX_SHAKE),
    Family("free_motion", 4, free_motion, per_index=True),
)}


# ------------------------------------------------------------------------------------------------ access
def clip_names(family: str | None = None) -> list[str]:
    """Stable names of all library clips (or of one family), in library order."""
    fams = FAMILIES.values() if family is None else [FAMILIES[family]]
    return [f"{f.name}_{i:02d}" for f in fams for i in range(f.count)]


def family_of(name: str) -> str:
    """Family of a clip name: the name without its trailing ``_NN`` (the name itself if it has none)."""
    m = re.fullmatch(r"(.+)_\d+", name)
    return m.group(1) if m else name


def clip_seed(name: str) -> int:
    return zlib.crc32(f"{BASE_SEED}:{name}".encode())


@functools.lru_cache(maxsize=256)
def _build(name: str, fps: float) -> Clip:
    extra = name.startswith(EXTRA + "_")
    fam = FAMILIES[family_of(name[len(EXTRA) + 1:] if extra else name)]
    index = int(name.rsplit("_", 1)[1]) + (fam.count if extra else 0)
    rng = np.random.default_rng(clip_seed(name))
    duration, traj = fam.make(rng, index) if fam.per_index else fam.make(rng)
    t = np.arange(int(np.floor(duration * fps)) + 1) / fps
    q, qd = traj(t)
    q.setflags(write=False)
    qd.setflags(write=False)
    return Clip(fps, q, qd, source=f"{EXTRA if extra else LIBRARY}:{name} seed={clip_seed(name)}", name=name)


def _copy(c: Clip) -> Clip:
    """A cached clip with its own arrays (callers may write them; the cache stays intact)."""
    return Clip(c.fps, c.qpos.copy(), c.qvel.copy(), c.source, c.name)


def synthetic_clip(name: str, fps: float = DEFAULT_FPS) -> Clip:
    """One library clip by name (e.g. ``reach_03``), sampled at fps; unknown name ⇒ BadInput."""
    if name not in clip_names():
        raise BadInput(f"unknown synthetic clip {name!r}; clips are {', '.join(clip_names())}")
    return _copy(_build(name, float(fps)))


def synthetic(spec: str = LIBRARY, fps: float = DEFAULT_FPS) -> list[Clip]:
    """Clips of a library spec: ``synthetic``, ``synthetic/<family>`` or ``synthetic/<clip name>``."""
    if spec == LIBRARY:
        names = clip_names()
    elif spec.startswith(LIBRARY + "/") and spec[len(LIBRARY) + 1:] in FAMILIES:
        names = clip_names(spec[len(LIBRARY) + 1:])
    elif spec.startswith(LIBRARY + "/") and spec[len(LIBRARY) + 1:] in clip_names():
        names = [spec[len(LIBRARY) + 1:]]
    else:
        raise BadInput(f"unknown library name {spec!r}; use {LIBRARY}, {LIBRARY}/<family> with family one of "
                       f"{', '.join(FAMILIES)}, or {LIBRARY}/<clip> (e.g. {LIBRARY}/reach_00)")
    return [synthetic_clip(n, fps) for n in names]


def extra_clips(spec: str, fps: float = DEFAULT_FPS) -> list[Clip]:
    """Clips of an ``extra/<family>/<n>`` spec: ``extra_<family>_00`` … (see the module doc); bad spec ⇒ BadInput."""
    m = re.fullmatch(rf"{EXTRA}/([a-z_]+)/(\d+)", spec)
    if m is None or m.group(1) not in FAMILIES or not 1 <= int(m.group(2)) <= MAX_EXTRA:
        raise BadInput(f"bad extra-clip spec {spec!r}: use {EXTRA}/<family>/<n> with family one of "
                       f"{', '.join(FAMILIES)} and 1 <= n <= {MAX_EXTRA} (e.g. {EXTRA}/free_motion/16)")
    return [_copy(_build(f"{EXTRA}_{m.group(1)}_{i:02d}", float(fps))) for i in range(int(m.group(2)))]


def is_library_spec(spec: str) -> bool:
    return spec == LIBRARY or spec.startswith(LIBRARY + "/")


def is_extra_spec(spec: str) -> bool:
    return spec.startswith(EXTRA + "/")


# ------------------------------------------------------------------------------------------------- split
def split_names(names: list[str], heldout_fraction: float = 0.2, seed: int = 0) -> tuple[list[str], list[str]]:
    """Deterministic train / held-out split of clip names, balanced per family.

    Names are grouped by :func:`family_of`; groups of one are pooled. In each group of n ≥ 2 the
    max(1, round(fraction · n)) names with the smallest crc32(seed:name) are held out (never all of them). The
    result depends only on the names, the fraction and the seed, not on their order; returned in input order.
    """
    if not 0.0 <= heldout_fraction < 1.0:
        raise BadInput(f"heldout_fraction must be in [0, 1), got {heldout_fraction}")
    groups: dict[str, list[str]] = {}
    for n in dict.fromkeys(names):
        groups.setdefault(family_of(n), []).append(n)
    singles = [g[0] for g in groups.values() if len(g) == 1]
    groups = {k: g for k, g in groups.items() if len(g) > 1}
    if singles:
        groups["\0singles"] = singles
    held: set[str] = set()
    for g in groups.values():
        if heldout_fraction == 0.0 or len(g) < 2:
            continue
        k = min(len(g) - 1, max(1, round(heldout_fraction * len(g))))
        held.update(sorted(g, key=lambda n: zlib.crc32(f"{seed}:{n}".encode()))[:k])
    return [n for n in names if n not in held], [n for n in names if n in held]


def split_clips(clips: list[Clip], heldout_fraction: float = 0.2, seed: int = 0) -> tuple[list[Clip], list[Clip]]:
    """(train, held-out) clips by :func:`split_names` of their names."""
    train, held = split_names([c.name for c in clips], heldout_fraction, seed)
    tr, he = set(train), set(held)
    return [c for c in clips if c.name in tr], [c for c in clips if c.name in he]
