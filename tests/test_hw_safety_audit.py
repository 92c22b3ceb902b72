"""The safety layer's answers to session 19's audit: a loop stall, a dropped encoder frame, a full transmit queue
at an e-stop or shutdown, a fault seen during INIT, a non-finite command, out-of-range config values, an
over-limit direct-drive frame on the wire, a remote e-stop frame and a 6-byte AK80 reply."""

import math

import can
import numpy as np
import pytest

from atp_warp.config import BadInput
from atp_warp.hw import ak80
from atp_warp.hw.hwconfig import load_hw
from atp_warp.hw.interface import FrameRouter, SensorState
from atp_warp.hw.safety import OFF_MIN_CYCLES, Mode, SafetyLayer, startup_checks


@pytest.fixture(scope="module")
def cfg():
    return load_hw()


class Bus:
    """A bus that records what is sent, or raises python-can's full-queue error while ``fail``."""

    def __init__(self):
        self.sent, self.fail, self.fail_next = [], False, 0

    def send(self, msg):
        if self.fail or self.fail_next > 0:
            self.fail_next -= 1
            raise can.CanOperationError("Transmit buffer full [Error Code 105]")
        self.sent.append(msg)


def _layer(cfg):
    buses = {b: Bus() for b in cfg.buses}
    sources = FrameRouter(cfg).sources
    return SafetyLayer(cfg, buses, sources), buses, sources


def _fresh(sources, now):
    st = SensorState(sources)
    st.last_rx[:] = now
    return st


def _run(sf, sources, k0, k1, u=40.0):
    for k in range(k0, k1):
        now = k * 1e-3
        sf.supervise(now, _fresh(sources, now))
        sf.write(np.full(5, u), now)


def test_a_loop_stall_goes_safe_and_the_rates_span_it(cfg):
    """A 20-ms gap between cycles: the frames that piled up look fresh, but the loop's own watchdog stops. The
    backlog is more than one cycle's read cap, so the first cycle after the gap gets angles from inside it: the
    encoder rates hold there, and the next cycle's rate is the angle change over the whole 22 ms. Before, that
    cycle read the rest of the backlog and divided it by one period: 14.7 rad/s on J5 against a true 1.7."""
    from atp_warp.hw.rig import Rig

    rig = Rig(cfg)
    d, dev = rig.driver, rig.device
    log = {}
    try:
        d.safety.enter()
        t, T = 0.0, cfg.period_s
        for k in range(430):
            if k == 300:
                t += 0.020
            dev.advance_to(t)
            d.cycle(t)
            if 299 <= k <= 301:
                log[k] = (t, d.router.state.q[2:].copy(), d.router.state.qd[2:].copy(), dev.true_state(),
                          set(d._backlog))
            if k == 300:
                mode_after = d.safety.mode
            if k > 301:  # after the cycle that spans the gap (checked below), every rate is the plant's
                assert np.all(np.abs(d.router.state.qd[2:] - dev.true_state()["qd"][2:]) < 0.3), k
            t += T
        mode_end = d.safety.mode  # before shutdown() stops it
    finally:
        d.shutdown()
        rig.close()
    assert mode_after == Mode.SAFE
    fault = next(f for f in d.safety.faults if f.kind == "watchdog")
    assert "loop stalled 21.0 ms" in fault.detail and not fault.latched
    assert d.safety.loop_stalls == 1 and not d.safety.fault_to_zero_s  # not a source timeout's reaction time
    assert mode_end == Mode.RUN and d.safety.recover_epoch == 1  # recovered after recover_s of regular cycles
    (t0, q0, qd0, _, _), (_, _, qd_held, _, behind), (t2, q2, qd2, true2, after) = log[299], log[300], log[301]
    assert behind == {"sensors"} and not after  # 21 ms of frames: more than one cycle's cap, less than two
    np.testing.assert_array_equal(qd_held, qd0)  # the backlogged cycle holds the rates
    assert d.router.backlog_holds == 3  # J3..J5, that one cycle
    np.testing.assert_allclose(qd2, (q2 - q0) / (t2 - t0), rtol=1e-12)  # the backward difference over 22 ms
    q_true0 = log[299][3]["q"][2:]  # the plant at the cycle before the gap
    enc_res = np.array([e.frame.field("angle_rad").scale for e in cfg.encoders])  # angle steps: the rate's is 2·res / 22 ms
    err = qd2 - (true2["q"][2:] - q_true0) / (t2 - t0)  # against the plant's mean rate over the gap
    assert np.all(np.abs(err) <= 2 * enc_res / (t2 - t0)), (err, enc_res)
    assert d.safety.max_sent_nm.max() < 49.0  # nothing ran into the limit


def test_a_start_up_backlog_keeps_init_until_it_is_read(cfg):
    """Frames that streamed in before the first cycle (the buses open before the lane is built) are read 64 per
    bus and cycle; while a bus is still behind, its values are old, so INIT does not go to RUN. Before, RUN came
    at cycle 2 with the J3..J5 rates frozen at 0 while the backlog was read (the plant reached 4-8 rad/s)."""
    from atp_warp.hw.rig import Rig

    rig = Rig(cfg)
    d, dev = rig.driver, rig.device
    seen = []
    try:
        dev.advance_to(0.3)
        d.safety.enter()
        t = 0.3
        for k in range(80):
            dev.advance_to(t)
            d.cycle(t)
            seen.append((d.safety.mode, bool(d._backlog)))
            if d.safety.mode == Mode.RUN:  # the rates are the plant's once running, measured from the first cycle
                assert d.router.rates_ready and np.all(np.abs(d.router.state.qd[2:] - dev.true_state()["qd"][2:]) < 0.3), k
            t += cfg.period_s
    finally:
        d.shutdown()
        rig.close()
    behind = [k for k, (_, b) in enumerate(seen) if b]
    first_run = next(k for k, (m, _) in enumerate(seen) if m == Mode.RUN)
    assert len(behind) >= 10 and first_run > behind[-1]  # ~0.3 s of frames: many cycles behind, then RUN
    assert not any(m == Mode.RUN and b for m, b in seen) and not d.safety.faults


def test_a_babbling_node_goes_safe_within_the_watchdog_timeout(cfg):
    """A node flooding the sensors bus keeps every source "fresh" by read time while the reader falls behind: a
    backlog longer than watchdog.timeout_s in RUN is a watchdog fault (unlatched); RUN again once it stops."""
    import can

    from atp_warp.hw.driver import open_buses
    from atp_warp.hw.rig import Rig

    rig = Rig(cfg)
    d, dev = rig.driver, rig.device
    babbler = open_buses(cfg, "virtual", dev.channels)["sensors"]
    modes = []
    try:
        d.safety.enter()
        t, T = 0.0, cfg.period_s
        for k in range(1400):
            dev.advance_to(t)
            if 500 <= k < 700:
                for _ in range(70):  # more than the reader's cap per cycle
                    babbler.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
            d.cycle(t)
            modes.append(d.safety.mode)
            t += T
    finally:
        d.shutdown()
        babbler.shutdown()
        rig.close()
    assert modes[499] == Mode.RUN
    safe_at = next(k for k in range(500, 700) if modes[k] == Mode.SAFE)
    assert safe_at - 500 <= round(cfg.watchdog_timeout_s / T) + 1  # within the timeout (+ the cycle that sees it)
    assert all(m == Mode.SAFE for m in modes[safe_at:700])  # no recovery while it babbles
    fault = next(f for f in d.safety.faults if f.kind == "watchdog")
    assert "backlog on sensors" in fault.detail and not fault.latched and d.safety.backlogs == 1
    assert modes[-1] == Mode.RUN  # the backlog read away, recover_s of regular cycles later


def test_a_backlog_that_never_clears_names_itself(cfg):
    """A node babbling from the first cycle: every source is fresh by read time, the bus never catches up, so
    INIT never goes to RUN, and the latched start-up fault says why (it said "no frames ... from none")."""
    import can

    from atp_warp.hw.driver import open_buses
    from atp_warp.hw.rig import Rig

    rig = Rig(cfg)
    d, dev = rig.driver, rig.device
    babbler = open_buses(cfg, "virtual", dev.channels)["sensors"]
    try:
        d.safety.enter()
        t, n = 0.0, int(round((cfg.startup_timeout_s + 0.05) / cfg.period_s))
        for _ in range(n):
            dev.advance_to(t)
            for _ in range(70):
                babbler.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
            d.cycle(t)
            assert d.safety.mode != Mode.RUN
            t += cfg.period_s
        mode = d.safety.mode
    finally:
        d.shutdown()
        babbler.shutdown()
        rig.close()
    fault = next(f for f in d.safety.faults if f.kind == "startup")
    assert mode == Mode.SAFE and fault.latched and fault.detail.startswith("backlog on sensors"), fault


def test_a_dropped_encoder_frame_holds_the_rate(cfg):
    r = FrameRouter(cfg)
    e = cfg.encoders[2]  # J5
    zero = cfg.calibration.encoders_zero_rad["J5"]

    def frame(q):
        return can.Message(arbitration_id=e.frame.can_id, is_extended_id=False,
                           data=e.frame.encode({"angle_rad": e.sign * (q + zero) % (2 * math.pi)}))

    qd_true, out = 1.0, []
    for k in range(12):
        t = 1e-3 * k
        if k != 6:  # frame 6 is lost
            r.ingest(e.bus, frame(0.2 + qd_true * t), t)
        r.end_cycle(t)
        out.append(r.state.qd[4])
    # one angle LSB over one period is the estimate's resolution; the lost frame neither zeroes nor doubles it
    tol = 2 * e.frame.field("angle_rad").scale / 1e-3  # two angle codes over one period (0 or 2x would be 1 rad/s off)
    np.testing.assert_allclose(out[2:], qd_true, atol=tol)


def test_estop_frames_are_sent_again_after_a_full_queue(cfg):
    sf, buses, src = _layer(cfg)
    _run(sf, src, 0, 200)
    for b in buses.values():
        b.fail = True
    sf.estop("button")
    _run(sf, src, 200, 203)  # the queue is full for 3 cycles: nothing went out
    for b in buses.values():
        b.fail = False
    _run(sf, src, 203, 400)
    assert sf.mode == Mode.ESTOP
    exits = sum(m.data == ak80.EXIT for b in buses.values() for m in b.sent)
    zeros = [m for b in buses.values() for m in b.sent if bytes(m.data) not in ak80.SPECIAL and len(m.data) == 8
             and abs(ak80.unpack_command(bytes(m.data)).t_ff) <= ak80.T_LSB]
    assert exits == len(cfg.motors) * OFF_MIN_CYCLES and zeros  # sent once the queue took them, then silence
    n = sum(len(b.sent) for b in buses.values())
    _run(sf, src, 400, 450)
    assert sum(len(b.sent) for b in buses.values()) == n


def test_shutdown_that_cannot_send_is_a_latched_fault(cfg, monkeypatch):
    import atp_warp.hw.safety as S

    monkeypatch.setattr(S, "SHUTDOWN_TRIES", 3)
    sf, buses, src = _layer(cfg)
    _run(sf, src, 0, 50)
    for b in buses.values():
        b.fail = True
    sf.shutdown()
    f = sf.faults[-1]
    assert f.kind == "tx_error" and f.latched and "not all sent" in f.detail
    monkeypatch.setattr(S, "SHUTDOWN_TRIES", 10)
    sf2, buses2, _ = _layer(cfg)  # a queue that frees up during the retries (its first 2 sends fail): no fault
    for b in buses2.values():
        b.fail_next = 2
    sf2.shutdown()
    assert sf2.tx_errors > 0 and not any(f.latched for f in sf2.faults)
    assert sum(m.data == ak80.EXIT for b in buses2.values() for m in b.sent) >= len(cfg.motors) * OFF_MIN_CYCLES


def test_a_fault_seen_during_init_keeps_it_out_of_run(cfg):
    sf, buses, src = _layer(cfg)
    st = _fresh(src, 0.0)
    st.motor_error[1] = 6  # J4 over_temp_motor in its first reply
    assert sf.supervise(0.0, st) == Mode.SAFE
    _run(sf, src, 1, 50)  # the error byte clears: still SAFE, zero torque
    assert sf.mode == Mode.SAFE and np.all(np.abs(sf.u_sent) < 0.05)  # the AK80's zero code: −0.035 N m


def test_bad_safety_config_values_are_refused(cfg):
    bad = [(cfg.replace(rate_limit_nm_s=np.full(5, 1e9)), "rate_nm_s"),
           (cfg.replace(imu_timeout_s=1e6), "imu_timeout_s"),
           (cfg.replace(recover_s=1e-6), "recover_s"),
           (cfg.replace(safe_ak80_kd=50.0), "ak80_kd"),
           (cfg.replace(safe_ak80_kd=-1.0), "ak80_kd")]
    for c, key in bad:
        with pytest.raises(BadInput, match=key) as e:
            startup_checks(c, check_gains=False)
        assert "\n" not in str(e.value)
    startup_checks(cfg.replace(recover_s=None), check_gains=False)  # null: stay latched


def test_the_wire_monitor_sees_an_over_limit_direct_drive_frame(cfg):
    """The tests' wire monitor reads a direct-drive command outside its field's range as its torque (so the
    limit checks fail on it), and only the exact enable / disable frames as raw frames."""
    from atp_warp.hw.rig import Monitor

    channels = {b: f"audit19-{b}" for b in cfg.buses}
    mon = Monitor(cfg, channels)
    d = cfg.direct_drive[0]
    tx = can.Bus(interface="virtual", channel=channels[d.bus], receive_own_messages=False)
    try:
        f = d.command.field("torque_nm")
        data = bytearray(d.command.encode({"torque_nm": 0.0}))
        raw = round(300.0 / f.scale)  # 300 N m: outside the field's range, so decode() refuses the frame
        data[f.byte:f.byte + f.length] = raw.to_bytes(f.length, "little" if f.little else "big", signed=True)
        frames = [bytes(data)] + [bytes(x[1]) for x in (d.enable, d.disable) if x]
        for i, b in enumerate(frames):
            cid = d.command.can_id if i == 0 else (d.enable, d.disable)[i - 1][0]
            tx.send(can.Message(arbitration_id=cid, data=b, is_extended_id=False))
        got = mon.drain(0.0)
    finally:
        tx.shutdown()
        mon.close()
    assert got[0].kind == "dd" and got[0].torque_nm == pytest.approx(d.sign * 300.0)
    assert [x.kind for x in got[1:]] == ["dd_raw"] * (len(frames) - 1)


def test_a_remote_estop_frame_stops_and_a_6_byte_reply_is_a_fault(cfg):
    r = FrameRouter(cfg)
    r.ingest(cfg.estop_bus, can.Message(arbitration_id=cfg.estop_id, is_remote_frame=True, is_extended_id=False), 0.0)
    assert r.estop_requested
    m = cfg.motors[0]
    reply = ak80.pack_reply(m.can_id, 0.0, 0.0, 0.0, 30, 0)[:6]
    for k in range(2):  # the first accepted after the spike filter's seed
        r.ingest(cfg.ak80_bus, can.Message(arbitration_id=cfg.ak80_reply_id, data=reply, is_extended_id=False),
                 1e-3 * k)
    assert r.state.motor_error[m.sea] == ak80.NO_ERROR_BYTE
    sf, _, src = _layer(cfg)
    st = _fresh(src, 0.0)
    st.motor_error[:] = r.state.motor_error
    assert sf.supervise(0.0, st) == Mode.SAFE and sf.faults[0].latched and "no_error_byte" in sf.faults[0].detail
