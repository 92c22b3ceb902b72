"""``configs/hw.yaml`` (+ its calibration file) → :class:`HwConfig`: buses, IDs, frame specs, limits, rates.

Structural problems (missing keys, bad types, frames that do not fit, unknown joints) are one
:class:`~atp_warp.config.BadInput` line here; whether the whole is *sane* to start with (limits against the exo's,
bus load, unique IDs, calibration present, gain conditions) is :func:`atp_warp.hw.safety.startup_checks`.
A missing calibration file is not an error at load (``calibration`` is None): it is one at start.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from atp_warp.config import CONFIGS, BadInput, load_yaml, yaml_bool, yaml_choice

from .yaml_codec import FrameSpec, frame_from_dict, raw_frame

JOINTS = ("J1", "J2", "J3", "J4", "J5")
SEA_JOINTS = ("J3", "J4", "J5")
DD_JOINTS = ("J1", "J2")
IMU_FIELDS = ("elv_angle", "shoulder_elv", "shoulder_rot", "elbow_flexion")  # MyoArm q_h order


@dataclasses.dataclass(frozen=True)
class BusSpec:
    name: str
    interface: str
    channel: str
    bitrate: int


@dataclasses.dataclass(frozen=True)
class Ak80Motor:
    joint: str  # J3..J5
    sea: int  # 0..2 (index into θ)
    can_id: int
    ratio: float  # θ = sign · p / ratio − zero
    sign: float


@dataclasses.dataclass(frozen=True)
class DirectDrive:
    joint: str  # J1, J2
    index: int  # 0, 1
    bus: str
    sign: float
    command: FrameSpec  # field torque_nm
    reply: FrameSpec  # fields position_rad, velocity_rad_s (+ torque_nm, status)
    enable: tuple[int, bytes] | None
    disable: tuple[int, bytes] | None


@dataclasses.dataclass(frozen=True)
class Encoder:
    joint: str  # J3..J5
    index: int  # joint index 2..4
    bus: str
    sign: float
    frame: FrameSpec  # field angle_rad


@dataclasses.dataclass(frozen=True)
class SensorFrame:
    """A torque-sensor frame (fields named by joint) or the IMU frame (fields :data:`IMU_FIELDS`)."""

    name: str
    bus: str
    frame: FrameSpec


@dataclasses.dataclass(frozen=True)
class Calibration:
    encoders_zero_rad: dict[str, float]
    direct_drive_zero_rad: dict[str, float]
    motors_zero_rad: dict[str, float]
    torque_sensors_zero_nm: dict[str, float]
    path: Path


@dataclasses.dataclass(frozen=True)
class HwConfig:
    """Everything of ``configs/hw.yaml``; arrays per joint J1..J5 unless named otherwise."""

    path: Path
    buses: dict[str, BusSpec]
    max_load: float
    control_hz: float
    imu_hz: float
    refiner_hz: float
    spin_s: float
    switch_interval_s: float
    lane: str
    watchdog_timeout_s: float
    imu_timeout_s: float
    startup_timeout_s: float
    recover_s: float | None
    torque_limit_nm: np.ndarray  # [5]
    torque_limit_source: str  # "exo" or the path of hw.yaml
    rate_limit_nm_s: np.ndarray  # [5]
    safe_ak80_kd: float
    controller_config: str
    controller_set: str
    tanks_config: str
    q_step_rad: float
    theta_step_rad: float
    tau_e_step_nm: float
    q_h_step_rad: float
    velocity_cutoff_hz: float
    imu_qd_window_s: float  # the torque reference's q̇_h window (TorqueReference qd_window)
    calibration_file: Path
    calibration: Calibration | None
    estop_bus: str
    estop_id: int
    ak80_bus: str
    ak80_reply_id: int
    motors: tuple[Ak80Motor, ...]
    direct_drive: tuple[DirectDrive, ...]
    torque_sensors: tuple[SensorFrame, ...]
    encoders: tuple[Encoder, ...]
    imu: SensorFrame | None
    virtual: dict[str, Any]
    # assistance lane (atp_warp.hw.stack) and scheduling of the loop process
    lane_timeout_s: float = 0.05  # no refined tau_d for longer (while assisting) -> zero assistance
    lane_nice: int = 0  # niceness of the lane's process (absolute, at least the loop's; never real-time)
    lane_cpu: int | None = None  # pin the lane's process to this core (None: the scheduler's choice)
    loop_cpu: int | None = None  # pin the loop (this process) to this core
    loop_nice: int | None = None  # niceness of the loop's thread while it runs (< 0 needs CAP_SYS_NICE)
    gc_during_run: bool = False  # False: gc.freeze() + gc.disable() while the loop runs (no collector pauses)
    timer_slack_us: float | None = 1.0  # Linux timer slack of the loop during a run (None: leave it)
    models: str = "trained"  # intention predictor + anomaly score: trained | standin (explicit only)
    guidance: bool = True  # anomaly-score guidance of the refiner

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_hz

    def replace(self, **kw: Any) -> "HwConfig":
        """A modified copy (tests, CLI overrides)."""
        return dataclasses.replace(self, **kw)


def _get(d: dict, key: str, src: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise BadInput(f"{src}: missing key '{key}'")
    return d[key]


def _num(d: dict, key: str, src: str, positive: bool = True, allow_none: bool = False) -> float | None:
    v = _get(d, key, src)
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0) \
            or v < 0:
        raise BadInput(f"{src}: {key} must be a {'positive' if positive else 'non-negative'} number, got {v!r}")
    return float(v)


def _window(d: dict, src: str) -> float:
    """``imu_qd_window_s``: the torque reference's q̇_h window, in [0, QD_WINDOW_MAX_S] seconds."""
    from atp_warp.control.torque_ref import QD_WINDOW_MAX_S

    w = _num(d, "imu_qd_window_s", src, positive=False)
    if w > QD_WINDOW_MAX_S:
        raise BadInput(f"{src}: imu_qd_window_s must be at most {QD_WINDOW_MAX_S} s (a lag of half of it), got {w!r}")
    return w


def _int_opt(d: dict, key: str, src: str, lo: int, hi: int | None, default, none_ok: bool = True):
    """``loop.<key>``: an integer in [lo, hi] (hi None: no upper bound), or null where ``none_ok``."""
    v = d.get(key, default)
    if v is None and none_ok:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        what = "an integer" + (f" in [{lo}, {hi}]" if hi is not None else f" >= {lo}")
        raise BadInput(f"{src}: loop.{key} must be {'null or ' if none_ok else ''}{what}, got {v!r}")
    return v


def _per_joint(v: Any, src: str, key: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise BadInput(f"{src}: {key} must be 5 numbers (J1..J5), got {v!r}") from None
    if a.shape != (5,) or not np.all(np.isfinite(a)):
        raise BadInput(f"{src}: {key} must be 5 finite numbers (J1..J5), got {v!r}")
    return a


def _can_id(d: dict, key: str, src: str) -> int:
    v = _get(d, key, src)
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0x7FF:
        raise BadInput(f"{src}: {key} must be an 11-bit CAN id (0 .. 0x7FF), got {v!r}")
    return v


def _sign(d: dict, src: str) -> float:
    s = d.get("sign", 1)
    if s not in (1, -1):
        raise BadInput(f"{src}: sign must be 1 or -1, got {s!r}")
    return float(s)


def _bus_name(d: dict, src: str, buses: dict) -> str:
    b = _get(d, "bus", src)
    if b not in buses:
        raise BadInput(f"{src}: bus '{b}' is not one of buses {sorted(buses)}")
    return b


def _joint_map(d: Any, joints: tuple[str, ...], src: str, key: str) -> dict:
    if not isinstance(d, dict) or set(d) != set(joints):
        got = sorted(d) if isinstance(d, dict) else d
        raise BadInput(f"{src}: {key} must name exactly {list(joints)}, got {got!r}")
    return d


def load_calibration(path: Path) -> Calibration | None:
    """The calibration file, None when it does not exist (startup_checks refuses to start then)."""
    if not path.is_file():
        return None
    d = load_yaml(path)
    src = str(path)
    out = {}
    for key in ("encoders_zero_rad", "direct_drive_zero_rad", "motors_zero_rad", "torque_sensors_zero_nm"):
        m = d.get(key)
        if not isinstance(m, dict):
            raise BadInput(f"{src}: missing mapping '{key}'")
        vals = {}
        for j, v in m.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise BadInput(f"{src}: {key}.{j} must be a finite number, got {v!r}")
            vals[str(j)] = float(v)
        out[key] = vals
    return Calibration(path=path, **out)


def imu_quantum_rad() -> float:
    """The IMU codec's pose quantum [rad]: the one scale of configs/hw.yaml ``imu.fields`` (the 4 coordinates)."""
    from atp_warp.config import load_config

    scales = {f["scale"] for f in load_config("hw")["imu"]["fields"].values()}
    if len(scales) != 1:
        raise BadInput(f"configs/hw.yaml imu fields have different scales {sorted(scales)}")
    return float(scales.pop())


def load_hw(config: str | Path | None = None) -> HwConfig:
    """Load ``configs/hw.yaml`` (default), a name under ``configs/`` or a path."""
    if config is None:
        path = CONFIGS / "hw.yaml"
    else:
        path = Path(config)
        if path.suffix and path.suffix not in (".yaml", ".yml"):
            raise BadInput(f"hw config {config}: expected a name under configs/ or a .yaml file")
        if not path.suffix:
            path = CONFIGS / f"{config}.yaml"
    d = load_yaml(path)
    src = str(path)

    buses = {}
    for name, b in (_get(d, "buses", src) or {}).items():
        s = f"{src}: buses.{name}"
        if not isinstance(b, dict):
            raise BadInput(f"{s}: expected a mapping with interface, channel, bitrate")
        buses[name] = BusSpec(name, str(_get(b, "interface", s)), str(_get(b, "channel", s)),
                              int(_num(b, "bitrate", s)))
    if not buses:
        raise BadInput(f"{src}: buses must name at least one bus")

    rates, loop, wd = (_get(d, k, src) for k in ("rates", "loop", "watchdog"))
    lim, pl = _get(d, "limits", src), _get(d, "plausibility", src)
    tl = _get(lim, "torque_nm", f"{src}: limits")
    if tl == "exo":
        from atp_warp.sim.exo.model import default_params

        torque_limit, tl_src = np.asarray(default_params().torque_limit, float).copy(), "exo"
    else:
        torque_limit, tl_src = _per_joint(tl, f"{src}: limits", "torque_nm"), str(path)
    lane = yaml_choice(loop, "lane", ("process", "inline"), src, "process", "loop.")
    cpus = {key: _int_opt(loop, key, src, 0, None, None) for key in ("cpu", "lane_cpu")}
    loop_nice = _int_opt(loop, "nice", src, -20, 19, None)
    nice = _int_opt(loop, "lane_nice", src, 0, 19, 0, none_ok=False)
    slack = loop.get("timer_slack_us", 1.0)
    if slack is not None and (isinstance(slack, bool) or not isinstance(slack, (int, float)) or not slack >= 0):
        raise BadInput(f"{src}: loop.timer_slack_us must be null or a number >= 0, got {slack!r}")
    gc_run = yaml_bool(loop, "gc_during_run", src, False, "loop.")
    assist = d.get("assist") or {}
    models = yaml_choice(assist, "models", ("trained", "standin"), src, "trained", "assist.")
    guidance = yaml_bool(assist, "guidance", src, True, "assist.")

    ctl = _get(d, "controller", src)
    cal_file = Path(str(_get(d, "calibration", src)))
    if not cal_file.is_absolute():
        cal_file = path.parent / cal_file
    estop = _get(d, "estop", src)

    ak = _get(d, "ak80", src)
    ak_src = f"{src}: ak80"
    motors_d = _joint_map(_get(ak, "motors", ak_src), SEA_JOINTS, ak_src, "motors")
    motors = []
    for i, j in enumerate(SEA_JOINTS):
        m, s = motors_d[j], f"{ak_src}.motors.{j}"
        motors.append(Ak80Motor(j, i, _can_id(m, "id", s), _num(m, "ratio", s), _sign(m, s)))

    dd_d = _joint_map(_get(d, "direct_drive", src), DD_JOINTS, src, "direct_drive")
    dds = []
    for i, j in enumerate(DD_JOINTS):
        m, s = dd_d[j], f"{src}: direct_drive.{j}"
        dds.append(DirectDrive(
            j, i, _bus_name(m, s, buses), _sign(m, s),
            frame_from_dict("command", _get(m, "command", s), s, ("torque_nm",)),
            frame_from_dict("reply", _get(m, "reply", s), s, ("position_rad", "velocity_rad_s")),
            raw_frame("enable", m["enable"], s) if m.get("enable") else None,
            raw_frame("disable", m["disable"], s) if m.get("disable") else None))

    ts = []
    seen: set[str] = set()
    for name, f in (_get(d, "torque_sensors", src) or {}).items():
        s = f"{src}: torque_sensors"
        fr = frame_from_dict(str(name), {k: v for k, v in f.items() if k != "bus"}, s)
        bad = [x.name for x in fr.fields if x.name not in JOINTS or x.name in seen]
        if bad:
            raise BadInput(f"{s}.{name}: fields must be joints J1..J5, each in one frame only; bad: {bad}")
        seen.update(x.name for x in fr.fields)
        ts.append(SensorFrame(str(name), _bus_name(f, f"{s}.{name}", buses), fr))
    if seen != set(JOINTS):
        raise BadInput(f"{src}: torque_sensors must cover every joint J1..J5, missing {sorted(set(JOINTS) - seen)}")

    enc_d = _joint_map(_get(d, "encoders", src), SEA_JOINTS, src, "encoders")
    encs = []
    for j in SEA_JOINTS:
        m, s = enc_d[j], f"{src}: encoders"
        fr = frame_from_dict(j, {k: v for k, v in m.items() if k not in ("bus", "sign")}, s, ("angle_rad",))
        encs.append(Encoder(j, JOINTS.index(j), _bus_name(m, f"{s}.{j}", buses), _sign(m, f"{s}.{j}"), fr))

    imu = None
    if d.get("imu"):
        m = d["imu"]
        fr = frame_from_dict("imu", {k: v for k, v in m.items() if k != "bus"}, src, IMU_FIELDS)
        imu = SensorFrame("imu", _bus_name(m, f"{src}: imu", buses), fr)

    return HwConfig(
        path=path, buses=buses, max_load=_num(d, "max_load", src),
        control_hz=_num(rates, "control_hz", f"{src}: rates"), imu_hz=_num(rates, "imu_hz", f"{src}: rates"),
        refiner_hz=_num(rates, "refiner_hz", f"{src}: rates"),
        spin_s=_num(loop, "spin_s", f"{src}: loop", positive=False),
        switch_interval_s=_num(loop, "switch_interval_s", f"{src}: loop"), lane=lane,
        watchdog_timeout_s=_num(wd, "timeout_s", f"{src}: watchdog"),
        imu_timeout_s=_num(wd, "imu_timeout_s", f"{src}: watchdog"),
        startup_timeout_s=_num(wd, "startup_timeout_s", f"{src}: watchdog"),
        recover_s=_num(wd, "recover_s", f"{src}: watchdog", allow_none=True),
        torque_limit_nm=torque_limit, torque_limit_source=tl_src,
        rate_limit_nm_s=_per_joint(_get(lim, "rate_nm_s", f"{src}: limits"), f"{src}: limits", "rate_nm_s"),
        safe_ak80_kd=_num(_get(d, "safe_mode", src), "ak80_kd", f"{src}: safe_mode", positive=False),
        controller_config=str(_get(ctl, "config", f"{src}: controller")),
        controller_set=str(_get(ctl, "set", f"{src}: controller")),
        tanks_config=str(_get(ctl, "tanks", f"{src}: controller")),
        q_step_rad=_num(pl, "q_step_rad", f"{src}: plausibility"),
        theta_step_rad=_num(pl, "theta_step_rad", f"{src}: plausibility"),
        tau_e_step_nm=_num(pl, "tau_e_step_nm", f"{src}: plausibility"),
        q_h_step_rad=_num(pl, "q_h_step_rad", f"{src}: plausibility"),
        velocity_cutoff_hz=_num(d, "encoder_velocity_cutoff_hz", src, positive=False),
        imu_qd_window_s=_window(d, src),
        calibration_file=cal_file, calibration=load_calibration(cal_file),
        estop_bus=_bus_name(estop, f"{src}: estop", buses), estop_id=_can_id(estop, "id", f"{src}: estop"),
        ak80_bus=_bus_name(ak, ak_src, buses), ak80_reply_id=_can_id(ak, "reply_id", ak_src),
        motors=tuple(motors), direct_drive=tuple(dds), torque_sensors=tuple(ts), encoders=tuple(encs), imu=imu,
        virtual=dict(d.get("virtual") or {}),
        lane_timeout_s=_num(wd, "lane_timeout_s", f"{src}: watchdog") if "lane_timeout_s" in wd else 0.05,
        lane_nice=nice, lane_cpu=cpus["lane_cpu"], loop_cpu=cpus["cpu"], loop_nice=loop_nice, gc_during_run=gc_run,
        timer_slack_us=None if slack is None else float(slack), models=models,
        guidance=guidance,
    )


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits on the wire of one data frame, stuff bits included (ISO 11898: stuffing over the
    SOF..CRC part, at most one stuff bit per 4 after the first)."""
    head = 54 if extended else 34  # SOF + arbitration + control + CRC bits that can be stuffed, minus data
    return head + 8 * dlc + 13 + (head + 8 * dlc - 1) // 4


def bus_loads(cfg: HwConfig) -> dict[str, float]:
    """Worst-case load (fraction of the bitrate) of each bus at the configured rates."""
    bits = {b: 0.0 for b in cfg.buses}
    f = cfg.control_hz
    for _m in cfg.motors:  # command + reply (8 bytes each) every cycle
        bits[cfg.ak80_bus] += 2 * f * frame_bits(8)
    for dd in cfg.direct_drive:
        bits[dd.bus] += f * (frame_bits(dd.command.dlc) + frame_bits(dd.reply.dlc))
    for s in cfg.torque_sensors:
        bits[s.bus] += f * frame_bits(s.frame.dlc, s.frame.extended)
    for e in cfg.encoders:
        bits[e.bus] += f * frame_bits(e.frame.dlc, e.frame.extended)
    if cfg.imu is not None:
        bits[cfg.imu.bus] += cfg.imu_hz * frame_bits(cfg.imu.frame.dlc, cfg.imu.frame.extended)
    return {b: bits[b] / cfg.buses[b].bitrate for b in cfg.buses}
