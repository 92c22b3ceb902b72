"""The hardware driver: python-can buses and a ros2_control-like ``read() → update() → write()`` cycle at 1 kHz.

* ``read(now)``    drain every bus (non-blocking) through :class:`~.interface.FrameRouter` into the sensor state
* ``update(now)``  :meth:`~.safety.SafetyLayer.supervise` (watchdog, faults, e-stop → mode); hand each fresh IMU
                   sample (:func:`~.stack.pack_sample`) to the assistance lane and take the newest refined τ_d it
                   has delivered, without waiting (:mod:`.stack`: the ATP pipeline, in its own process on the
                   wall clock); in ``RUN`` one step of the passivity controller → u
* ``write(now)``   :meth:`~.safety.SafetyLayer.write`: limits, encoding, send — the only path to the bus

:meth:`Driver.run` schedules cycles on an absolute grid t₀ + k·T with :class:`RealClock` (``time.perf_counter``;
sleep until ``spin_s`` before the deadline, then busy-wait) or :class:`SimClock` (simulated time; its
``on_advance`` hook steps a virtual device in lockstep, which makes tests deterministic and fast). A cycle that
ends after its slot is an *overrun*; slots that passed entirely are *missed* and skipped, so the grid keeps its
phase. :class:`LoopStats` records start lateness (jitter), start-to-start periods and work time per cycle;
:meth:`Driver.summary` is the JSON the CLI writes at exit.

Zero assistance (τ_d = 0, the controller keeps running) while the IMU sample is older than
``watchdog.imu_timeout_s``, while the lane has delivered nothing for ``watchdog.lane_timeout_s`` (it fell behind
or stalled: ``assist.lane_stale_events``), or for good once the lane has failed (a ``lane`` fault). During a
run the loop's thread may be pinned to a core (``loop.cpu``) and given a niceness (``loop.nice``), its Linux
timer slack is 1 µs (``loop.timer_slack_us``: sleeps end ~30 µs late instead of ~85 µs) and the garbage
collector is frozen and off (``loop.gc_during_run: false``; ``hw_run.json`` reports what it collects after).

Buses: ``open_buses`` opens one python-can bus per entry of ``configs/hw.yaml`` ``buses`` (``socketcan`` on the
real machine; any python-can interface name works, e.g. ``virtual`` for tests).
"""

from __future__ import annotations

import gc
import os
import sys
import time

import can
import numpy as np

from .hwconfig import HwConfig
from .interface import FrameRouter
from .safety import Fault, Mode, SafetyLayer
from .stack import SAMPLE_LEN, TauSchedule, pack_sample

MAX_FRAMES_PER_BUS = 64  # per cycle: a babbling node cannot stall the loop


def _timer_slack(us: float | None) -> float | None:
    """Set this thread's Linux timer slack (prctl PR_SET_TIMERSLACK) to ``us``; returns the old value in µs, or
    None where it cannot be set (not Linux, or us is None)."""
    if us is None or not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        old = libc.prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK (ns)
        if old < 0 or libc.prctl(29, max(1, round(us * 1e3)), 0, 0, 0) != 0:  # PR_SET_TIMERSLACK
            return None
        return old / 1e3
    except (OSError, AttributeError):
        return None


class RealClock:
    """Wall time from ``time.perf_counter`` (seconds since construction); sleep + spin to deadlines.

    on_advance(t) is called before waiting for deadline t (e.g. a virtual device stepped in this thread, so its
    frames are on the bus when the cycle starts and its cost does not count as start lateness).
    """

    def __init__(self, spin_s: float = 3e-4, on_advance=None):
        self.spin_s = spin_s
        self.on_advance = on_advance
        self._t0 = time.perf_counter()

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t: float) -> None:
        if self.on_advance is not None:
            self.on_advance(t)
        target = self._t0 + t
        rem = target - time.perf_counter()
        if rem > self.spin_s:
            time.sleep(rem - self.spin_s)
        while time.perf_counter() < target:
            pass


class SimClock:
    """Simulated time: ``sleep_until`` jumps there and calls ``on_advance(t)`` (e.g. a virtual device)."""

    def __init__(self, on_advance=None, work_s: float = 0.0):
        self.t = 0.0
        self.on_advance = on_advance
        self.work_s = work_s  # simulated work per now() call (0: cycles take no time)

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            self.t = t
        if self.on_advance is not None:
            self.on_advance(self.t)


class LoopStats:
    """Per-cycle timing of a run (preallocated; summary in ms)."""

    def __init__(self, period: float, capacity: int):
        self.period = period
        self.start = np.zeros(capacity)
        self.late = np.zeros(capacity)
        self.work = np.zeros(capacity)
        self.n = 0
        self.overruns = 0
        self.missed = 0

    def record(self, start: float, deadline: float, end: float) -> None:
        if self.n < len(self.start):
            self.start[self.n], self.late[self.n], self.work[self.n] = start, start - deadline, end - start
            self.n += 1
        if end > deadline + self.period:
            self.overruns += 1

    @staticmethod
    def _ms(x: np.ndarray) -> dict:
        if len(x) == 0:
            return {}
        return {"mean": round(1e3 * float(x.mean()), 4), "std": round(1e3 * float(x.std()), 4),
                "median": round(1e3 * float(np.median(x)), 4),
                "p99": round(1e3 * float(np.percentile(x, 99)), 4), "max": round(1e3 * float(x.max()), 4),
                "min": round(1e3 * float(x.min()), 4)}

    def summary(self) -> dict:
        n = self.n
        per = np.diff(self.start[:n])
        span = self.start[n - 1] - self.start[0] + self.period if n > 1 else 0.0
        return {"cycles": n, "period_target_ms": round(1e3 * self.period, 4),
                "rate_hz": round(n / span, 2) if span > 0 else None, "period_ms": self._ms(per),
                "period_jitter_ms": self._ms(np.abs(per - self.period)) if len(per) else {},
                "start_lateness_ms": self._ms(self.late[:n]), "work_ms": self._ms(self.work[:n]),
                "overruns": self.overruns, "missed_cycles": self.missed}


def open_buses(cfg: HwConfig, interface: str | None = None, channels: dict[str, str] | None = None) -> dict:
    """One python-can bus per configured bus (``interface``/``channels`` override the config, e.g. virtual)."""
    out = {}
    for name, b in cfg.buses.items():
        itf = interface or b.interface
        ch = (channels or {}).get(name, b.channel)
        kw = {"bitrate": b.bitrate} if itf not in ("virtual", "socketcan") else {}
        if itf == "virtual":
            kw["receive_own_messages"] = False
        out[name] = can.Bus(interface=itf, channel=ch, **kw)
    return out


class Driver:
    """One exoskeleton on CAN: read → update → write (module docstring).

    controller: a :class:`~.stack.FastController` (or anything with ``step(state, tau_d) -> u[5]`` and
    ``reset()``); lane: an assistance lane (``submit``/``poll``/``close``) or None for τ_d = 0.
    """

    def __init__(self, cfg: HwConfig, buses: dict[str, can.BusABC], controller, lane=None):
        self.cfg = cfg
        self.buses = buses
        self.router = FrameRouter(cfg)
        self.safety = SafetyLayer(cfg, buses, self.router.sources)
        self.controller = controller
        self.lane = lane
        self.schedule = TauSchedule(1.0 / cfg.refiner_hz)
        self.u = np.zeros(5)
        self.tau_d = np.zeros(5)
        self._rx = list(buses.items())
        self._backlog: set[str] = set()  # buses whose frames were not all read this cycle (MAX_FRAMES_PER_BUS)
        self._epoch = 0
        self._imu_seq = 0
        self._imu_stale = True
        self._lane_fault = False
        self._lane_t: float | None = None  # loop time of the last refined τ_d from the lane
        self._lane_stale = False
        self._sample = np.zeros(SAMPLE_LEN)
        self.lane_stale_events = 0
        self.gc_collected_after: int | None = None
        self._stop = False
        self.stats: LoopStats | None = None
        # tracking / assistance statistics over RUN cycles
        self._n_run = 0
        self._err2 = np.zeros(5)
        self._tau_d_max = np.zeros(5)
        self._u_req_max = np.zeros(5)
        self.imu_stale_events = 0

    # ---- the cycle ---------------------------------------------------------------------------------------
    def read(self, now: float) -> None:
        ingest, backlog = self.router.ingest, self._backlog
        backlog.clear()
        for name, bus in self._rx:
            for _ in range(MAX_FRAMES_PER_BUS):
                msg = bus.recv(0.0)
                if msg is None:
                    break
                ingest(name, msg, now)
            else:  # the cap was reached: frames may still wait, so this bus's newest values are not yet in
                backlog.add(name)
        self.router.end_cycle(now, backlog)  # and the safety layer's supervise (update)

    def update(self, now: float) -> None:
        st = self.router.state
        mode = self.safety.supervise(now, st, self.router.estop_requested, self._backlog, self.router.rates_ready)
        lane_stale = False
        if self.lane is not None:
            if st.imu_seq != self._imu_seq and not self._backlog:  # a backlog's pose is old: the next cycle's
                self._imu_seq = st.imu_seq
                self.lane.submit(pack_sample(now, st, self._sample))
            out = self.lane.poll(now)
            if out is not None:
                self._lane_t = now
            elif self._lane_t is not None and now - self._lane_t > self.cfg.lane_timeout_s:
                lane_stale = True  # the lane fell behind or stalled: its last τ_d is too old to apply
            if self.lane.error and not self._lane_fault:
                self._lane_fault = True
                self.safety.faults.append(Fault(now, "lane", self.lane.error, False))
        else:
            out = None
        imu_stale = now - st.imu_t > self.cfg.imu_timeout_s
        if imu_stale or lane_stale or self._lane_fault:
            # no fresh wearer pose / no torque generation: zero assistance, the controller stays on
            self.imu_stale_events += imu_stale and not self._imu_stale
            self.lane_stale_events += lane_stale and not self._lane_stale
            self.schedule.zero()
        elif out is not None:
            self.schedule.set(now, out[1])
        self._imu_stale, self._lane_stale = imu_stale, lane_stale
        if mode == Mode.RUN and self.controller is not None:
            if self.safety.recover_epoch != self._epoch:
                self._epoch = self.safety.recover_epoch
                self.controller.reset()
            self.tau_d = self.schedule.value(now)
            self.u = np.asarray(self.controller.step(st, self.tau_d), float)
            self._n_run += 1
            self._err2 += (st.tau_e - self.tau_d) ** 2
            np.maximum(self._tau_d_max, np.abs(self.tau_d), out=self._tau_d_max)
            np.maximum(self._u_req_max, np.where(np.isfinite(self.u), np.abs(self.u), 0.0), out=self._u_req_max)
        else:
            self.u = np.zeros(5)

    def write(self, now: float) -> np.ndarray:
        return self.safety.write(self.u, now)

    def cycle(self, now: float) -> np.ndarray:
        """One read → update → write; returns the decoded joint torques sent."""
        self.read(now)
        self.update(now)
        return self.write(now)

    # ---- scheduling ----------------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`run` to end after the current cycle (signal handlers)."""
        self._stop = True

    def run(self, seconds: float, clock=None, on_cycle=None) -> LoopStats:
        """Cycles on the absolute grid for ``seconds`` (module docstring), then :meth:`shutdown`.

        on_cycle(k, now, sent) is called after each cycle (tests).
        """
        clock = clock or RealClock(self.cfg.spin_s)
        T = self.cfg.period_s
        n = int(round(seconds / T))
        self.stats = stats = LoopStats(T, n)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(self.cfg.switch_interval_s)
        old_aff = old_nice = None
        try:  # a failing start-up step puts back what the steps before it changed
            if self.cfg.loop_cpu is not None:
                old_aff = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {self.cfg.loop_cpu})
            if self.cfg.loop_nice is not None:
                old_nice = os.getpriority(os.PRIO_PROCESS, 0)
                try:
                    os.setpriority(os.PRIO_PROCESS, 0, self.cfg.loop_nice)  # Linux: this thread
                except PermissionError:
                    raise RuntimeError(f"loop.nice = {self.cfg.loop_nice} needs CAP_SYS_NICE (or root)") from None
        except BaseException:
            sys.setswitchinterval(old_switch)
            if old_aff is not None:
                os.sched_setaffinity(0, old_aff)
            raise
        old_slack = _timer_slack(self.cfg.timer_slack_us)
        gc_was = gc.isenabled()
        if not self.cfg.gc_during_run:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            self.safety.enter()
            t0 = clock.now()
            k = 0
            while k < n and not self._stop:
                deadline = t0 + k * T
                clock.sleep_until(deadline)
                start = clock.now()
                sent = self.cycle(start)
                end = clock.now()
                stats.record(start, deadline, end)
                if on_cycle is not None:
                    on_cycle(k, start, sent)
                k += 1
                behind = int((end - (t0 + k * T)) // T)
                if behind > 0:
                    stats.missed += behind
                    k += behind
        finally:
            sys.setswitchinterval(old_switch)
            self.shutdown()
            if not self.cfg.gc_during_run:
                gc.unfreeze()
                self.gc_collected_after = gc.collect()
                if gc_was:
                    gc.enable()
            if old_aff is not None:
                os.sched_setaffinity(0, old_aff)
            if old_slack is not None:
                _timer_slack(old_slack)
            if old_nice is not None:
                try:
                    os.setpriority(os.PRIO_PROCESS, 0, old_nice)
                except PermissionError:
                    pass
        return stats

    def shutdown(self) -> None:
        """Zero commands and motors off; close the lane (the buses belong to the caller)."""
        self.safety.shutdown()
        if self.lane is not None:
            self.lane.close()

    # ---- report --------------------------------------------------------------------------------------------
    def summary(self) -> dict:
        sf = self.safety
        n = max(self._n_run, 1)
        out = {
            "loop": {**(self.stats.summary() if self.stats else {}),
                     "gc_during_run": self.cfg.gc_during_run, "gc_collected_after": self.gc_collected_after,
                     "cpu": self.cfg.loop_cpu, "nice": self.cfg.loop_nice},
            "frames": {**self.router.counters(), "tx": sf.tx, "tx_errors": sf.tx_errors},
            "torque": sf.report(),
            "assist": {
                "lane": getattr(self.lane, "label", None), "samples": getattr(self.lane, "samples", 0),
                "refined": getattr(self.lane, "results", 0), "imu_stale_events": self.imu_stale_events,
                "lane_stale_events": self.lane_stale_events,
                "tau_d_max_abs_nm": [round(float(x), 4) for x in self._tau_d_max],
                **({"lane_stats": self.lane.stats.summary()} if hasattr(self.lane, "stats") else {}),
            },
            "tracking": {"tau_error_rms_nm": [round(float(x), 4) for x in np.sqrt(self._err2 / n)],
                         "controller_request_max_abs_nm": [round(float(x), 3) for x in self._u_req_max]},
            "safety": {"final_mode": sf.mode.name, "mode_cycles": sf.mode_cycles,
                       "watchdog_reaction_ms": {
                           "max": round(1e3 * max(sf.fault_to_zero_s), 4) if sf.fault_to_zero_s else None,
                           "trips": len(sf.fault_to_zero_s)},
                       "loop_stalls": sf.loop_stalls, "backlogs": sf.backlogs,
                       "faults": [f.as_dict() for f in sf.faults[:50]], "faults_total": len(sf.faults)},
        }
        return out
