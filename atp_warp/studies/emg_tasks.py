"""The paper's five EMG tasks (fig:EMG) as motion clips with repetitions.

Three static holds (forearm horizontal — BB; arm held elevated — TB; arm raised laterally — DELT) and two dynamic
tasks (elbow flexion; a coordinated three-joint movement), parameters in ``configs/emg.yaml`` ``tasks``.
Each trial is a :class:`~atp_warp.tasks.motions.clip.Clip` at the policy rate, a closed-form function of time
(as the synthetic library's clips are, built from its minimum-jerk and smooth-step pieces), drawn from
``(seed, task, repetition)``:

* static: the task pose + a uniform jitter of ±``pose_jitter_rad`` per joint, plus a physiological sway (sum
  of slow sines, amplitude ``sway_rad``); the trial starts at the pose; EMG is taken after ``static_settle_s``
  over ``static_hold_s``;
* dynamic: a hold of ``dynamic_lead_s`` at the (jittered) low pose, then ``cycles`` × (minimum-jerk move up in
  ``move_s``, hold ``hold_s``, move down, hold), every duration scaled by U(1 ± ``timing_jitter``); EMG over
  everything after the lead-in.

Every trial is checked against the MyoArm joint ranges (CONTRACTS §1).
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np

from atp_warp.config import BadInput
from atp_warp.tasks.motions.clip import Clip, validate
from atp_warp.tasks.motions.library import minjerk

KINDS = ("static", "dynamic")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task of configs/emg.yaml ``tasks``."""

    key: str  # task1 … task5
    label: str
    kind: str  # static | dynamic
    primary: tuple[str, ...]  # muscle groups the task engages (the paper's target muscles)
    pose: np.ndarray | None = None  # static
    low: np.ndarray | None = None  # dynamic
    high: np.ndarray | None = None
    cycles: int = 0
    move_s: float = 0.0
    hold_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class Protocol:
    seeds: tuple[int, ...]
    repetitions: int
    static_settle_s: float
    static_hold_s: float
    pose_jitter_rad: float
    sway_rad: float
    timing_jitter: float
    dynamic_lead_s: float


@dataclasses.dataclass(eq=False)
class Trial:
    """One repetition of one task: the clip to track and the EMG window [t0, t1] in seconds."""

    task: str
    seed: int
    rep: int
    clip: Clip
    window_s: tuple[float, float]


def _vec4(where: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (4,) or not np.isfinite(a).all():
        raise BadInput(f"{where}: expected 4 finite angles [rad], got {x!r}")
    return a


def parse_tasks(cfg: dict, groups: dict) -> list[TaskSpec]:
    """TaskSpecs from the ``tasks`` mapping; unknown kinds, groups or malformed poses are BadInput."""
    tasks = cfg.get("tasks")
    if not isinstance(tasks, dict) or not tasks:
        raise BadInput("emg config: 'tasks' must be a non-empty mapping")
    out = []
    for key, t in tasks.items():
        where = f"emg config: tasks.{key}"
        if not isinstance(t, dict):
            raise BadInput(f"{where}: expected a mapping")
        kind = t.get("kind")
        if kind not in KINDS:
            raise BadInput(f"{where}.kind: {kind!r} is not one of {', '.join(KINDS)}")
        primary = tuple(t.get("primary", ()))
        bad = [g for g in primary if g not in groups]
        if bad:
            raise BadInput(f"{where}.primary: unknown muscle group {bad[0]!r} (groups: {', '.join(groups)})")
        if kind == "static":
            out.append(TaskSpec(key, str(t.get("label", key)), kind, primary, pose=_vec4(f"{where}.pose", t.get("pose"))))
        else:
            try:
                cycles, move_s, hold_s = int(t["cycles"]), float(t["move_s"]), float(t["hold_s"])
            except (KeyError, TypeError, ValueError) as e:
                raise BadInput(f"{where}: dynamic tasks need cycles, move_s, hold_s ({e})") from None
            if cycles < 1 or not math.isfinite(move_s + hold_s) or not move_s > 0 or hold_s < 0:
                raise BadInput(f"{where}: need cycles >= 1, move_s > 0, hold_s >= 0")
            out.append(TaskSpec(key, str(t.get("label", key)), kind, primary, low=_vec4(f"{where}.low", t.get("low")),
                                high=_vec4(f"{where}.high", t.get("high")), cycles=cycles, move_s=move_s,
                                hold_s=hold_s))
    return out


def parse_protocol(cfg: dict) -> Protocol:
    p = cfg.get("protocol", {}) or {}
    try:
        pr = Protocol(tuple(int(s) for s in p.get("seeds", [0])), int(p.get("repetitions", 1)),
                      float(p.get("static_settle_s", 1.5)), float(p.get("static_hold_s", 3.0)),
                      float(p.get("pose_jitter_rad", 0.0)), float(p.get("sway_rad", 0.0)),
                      float(p.get("timing_jitter", 0.0)), float(p.get("dynamic_lead_s", 0.5)))
    except (TypeError, ValueError) as e:
        raise BadInput(f"emg config: protocol: {e}") from None
    times = (pr.static_settle_s, pr.static_hold_s, pr.pose_jitter_rad, pr.sway_rad, pr.timing_jitter, pr.dynamic_lead_s)
    if not all(math.isfinite(x) for x in times):
        raise BadInput(f"emg config: protocol values must be finite numbers, got {times}")
    if not pr.seeds or pr.repetitions < 1 or pr.static_hold_s <= 0 or pr.static_settle_s < 0:
        raise BadInput("emg config: protocol needs >= 1 seed, repetitions >= 1, static_hold_s > 0, static_settle_s >= 0")
    if not 0 <= pr.timing_jitter < 0.5 or pr.pose_jitter_rad < 0 or pr.sway_rad < 0 or pr.dynamic_lead_s < 0:
        raise BadInput("emg config: protocol jitters must be >= 0 (timing_jitter < 0.5), dynamic_lead_s >= 0")
    return pr


def trial_rng(seed: int, task: str, rep: int) -> np.random.Generator:
    """The generator of one trial: depends only on (seed, task, repetition)."""
    return np.random.default_rng(zlib.crc32(f"emg:{seed}:{task}:{rep}".encode()))


def _sway(rng: np.random.Generator, amp: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Σ of 3 slow sines per joint (0.1–1 Hz), each of amplitude amp/3: position and rate [T, 4]."""
    a = rng.uniform(0.5, 1.0, (3, 4)) * amp / 3.0
    w = 2 * np.pi * rng.uniform(0.1, 1.0, (3, 4))
    ph = rng.uniform(0, 2 * np.pi, (3, 4))
    arg = w[None] * t[:, None, None] + ph[None]
    return (a * np.sin(arg)).sum(1), (a * w * np.cos(arg)).sum(1)


def make_trial(task: TaskSpec, proto: Protocol, seed: int, rep: int, fps: float) -> Trial:
    """The clip of one repetition (module docstring), sampled at ``fps`` (the policy rate)."""
    rng = trial_rng(seed, task.key, rep)
    j = proto.pose_jitter_rad
    if task.kind == "static":
        pose = task.pose + rng.uniform(-j, j, 4)
        t0 = proto.static_settle_s
        dur = t0 + proto.static_hold_s
        t = np.arange(round(dur * fps) + 1) / fps
        dq, dqd = _sway(rng, proto.sway_rad, t)
        q, qd = pose + dq, dqd
        window = (t0, float(t[-1]))
    else:
        low = task.low + rng.uniform(-j, j, 4)
        high = task.high + rng.uniform(-j, j, 4)
        s = lambda x: x * rng.uniform(1 - proto.timing_jitter, 1 + proto.timing_jitter)
        knots_t, knots_q, tt = [0.0], [low], proto.dynamic_lead_s
        knots_t.append(tt)
        knots_q.append(low)
        for _ in range(task.cycles):
            for target in (high, low):
                tt += s(task.move_s)
                knots_t.append(tt)
                knots_q.append(target)
                if task.hold_s > 0:
                    tt += s(task.hold_s)
                    knots_t.append(tt)
                    knots_q.append(target)
        t = np.arange(round(tt * fps) + 1) / fps
        q, qd = minjerk(np.array(knots_t), np.array(knots_q))(t)
        window = (proto.dynamic_lead_s, float(t[-1]))
    clip = Clip(fps, q, qd, source=f"emg:{task.key} seed={seed} rep={rep}", name=f"emg_{task.key}_s{seed}_r{rep}")
    return Trial(task.key, seed, rep, validate(clip, where=f"emg config: tasks.{task.key} (seed {seed}, rep {rep})"),
                 window)
