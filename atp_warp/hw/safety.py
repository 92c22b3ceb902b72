"""Safety: start-up checks, the watchdog/mode machine, and :class:`SafetyLayer`, the only path to the bus.

**Start-up checks** (:func:`startup_checks`, before any bus is opened) refuse to start with one
:class:`~atp_warp.config.BadInput` line (exit 2) when: the passivity gain set violates equ:con1–3 or k_g > ζ
(:func:`atp_warp.control.passivity.conditions.require`); the calibration file is missing or lacks a device; a
torque limit is ≤ 0, above ``configs/exo.yaml`` ``torque_limit_nm`` or above what the device's frame can carry;
a rate limit is ≤ 0 or so large that one period spans the torque limit; ``safe_mode.ak80_kd`` is outside the
MIT command's Kd range; ``imu_timeout_s`` or ``recover_s`` is outside its bounds; the rates do not divide the
control rate or disagree with the refiner/controller configs; the watchdog timeout is shorter than two periods or longer than 50 ms; the assistance lane's timeout is shorter
than two refiner periods or longer than 0.5 s; two frames share an identifier on a bus;
a bus's worst-case load exceeds ``max_load``.

**Modes** (:class:`Mode`), advanced once per cycle by :meth:`SafetyLayer.supervise`:

* ``INIT``  zero commands (they poll the AK80s, which only reply to commands) until every source is fresh, no
  bus is backlogged (the driver read all its frames: a backlog's values are older than their read time) and the
  encoder rates have their first angle → ``RUN``; not so after ``startup_timeout_s`` → ``SAFE`` (latched, the
  detail names the silent sources or the backlog); a latched fault seen during ``INIT`` (an AK80 error byte, a
  direct-drive status) → ``SAFE``, even once the byte clears.
* ``RUN``   the controller's command, limited (below). A source without a fresh frame for more than
  ``watchdog.timeout_s`` → ``SAFE`` in that same cycle, i.e. zero torque at most one period after the timeout
  (the 2 ms requirement). A cycle that starts more than ``watchdog.timeout_s`` after the previous one → ``SAFE``
  too (a stall: the frames that piled up would look fresh). A stalled loop sends nothing, so this is caught only
  when the loop resumes: during the stall the drives hold the last command (a drive's own CAN timeout, where it
  has one, is the only guard), and since ``Driver.run`` skips to the next grid slot after an overrun, a cycle whose work takes about
  two periods already trips it. A bus backlogged for more than ``watchdog.timeout_s`` → ``SAFE`` (a babbling
  node, a queue that filled while the loop was not reading; unlatched, counted in ``backlogs``). An AK80 error byte or
  a direct-drive status ≠ 0 → ``SAFE`` latched; a non-finite controller command → ``SAFE`` in that cycle
  (zero torque on every joint; unlatched, the controller restarts on recovery).
* ``SAFE``  zero assistance: AK80 MIT command p = v = Kp = τ = 0 with Kd = ``safe_mode.ak80_kd``, direct-drive
  torque 0, sent every cycle (the motors keep answering, so recovery is observable). Unlatched watchdog
  faults return to ``RUN`` after ``recover_s`` of continuously fresh data without a backlog (``recover_epoch`` increments: the
  driver re-initialises the controller, and the rate limit ramps the torque up from 0).
* ``ESTOP`` (e-stop frame, :meth:`SafetyLayer.estop`, SIGINT): zero commands, then the AK80 exit frames and the
  direct-drive disable frames, every cycle until ``OFF_MIN_CYCLES`` such bursts went out without a send error (a
  frame lost to a full queue is sent again); nothing after that. Latched.
* ``STOPPED`` after :meth:`SafetyLayer.shutdown` (end of a run): same frames as ``ESTOP``, retried up to
  ``SHUTDOWN_TRIES`` times one period apart; a burst that never went out whole is a latched ``tx_error`` fault.

**Limits at the last stage** (:meth:`SafetyLayer.write`): in ``RUN`` each joint command is clamped to
±``limits.torque_nm`` and to ``limits.rate_nm_s``·period from the previously *sent* value; a drop to zero (any
fault) is exempt from the rate limit. Non-finite commands become 0 (and the mode ``SAFE``). Every frame is then decoded back and its
torque checked against the limit: AK80 torque codes are chosen so that the quantised value (truncating 12-bit
code) lies inside the limit, direct-drive raw values likewise. :attr:`SafetyLayer.max_sent_nm` is the largest
decoded |torque| per joint over everything sent.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time

import can
import numpy as np

from atp_warp.config import BadInput

from . import ak80
from .hwconfig import JOINTS, HwConfig, bus_loads
from .interface import SensorState


class Mode(enum.IntEnum):
    INIT = 0
    RUN = 1
    SAFE = 2
    ESTOP = 3
    STOPPED = 4


@dataclasses.dataclass
class Fault:
    t: float
    kind: str  # watchdog | startup | motor_error | dd_status | estop | nonfinite_command | tx_error | lane
    detail: str
    latched: bool

    def as_dict(self) -> dict:
        t = round(self.t, 6) if math.isfinite(self.t) else None  # None: outside a cycle (shutdown, tx)
        return {"t": t, "kind": self.kind, "detail": self.detail, "latched": self.latched}


IMU_TIMEOUT_MAX_S = 0.5  # assistance computed from a wearer pose older than this is not assistance
RECOVER_MIN_S, RECOVER_MAX_S = 0.02, 10.0  # shorter: SAFE flaps back to RUN on a flickering source
SHUTDOWN_TRIES = 50  # shutdown() sends the burst up to this many times, one period apart
OFF_MIN_CYCLES = 3  # ESTOP / STOPPED: the zero + motors-off burst is sent every cycle until this many bursts have
# gone out without a send error


# ---------------------------------------------------------------------------------------------------------
def startup_checks(cfg: HwConfig, gains=None, check_gains: bool = True) -> dict:
    """Refuse to start (one BadInput line) unless cfg is sane (module docstring); returns a report.

    gains: the :class:`~atp_warp.control.passivity.gains.Gains` to check (default: the configured set).
    """
    src = str(cfg.path)
    cal = cfg.calibration
    if cal is None:
        raise BadInput(f"{src}: calibration file {cfg.calibration_file} not found: run the zero-pose calibration")
    need = {"encoders_zero_rad": [e.joint for e in cfg.encoders],
            "direct_drive_zero_rad": [d.joint for d in cfg.direct_drive],
            "motors_zero_rad": [m.joint for m in cfg.motors],
            "torque_sensors_zero_nm": [f.name for s in cfg.torque_sensors for f in s.frame.fields]}
    for key, joints in need.items():
        have = getattr(cal, key)
        missing = [j for j in joints if j not in have]
        if missing:
            raise BadInput(f"{cal.path}: calibration {key} has no entry for {missing}")
        if any(abs(v) > 100.0 for v in have.values()):
            raise BadInput(f"{cal.path}: calibration {key} has an implausible value {have}")

    from atp_warp.sim.exo.model import default_params

    tl, exo_tl = cfg.torque_limit_nm, np.asarray(default_params().torque_limit, float)
    if np.any(tl <= 0) or np.any(tl > exo_tl + 1e-9):
        raise BadInput(f"{src}: limits.torque_nm {tl.tolist()} must be > 0 and <= configs/exo.yaml "
                       f"torque_limit_nm {exo_tl.tolist()}")
    for m in cfg.motors:
        if tl[JOINTS.index(m.joint)] > ak80.T_MAX * m.ratio:
            raise BadInput(f"{src}: limits.torque_nm of {m.joint} exceeds the AK80-64 range "
                           f"{ak80.T_MAX} N m x ratio {m.ratio}")
        if not 1 <= m.can_id <= 0xFF:  # (0 would collide with the master/reply id)
            raise BadInput(f"{src}: AK80 id of {m.joint} must be 1..255 (the reply names it in one byte)")
    for d in cfg.direct_drive:
        f = d.command.field("torque_nm")
        if tl[d.index] > min(f.hi, -f.lo):
            raise BadInput(f"{src}: limits.torque_nm of {d.joint} exceeds its command field limits [{f.lo}, {f.hi}]")
    if np.any(cfg.rate_limit_nm_s <= 0):
        raise BadInput(f"{src}: limits.rate_nm_s must be > 0, got {cfg.rate_limit_nm_s.tolist()}")
    if np.any(cfg.rate_limit_nm_s * cfg.period_s > tl):  # a step that spans the limit in one period limits nothing
        raise BadInput(f"{src}: limits.rate_nm_s {cfg.rate_limit_nm_s.tolist()} x one period must not exceed "
                       f"limits.torque_nm {tl.tolist()} (it would allow the whole range in one cycle)")
    if not ak80.KD_MIN <= cfg.safe_ak80_kd <= ak80.KD_MAX:
        raise BadInput(f"{src}: safe_mode.ak80_kd = {cfg.safe_ak80_kd} must lie in [{ak80.KD_MIN}, {ak80.KD_MAX}] "
                       "N m s/rad (the MIT command's Kd range)")

    f = cfg.control_hz
    for name, r in (("imu_hz", cfg.imu_hz), ("refiner_hz", cfg.refiner_hz)):
        if r > f or abs(f / r - round(f / r)) > 1e-9:
            raise BadInput(f"{src}: rates.{name} = {r} must divide rates.control_hz = {f}")
    from atp_warp.control.passivity.gains import control_dt
    from atp_warp.control.refiner import RefinerConfig

    rdt = RefinerConfig.load().dt
    if abs(rdt * cfg.refiner_hz - 1.0) > 1e-9:
        raise BadInput(f"{src}: rates.refiner_hz = {cfg.refiner_hz} but configs/refiner.yaml dt_s = {rdt}")
    cdt = control_dt(cfg.controller_config)
    if abs(cdt * f - 1.0) > 1e-9:
        raise BadInput(f"{src}: rates.control_hz = {f} but configs/{cfg.controller_config}.yaml control_dt_s = {cdt}")
    if not 2.0 / f <= cfg.watchdog_timeout_s <= 0.05:
        raise BadInput(f"{src}: watchdog.timeout_s = {cfg.watchdog_timeout_s} must lie in [2 periods, 0.05 s]")
    if cfg.imu is not None and not 2.0 / cfg.imu_hz <= cfg.imu_timeout_s <= IMU_TIMEOUT_MAX_S:
        raise BadInput(f"{src}: watchdog.imu_timeout_s = {cfg.imu_timeout_s} must lie in [two IMU periods, "
                       f"{IMU_TIMEOUT_MAX_S} s]")
    if cfg.recover_s is not None and not RECOVER_MIN_S <= cfg.recover_s <= RECOVER_MAX_S:
        raise BadInput(f"{src}: watchdog.recover_s = {cfg.recover_s} must lie in [{RECOVER_MIN_S}, {RECOVER_MAX_S}] s "
                       "(or null: stay latched)")
    if not 2.0 / cfg.refiner_hz <= cfg.lane_timeout_s <= 0.5:
        raise BadInput(f"{src}: watchdog.lane_timeout_s = {cfg.lane_timeout_s} must lie in [2 refiner periods, 0.5 s]")

    ids: dict[tuple[str, int], str] = {}

    def claim(bus: str, cid: int, what: str) -> None:
        if (bus, cid) in ids:
            raise BadInput(f"{src}: CAN id {cid:#x} on bus {bus} is used by both {ids[(bus, cid)]} and {what}")
        ids[(bus, cid)] = what

    for m in cfg.motors:
        claim(cfg.ak80_bus, m.can_id, f"ak80:{m.joint}")
    claim(cfg.ak80_bus, cfg.ak80_reply_id, "ak80_reply")
    for d in cfg.direct_drive:  # command, enable, disable share the module's id
        for cid in {d.command.can_id, *(x[0] for x in (d.enable, d.disable) if x)}:
            claim(d.bus, cid, f"dd:{d.joint}")
        claim(d.bus, d.reply.can_id, f"dd_reply:{d.joint}")
    for s in cfg.torque_sensors:
        claim(s.bus, s.frame.can_id, f"torque:{s.name}")
    for e in cfg.encoders:
        claim(e.bus, e.frame.can_id, f"encoder:{e.joint}")
    if cfg.imu is not None:
        claim(cfg.imu.bus, cfg.imu.frame.can_id, "imu")
    claim(cfg.estop_bus, cfg.estop_id, "estop")

    loads = bus_loads(cfg)
    for b, load in loads.items():
        if load > cfg.max_load:
            raise BadInput(f"{src}: bus {b} would carry {100 * load:.0f} % of its bitrate (worst case) at "
                           f"{f:g} Hz, above max_load {100 * cfg.max_load:.0f} %: move devices to another bus")
    report = {"bus_load": {b: round(x, 3) for b, x in loads.items()}}
    if check_gains:
        from atp_warp.control.passivity import conditions
        from atp_warp.control.passivity.gains import load_gains, load_tanks

        gains = gains if gains is not None else load_gains(cfg.controller_set, cfg.controller_config)
        report["gain_margins"] = {c.name: float(c.margin) for c in conditions.require(gains)}
        load_tanks(cfg.tanks_config)
    return report


# ---------------------------------------------------------------------------------------------------------
class SafetyLayer:
    """Watchdog/mode machine and the last stage before the bus (module docstring)."""

    def __init__(self, cfg: HwConfig, buses: dict[str, can.BusABC], sources: list[str]):
        self.cfg = cfg
        self._buses = buses
        self.sources = list(sources)
        self.mode = Mode.INIT
        self.faults: list[Fault] = []
        self.recover_epoch = 0
        self.limit = np.asarray(cfg.torque_limit_nm, float).copy()
        self.rate_step = np.asarray(cfg.rate_limit_nm_s, float) * cfg.period_s
        self.u_sent = np.zeros(5)  # last sent (decoded) joint torque
        self.max_sent_nm = np.zeros(5)
        self.clipped = np.zeros(5, dtype=int)  # cycles with the torque limit active, per joint
        self.rate_limited = np.zeros(5, dtype=int)
        self.tx = 0
        self.tx_errors = 0
        self.nonfinite = 0
        self.mode_cycles = {m.name: 0 for m in Mode}
        self._t0: float | None = None
        self._fresh_since: float | None = None
        self._latched = False
        self._estop_reason: str | None = None
        self._off_sent = False  # a whole zero + motors-off burst went out without a send error
        self._off_bursts = 0
        self._last_now: float | None = None  # the previous cycle's time (the loop's own watchdog)
        self.loop_stalls = 0
        self._backlog_since: dict[str, float] = {}  # bus → since when its frames were not all read, every cycle
        self.backlogs = 0  # RUN → SAFE because a bus stayed backlogged longer than the watchdog timeout
        self._mit_head: dict[float, tuple[int, ...]] = {}
        self._t_zero = ak80.float_to_uint(0.0, ak80.T_MIN, ak80.T_MAX, 12)
        self.fault_to_zero_s: list[float] = []  # delays from a watchdog timeout to the first zero command

    # ---- mode machine ------------------------------------------------------------------------------------
    def _fault(self, now: float, kind: str, detail: str, latched: bool) -> None:
        if self.faults and self.faults[-1].kind == kind and self.faults[-1].detail == detail and self.mode != Mode.RUN:
            return
        self.faults.append(Fault(now, kind, detail, latched))
        self._latched = self._latched or latched

    def estop(self, reason: str = "requested") -> None:
        """Request an e-stop; takes effect at the next :meth:`supervise` (thread-safe: one assignment)."""
        self._estop_reason = reason

    def supervise(self, now: float, st: SensorState, estop_frame: bool = False,
                  backlog: frozenset[str] | set[str] = frozenset(), rates_ready: bool = True) -> Mode:
        """Advance the mode machine for this cycle (module docstring). ``backlog``: the buses whose frames the
        driver did not all read this cycle (its per-cycle cap). Their frames carry the read time, so they look
        fresh while their values are older: a backlog blocks INIT → RUN and the SAFE recovery, and one that lasts
        longer than the watchdog timeout in RUN is a watchdog fault (a babbling node, or a queue that filled
        while the loop was not reading). ``rates_ready``: the J3..J5 encoder rates have their first angle
        (:attr:`~.interface.FrameRouter.rates_ready`); INIT waits for it."""
        if self._t0 is None:
            self._t0 = now
        if estop_frame and self._estop_reason is None:
            self._estop_reason = "e-stop frame"
        if self.mode in (Mode.ESTOP, Mode.STOPPED):
            return self.mode
        if self._estop_reason is not None:
            self._fault(now, "estop", self._estop_reason, True)
            self.mode = Mode.ESTOP
            return self.mode
        timeout = self.cfg.watchdog_timeout_s
        stale = [s for s, t in zip(self.sources, st.last_rx) if now - t > timeout]
        err = [f"{j}: {ak80.FAULT_NAMES.get(int(c), int(c))}" for j, c in zip(("J3", "J4", "J5"), st.motor_error) if c]
        dd = [f"{j}: status {int(c)}" for j, c in zip(("J1", "J2"), st.dd_status) if c]
        if err:
            self._fault(now, "motor_error", "; ".join(err), True)
        if dd:
            self._fault(now, "dd_status", "; ".join(dd), True)
        loop_gap = None if self._last_now is None else now - self._last_now
        self._last_now = now
        behind = []
        if backlog or self._backlog_since:  # (a regular cycle skips this)
            self._backlog_since = {b: self._backlog_since.get(b, now) for b in sorted(backlog)}
            behind = [(b, now - t) for b, t in self._backlog_since.items() if now - t > timeout + 1e-9]  # float time
        if self.mode == Mode.INIT:
            if self._latched:  # a motor / drive fault seen at start stays a fault once its byte clears
                self.mode = Mode.SAFE
            elif (not stale and not err and not dd and not backlog and rates_ready
                  and not (loop_gap is not None and loop_gap > timeout)):
                self.mode = Mode.RUN
            elif now - self._t0 > self.cfg.startup_timeout_s:
                why = [f"no frames within {self.cfg.startup_timeout_s} s from {', '.join(stale)}"] if stale else []
                why += [f"backlog on {', '.join(sorted(backlog))} (frames older than their read time)"] if backlog else []
                if not why and not rates_ready:
                    why.append("no encoder angle for the rates")
                self._fault(now, "startup", "; ".join(why) or "not ready", True)
                self.mode = Mode.SAFE
        elif self.mode == Mode.RUN:
            if loop_gap is not None and loop_gap > timeout:
                # the loop itself stalled: frames that piled up look fresh, the rates span the gap and the
                # controller's state is old, so stop as for a stale source (the controller restarts on recovery)
                self._fault(now, "watchdog", f"loop stalled {1e3 * loop_gap:.1f} ms", self.cfg.recover_s is None)
                self.loop_stalls += 1  # not a reaction time (fault_to_zero_s): nothing was sent during the stall
                self.mode = Mode.SAFE
                self._fresh_since = None
            elif behind:
                self._fault(now, "watchdog", "backlog on " + ", ".join(f"{b} ({1e3 * a:.1f} ms)" for b, a in behind)
                            + ": its frames are older than their read time", self.cfg.recover_s is None)
                self.backlogs += 1
                self.mode = Mode.SAFE
                self._fresh_since = None
            elif stale:
                age = max(now - st.last_rx[self.sources.index(s)] for s in stale)
                self._fault(now, "watchdog", f"stale {', '.join(stale)} ({1e3 * age:.1f} ms)",
                            self.cfg.recover_s is None)
                self.fault_to_zero_s.append(age - timeout)
                self.mode = Mode.SAFE
                self._fresh_since = None
            elif err or dd:
                self.mode = Mode.SAFE
        elif self.mode == Mode.SAFE and not self._latched:
            if stale or err or dd or backlog or (loop_gap is not None and loop_gap > timeout):
                self._fresh_since = None
            else:
                self._fresh_since = now if self._fresh_since is None else self._fresh_since
                if now - self._fresh_since >= self.cfg.recover_s - 1e-12:
                    self.mode = Mode.RUN
                    self.recover_epoch += 1
        return self.mode

    # ---- the last stage ----------------------------------------------------------------------------------
    def _send(self, bus: str, can_id: int, data: bytes) -> None:
        try:
            self._buses[bus].send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            self.tx += 1
        except (can.CanError, OSError) as e:  # a full queue / bus-off must not stop the loop
            self.tx_errors += 1
            if self.tx_errors == 1:
                self.faults.append(Fault(math.nan, "tx_error", str(e).splitlines()[0][:120], False))

    def limit_command(self, u: np.ndarray) -> np.ndarray:
        """RUN-mode limits: finite, |u| ≤ limit, |u − u_sent| ≤ rate·period (counted per joint)."""
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)):
            self.nonfinite += 1
            u = np.where(np.isfinite(u), u, 0.0)
        lim = np.clip(u, -self.limit, self.limit)
        self.clipped += lim != u
        lo, hi = self.u_sent - self.rate_step, self.u_sent + self.rate_step
        out = np.clip(lim, lo, hi)
        self.rate_limited += out != lim
        return out

    def write(self, u: np.ndarray | None, now: float) -> np.ndarray:
        """Send this cycle's frames for command u [5] (joint side, N m) under the current mode; returns the
        decoded joint torques sent (zeros when the mode sends none)."""
        self.mode_cycles[self.mode.name] += 1
        if self.mode in (Mode.ESTOP, Mode.STOPPED):
            self._send_off_burst()
            self.u_sent = np.zeros(5)
            return self.u_sent
        cmd = np.zeros(5)
        if self.mode == Mode.RUN and u is not None:
            seen = self.nonfinite
            cmd = self.limit_command(u)
            if self.nonfinite != seen:  # the controller's state is broken: zero torque on every joint, SAFE
                self._fault(now, "nonfinite_command", f"controller command {np.asarray(u).tolist()}",
                            self.cfg.recover_s is None)
                self.mode, self._fresh_since, cmd = Mode.SAFE, None, np.zeros(5)
        self.u_sent = self._send_torques(cmd, kd=0.0 if self.mode == Mode.RUN else self.cfg.safe_ak80_kd)
        return self.u_sent

    def _send_torques(self, cmd: np.ndarray, kd: float) -> np.ndarray:
        cfg = self.cfg
        sent = np.zeros(5)
        head = self._mit_head.get(kd)
        if head is None:  # p = v = Kp = 0 and this Kd: the constant part of the MIT command
            head = self._mit_head[kd] = ak80.command_ints(ak80.MitCommand(0.0, 0.0, 0.0, kd, 0.0))[:4]
        for m in cfg.motors:
            j = 2 + m.sea
            c = float(cmd[j])
            t_int = ak80.torque_code_within(m.sign * c / m.ratio, self.limit[j] / m.ratio) if c != 0.0 \
                else self._t_zero
            sent[j] = m.sign * ak80.uint_to_float(t_int, ak80.T_MIN, ak80.T_MAX, 12) * m.ratio
            self._send(cfg.ak80_bus, m.can_id, ak80.pack_ints(*head, t_int))
        for d in cfg.direct_drive:
            j = d.index
            f = d.command.field("torque_nm")
            data = d.command.encode({"torque_nm": d.sign * float(cmd[j])})
            back = f.decode(data)
            if abs(back) > self.limit[j]:  # rounding past the limit: one code towards zero
                data = d.command.encode({"torque_nm": back - math.copysign(abs(f.scale), back)})
                back = f.decode(data)
            sent[j] = d.sign * back
            self._send(d.bus, d.command.can_id, data)
        np.maximum(self.max_sent_nm, np.abs(sent), out=self.max_sent_nm)
        return sent

    def _send_zero(self) -> None:
        self._send_torques(np.zeros(5), kd=self.cfg.safe_ak80_kd)

    def _send_mode(self, ak80_frame: bytes, dd_frame: str) -> None:
        """One special frame to every AK80 and the ``enable``/``disable`` frame to every direct-drive module."""
        for m in self.cfg.motors:
            self._send(self.cfg.ak80_bus, m.can_id, ak80_frame)
        for d in self.cfg.direct_drive:
            frame = getattr(d, dd_frame)
            if frame is not None:
                self._send(d.bus, frame[0], frame[1])

    def _send_off(self) -> None:
        self._send_mode(ak80.EXIT, "disable")

    def _send_off_burst(self) -> bool:
        """Zero commands, then motors off, until OFF_MIN_CYCLES bursts have gone out whole (a frame lost to a full
        queue is sent again next time). True once done."""
        if self._off_sent:
            return True
        errors = self.tx_errors
        self._send_zero()
        self._send_off()
        self._off_bursts += self.tx_errors == errors  # bursts that went out whole
        self._off_sent = self._off_bursts >= OFF_MIN_CYCLES
        return self._off_sent

    def enter(self) -> None:
        """Start-up frames: AK80 enter-motor-control-mode, direct-drive enable (then INIT's zero commands)."""
        self._send_mode(ak80.ENTER, "enable")

    def shutdown(self) -> None:
        """End of a run: zero commands, then motors off (exit / disable frames). Idempotent. A pending e-stop
        request (e.g. SIGINT between cycles) is recorded as such."""
        if self._estop_reason is not None and self.mode != Mode.ESTOP:
            self._fault(math.nan, "estop", self._estop_reason, True)
            self.mode = Mode.ESTOP
        for _ in range(SHUTDOWN_TRIES):
            if self._send_off_burst():
                break
            time.sleep(self.cfg.period_s)
        else:
            self._fault(math.nan, "tx_error", f"zero / motors-off frames not all sent in {SHUTDOWN_TRIES} tries: "
                        "check the drives are off", True)
        if self.mode != Mode.ESTOP:
            self.mode = Mode.STOPPED
        self.u_sent = np.zeros(5)

    def report(self) -> dict:
        return {
            "limit_nm": self.limit.tolist(), "rate_limit_nm_s": self.cfg.rate_limit_nm_s.tolist(),
            "max_commanded_nm": [round(float(x), 4) for x in self.max_sent_nm],
            "max_abs_nm": round(float(self.max_sent_nm.max()), 4),
            "clipped_cycles": self.clipped.tolist(), "rate_limited_cycles": self.rate_limited.tolist(),
            "nonfinite_commands": self.nonfinite,
        }
