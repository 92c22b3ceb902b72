"""Read side of the hardware interface: every received CAN frame → :class:`SensorState`, or a counted rejection.

:class:`FrameRouter` dispatches a frame by (bus, identifier) to its decoder — AK80-64 replies (:mod:`.ak80`),
direct-drive replies, torque-sensor, encoder and IMU frames (:mod:`.yaml_codec`) — applies the calibration
(``configs/hw_calibration.yaml``) and the signs/ratios of ``configs/hw.yaml``, and timestamps each *source*
(one per device frame) with the loop's clock for the watchdog. It never raises on received data. Rejections,
counted by reason in :attr:`FrameRouter.rejected`:

* ``unknown_id``   no such (bus, identifier), or an AK80 reply whose DATA[0] names no configured motor
* ``bad_dlc``      wrong data length
* ``bad_content``  a constant byte does not match (yaml codec), or an error-frame / remote frame
* ``out_of_range`` a field outside its ``limits`` or a non-finite value
* ``spike``        a value farther from the last accepted one than ``plausibility`` allows per elapsed cycle
                   (at start, a value is accepted once two consecutive frames agree: ``seeding``)

Duplicates (same source, same bytes, same cycle) are counted in :attr:`FrameRouter.duplicates` and are harmless
(the latest value wins). Joint rates of J3..J5 come from the encoder angles by a dirty derivative
(``encoder_velocity_cutoff_hz``; 0 = backward difference) over the loop time, in whole periods, that passed
between the cycles in which an encoder delivered a new angle: a cycle without one holds the rate (a dropped frame is not a
stop), and after a stall the angle change is divided by the stall's length, not by one period. J1/J2 rates come
from the direct-drive replies; θ̇ from the AK80 replies. The e-stop identifier is honoured in any frame on its
bus, remote frames included.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from . import ak80
from .hwconfig import IMU_FIELDS, JOINTS, HwConfig


def wrap_angle(x: float) -> float:
    """x wrapped to (−π, π]."""
    return x - 2.0 * math.pi * math.ceil((x - math.pi) / (2.0 * math.pi))


class SensorState:
    """The latest accepted measurements (robot convention, calibrated) and per-source receive times."""

    def __init__(self, sources: list[str]):
        self.q = np.zeros(5)  # joint angles J1..J5 [rad]
        self.qd = np.zeros(5)  # joint rates [rad/s]
        self.theta = np.zeros(3)  # SEA motor angles J3..J5 (joint side of the cable) [rad]
        self.theta_dot = np.zeros(3)
        self.tau_e = np.zeros(5)  # interaction torque of the wearer on the robot [N m]
        self.tau_motor = np.zeros(5)  # torque the drives report (J1, J2 modules; J3..J5 AK80, joint side)
        self.q_h = np.zeros(4)  # IMU: MyoArm coordinates (IMU_FIELDS order)
        self.imu_t = -math.inf  # receive time of the last accepted IMU sample
        self.imu_seq = 0  # number of accepted IMU samples
        self.motor_temp_c = np.zeros(3)
        self.motor_error = np.zeros(3, dtype=int)  # AK80 error byte (0 ok)
        self.dd_status = np.zeros(2, dtype=int)  # direct-drive status byte (0 ok)
        self.sources = list(sources)
        self.last_rx = np.full(len(sources), -math.inf)  # receive time per source

    def stale(self, now: float, timeout: float) -> list[str]:
        """Sources without an accepted frame for longer than ``timeout``."""
        return [s for s, t in zip(self.sources, self.last_rx) if now - t > timeout]

    def snapshot(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in ("q", "qd", "theta", "theta_dot", "tau_e", "q_h")}


class _Plausible:
    """Spike filter of one scalar signal (module docstring)."""

    __slots__ = ("step", "period", "last", "t", "candidate")

    def __init__(self, step: float, period: float):
        self.step, self.period = step, period
        self.last = None
        self.t = -math.inf
        self.candidate = None

    def accept(self, x: float, now: float) -> str:
        """"ok", "spike", or "seed" (the first of the two agreeing frames needed at start).

        The allowed step grows with the time since the last accepted value, so a loop that stalled accepts the
        frames that piled up, and a signal that really jumped is accepted again after |jump| / step periods
        (the watchdog has tripped by then if that is longer than its timeout)."""
        if self.last is None:
            if self.candidate is not None and abs(x - self.candidate) <= self.step:
                self.last, self.t, self.candidate = x, now, None
                return "ok"
            self.candidate = x
            return "seed"
        n = max(1.0, round((now - self.t) / self.period))
        if abs(x - self.last) > self.step * n:
            return "spike"
        self.last, self.t = x, now
        return "ok"


class FrameRouter:
    """Decode frames into a :class:`SensorState` (module docstring)."""

    def __init__(self, cfg: HwConfig):
        if cfg.calibration is None:
            raise ValueError("FrameRouter needs a calibration (startup_checks refuses to start without one)")
        self.cfg = cfg
        cal = cfg.calibration
        dt = cfg.period_s
        self.sources = ([f"motor:{m.joint}" for m in cfg.motors] + [f"dd:{d.joint}" for d in cfg.direct_drive]
                        + [f"torque:{s.name}" for s in cfg.torque_sensors]
                        + [f"encoder:{e.joint}" for e in cfg.encoders])
        self.state = SensorState(self.sources)
        self.rejected: Counter[str] = Counter()
        self.rx = 0
        self.duplicates = 0
        self.seeding = 0  # frames held back as the first of two at start
        self.cycle = 0
        self._last_bytes: dict[int, tuple[int, bytes]] = {}
        self._motor_by_id = {m.can_id: (self.sources.index(f"motor:{m.joint}"), m, _Plausible(cfg.theta_step_rad, dt),
                                        cal.motors_zero_rad.get(m.joint, 0.0)) for m in cfg.motors}
        self._dispatch: dict[tuple[str, int], tuple] = {(cfg.ak80_bus, cfg.ak80_reply_id): ("ak80",)}
        for d in cfg.direct_drive:
            self._dispatch[(d.bus, d.reply.can_id)] = (
                "dd", self.sources.index(f"dd:{d.joint}"), d, _Plausible(cfg.q_step_rad, dt),
                cal.direct_drive_zero_rad.get(d.joint, 0.0))
        for s in cfg.torque_sensors:
            filt = {f.name: _Plausible(cfg.tau_e_step_nm, dt) for f in s.frame.fields}
            zero = {f.name: cal.torque_sensors_zero_nm.get(f.name, 0.0) for f in s.frame.fields}
            self._dispatch[(s.bus, s.frame.can_id)] = ("tau", self.sources.index(f"torque:{s.name}"), s, filt, zero)
        for e in cfg.encoders:
            self._dispatch[(e.bus, e.frame.can_id)] = (
                "enc", self.sources.index(f"encoder:{e.joint}"), e, _Plausible(cfg.q_step_rad, dt),
                cal.encoders_zero_rad.get(e.joint, 0.0))
        if cfg.imu is not None:
            self._imu_filt = [_Plausible(cfg.q_h_step_rad, 1.0 / cfg.imu_hz) for _ in IMU_FIELDS]
            self._dispatch[(cfg.imu.bus, cfg.imu.frame.can_id)] = ("imu", -1, cfg.imu)
        self._estop_key = (cfg.estop_bus, cfg.estop_id)
        self.estop_requested = False
        # encoder-rate dirty derivative
        fc = cfg.velocity_cutoff_hz
        self._omega = math.inf if fc <= 0 else 2.0 * math.pi * fc
        self._q_last = np.zeros(3)  # per encoder: the angle at its last rate update
        self._t_last = np.full(3, math.nan)  # and that cycle's time (NaN: no angle yet)
        self._enc_new = np.zeros(3, dtype=bool)  # a new angle arrived this cycle
        self._enc_seed = np.zeros(3, dtype=bool)  # a first angle arrived: seed q_last at a cycle without backlog
        self._enc_bus = [e.bus for e in cfg.encoders]
        self.backlog_holds = 0  # encoder-rate updates held because their bus still had frames waiting
        self.rates_ready = False  # every J3..J5 rate has its first angle (q̇ before that is 0, not measured)

    # ------------------------------------------------------------------------------------------------------
    def ingest(self, bus: str, msg, now: float) -> bool:
        """Decode one received frame; True if it was accepted. Never raises."""
        try:
            return self._ingest(bus, msg, now)
        except Exception:  # noqa: BLE001 - a malformed frame must never stop the loop
            self.rejected["bad_content"] += 1
            return False

    def _reject(self, why: str) -> bool:
        self.rejected[why] += 1
        return False

    def _hold(self, verdict: str) -> bool:
        """A plausibility verdict other than ok: a spike is a rejection, a seed frame only waits for the next."""
        if verdict == "spike":
            return self._reject("spike")
        self.seeding += 1
        return False

    def _ingest(self, bus: str, msg, now: float) -> bool:
        self.rx += 1
        if getattr(msg, "is_error_frame", False):
            return self._reject("bad_content")
        key = (bus, msg.arbitration_id)
        if key == self._estop_key:  # whatever its content or kind: an e-stop button may send a remote frame
            self.estop_requested = True
            return True
        if getattr(msg, "is_remote_frame", False):
            return self._reject("bad_content")
        entry = self._dispatch.get(key)
        if entry is None:
            return self._reject("unknown_id")
        data = bytes(msg.data)
        kind = entry[0]
        if kind == "ak80":
            return self._ak80(data, now)
        src = entry[1]  # watchdog source index; the IMU (-1) is watched separately (imu_timeout_s)
        prev = self._last_bytes.get(src)
        if prev is not None and prev == (self.cycle, data):
            self.duplicates += 1
            return True
        if kind == "dd":
            ok = self._dd(entry, data, now)
        elif kind == "tau":
            ok = self._tau(entry, data, now)
        elif kind == "enc":
            ok = self._enc(entry, data, now)
        else:
            ok = self._imu(entry, data, now)
        if ok:
            self._last_bytes[src] = (self.cycle, data)
            if src >= 0:
                self.state.last_rx[src] = now
        return ok

    def _ak80(self, data: bytes, now: float) -> bool:
        r = ak80.unpack_reply(data)
        if r is None:
            return self._reject("bad_dlc")
        entry = self._motor_by_id.get(r.motor_id)
        if entry is None:
            return self._reject("unknown_id")
        src, m, filt, zero = entry
        prev = self._last_bytes.get(src)
        if prev is not None and prev == (self.cycle, data):
            self.duplicates += 1
            return True
        th = m.sign * r.p / m.ratio - zero
        verdict = filt.accept(th, now)
        if verdict != "ok":
            return self._hold(verdict)
        st, i = self.state, m.sea
        st.theta[i] = th
        st.theta_dot[i] = m.sign * r.v / m.ratio
        st.tau_motor[2 + i] = m.sign * r.t * m.ratio
        if r.temperature_c is not None:
            st.motor_temp_c[i] = r.temperature_c
            st.motor_error[i] = r.error
        else:  # a reply without the error byte: a motor fault could never be seen, so it counts as one (latched)
            st.motor_error[i] = ak80.NO_ERROR_BYTE
        self._last_bytes[src] = (self.cycle, data)
        st.last_rx[src] = now
        return True

    def _plausible(self, frame, data: bytes, now: float, filt: _Plausible, value_of):
        """Decode ``frame`` and run the spike filter on ``value_of(values)``: (values, value), or None (counted)."""
        vals, why = frame.decode(data)
        if vals is None:
            return self._reject(why) or None
        x = value_of(vals)
        verdict = filt.accept(x, now)
        if verdict != "ok":
            return self._hold(verdict) or None
        return vals, x

    def _dd(self, entry, data: bytes, now: float) -> bool:
        _, _, d, filt, zero = entry
        got = self._plausible(d.reply, data, now, filt, lambda v: d.sign * v["position_rad"] - zero)
        if got is None:
            return False
        vals, q = got
        st, i = self.state, d.index
        st.q[i] = q
        st.qd[i] = d.sign * vals["velocity_rad_s"]
        st.tau_motor[i] = d.sign * vals.get("torque_nm", 0.0)
        st.dd_status[i] = int(vals.get("status", 0))
        return True

    def _tau(self, entry, data: bytes, now: float) -> bool:
        _, _, s, filt, zero = entry
        vals, why = s.frame.decode(data)
        if vals is None:
            return self._reject(why)
        tau = {j: v - zero[j] for j, v in vals.items()}
        # all-or-nothing: a frame with one spiking channel is rejected whole (seeds still advance)
        verdicts = [filt[j].accept(v, now) for j, v in tau.items()]
        if any(v != "ok" for v in verdicts):
            return self._hold("spike" if "spike" in verdicts else "seed")
        for j, v in tau.items():
            self.state.tau_e[JOINTS.index(j)] = v
        return True

    def _enc(self, entry, data: bytes, now: float) -> bool:
        _, _, e, filt, zero = entry
        got = self._plausible(e.frame, data, now, filt, lambda v: wrap_angle(e.sign * v["angle_rad"] - zero))
        if got is None:
            return False
        q = got[1]
        i = e.index - 2
        self.state.q[e.index] = q
        if math.isnan(self._t_last[i]):  # no rate start yet (end_cycle seeds it): the rate starts from 0, not q/dt
            self._enc_seed[i] = True
        else:
            self._enc_new[i] = True
        return True

    def _imu(self, entry, data: bytes, now: float) -> bool:
        vals, why = entry[2].frame.decode(data)
        if vals is None:
            return self._reject(why)
        q_h = [vals[n] for n in IMU_FIELDS]
        verdicts = [f.accept(x, now) for f, x in zip(self._imu_filt, q_h)]
        if any(v != "ok" for v in verdicts):
            return self._hold("spike" if "spike" in verdicts else "seed")
        st = self.state
        st.q_h[:] = q_h
        st.imu_t = now
        st.imu_seq += 1
        return True

    # ------------------------------------------------------------------------------------------------------
    def end_cycle(self, now: float, backlog: frozenset[str] | set[str] = frozenset()) -> None:
        """After all frames of the cycle at loop time ``now``: the rates of the J3..J5 encoders that delivered a
        new angle, q̇ ← q̇ + a·((q − q_last)/Δt − q̇) with Δt the loop time since their last update in whole
        periods (at least one) and a = min(1, ω·Δt) (the dirty derivative ω·s/(s + ω) at a fixed step; a = 1 is
        the backward difference). A regular 1 kHz stream gives exactly the fixed-step filter.

        ``backlog``: the buses whose frames were not all read this cycle (the reader's per-cycle cap, after a
        stall). Their encoders' angles are older than ``now``, so their rates hold (counted in
        :attr:`backlog_holds`) and the next update divides the whole change by the whole time; dividing it by
        ``now`` − t_last would understate the rate now and overstate it by the rest of the backlog next cycle
        (8.6× the true rate after a 20-ms stall, tests/test_hw_safety_audit.py)."""
        T = self.cfg.period_s
        if not self.rates_ready:  # start-up only: a first angle from inside a backlog is older than now
            for i in np.flatnonzero(self._enc_seed):
                if self._enc_bus[i] not in backlog:
                    self._q_last[i], self._t_last[i] = self.state.q[2 + i], now
                    self._enc_seed[i] = False
            self.rates_ready = not np.isnan(self._t_last).any()
        for i in np.flatnonzero(self._enc_new):
            if self._enc_bus[i] in backlog:
                self.backlog_holds += 1
                continue
            # whole periods: the angles were sampled on the encoder's clock, so a late cycle start is not rate
            dt = T * max(1.0, round((now - self._t_last[i]) / T))
            q = self.state.q[2 + i]
            a = min(1.0, self._omega * dt)
            self.state.qd[2 + i] += a * ((q - self._q_last[i]) / dt - self.state.qd[2 + i])
            self._q_last[i], self._t_last[i] = q, now
        self._enc_new[:] = False
        self.cycle += 1

    def counters(self) -> dict:
        return {"rx": self.rx, "rejected": dict(sorted(self.rejected.items())),
                "rejected_total": int(sum(self.rejected.values())), "duplicates": self.duplicates,
                "seeding": self.seeding, "backlog_holds": self.backlog_holds}
