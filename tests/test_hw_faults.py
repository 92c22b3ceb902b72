"""Fault injection on the virtual bus, in simulated lockstep time: dropped, delayed, duplicated and corrupted
frames, sensor spikes, a motor that stops answering, motor errors, e-stop and absurd controller commands.

Every scenario ends safe (asserted on the mode and on the wire), and every torque frame the driver puts on the
bus, decoded back by an independent monitor, stays within its limit; in RUN the rate limit holds frame to frame.
"""

import numpy as np
import pytest

from atp_warp.hw import ak80
from atp_warp.hw.faults import FaultInjector, Rule
from atp_warp.hw.hwconfig import JOINTS, load_hw
from atp_warp.hw.rig import Rig

ZERO_T = ak80.uint_to_float(2047, ak80.T_MIN, ak80.T_MAX, 12)  # what a 0 N m MIT command decodes to (-0.035)


@pytest.fixture(scope="module")
def cfg():
    return load_hw()


def run_rig(cfg, seconds, injector=None, controller="default", setup=None):
    rig = Rig(cfg, controller=controller, injector=injector)
    if setup is not None:
        setup(rig)
    try:
        rig.run(seconds)
    finally:
        rig.close()
    return rig


def assert_limits_on_wire(rig):
    """Every torque frame within its limit; in RUN (both cycles) consecutive frames within the rate limit."""
    lim = dict(zip(JOINTS, rig.cfg.torque_limit_nm))
    step = dict(zip(JOINTS, rig.cfg.rate_limit_nm_s * rig.cfg.period_s))
    frames = rig.monitor.frames
    assert frames, "the driver sent nothing"
    for f in frames:
        assert abs(f.torque_nm) <= lim[f.joint], f
        if f.kind == "mit":
            assert f.kp == 0.0 and f.kd <= rig.cfg.safe_ak80_kd + 5.0 / 4095
    modes = dict(rig.modes)
    for j in JOINTS:
        tq = rig.monitor.torque(j)
        for (t0, a), (t1, b) in zip(tq[:-1], tq[1:]):
            if modes.get(t0) == "RUN" and modes.get(t1) == "RUN" and b != 0 and abs(b - ZERO_T) > 1e-9:
                assert abs(b - a) <= step[j] + ak80.T_LSB + 1e-9, (j, t0, a, b)


def zero_after(rig, t0, t1=np.inf):
    """All torque frames sent in [t0, t1) command zero (AK80: the 0-code, -0.035 N m; direct drive: 0)."""
    fr = [f for f in rig.monitor.frames if t0 - 1e-9 <= f.t < t1 and f.kind in ("mit", "dd")]
    assert fr
    return all((f.torque_nm == pytest.approx(ZERO_T) if f.kind == "mit" else f.torque_nm == 0.0) for f in fr)


def first_zero_time(rig, after):
    """Time of the first cycle after ``after`` whose torque frames are all zero."""
    for t, sent in rig.sent:
        if t > after and np.all(sent[:2] == 0) and np.all(np.abs(sent[2:] - ZERO_T) < 1e-9):
            return t
    return None


# ---------------------------------------------------------------------------------------------------------
def test_motor_stops_answering(cfg):
    rig = run_rig(cfg, 0.35, setup=lambda r: r.device.silence("J4", 0.2))
    sf = rig.driver.safety
    assert rig.mode_at(0.19) == "RUN" and rig.modes[-1][1] == "SAFE"
    assert sf.faults[0].kind == "watchdog" and "motor:J4" in sf.faults[0].detail
    # last reply from J4 at the tick ending 0.200 s; zero torque on every joint within timeout + 2 ms
    t_zero = first_zero_time(rig, 0.2)
    assert t_zero is not None and t_zero - 0.2 <= cfg.watchdog_timeout_s + 0.002 + 1e-9
    assert zero_after(rig, t_zero)
    assert max(sf.fault_to_zero_s) <= cfg.period_s + 1e-9  # zero in the first cycle after the timeout
    safe = [f for f in rig.monitor.frames if f.t > t_zero and f.kind == "mit"]
    assert all(f.kp == 0.0 and f.kd == 0.0 for f in safe)  # safe mode: MIT command with zero gains
    assert_limits_on_wire(rig)


def test_dropped_frames_trip_then_recover(cfg):
    enc_j4 = cfg.encoders[1].frame.can_id
    inj = FaultInjector([Rule("drop", can_id=enc_j4, t_start=0.15, t_end=0.17)])
    rig = run_rig(cfg, 0.33, injector=inj)
    assert inj.applied["drop:%d" % enc_j4] == 20
    assert rig.mode_at(0.149) == "RUN" and rig.mode_at(0.16) == "SAFE"
    t_zero = first_zero_time(rig, 0.15)
    assert t_zero - 0.15 <= cfg.watchdog_timeout_s + 0.002 + 1e-9 and zero_after(rig, t_zero, 0.26)
    # fresh again from 0.171 s: back to RUN after recover_s = 0.1 s, torque ramping up from zero
    assert rig.mode_at(0.26) == "SAFE" and rig.mode_at(0.28) == "RUN" and rig.modes[-1][1] == "RUN"
    assert rig.driver.safety.recover_epoch == 1 and len(rig.driver.safety.faults) == 1
    assert_limits_on_wire(rig)


def test_random_drops_never_exceed_limits(cfg):
    inj = FaultInjector([Rule("drop", prob=0.05)], seed=3)
    rig = run_rig(cfg, 0.3, injector=inj)
    assert 100 < inj.applied["drop:*"] < 250  # 5 % of ~3000 device frames
    assert rig.modes[-1][1] in ("RUN", "SAFE")
    assert_limits_on_wire(rig)


def test_delayed_frames(cfg):
    ts = cfg.torque_sensors[0].frame.can_id
    enc = [e.frame.can_id for e in cfg.encoders]
    # torque frames held for 10 ms from 0.15 s on (> 3 ms timeout); encoders always 2 ms late (< timeout)
    inj = FaultInjector([Rule("delay", can_id=ts, t_start=0.15, delay_s=0.010)]
                        + [Rule("delay", can_id=c, delay_s=0.002) for c in enc])
    rig = run_rig(cfg, 0.33, injector=inj)
    sf = rig.driver.safety
    assert rig.mode_at(0.14) == "RUN" and rig.mode_at(0.155) == "SAFE"
    assert len(sf.faults) == 1 and "torque:tau_a" in sf.faults[0].detail  # the 2 ms encoder latency never trips
    assert rig.mode_at(0.27) == "RUN"  # late but regular frames are fresh again: recovered after recover_s
    assert_limits_on_wire(rig)


def test_duplicated_frames_change_nothing(cfg):
    clean = run_rig(cfg, 0.2)
    inj = FaultInjector([Rule("duplicate", t_start=0.02)])  # from the start, pairs would also speed up seeding
    dup = run_rig(cfg, 0.2, injector=inj)
    a = np.array([s for _, s in clean.sent])
    b = np.array([s for _, s in dup.sent])
    np.testing.assert_array_equal(a, b)  # the latest value wins and it is the same value
    assert dup.driver.router.duplicates == inj.applied["duplicate:*"] > 1500
    assert dup.driver.safety.faults == [] and dup.modes[-1][1] == "RUN"
    assert_limits_on_wire(dup)


def test_corrupted_frames_rejected_and_counted(cfg):
    e3 = cfg.encoders[0].frame.can_id
    tb = cfg.torque_sensors[1].frame.can_id
    inj = FaultInjector([
        Rule("corrupt", can_id=e3, every=10, how="dlc", t_start=0.05),
        Rule("corrupt", can_id=tb, every=7, how="unknown_id", t_start=0.05),
        Rule("corrupt", can_id=cfg.ak80_reply_id, bus="arm", every=9, how="flip", bit=0, t_start=0.05),
        Rule("corrupt", can_id=cfg.imu.frame.can_id, every=4, how="garbage", t_start=0.05),
    ])
    rig = run_rig(cfg, 0.25, injector=inj)
    rej = rig.driver.router.rejected
    assert rej["bad_dlc"] == inj.applied[f"corrupt:{e3}"] == 20
    # bit 0 of DATA[0] turns motor id 3 <-> 2 (unknown), 4 -> 5 and 5 -> 4 (a valid id: a spike or accepted)
    flips = inj.applied[f"corrupt:{cfg.ak80_reply_id}"]
    assert rej["unknown_id"] >= inj.applied[f"corrupt:{tb}"] + flips // 3 - 1
    assert rej["spike"] >= inj.applied[f"corrupt:{cfg.imu.frame.can_id}"] - 1  # 0xFF.. = -1e-4 rad: a jump
    assert rig.driver.safety.faults == [] and rig.modes[-1][1] == "RUN"  # isolated losses never trip 3 ms
    assert_limits_on_wire(rig)


def test_sensor_spikes(cfg):
    def setup(r):
        r.device.spike("tau_e", "J2", 0.15, 30.0)  # in range, 2x the plausible step: spike
        r.device.spike("encoder", "J3", 0.20, 0.5)  # 0.5 rad jump in one frame: spike
        r.device.spike("imu", "elbow_flexion", 0.205, 1.0)

    ta = cfg.torque_sensors[0].frame.can_id
    # J4 raw 0x7D00 = 32000 -> 160 N m, beyond the field's limits of 150 N m: out of range
    inj = FaultInjector([Rule("corrupt", can_id=ta, how="set", patch={6: 0x00, 7: 0x7D}, t_start=0.1, t_end=0.1005)])
    rig = run_rig(cfg, 0.25, injector=inj, setup=setup)
    rej = rig.driver.router.rejected
    assert inj.applied[f"corrupt:{ta}"] == 1
    assert rej["out_of_range"] == 1 and rej["spike"] == 3
    assert rig.driver.safety.faults == [] and rig.modes[-1][1] == "RUN"
    assert_limits_on_wire(rig)


def test_motor_error_latches_safe(cfg):
    rig = run_rig(cfg, 0.3, setup=lambda r: r.device.set_error("J5", 0.15, 5))
    sf = rig.driver.safety
    assert rig.mode_at(0.149) == "RUN" and rig.modes[-1][1] == "SAFE"  # latched although all data are fresh
    assert sf.faults[0].kind == "motor_error" and "over_temp_fet" in sf.faults[0].detail and sf.faults[0].latched
    assert zero_after(rig, 0.152)
    assert_limits_on_wire(rig)


def test_estop_frame(cfg):
    def setup(r):
        import can

        bus = r.device.buses[cfg.estop_bus]
        r.hooks.append(lambda k, t, rr: k == 150 and bus.send(can.Message(arbitration_id=cfg.estop_id, data=b"\x01",
                                                                          is_extended_id=False)))

    rig = run_rig(cfg, 0.3, setup=setup)
    assert rig.mode_at(0.15) == "RUN" and rig.modes[-1][1] == "ESTOP"
    after = [f for f in rig.monitor.frames if f.t > 0.1505]
    # zero commands, then exit / disable frames, for OFF_MIN_CYCLES cycles (nothing failed to send), then silence
    # (the monitor reads bus by bus)
    from atp_warp.hw.safety import OFF_MIN_CYCLES

    burst = ["mit"] * 3 + ["special"] * 3 + ["dd"] * 2 + ["dd_raw"] * 2
    assert [f.kind for f in after] == burst * OFF_MIN_CYCLES
    assert len({f.t for f in after}) == OFF_MIN_CYCLES
    assert all(f.data == ak80.EXIT for f in after if f.kind == "special")
    assert all(f.torque_nm == pytest.approx(ZERO_T) for f in after if f.kind == "mit")
    assert rig.driver.safety.faults[0].kind == "estop"
    assert_limits_on_wire(rig)


class Absurd:
    """A controller that asks for everything a broken one could: huge, NaN, alternating steps."""

    def __init__(self):
        self.k = 0

    def reset(self):
        pass

    def step(self, st, tau_d):
        self.k += 1
        k = self.k
        if k == 150:  # once: the safety layer goes SAFE on it (below)
            return np.array([np.nan, np.inf, -np.inf, 1.0, np.nan])
        if k < 100:  # sustained: the torque ramps into the limit
            return np.array([1e6, -1e6, 1e6, -1e6, 1e6])
        if k % 2:
            return np.array([1e6, -1e6, 1e6, -1e6, 1e6])
        return np.array([-1e6, 40.0, -3.0, 1e6, 0.0])


def test_absurd_commands_are_limited_at_the_last_stage(cfg):
    ctl = Absurd()
    rig = run_rig(cfg, 0.3, controller=ctl)
    sf = rig.driver.safety
    assert ctl.k > 150 and sf.nonfinite == 1
    np.testing.assert_allclose(sf.max_sent_nm, cfg.torque_limit_nm, atol=ak80.T_LSB)
    # the non-finite command: SAFE in that cycle, zero torque on every joint (not only the NaN ones), an
    # unlatched fault, RUN again after recover_s with the controller reset
    t_nan = next(t for (t, m), (_, m0) in zip(rig.modes[1:], rig.modes) if m == "SAFE" and m0 == "RUN")
    assert all(f.torque_nm == 0.0 or abs(f.torque_nm - ZERO_T) < 1e-9 for f in rig.monitor.frames
               if abs(f.t - t_nan) < 1e-9)
    fault = next(f for f in sf.faults if f.kind == "nonfinite_command")
    assert not fault.latched and fault.t == pytest.approx(t_nan)
    assert rig.mode_at(t_nan + cfg.recover_s + 0.01) == "RUN" and sf.recover_epoch == 1
    tq = rig.monitor.torque("J1")
    steps = np.array([abs(b - a) for (t0, a), (t1, b) in zip(tq[:-1], tq[1:])  # consecutive RUN cycles
                      if rig.mode_at(t0) == rig.mode_at(t1) == "RUN" and t1 - t0 < 1.5 * cfg.period_s
                      and b != 0.0])  # a drop to 0 is exempt
    assert steps.max() <= cfg.rate_limit_nm_s[0] * cfg.period_s + 1e-9 and steps.max() > 3.9  # 4 N m per ms
    assert_limits_on_wire(rig)


def test_device_silent_at_start(cfg):
    short = cfg.replace(startup_timeout_s=0.05)
    rig = run_rig(short, 0.1, setup=lambda r: r.device.silence("J2", 0.0))
    sf = rig.driver.safety
    assert rig.mode_at(0.049) == "INIT" and rig.modes[-1][1] == "SAFE"
    assert sf.faults[0].kind == "startup" and "dd:J2" in sf.faults[0].detail and sf.faults[0].latched
    assert zero_after(rig, 0.0)  # nothing but zero torque was ever commanded
    assert_limits_on_wire(rig)


class StubLane:
    """An assistance lane that delivers a fixed robot-side τ_d at every other sample (every 10 ms at 200 Hz, the
    refiner rate): ``TAU`` until ``t_stop``, then nothing (it hangs) until ``t_resume``, from then on ``TAU2`` (a
    different value, so that a result of the resumed lane is told from a held old one) until ``t_stop2``; or it
    reports an error from ``t_error`` on. ``result_t``: the sample times of the results it delivered."""

    TAU = np.array([3.0, -2.0, 1.0, 1.5, 0.5])
    TAU2 = np.array([-1.0, 2.5, -0.5, 0.8, -0.3])

    def __init__(self, t_stop=np.inf, t_error=np.inf, t_resume=np.inf, t_stop2=np.inf):
        self.t_stop, self.t_error, self.t_resume, self.t_stop2 = t_stop, t_error, t_resume, t_stop2
        self.label, self.error = "stub", None
        self.samples = self.results = 0
        self.last_t = None
        self.result_t: list[float] = []
        self._out = None

    def submit(self, x):
        self.samples += 1
        t = float(x[0])
        if t >= self.t_error:
            self.error = "stub lane failed"
            return
        delivering = t < self.t_stop or self.t_resume <= t < self.t_stop2
        if delivering and self.samples % 2 == 0:
            self._out, self.last_t = (t, (self.TAU if t < self.t_stop else self.TAU2).copy()), t
            self.result_t.append(t)
            self.results += 1

    def poll(self, now=None):
        out, self._out = self._out, None
        return out

    def close(self):
        pass


def _tau_d_trace(cfg, lane, seconds):
    rig = Rig(cfg, lane=lane)
    trace = []
    rig.hooks.append(lambda k, t, r: trace.append((t, r.driver.tau_d.copy(), r.driver.u.copy())))
    try:
        rig.run(seconds)
    finally:
        rig.close()
    return rig, trace


def test_stalled_lane_zeroes_assistance(cfg):
    """A lane that stops delivering τ_d: zero assistance once its last τ_d is older than lane_timeout_s; the
    controller and the bus keep running (RUN, no fault). Resuming: test_stalled_lane_resumes_with_fresh_results."""
    lane = StubLane(t_stop=0.15)
    rig, trace = _tau_d_trace(cfg, lane, 0.3)
    t_zero = lane.last_t + cfg.lane_timeout_s
    before = [tau for t, tau, _ in trace if lane.last_t - 0.02 < t < lane.last_t]
    after = [tau for t, tau, _ in trace if t > t_zero + 1.5e-3]
    assert before and all(np.allclose(tau, StubLane.TAU) for tau in before)  # assisting, ramp done
    assert after and all(np.all(tau == 0.0) for tau in after)
    assert all(not np.all(tau == 0.0) for t, tau, _ in trace if lane.last_t < t < t_zero - 1e-3)  # held until then
    d = rig.driver.summary()
    assert d["assist"]["lane_stale_events"] == 1 and rig.modes[-1][1] == "RUN" and d["safety"]["faults_total"] == 0
    assert_limits_on_wire(rig)


def test_stalled_lane_resumes_with_fresh_results(cfg):
    """The lane hangs at 0.15 s and comes back at 0.25 s with a new τ_d (TAU2), then hangs again at 0.33 s.
    Documented behaviour (hw/driver.py, hw/stack.py TauSchedule): the last τ_d is held until it is older than
    lane_timeout_s, then τ_d = 0 at once (no ramp down) while the lane stays silent; the first fresh result is
    ramped to linearly from zero over one refiner period, τ_d(t) = min((t − t_r) / T_ref, 1) TAU2, after which the
    loop tracks the fresh value, never the old one; the second hang zeroes again (a second stale event)."""
    T_ref = 1.0 / cfg.refiner_hz
    lane = StubLane(t_stop=0.15, t_resume=0.25, t_stop2=0.33)
    rig, trace = _tau_d_trace(cfg, lane, 0.43)
    res = np.array(lane.result_t)
    t_last1 = res[res < 0.15].max()  # the last result before the hang
    t_r = res[res >= 0.25].min()  # the first fresh one
    t_last2 = res.max()
    assert 0.25 <= t_r <= 0.25 + 0.011 and t_last2 < 0.33
    margin = 5e-4  # half a cycle: no assert on the cycle that sits on a boundary
    seen = {"held": 0, "zero": 0, "ramp": 0, "fresh": 0, "held2": 0, "zero2": 0}
    for t, tau, _ in trace:
        if t_last1 - 0.02 < t <= t_last1 + cfg.lane_timeout_s - margin:
            np.testing.assert_allclose(tau, StubLane.TAU, atol=1e-9, err_msg=f"t={t:.4f}: held old τ_d")
            seen["held"] += 1
        elif t_last1 + cfg.lane_timeout_s + margin < t < t_r - margin:
            assert np.all(tau == 0.0), (t, tau)  # stale: zero, not a ramp down
            seen["zero"] += 1
        elif t_r - margin < t < t_r + T_ref - margin:
            np.testing.assert_allclose(tau, (t - t_r) / T_ref * StubLane.TAU2, atol=1e-9,
                                       err_msg=f"t={t:.4f}: ramp from zero to the fresh τ_d")
            seen["ramp"] += 1
        elif t_r + T_ref - margin <= t <= t_last2 + margin:
            np.testing.assert_allclose(tau, StubLane.TAU2, atol=1e-9, err_msg=f"t={t:.4f}: fresh τ_d")
            seen["fresh"] += 1
        elif t_last2 + margin < t <= t_last2 + cfg.lane_timeout_s - margin:
            np.testing.assert_allclose(tau, StubLane.TAU2, atol=1e-9)
            seen["held2"] += 1
        elif t > t_last2 + cfg.lane_timeout_s + margin:
            assert np.all(tau == 0.0), (t, tau)
            seen["zero2"] += 1
    assert seen["zero"] >= 40 and seen["ramp"] == 10 and seen["fresh"] >= 60 and seen["zero2"] >= 20, seen
    assert seen["held"] >= 60 and seen["held2"] >= 40, seen
    d = rig.driver.summary()
    assert d["assist"]["lane_stale_events"] == 2 and d["safety"]["faults_total"] == 0
    assert rig.mode_at(0.2) == rig.mode_at(0.3) == rig.modes[-1][1] == "RUN"  # the controller never stopped
    assert d["assist"]["refined"] == len(res)
    np.testing.assert_allclose(d["assist"]["tau_d_max_abs_nm"], np.maximum(np.abs(StubLane.TAU),
                                                                              np.abs(StubLane.TAU2)), atol=1e-4)
    assert_limits_on_wire(rig)


def test_failed_lane_is_a_fault_and_zero_assistance(cfg):
    lane = StubLane(t_error=0.1)
    rig, trace = _tau_d_trace(cfg, lane, 0.2)
    sf = rig.driver.safety
    assert [f.kind for f in sf.faults] == ["lane"] and "stub lane failed" in sf.faults[0].detail
    t_err = sf.faults[0].t
    assert 0.1 <= t_err <= 0.106
    assert all(np.all(tau == 0.0) for t, tau, _ in trace if t >= t_err)  # in that very cycle, for good
    assert any(np.allclose(tau, StubLane.TAU) for t, tau, _ in trace if t < t_err)
    assert rig.modes[-1][1] == "RUN"  # the interaction controller stays on (transparent, τ_d = 0)
    assert_limits_on_wire(rig)
