"""The 1 kHz hardware loop against the virtual device on the wall clock: achieved rate, work per cycle, jitter.

    python bench/hw_loop.py --seconds 5 --repeats 2 --out bench/results/hw_loop_cpu.json
    python bench/hw_loop.py --baseline-tree /tmp/old --seconds 5 --repeats 2   # + an older checkout, interleaved
    python bench/hw_loop.py --stages --seconds 3                                # per-stage cost, simulated clock

Each measurement is one fresh process running ``atp_warp.hw.run`` (the CLI's own code path, default flags
unless ``--run-args``) for ``--seconds`` of wall time; the bench reads the driver's per-cycle records and
reports the work per cycle (read → update → write: median, p99), the achieved cycle rate (cycles / seconds),
period jitter, start lateness, overruns, missed cycles, the assistance lane's numbers and the load average
before and after. With ``--baseline-tree DIR`` (an exported older checkout, e.g. ``git archive REV | tar -x -C
DIR``) the same measurement of that tree runs interleaved with this one (A B A B ...), so both see the same
load; the ratios are after / before.

``--stages`` instead runs the loop in simulated lockstep time (inline lane) and times each stage of a cycle
with ``time.perf_counter`` (virtual-device tick, read, supervise, lane submit, controller, write) plus a
cProfile top list: where the time of a cycle goes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded

REPO = Path(__file__).resolve().parents[1]


def _ms(x) -> dict:
    import numpy as np

    x = np.asarray(x, float) * 1e3
    if len(x) == 0:
        return {}
    return {"median": round(float(np.median(x)), 4), "p99": round(float(np.percentile(x, 99)), 4),
            "mean": round(float(x.mean()), 4), "max": round(float(x.max()), 4)}


def worker(seconds: float, run_args: list[str]) -> dict:
    """One wall-clock run of the CLI's code in this process; returns the measurement."""
    import tempfile

    from atp_warp.hw import driver as drv
    from atp_warp.hw import run as hwrun

    captured = {}
    orig = drv.Driver.run

    def run(self, *a, **k):
        captured["driver"] = self
        return orig(self, *a, **k)

    drv.Driver.run = run
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as out:
        a = hwrun.parse_args(["--virtual", "--seconds", str(seconds), "--out", out, *run_args])
        summary = hwrun.run(a)
    load1 = os.getloadavg()
    d = captured["driver"]
    st = d.stats
    n = st.n
    period = (st.start[1:n] - st.start[:n - 1])
    res = {
        "tree": str(Path(hwrun.__file__).resolve().parents[2]),
        "run_args": run_args, "seconds": seconds, "load_avg_before": [round(x, 2) for x in load0],
        "load_avg_after": [round(x, 2) for x in load1],
        "cycles": n, "cycles_target": round(seconds * d.cfg.control_hz),
        "achieved_hz": round(n / seconds, 1),
        "work_ms": _ms(st.work[:n]), "period_ms": _ms(period),
        "period_jitter_ms": _ms(abs(period - st.period)), "start_lateness_ms": _ms(st.late[:n]),
        "overruns": int(st.overruns), "missed_cycles": int(st.missed),
        "mode_cycles": summary["safety"]["mode_cycles"], "faults_total": summary["safety"]["faults_total"],
        "max_commanded_nm": summary["torque"]["max_commanded_nm"],
        "limit_nm": summary["torque"]["limit_nm"], "assist": summary.get("assist"),
        "lane": summary.get("lane"), "assist_source": summary.get("assist_source"),
    }
    return res


def stages(seconds: float, run_args: list[str], use_cprofile: bool = False) -> dict:
    """Per-stage cost of a cycle in simulated lockstep time (module docstring)."""
    import cProfile
    import io
    import pstats

    import numpy as np

    from atp_warp.hw import driver as drv
    from atp_warp.hw import run as hwrun
    from atp_warp.hw import virtual_device as vd

    times: dict[str, list[float]] = {}

    def timed(obj, name, key):
        f = getattr(obj, name)
        times[key] = []

        def g(*a, **k):
            t = time.perf_counter()
            r = f(*a, **k)
            times[key].append(time.perf_counter() - t)
            return r

        setattr(obj, name, g)

    orig_run = drv.Driver.run
    prof = cProfile.Profile()

    def run(self, secs, clock=None, on_cycle=None):
        timed(self, "read", "read")
        timed(self, "update", "update")
        timed(self, "write", "write")
        timed(self.safety, "supervise", "supervise")
        if self.controller is not None:
            timed(self.controller, "step", "controller")
        if self.lane is not None:
            timed(self.lane, "submit", "lane_submit")
        if use_cprofile:
            prof.enable()
        try:
            return orig_run(self, secs, clock, on_cycle)
        finally:
            prof.disable()

    drv.Driver.run = run
    orig_tick = vd.VirtualExo.tick
    times["device_tick"] = []

    def tick(self):
        t = time.perf_counter()
        orig_tick(self)
        times["device_tick"].append(time.perf_counter() - t)

    vd.VirtualExo.tick = tick
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        a = hwrun.parse_args(["--virtual", "--sim-clock", "--seconds", str(seconds), "--out", out, *run_args])
        summary = hwrun.run(a)
    top = None
    if use_cprofile:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(20)
        top = [ln.strip() for ln in s.getvalue().splitlines() if ln.strip()[:1].isdigit()][:22]
    return {"stages_us": {k: {"calls": len(v), "median": round(1e6 * float(np.median(v)), 1),
                              "p99": round(1e6 * float(np.percentile(v, 99)), 1)} for k, v in times.items() if v},
            "lane": summary.get("lane"), "assist_source": summary.get("assist_source"),
            "cprofile": use_cprofile, "cprofile_top_tottime": top}


def _spawn(tree: Path, seconds: float, run_args: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--seconds", str(seconds),
           "--run-args", " ".join(run_args)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree), check=False)
    if p.returncode != 0:
        raise RuntimeError(f"worker in {tree} failed: {p.stderr.strip().splitlines()[-1:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


@guarded
def main(argv=None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--run-args", default="", help="extra flags for atp_warp.hw.run (one string)")
    p.add_argument("--baseline-tree", default=None, help="an older exported checkout to measure interleaved")
    p.add_argument("--baseline-run-args", default=None, help="flags for the baseline tree (default: --run-args)")
    p.add_argument("--stages", action="store_true", help="per-stage cost in simulated time instead")
    p.add_argument("--cprofile", action="store_true", help="with --stages: also a cProfile top list (inflates)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    run_args = a.run_args.split()
    if a.worker:
        print(json.dumps(worker(a.seconds, run_args)))
        return 0
    from atp_warp.control.torque_ref import single_thread_blas

    head = {"bench": "hw_loop", "cpu": cpu_name(), "cores": os.cpu_count(), "date": time.strftime("%Y-%m-%d"),
            "python": sys.version.split()[0]}
    if a.stages:
        single_thread_blas()
        emit({**head, "mode": "stages (simulated clock)", "seconds": a.seconds, **stages(a.seconds, run_args, a.cprofile)},
             a.out)
        return 0
    runs, base = [], []
    b_args = a.baseline_run_args.split() if a.baseline_run_args is not None else run_args
    for _ in range(a.repeats):
        if a.baseline_tree:
            base.append(_spawn(Path(a.baseline_tree), a.seconds, b_args))
        runs.append(_spawn(REPO, a.seconds, run_args))
    res = {**head, "mode": "wall clock", "runs": runs}
    if base:
        import numpy as np

        res["baseline_runs"] = base

        def med(rs, key, sub=None):
            return float(np.median([r[key][sub] if sub else r[key] for r in rs]))

        res["ratios_after_over_before"] = {
            "achieved_hz": round(med(runs, "achieved_hz") / med(base, "achieved_hz"), 3),
            "work_median": round(med(runs, "work_ms", "median") / med(base, "work_ms", "median"), 3),
            "work_p99": round(med(runs, "work_ms", "p99") / med(base, "work_ms", "p99"), 3),
        }
    emit(res, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
