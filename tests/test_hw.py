"""hw/: AK80-64 MIT codec (hand-packed frames, the manual's byte-6 slip), the YAML codec, hw config and start-up
checks, and the driver against the virtual device in simulated lockstep time (numbers, never "it runs")."""

import json
import math

import numpy as np
import pytest

from atp_warp.config import BadInput
from atp_warp.hw import ak80
from atp_warp.hw.hwconfig import bus_loads, frame_bits, load_hw
from atp_warp.hw.interface import FrameRouter, wrap_angle
from atp_warp.hw.yaml_codec import frame_from_dict


@pytest.fixture(scope="module")
def cfg():
    return load_hw()


# ---- AK80-64 MIT mode ----------------------------------------------------------------------------------
def test_float_to_uint_by_hand():
    assert ak80.float_to_uint(0.0, -12.5, 12.5, 16) == 32767  # int(12.5 · 65535 / 25) = int(32767.5)
    assert ak80.float_to_uint(-12.5, -12.5, 12.5, 16) == 0
    assert ak80.float_to_uint(12.5, -12.5, 12.5, 16) == 65535  # the manual's (1<<bits)/span would give 65536
    assert ak80.float_to_uint(999.0, -144, 144, 12) == 4095 and ak80.float_to_uint(-1e9, -144, 144, 12) == 0
    assert ak80.uint_to_float(4095, -144, 144, 12) == 144.0 and ak80.uint_to_float(0, 0, 5, 12) == 0.0
    assert ak80.uint_to_float(2047, -144, 144, 12) == pytest.approx(-144 + 2047 * 288 / 4095)  # "0" = -0.0352
    with pytest.raises(ValueError):
        ak80.float_to_uint(math.nan, 0, 1, 12)


def test_special_frames_exact_bytes():
    assert ak80.ENTER.hex(" ") == "ff ff ff ff ff ff ff fc"
    assert ak80.EXIT.hex(" ") == "ff ff ff ff ff ff ff fd"
    assert ak80.ZERO.hex(" ") == "ff ff ff ff ff ff ff fe"
    assert ak80.unpack_command(ak80.EXIT) is None


def test_command_hand_packed_and_byte6_slip():
    # p = 1 rad -> 35388 = 0x8A3C; v = -2 rad/s -> 1535 = 0x5FF; Kp = 100 -> 819 = 0x333;
    # Kd = 1.5 -> 1228 = 0x4CC; tau = 10 N m -> int(154 · 4095/288) = 2189 = 0x88D
    cmd = ak80.MitCommand(1.0, -2.0, 100.0, 1.5, 10.0)
    assert ak80.command_ints(cmd) == (0x8A3C, 0x5FF, 0x333, 0x4CC, 0x88D)
    assert ak80.pack_command(cmd) == bytes([0x8A, 0x3C, 0x5F, 0xF3, 0x33, 0x4C, 0xC8, 0x8D])
    # byte 6 = (kd & 0xF) << 4 | t >> 8 = 0xC0 | 0x8; the manual's sample code ORs kp >> 8 = 0x3 instead
    assert ak80.pack_command_manual_slip(cmd)[6] == 0xC3
    back = ak80.unpack_command(ak80.pack_command(cmd))
    np.testing.assert_allclose(back, cmd, atol=1.5 * 288 / 4095)
    # with the slip, a 0 N m pure-torque command (Kp = 0) arrives as -126.07 N m
    slip = ak80.unpack_command(ak80.pack_command_manual_slip(ak80.MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)))
    assert slip.t_ff == pytest.approx(-144 + 0x0FF * 288 / 4095) and slip.t_ff == pytest.approx(-126.0659, abs=1e-4)
    zero = ak80.unpack_command(ak80.pack_command(ak80.MitCommand(0, 0, 0, 0, 0)))
    assert zero.t_ff == pytest.approx(-0.03516, abs=1e-4)


def test_command_round_trip_within_one_lsb():
    rng = np.random.default_rng(0)
    lo = np.array([ak80.P_MIN, ak80.V_MIN, ak80.KP_MIN, ak80.KD_MIN, ak80.T_MIN])
    hi = np.array([ak80.P_MAX, ak80.V_MAX, ak80.KP_MAX, ak80.KD_MAX, ak80.T_MAX])
    lsb = (hi - lo) / np.array([65535, 4095, 4095, 4095, 4095])
    for x in rng.uniform(lo, hi, (500, 5)):
        data = ak80.pack_command(ak80.MitCommand(*x))
        ints = ak80.command_ints(ak80.MitCommand(*x))
        assert data[6] == ((ints[3] & 0xF) << 4) | (ints[4] >> 8)
        err = x - np.array(ak80.unpack_command(data))
        assert np.all(err >= -1e-9) and np.all(err < lsb + 1e-9)  # truncation: decoded within one LSB below


def test_reply_hand_packed():
    # id 4, p = 0x9000 -> 36864·25/65535 - 12.5, v = 0x7A3, t = 0x901, 35 °C, error 6 (over_temp_motor)
    data = bytes([0x04, 0x90, 0x00, 0x7A, 0x39, 0x01, 35, 6])
    r = ak80.unpack_reply(data)
    assert r.motor_id == 4 and r.temperature_c == 35 and r.error == 6
    assert r.p == pytest.approx(0x9000 * 25 / 65535 - 12.5)
    assert r.v == pytest.approx(0x7A3 * 16 / 4095 - 8)
    assert r.t == pytest.approx(0x901 * 288 / 4095 - 144)
    assert ak80.FAULT_NAMES[r.error] == "over_temp_motor"
    r6 = ak80.unpack_reply(data[:6])
    assert r6.temperature_c is None and r6.p == r.p
    assert ak80.unpack_reply(data[:7]) is None and ak80.unpack_reply(b"") is None
    assert ak80.unpack_reply(bytes([4, 0, 0, 0, 0, 0, 0xF6, 0])).temperature_c == -10
    assert ak80.pack_reply(4, r.p, r.v, r.t, 35, 6) == data


def test_torque_code_within_limit():
    for lim in (50.0, 12.0, 0.5):
        for x in (lim, -lim, 10 * lim, -10 * lim):
            code = ak80.torque_code_within(x, lim)
            val = ak80.uint_to_float(code, ak80.T_MIN, ak80.T_MAX, 12)
            assert abs(val) <= lim and abs(val - np.clip(x, -lim, lim)) <= ak80.T_LSB + 1e-9


# ---- YAML codec -----------------------------------------------------------------------------------------
def test_yaml_fields_decode_by_hand():
    spec = frame_from_dict("f", {"id": 0x200, "dlc": 8, "const": {7: 0xA5}, "fields": {
        "a": {"byte": 0, "length": 2, "signed": True, "endian": "little", "scale": 0.01, "limits": [-100, 100]},
        "b": {"byte": 2, "length": 3, "signed": False, "endian": "big", "mask": 0x3FFFF, "scale": 1.0,
              "offset": -5.0, "limits": [-10, 3e5]},
        "c": {"byte": 5, "length": 2, "signed": True, "endian": "big", "scale": 2.0, "limits": [-1e5, 1e5]}}}, "t")
    data = bytes([0x18, 0xFC, 0xC1, 0x23, 0x45, 0xFF, 0xFE, 0xA5])
    vals, why = spec.decode(data)
    assert why is None
    assert vals["a"] == pytest.approx(-10.0)  # 0xFC18 = -1000 · 0.01
    assert vals["b"] == 0x12345 - 5.0  # 0xC12345 & 0x3FFFF = 0x12345
    assert vals["c"] == -4.0  # 0xFFFE = -2 · 2
    assert spec.decode(data[:7]) == (None, "bad_dlc")
    assert spec.decode(data[:7] + b"\x00") == (None, "bad_content")
    assert spec.decode(bytes([0x10, 0x27]) + data[2:])[0]["a"] == pytest.approx(100.0)  # 10000 · 0.01: at the limit
    assert spec.decode(bytes([0x11, 0x27]) + data[2:]) == (None, "out_of_range")  # 100.01 > 100
    enc = spec.encode({"a": 123.456, "c": -4.0})  # clamped to 100 -> 10000 = 0x2710
    assert enc[:2] == bytes([0x10, 0x27]) and enc[7] == 0xA5 and enc[5:7] == bytes([0xFF, 0xFE])


@pytest.mark.parametrize("bad, msg", [
    ({"id": 1, "dlc": 2, "fields": {"x": {"byte": 1, "length": 2, "limits": [0, 1]}}}, "do not fit"),
    ({"id": 1, "dlc": 4, "fields": {"x": {"byte": 0, "length": 2, "limits": [0, 1]},
                                    "y": {"byte": 1, "length": 2, "limits": [0, 1]}}}, "overlap at byte 1"),
    ({"id": 1, "dlc": 2, "fields": {"x": {"byte": 0, "length": 2, "endian": "middle", "limits": [0, 1]}}}, "endian"),
    ({"id": 1, "dlc": 2, "fields": {"x": {"byte": 0, "length": 2, "limits": [1, 0]}}}, "limits"),
    ({"id": 0x800, "dlc": 2, "fields": {}}, "id must be"),
    ({"id": 1, "dlc": 2, "fields": {"x": {"byte": 0, "length": 2, "limits": [0, 1], "sclae": 2}}}, "unknown keys"),
])
def test_yaml_spec_errors_are_one_line(bad, msg):
    with pytest.raises(BadInput, match=msg) as e:
        frame_from_dict("f", bad, "hw.yaml")
    assert "\n" not in str(e.value)


# ---- config, bus load, start-up checks ------------------------------------------------------------------
def test_config_and_bus_load_by_hand(cfg):
    assert frame_bits(8) == 135 and frame_bits(2) == 75 and frame_bits(4) == 95  # 47 + 8n + stuff bits
    loads = bus_loads(cfg)
    assert loads["arm"] == pytest.approx(3 * 2 * 1000 * 135 / 1e6)  # 3 AK80: command + reply each ms
    assert loads["shoulder"] == pytest.approx((2 * 2 * 135 * 1000 + 200 * 135) / 1e6)
    assert loads["sensors"] == pytest.approx((135 + 75 + 3 * 95) * 1000 / 1e6)
    assert [m.can_id for m in cfg.motors] == [3, 4, 5] and cfg.watchdog_timeout_s == 0.003
    np.testing.assert_array_equal(cfg.torque_limit_nm, [60, 60, 50, 50, 50])  # 'exo' = configs/exo.yaml


def test_startup_checks(cfg, tmp_path):
    from atp_warp.control.passivity.gains import load_gains
    from atp_warp.hw.safety import startup_checks

    rep = startup_checks(cfg, check_gains=False)
    assert rep["bus_load"]["arm"] == 0.81
    cases = [
        (cfg.replace(calibration=None), "calibration file"),
        (cfg.replace(torque_limit_nm=np.array([60, 60, 50, 70, 50.0])), "torque_limit_nm"),
        (cfg.replace(rate_limit_nm_s=np.array([1, 1, 0, 1, 1.0])), "rate_nm_s"),
        (cfg.replace(watchdog_timeout_s=0.0015), "watchdog.timeout_s"),
        (cfg.replace(imu_hz=300.0), "must divide"),
        (cfg.replace(refiner_hz=200.0), "refiner.yaml dt_s"),
        (cfg.replace(max_load=0.5), "bus arm would carry 81 %"),
        (cfg.replace(estop_id=0x241, estop_bus="shoulder"), "used by both"),
    ]
    for bad, msg in cases:
        with pytest.raises(BadInput, match=msg) as e:
            startup_checks(bad, check_gains=False)
        assert "\n" not in str(e.value)
    g = load_gains(cfg.controller_set, cfg.controller_config).replace(k_g=0.1, zeta=0.2)
    with pytest.raises(BadInput, match="k_g>zeta violated"):
        startup_checks(cfg, gains=g)
    cal = tmp_path / "cal.yaml"
    cal.write_text("encoders_zero_rad: {J3: 0, J4: 0}\ndirect_drive_zero_rad: {J1: 0, J2: 0}\n"
                   "motors_zero_rad: {J3: 0, J4: 0, J5: 0}\n"
                   "torque_sensors_zero_nm: {J1: 0, J2: 0, J3: 0, J4: 0, J5: 0}\n")
    from atp_warp.hw.hwconfig import load_calibration

    with pytest.raises(BadInput, match=r"encoders_zero_rad has no entry for \['J5'\]"):
        startup_checks(cfg.replace(calibration=load_calibration(cal)), check_gains=False)


def test_router_decodes_calibrated_sensors(cfg):
    r = FrameRouter(cfg)
    cal = cfg.calibration
    e = cfg.encoders[1]  # J4: 18-bit single turn, big endian, mounted at zero 3.0416 rad
    q = 1.25
    counts = round(((q + cal.encoders_zero_rad["J4"]) % (2 * math.pi)) / (2 * math.pi / 262144))
    msg = _msg(e.frame.can_id, counts.to_bytes(4, "big"))
    for k in range(2):  # the first frame after start only seeds the spike filter
        r.ingest("sensors", msg, 0.001 * k)
        r.end_cycle(0.001 * k)
    assert r.state.q[3] == pytest.approx(q, abs=2 * math.pi / 262144) and r.seeding == 1
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi) and wrap_angle(-0.5) == -0.5
    s = cfg.torque_sensors[0]
    data = s.frame.encode({"J1": 2.0 + cal.torque_sensors_zero_nm["J1"], "J4": -7.5 + cal.torque_sensors_zero_nm["J4"]})
    for k in range(2):
        r.ingest("sensors", _msg(s.frame.can_id, data), 0.002 + 0.001 * k)
    assert r.state.tau_e[0] == pytest.approx(2.0, abs=0.0025) and r.state.tau_e[3] == pytest.approx(-7.5, abs=0.0025)
    r.ingest("sensors", _msg(0x7F0, b"\x00"), 0.004)
    r.ingest("sensors", _msg(s.frame.can_id, data[:5]), 0.004)
    r.ingest("arm", _msg(cfg.ak80_reply_id, bytes([9, 0, 0, 0, 0, 0, 0, 0])), 0.004)  # no motor 9
    assert r.rejected == {"unknown_id": 2, "bad_dlc": 1}


def _msg(cid, data):
    import can

    return can.Message(arbitration_id=cid, data=bytes(data), is_extended_id=False)


# ---- driver + virtual device in lockstep ------------------------------------------------------------------
def test_clean_lockstep_run(cfg):
    from atp_warp.hw.rig import Rig

    rig = Rig(cfg)
    truth = []
    rig.hooks.append(lambda k, t, r: truth.append((r.device.true_state(), r.driver.router.state.snapshot())))
    try:
        stats = rig.run(0.3)
    finally:
        rig.close()
    d = rig.driver.summary()
    assert stats.n == 300 and stats.overruns == 0 and stats.missed == 0
    assert d["loop"]["start_lateness_ms"]["max"] == 0.0  # simulated time: no jitter by construction
    assert [m for _, m in rig.modes[:2]] == ["INIT", "INIT"] and rig.mode_at(0.01) == "RUN"
    assert d["safety"]["faults_total"] == 0 and d["frames"]["rejected_total"] == 0
    # the driver's decoded sensors equal the device's true state up to the codecs' quantisation
    tru, meas = truth[-1]
    assert np.abs(np.array(meas["q"][:2]) - tru["q"][:2]).max() < 1e-6  # direct drive, 5e-7 rad LSB
    assert abs(meas["q"][3] - tru["q"][3]) < 2.5e-5  # 18-bit SSI elbow
    assert np.abs(np.array(meas["q"])[[2, 4]] - tru["q"][[2, 4]]).max() < 6.1e-5  # 20-bit 10-turn pots
    assert np.abs(np.array(meas["theta"]) - tru["theta"]).max() <= 25 / 65535  # AK80 16-bit position, one LSB
    # every frame on the wire: torque within the limit; first frames are enter, last are exit
    lim = dict(zip(("J1", "J2", "J3", "J4", "J5"), cfg.torque_limit_nm))
    mon = rig.monitor.frames
    assert all(abs(f.torque_nm) <= lim[f.joint] for f in mon)
    first = {j: next(f for f in mon if f.joint == j) for j in lim}
    last = {j: [f for f in mon if f.joint == j][-1] for j in lim}
    assert all(first[j].data == ak80.ENTER and last[j].data == ak80.EXIT for j in ("J3", "J4", "J5"))
    assert first["J1"].data == bytes([0x88] + [0] * 7) and last["J2"].data == bytes([0x80] + [0] * 7)
    sent = np.array([s for _, s in rig.sent])
    assert np.abs(sent).max() > 0.5  # the controller did command torque
    np.testing.assert_allclose(np.abs(sent).max(0), d["torque"]["max_commanded_nm"], atol=1e-3)


@pytest.fixture(scope="module")
def real_stack_run(cfg):
    """0.3 s in lockstep with the real stack behind an inline lane (shipped policy, intention predictor and anomaly
    score: ATPPipeline), every sample the lane got and every τ_d it gave recorded."""
    from atp_warp.hw.rig import Rig
    from atp_warp.hw.stack import AssistSpec, InlineLane, StackSpec, build_core
    from atp_warp.tasks.policy_io import SHIPPED_POLICY

    spec = StackSpec(AssistSpec("policy", str(SHIPPED_POLICY), qd_window_s=cfg.imu_qd_window_s))  # as hw.run
    core = build_core(spec)
    lane = InlineLane(core, log=True)
    samples = []
    submit = lane.submit
    lane.submit = lambda x: (samples.append(np.array(x, copy=True)), submit(x))
    rig = Rig(cfg, lane=lane)
    taus = []
    rig.hooks.append(lambda k, t, r: taus.append(r.driver.tau_d.copy()))
    try:
        rig.run(0.3)
    finally:
        rig.close()
    return spec, core, lane, rig, np.array(samples), np.array(taus)


def test_real_stack_lockstep_within_limits(cfg, real_stack_run):
    """The hw loop runs the real models; τ_d stays in the refiner's box and ramps; every frame within its limit."""
    from atp_warp.control.refiner import RefinerConfig
    from atp_warp.hw.hwconfig import JOINTS

    spec, core, lane, rig, samples, taus = real_stack_run
    p = core.pipeline
    assert p.scorer.name == "anomaly_model" and p.predictor.name == "intention_model"
    assert type(p.source).__name__ == "PolicyAssist" and spec.models == "trained"
    assert p.source.ref.qd_window == cfg.imu_qd_window_s > 0  # the hw config's q̇_h window, not the sim's
    # IMU frames at 5, 10, .., 295 ms, the first only seeds the spike filter: samples at 10..295 ms (58), refiner
    # steps at 10, 20, .., 290 ms (29)
    assert lane.samples == 58 and lane.results == 29 and samples[0][0] == pytest.approx(0.01)
    np.testing.assert_allclose(samples[:, 0], 0.01 + 0.005 * np.arange(58), atol=1e-9)
    d = rig.driver.summary()
    assert d["safety"]["faults_total"] == 0 and rig.mode_at(0.011) == "RUN"
    assert d["assist"]["lane_stale_events"] == 0 and d["assist"]["imu_stale_events"] == 0
    assert np.abs(samples[:, 22:26]).max() > 0.1  # the IMU pose reached the pipeline
    rc = RefinerConfig.load()
    assert np.abs(taus).max() > 0.5  # the real reference reached the controller
    assert np.all(-taus <= rc.tau_max + 1e-9) and np.all(-taus >= rc.tau_min - 1e-9)  # τ_d = -τ_d,wearer in T
    assert np.all(np.abs(np.diff(taus, axis=0)) <= rc.u_max * rc.dt / 10 + 1e-9)  # ramp over one refiner period
    lim = dict(zip(JOINTS, cfg.torque_limit_nm))
    assert all(abs(f.torque_nm) <= lim[f.joint] for f in rig.monitor.frames)
    sent = np.array([s for _, s in rig.sent])
    assert np.all(np.abs(sent) <= cfg.torque_limit_nm + 1e-9) and np.abs(sent).max() > 0.5
    # each refined τ_d is what the controller tracks one refiner period later (end of its ramp, cycle = 1 ms)
    for t, tau in lane.log[:-1]:
        np.testing.assert_allclose(taus[round((t + 0.01) * 1000)], tau, atol=1e-12)


def _replay(spec, samples, **kw):
    """(t, robot-side τ_d) of a fresh ATPPipeline fed the recorded samples, at its refiner steps."""
    from atp_warp.control.pipeline import ATPPipeline
    from atp_warp.hw.stack import build_source

    pipe = ATPPipeline(build_source(spec.assist), **kw)
    out = []
    for x in samples:
        n = pipe.refined
        tau = pipe.step(x[0], x[1:6], x[6:11], x[11:14], x[14:17], x[17:22], q_h=x[22:26])
        if pipe.refined != n:
            out.append((float(x[0]), np.array(tau)))
    return out


def test_hw_stack_gives_the_same_tau_d_as_atp_pipeline(real_stack_run):
    """One implementation: on the inputs the loop recorded, the lane's τ_d equals that of an ATPPipeline built
    with its defaults (as the scenarios build it). The stand-ins and the unguided refiner on the same inputs give
    a different τ_d, so this comparison fails if the hw lane runs anything else."""
    from atp_warp.control.pipeline import ConstantVelocityPredictor, ZeroScorer
    from atp_warp.control.refiner import RefinerConfig

    spec, _, lane, _, samples, _ = real_stack_run
    got = np.array([tau for _, tau in lane.log])
    ref = _replay(spec, samples)
    assert [t for t, _ in lane.log] == pytest.approx([t for t, _ in ref], abs=1e-12)
    np.testing.assert_allclose(got, np.array([tau for _, tau in ref]), rtol=0, atol=1e-9)
    rc = RefinerConfig.load()
    cv = ConstantVelocityPredictor(rc.dt * np.arange(1, rc.horizon + 1))
    stand = _replay(spec, samples, scorer=ZeroScorer(), predictor=cv)
    # normal motion: the calibrated anomaly score is ≈ 0 (docs/anomaly.md), so the models move τ_d by mN m only —
    # still 10⁵–10⁶ × the agreement tolerance above (measured 9.4e-3 and 1.1e-3 N m on 2026-12-13)
    assert np.abs(got - np.array([tau for _, tau in stand])).max() > 1e-3
    unguided = _replay(spec, samples, guidance=False)
    assert np.abs(got - np.array([tau for _, tau in unguided])).max() > 1e-4


def test_process_lane_matches_inline(real_stack_run):
    """The wall-clock lane (own process, spawn) computes the same τ_d from the same samples."""
    from atp_warp.hw.stack import ProcessLane

    spec, _, lane, _, samples, _ = real_stack_run
    pl = ProcessLane(spec, log=True)
    try:
        for x in samples:
            pl.submit(x)
            pl.sync(60.0)
        assert pl.poll() is None  # everything was taken by sync
    finally:
        pl.close()
    st = pl.stats.summary()
    assert pl.error is None and st["processed"] == 58 and st["dropped"] == 0 and st["refined"] == 29
    assert [t for t, _ in pl.log] == pytest.approx([t for t, _ in lane.log], abs=1e-12)
    # ulp-level differences only (TorchScript's executor is warmed up in the child)
    np.testing.assert_allclose(np.array([tau for _, tau in pl.log]), np.array([tau for _, tau in lane.log]),
                               rtol=0, atol=1e-6)


# ---- CLI --------------------------------------------------------------------------------------------------
def test_cli_sim_clock_json_and_bad_input(tmp_path, capsys, monkeypatch):
    from atp_warp.hw import run as hwrun
    from atp_warp.hw import safety

    assert hwrun.main(["--virtual", "--seconds", "-1", "--out", str(tmp_path)]) == 2
    assert hwrun.main(["--seconds", "1", "--sim-clock", "--out", str(tmp_path)]) == 2
    assert hwrun.main(["--virtual", "--out", str(tmp_path), "--config", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("error: ") for e in err)
    # the shipped gain set is the passivity engineers' to tune: check it in its own test, not here
    real = safety.startup_checks
    monkeypatch.setattr(hwrun, "startup_checks", lambda c: real(c, check_gains=False))
    out = tmp_path / "run"
    rc = hwrun.main(["--virtual", "--seconds", "0.1", "--sim-clock", "--assist", "zero", "--lane", "inline",
                     "--out", str(out)])
    assert rc == 0
    d = json.loads((out / "hw_run.json").read_text())
    assert d["clock"] == "sim" and d["loop"]["cycles"] == 100 and d["loop"]["overruns"] == 0
    assert d["torque"]["max_abs_nm"] <= 60.0 and len(d["torque"]["max_commanded_nm"]) == 5
    assert d["safety"]["final_mode"] == "STOPPED" and d["frames"]["rejected_total"] == 0
    assert d["assist"]["samples"] == 18 and d["models"] == "trained" and d["assist"]["lane_stats"]["refined"] == 9
    # τ_r = 0: only the anomaly score's gradient moves τ_d off zero (a little)
    assert 0.0 < max(d["assist"]["tau_d_max_abs_nm"]) < 0.05
    # the stand-ins only when asked (s = 0: τ_d stays 0); missing trained models are one line and exit 2
    rc = hwrun.main(["--virtual", "--seconds", "0.05", "--sim-clock", "--assist", "zero", "--models", "standin",
                     "--out", str(out)])
    d = json.loads((out / "hw_run.json").read_text())
    assert rc == 0 and d["models"] == "standin" and d["assist"]["tau_d_max_abs_nm"] == [0.0] * 5
    capsys.readouterr()
    from atp_warp.hw import stack

    monkeypatch.setattr(stack, "ASSETS", tmp_path / "no_assets")
    assert hwrun.main(["--virtual", "--seconds", "0.05", "--sim-clock", "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "anomaly.pt" in err[0] and "--models standin" in err[0]


@pytest.mark.parametrize("key, value, expect", [
    ("cpu", -1, "loop.cpu must be null or an integer >= 0"), ("cpu", True, "loop.cpu"),
    ("nice", 30, "loop.nice must be null or an integer in [-20, 19]"), ("lane_nice", None, "loop.lane_nice"),
    ("lane", "thread", "loop.lane must be process or inline"), ("timer_slack_us", -1, "loop.timer_slack_us"),
    ("gc_during_run", "yes", "loop.gc_during_run"),
])
def test_loop_settings_are_checked(key, value, expect, tmp_path):
    import re

    import yaml

    d = yaml.safe_load(open("configs/hw.yaml"))
    d["loop"][key] = value
    (tmp_path / "hw.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(BadInput, match=re.escape(expect)):
        load_hw(tmp_path / "hw.yaml")


def test_policy_assist_refuses_a_reference_without_a_policy():
    from atp_warp.control.torque_ref import TorqueReference
    from atp_warp.hw.stack import PolicyAssist

    with pytest.raises(ValueError, match="needs a policy"):
        PolicyAssist(None)
    with pytest.raises(ValueError, match="needs a policy"):
        PolicyAssist(TorqueReference(None))


def test_hw_run_gives_the_policy_the_hw_configs_qd_window(cfg, tmp_path):
    """hw.run's policy source takes configs/hw.yaml ``imu_qd_window_s`` (the real IMU's noise), not the
    simulations' configs/pipeline.yaml ``qd_window_s``; a bad value is one line."""
    import argparse

    import yaml

    from atp_warp.config import load_config
    from atp_warp.hw.run import _assist_spec
    from atp_warp.hw.stack import build_source
    from atp_warp.tasks.policy_io import SHIPPED_POLICY

    spec = _assist_spec(argparse.Namespace(assist="policy", policy=str(SHIPPED_POLICY)), cfg)
    assert spec.qd_window_s == cfg.imu_qd_window_s == 0.04 != load_config("pipeline")["qd_window_s"]
    assert build_source(spec).ref.qd_window == 0.04
    d = yaml.safe_load(open("configs/hw.yaml"))
    for bad, msg in ((-0.01, "imu_qd_window_s must be a non-negative number"), (40, "imu_qd_window_s must be at most 0.2 s")):
        d["imu_qd_window_s"] = bad
        (tmp_path / "hw.yaml").write_text(yaml.safe_dump(d))
        with pytest.raises(BadInput, match=msg):
            load_hw(tmp_path / "hw.yaml")
    from atp_warp.hw.stack import PolicyAssist

    with pytest.raises(ValueError, match="has its own qd_window"):
        PolicyAssist(build_source(spec).ref, qd_window=0.04)
