"""Run the ATP loop on the exoskeleton's CAN buses, or against the virtual device.

    python -m atp_warp.hw.run --virtual --seconds 5 --out DIR

starts the virtual device (virtual CAN buses), runs the 1 kHz read → update → write loop against it for the
given wall-clock seconds with the single-instance ATP stack — the passivity controller at 1 kHz in the loop;
:class:`~atp_warp.control.pipeline.ATPPipeline` (MyoArm-24 + policy torque reference on every 200 Hz IMU
sample, intention predictor, anomaly score and refiner at 100 Hz) in its own process by default — shuts the
motors down and writes ``DIR/hw_run.json``: loop timing (achieved rate, period jitter, start lateness, work
time, overruns, missed cycles), frame counters (received, rejected by reason, duplicates, sent), torque
(limits, max commanded torque per joint decoded from the sent frames, cycles clipped/rate-limited), assistance
(lane samples, dropped, refined, the lane's work time and latency) and tracking numbers, and the safety
record (final mode, cycles per mode, watchdog reaction, faults). ``--models standin`` (or ``assist.models`` in
the config) replaces the trained intention predictor and anomaly score by the constant-velocity predictor and
s = 0; only when asked, never as a fallback. Without ``--virtual`` it opens the buses of
``configs/hw.yaml`` (socketcan). ``--sim-clock`` (with ``--virtual``) runs in simulated lockstep time instead:
deterministic, as fast as the CPU allows. ``--device thread`` runs the virtual device in its own thread
instead of stepping it in the loop's thread (the default): with CPython's GIL the two threads share one core's
worth of interpreter, and the device's ~0.25 ms per period plus the cycle's ~0.45 ms (simulated-clock medians,
``bench/hw_loop.py --stages``) leave no slack on the loaded 2-core development box, so the starved device thread
trips the watchdog (measured: SAFE for 98 % of a 5 s run, against RUN throughout when stepped inline); inline,
the device's tick runs before each deadline and is not counted in the cycle's work time. Bad input (flags, configs, calibration, gain conditions) is one line
on stderr and exit 2; a device that cannot be opened is exit 1. SIGINT is an e-stop.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
import time
from pathlib import Path

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput, atomic_write, repo_relative

from .hwconfig import load_hw
from .safety import startup_checks


def _cpu() -> str:
    try:
        names = [ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")]
    except OSError:
        names = []
    return names[0] if names else (platform.processor() or "cpu")


def parse_args(argv=None) -> argparse.Namespace:
    p = Parser(prog="python -m atp_warp.hw.run", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="The JSON keys are described in the module docstring and the README.")
    p.add_argument("--virtual", action="store_true", help="run against the virtual device (virtual CAN buses)")
    p.add_argument("--seconds", type=float, default=5.0, help="run length in seconds (default 5)")
    p.add_argument("--out", required=True, help="output folder; the summary is OUT/hw_run.json")
    p.add_argument("--config", default=None, help="hardware config (default configs/hw.yaml)")
    p.add_argument("--assist", choices=("auto", "policy", "gravity", "zero"), default="auto",
                   help="torque reference: the muscle-controller policy, the MyoArm gravity baseline, or zero; "
                        "auto = policy if --policy or the shipped assets/policy/policy.pt exists, else gravity")
    p.add_argument("--policy", default=None, help="policy file (TorchScript or train.py checkpoint)")
    p.add_argument("--lane", choices=("process", "inline"), default=None,
                   help="where the assistance stack (torque reference, intention, anomaly score, refiner) runs "
                        "(default: loop.lane of the config; inline with --sim-clock)")
    p.add_argument("--models", choices=("trained", "standin"), default=None,
                   help="intention predictor + anomaly score: the shipped trained models, or the stand-ins "
                        "(constant velocity, s = 0); default: assist.models of the config (trained)")
    p.add_argument("--sim-clock", action="store_true", help="simulated lockstep time (needs --virtual)")
    p.add_argument("--device", choices=("inline", "thread"), default="inline",
                   help="virtual device on the wall clock: one device period stepped in the loop's thread at each "
                        "deadline, just before read() (default: no GIL hand-offs; its cost counts in the cycle and "
                        "the virtual world slows down when cycles are missed), or in its own thread")
    a = p.parse_args(argv)
    if not (a.seconds > 0 and a.seconds <= 3600):
        raise BadInput(f"--seconds must be in (0, 3600], got {a.seconds}")
    if a.sim_clock and not a.virtual:
        raise BadInput("--sim-clock needs --virtual (a real device runs on the wall clock)")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: exists and is not a folder")
    return a


def _assist_spec(a, cfg):
    """The τ_h source of the flags; a policy's q̇_h window is the hw config's (``imu_qd_window_s``)."""
    from .stack import AssistSpec

    kind, path = a.assist, a.policy
    if path is not None and kind not in ("auto", "policy"):
        raise BadInput(f"--policy is the policy source's file; --assist {kind} would ignore it")
    if kind in ("auto", "policy"):
        from atp_warp.tasks.policy_io import SHIPPED_POLICY, load_policy

        p = Path(path) if path else SHIPPED_POLICY
        if p.is_file():
            load_policy(p)  # a file that is no policy: one line before Warp or any bus starts (BadInput)
            return AssistSpec("policy", str(p), qd_window_s=cfg.imu_qd_window_s)
        if kind == "policy" or path:
            raise BadInput(f"{p}: policy file not found")
        kind = "gravity"
    return AssistSpec(kind, None)


def run(a) -> dict:
    from atp_warp.config import load_config
    from atp_warp.control.passivity.gains import load_gains, load_tanks
    from atp_warp.control.torque_ref import single_thread_blas
    from atp_warp.sim.exo.model import default_params

    from .driver import Driver, RealClock, SimClock, open_buses
    from .stack import FastController, InlineLane, ProcessLane, StackSpec, build_core, require_models
    from .virtual_device import VirtualExo

    cfg = load_hw(a.config)
    startup = startup_checks(cfg)  # refuses to start with one line (BadInput)
    single_thread_blas()  # one-core path: a multi-threaded BLAS only spins on 5x5 matrices
    spec = StackSpec(_assist_spec(a, cfg), models=a.models or cfg.models, guidance=cfg.guidance,
                     predict_points=int(load_config("pipeline").get("predict_points", 3)),
                     imu_pose=cfg.imu is not None)
    require_models(spec)  # before any bus or process: one line, exit 2
    lane_kind = a.lane or ("inline" if a.sim_clock else cfg.lane)  # sim time: deterministic unless asked
    gains = load_gains(cfg.controller_set, cfg.controller_config)
    controller = FastController(default_params(), gains, load_tanks(cfg.tanks_config), cfg.period_s)
    device, buses = None, {}
    if a.virtual:
        device = VirtualExo(cfg)
        buses = open_buses(cfg, "virtual", device.channels)
    else:
        try:
            buses = open_buses(cfg)
        except Exception as e:  # noqa: BLE001 - python-can raises several types for a missing device
            raise RuntimeError(f"cannot open the CAN buses of {cfg.path}: {str(e).splitlines()[0]}") from None
    lane = None
    try:
        t_build = time.perf_counter()
        if lane_kind == "process":
            lane = ProcessLane(spec, nice=cfg.lane_nice, cpu=cfg.lane_cpu)
        else:
            core = build_core(spec)
            if not a.sim_clock:
                core.warmup()
            lane = InlineLane(core, f"inline: {spec.label()}")
        build_s = time.perf_counter() - t_build
        driver = Driver(cfg, buses, controller, lane)
        if a.sim_clock:
            clock = SimClock(on_advance=device.advance_to)
        elif device is not None and a.device == "inline":
            clock = RealClock(cfg.spin_s, on_advance=lambda t: device.tick())  # one device period per cycle
        else:
            clock = RealClock(cfg.spin_s)
            if device is not None:
                device.start()
        old = signal.signal(signal.SIGINT, lambda *_: (driver.safety.estop("SIGINT"), driver.stop()))
        t0 = time.perf_counter()
        try:
            driver.run(a.seconds, clock)
        finally:
            signal.signal(signal.SIGINT, old)
        wall = time.perf_counter() - t0
        if device is not None:
            device.stop()
        summary = {
            "virtual": bool(a.virtual), "clock": "sim" if a.sim_clock else "wall", "seconds": a.seconds,
            "wall_s": round(wall, 3), "control_hz": cfg.control_hz, "config": repo_relative(cfg.path),
            "virtual_device_runs": ("lockstep" if a.sim_clock else a.device) if a.virtual else None,
            "device": {"cpu": _cpu(), "cores": os.cpu_count(), "python": platform.python_version()},
            "assist_source": spec.assist.label(), "models": spec.models, "guidance": spec.guidance,
            "lane": lane_kind, "lane_build_s": round(build_s, 3),
            "gains": cfg.controller_set, "startup": startup, **driver.summary(),
        }
        if device is not None:
            summary["virtual_device"] = {"ticks": device.ticks, "frames_sent": device.sent,
                                         "frames_received": device.rx, "motion": cfg.virtual.get("motion")}
        return summary
    finally:
        if lane is not None:
            lane.close()
        if device is not None:
            device.close()
        for b in buses.values():
            b.shutdown()


@guarded
def main(argv=None) -> int:
    a = parse_args(argv)
    try:
        summary = run(a)
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    text = json.dumps(summary, indent=2)
    atomic_write(Path(a.out) / "hw_run.json", text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
