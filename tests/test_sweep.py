"""Controller/human pair sweeps (issue 7): outputs per CONTRACTS §3, passivity bookkeeping, twins, bad input.

Short runs (≤ 3 s simulated, a handful of pairs) on Warp's CPU device and the elbow-flexion clips.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("warp")

MOTIONS = "synthetic/elbow_flexion"
METRICS = ["torque_rmse_nm", "port_energy_j", "storage_initial_j", "tank_min_j", "tank_depleted_s",
           "passivity_margin_j", "passive", "nan"]
SUMMARY_KEYS = {"pairs", "passive_pairs", "nan_pairs", "wall_s", "pair_steps_per_s", "device"}
TOL_J = 0.05


@pytest.fixture(scope="module")
def tab():
    from atp_warp.sweep.wearer import motion_table

    return motion_table(MOTIONS, 3.3, 5.0)


def _pairs(tab, assigns):
    from atp_warp.sweep.params import build_pair

    return [build_pair(a, tab.names, i) for i, a in enumerate(assigns)]


def _batch(tab, assigns, steps, log=()):
    from atp_warp.sweep.pairs_warp import PairBatch

    return PairBatch(_pairs(tab, assigns), tab, device="cpu", log=log).run(steps)


def _write(tmp_path: Path, text: str, name: str = "sweep.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GRID = f"""
name: tiny
seconds: 0.3
motions: "{MOTIONS}"
base: {{motion.clip: elbow_flexion_00}}
grid:
  controller.alpha_theta: [10.0, 20.0]
  tanks.torque.U: [0.5, 1.0]
"""


def _cli(args, capsys):
    from atp_warp.sweep.cli import main

    rc = main([*args, *([] if "--device" in args else ["--device", "cpu"]), "--no-progress"])
    return rc, capsys.readouterr()


# --- the wearer model --------------------------------------------------------------------------------------

def test_de_leva_scaling_is_uniform_in_mass_and_height():
    """A wearer of mass M and height H is the reference arm scaled: M_w = s_m s_l² M_ref, g_w = s_m s_l g_ref
    (what lets one reference model serve every pair); masses are de Leva's fractions of body mass."""
    from atp_warp.sim.exo import dynamics as ed
    from atp_warp.sweep.wearer import reference_arm, segment_parameters

    seg = segment_parameters(80.0, 1.8)
    assert sum(s["mass"] for s in seg.values()) == pytest.approx(80.0 * (0.0271 + 0.0162 + 0.0061))
    assert seg["upper_arm"]["length"] == pytest.approx(1.8 * 0.2817 / 1.741)
    zero = (0.0,) * 5
    a, b = reference_arm(70.0, 1.75, zero), reference_arm(85.0, 1.9, zero)
    sm, sl = 85.0 / 70.0, 1.9 / 1.75
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-1, 1, 5)
        qd = rng.uniform(-2, 2, 5)
        assert np.allclose(ed.mass_matrix(b, q), sm * sl**2 * ed.mass_matrix(a, q), rtol=1e-10, atol=1e-14)
        assert np.allclose(ed.gravity(b, q), sm * sl * ed.gravity(a, q), rtol=1e-10, atol=1e-12)
        cq_a = ed.bias(a, q, qd) - ed.gravity(a, q)
        assert np.allclose(ed.bias(b, q, qd) - ed.gravity(b, q), sm * sl**2 * cq_a, rtol=1e-9, atol=1e-12)


def test_intention_tables_skip_the_exo_gimbal_lock(tab):
    """Every table window keeps the mapped rates below motion.max_speed_rad_s (no J1/J3 flips)."""
    assert len(tab.names) >= 3 and np.all(np.isfinite(tab.q))
    assert np.abs(tab.qd[:, :4]).max() <= 5.0 and np.all(tab.q[:, 4] == 0.0)


# --- passivity bookkeeping -----------------------------------------------------------------------------------

def test_paper_gains_pair_is_passive_and_port_energy_matches_the_trace(tab):
    """The `exo` gain set with the configured tanks on a default wearer: margin ≥ −tol; the reported port energy
    is Σ τ_eᵀ(q_{k+1} − q_k) recomputed from the logged trace, the margin its running value at the end."""
    from atp_warp.sweep.pairs_warp import TRACE_FIELDS as F

    r = _batch(tab, [{"motion.clip": "elbow_flexion_00"}], 1500, log=[0])
    assert r.flags[0] == 0 and not r.nonfinite[0]
    assert r.passivity_margin_j[0] >= -TOL_J
    tr = r.traces[0].astype(np.float64)
    te, q = tr[:, 5:10], tr[:, [F.index(f"q{j}") for j in range(1, 6)]]
    W = np.sum(te[:-1] * np.diff(q, axis=0))
    assert r.port_energy_j[0] == pytest.approx(W, abs=2e-3)
    assert r.passivity_margin_j[0] == pytest.approx(tr[-1, F.index("margin")], abs=1e-4)
    assert r.tank_min_j[0] == pytest.approx(tr[:, [F.index("H_f"), F.index("H_o")]].min(), abs=1e-6)
    assert r.storage_initial_j[0] == pytest.approx(0.0, abs=1e-3)  # starts at equilibrium on the intention


def test_tanks_disabled_under_energy_releasing_fight_fails_the_margin(tab):
    """A wearer who shakes the arm while the assistance lags the motion by 50 ms: the inertial assistance turns
    into negative damping and the robot pumps energy into the wearer. Without tanks the margin is far below
    −tol; with tanks the torque tank pays for it until it is depleted and the pair stays passive."""
    base = {"motion.clip": "elbow_flexion_00", "disturbance.fight.time_s": 0.5, "assist.latency_s": 0.05}
    r = _batch(tab, [{**base, "tanks.enabled": True}, {**base, "tanks.enabled": False}], 3000)
    assert np.all(r.flags == 0) and not np.any(r.nonfinite)
    assert r.passivity_margin_j[0] >= -TOL_J
    assert r.passivity_margin_j[1] < -0.5, r.passivity_margin_j
    assert r.tank_depleted_s[0] > 0.05 and r.tank_depleted_s[1] == 0.0


# --- twins --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("refiner", [False, True])
def test_batched_equals_single(tab, refiner):
    """The Warp batch (float32) and the numpy single instance (float64, proxsuite refiner) on the same pair."""
    from atp_warp.sweep.pairs_warp import TRACE_FIELDS as F
    from atp_warp.sweep.single import run_single

    a = {"motion.clip": "elbow_flexion_00", "refiner.enabled": refiner, "assist.ramp_s": 0.2}
    steps = 600
    pr = _pairs(tab, [a])[0]
    b = _batch(tab, [a, a], steps, log=[0])
    s = run_single(pr, tab, steps, trace=True)
    assert b.steps == s.steps == steps
    assert b.torque_rmse_nm[0] == pytest.approx(b.torque_rmse_nm[1], abs=0)  # pairs are independent
    assert b.torque_rmse_nm[0] == pytest.approx(s.torque_rmse_nm[0], rel=0.05)
    for k in ("port_energy_j", "passivity_margin_j", "tank_min_j", "storage_initial_j"):
        assert getattr(b, k)[0] == pytest.approx(getattr(s, k)[0], rel=0.05, abs=5e-3), k
    tb, ts = b.traces[0], s.traces[0]
    assert np.allclose(tb[:, :5], ts[:, :5], atol=1e-4)  # τ_d: the same refiner answers / assistance
    qi = [F.index(f"q{j}") for j in range(1, 5)]
    assert np.abs(tb[:, qi] - ts[:, qi]).max() < 2e-3


# --- the CLI --------------------------------------------------------------------------------------------------

def test_cli_outputs_follow_contracts_and_list_rejected_pairs(tmp_path, capsys):
    cfg = _write(tmp_path, GRID)
    out = tmp_path / "out"
    rc, cap = _cli(["--config", str(cfg), "--out", str(out)], capsys)
    assert rc == 0, cap.err
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["pair", "controller.alpha_theta", "tanks.torque.U", *METRICS]
    assert [r[0] for r in rows[1:]] == ["2", "3"]  # alpha_theta = 10 (pairs 0, 1) breaks equ:con1
    assert all(r[-2] in ("true", "false") and r[-1] in ("true", "false") for r in rows[1:])
    s = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s) and s["pairs"] == 2 and s["complete"] is True and s["device"] == "cpu"
    assert s["passive_pairs"] == sum(r[-2] == "true" for r in rows[1:]) and s["nan_pairs"] == 0
    assert s["rejected_pairs"] == 2 and [r["pair"] for r in s["rejected"]] == [0, 1]
    assert any("equ:con1" in v for v in s["rejected"][0]["violated"])
    assert cap.err.count("rejected pair") == 2 and "equ:con1" in cap.err
    assert s["pair_steps_per_s"] > 0 and s["wall_s"] > 0
    for name in s["plots"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(s["plots"]) == {"plot_controller.alpha_theta.png", "plot_tanks.torque.U.png"}


def test_chunking_gives_the_same_rows(tmp_path, capsys):
    cfg = _write(tmp_path, GRID.replace("[10.0, 20.0]", "[20.0, 40.0]"))
    rc1, _ = _cli(["--config", str(cfg), "--out", str(tmp_path / "one")], capsys)
    rc2, _ = _cli(["--config", str(cfg), "--out", str(tmp_path / "two"), "--chunk", "3"], capsys)
    assert rc1 == rc2 == 0
    assert json.loads((tmp_path / "two" / "summary.json").read_text())["chunks"] == 2
    assert (tmp_path / "one" / "results.csv").read_text() == (tmp_path / "two" / "results.csv").read_text()


def test_random_sampling_is_seeded_and_limit_keeps_the_first_pairs(tmp_path):
    from atp_warp.sweep.plan import assignments, load_sweep

    cfg = _write(tmp_path, f"""
motions: "{MOTIONS}"
random:
  n: 50
  params:
    wearer.body_mass_kg: {{uniform: [50, 100]}}
    cuff.stiffness_nm_rad[3]: {{loguniform: [40, 160]}}
    wearer.delay_s: {{choice: [0.02, 0.05]}}
    motion.clip: {{integer: [0, 2]}}
""")
    c = load_sweep(cfg)
    a, b = assignments(c), assignments(c, limit=7)
    assert len(a) == 50 and a[:7] == b and a == assignments(load_sweep(cfg))
    assert a != assignments(load_sweep(cfg, seed=1))
    assert all(50 <= x["wearer.body_mass_kg"] <= 100 and 40 <= x["cuff.stiffness_nm_rad[3]"] <= 160 for x in a)


def test_failed_chunk_keeps_finished_rows(tmp_path, capsys, monkeypatch):
    from atp_warp.sweep import pairs_warp

    calls = {"n": 0}
    orig = pairs_warp.PairBatch.run

    def flaky(self, steps, progress=None):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("device lost")
        return orig(self, steps, progress)

    monkeypatch.setattr(pairs_warp.PairBatch, "run", flaky)
    cfg = _write(tmp_path, GRID.replace("[10.0, 20.0]", "[20.0, 40.0]"))
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="device lost"):
        _cli(["--config", str(cfg), "--out", str(out), "--chunk", "2"], capsys)
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["stopped"] == "error" and "device lost" in s["error"]
    assert s["chunks_done"] == 1 and s["chunks"] == 2 and s["pairs"] == 2
    assert len((out / "results.csv").read_text().splitlines()) == 3


def test_rrd_logs_chosen_pairs(tmp_path, capsys):
    cfg = _write(tmp_path, GRID.replace("[10.0, 20.0]", "[20.0]"))
    rc, cap = _cli(["--config", str(cfg), "--out", str(tmp_path / "o"), "--rrd", str(tmp_path / "rrd"),
                    "--rrd-pairs", "1"], capsys)
    assert rc == 0, cap.err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert [r["pair"] for r in s["rrd"]] == [1] and "torque/J4/tau_d" in s["rrd"][0]["entities"]
    data = (tmp_path / "rrd" / "pair_1.rrd").read_bytes()
    assert len(data) > 10_000 and not list((tmp_path / "rrd").glob(".*tmp"))


@pytest.mark.parametrize("text, msg", [
    ("grid: {wearer.shoe_size: [1, 2]}", "unknown parameter 'wearer.shoe_size'"),
    ("grid: {}", "grid is empty"),
    ("grid: {tanks.torque.U: []}", "grid.tanks.torque.U is empty"),
    ("grid: {tanks.torque.U: [1.0]\n  x", "not valid YAML"),
    ("grid: {wearer.height_m: [1.7, 5.0]}", "wearer.height_m must be <= 2.3"),
    ("grid: {tanks.torque.U: [0.01]}", "tanks.torque"),
    ("grid: {\"controller.K_v[7]\": [1.0]}", "index [7] out of range"),
    ("grid: {assist.reference_mass_kg: [60]}", "model constant"),
    ("random: {n: 5, params: {wearer.delay_s: {gauss: [0, 1]}}}", "expected one of"),
    ("grid: {tanks.torque.U: [1.0]}\nrandom: {n: 3}", "exactly one of"),
    ("grids: {tanks.torque.U: [1.0]}", "unknown key"),
    ("grid: {controller.set: [paper_single_joint]}", "another plant"),
    ("grid: {motion.clip: [no_such_clip]}", "not a clip"),
])
def test_bad_config_exit_2_one_line_nothing_written(tmp_path, capsys, text, msg):
    cfg = _write(tmp_path, f'motions: "{MOTIONS}"\nseconds: 0.2\n' + text)
    out = tmp_path / "out"
    rc, cap = _cli(["--config", str(cfg), "--out", str(out)], capsys)
    assert rc == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and msg in lines[0], cap.err
    assert not out.exists()


@pytest.mark.parametrize("flags, msg", [
    (["--limit", "0"], "--limit"), (["--rrd", "x", "--rrd-pairs", "a"], "--rrd-pairs"),
    (["--rrd", "x", "--rrd-pairs", "9"], "no pair 9"), (["--bogus"], "unrecognized"),
    (["--device", "cuda:3"], "--device"), (["--seconds", "-1"], "seconds"),
])
def test_bad_flags_exit_2(tmp_path, capsys, flags, msg):
    cfg = _write(tmp_path, GRID)
    rc, cap = _cli(["--config", str(cfg), "--out", str(tmp_path / "out"), *flags], capsys)
    assert rc == 2 and len(cap.err.strip().splitlines()) == 1 and msg in cap.err, cap.err
    assert not (tmp_path / "out").exists()


def test_script_help_and_exit_code(tmp_path):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    h = subprocess.run([sys.executable, str(root / "sweep.py"), "--help"], capture_output=True, text=True, timeout=120)
    assert h.returncode == 0 and "--config" in h.stdout and "--rrd-pairs" in h.stdout
    bad = _write(tmp_path, "grid: {nope: [1]}")
    r = subprocess.run([sys.executable, str(root / "sweep.py"), "--config", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "nope" in r.stderr


def test_struct_array_equals_warp_struct_instances(tab):
    """The host-side conversion of pair and controller parameters (one numpy structured array) gives the same
    device bytes as a list of Warp struct instances filled field by field (the old path), for pairs with
    different gains, tanks and wearers; a row with a missing or extra field is refused."""
    from atp_warp.control.passivity.controller_warp import PassivityParamsWarp, params_row
    from atp_warp.structs import struct_array, struct_instances
    from atp_warp.sweep.pairs_warp import PairParamsWarp, pair_row

    assigns = [{}, {"controller.K_p": 40.0, "tanks.enabled": False, "wearer.delay_s": 0.05},
               {"wearer.body_mass_kg": 95.0, "tanks.torque.U": 3.0, "controller.k_g": 0.0}]
    pairs = _pairs(tab, assigns)
    for struct, rows in ((PassivityParamsWarp, [params_row(p.gains, p.tanks) for p in pairs]),
                         (PairParamsWarp, [pair_row(p, tab, 1e-3) for p in pairs])):
        ref = struct_instances(struct, rows, "cpu").numpy()
        got = struct_array(struct, rows, "cpu").numpy()
        assert ref.tobytes() == got.tobytes(), struct.key
        assert len({got[i].tobytes() for i in range(3)}) == 3  # the pairs differ
        with pytest.raises(ValueError, match="wrong for"):
            struct_array(struct, [{**rows[0], "extra": 1}], "cpu")
        vec = next(k for k, v in rows[0].items() if np.ndim(v) == 1)
        whole = next(k for k, v in rows[0].items() if isinstance(v, int))
        with pytest.raises(ValueError, match="takes shape"):  # a scalar for a vector field is refused
            struct_array(struct, [{**rows[0], vec: 1.0}], "cpu")
        with pytest.raises(ValueError, match="integer field"):
            struct_array(struct, [{**rows[0], whole: 1.9}], "cpu")
    # the values land in the right fields (pair 1: K_p 40 on the active joints, tanks off, 50-ms delay)
    ctrl = struct_array(PassivityParamsWarp, [params_row(p.gains, p.tanks) for p in pairs], "cpu").numpy()
    wear = struct_array(PairParamsWarp, [pair_row(p, tab, 1e-3) for p in pairs], "cpu").numpy()
    act = pairs[1].gains.active > 0
    assert np.all(ctrl["K_p"][1][act] == 40.0) and ctrl["tanks"].tolist() == [1, 0, 1]
    assert wear["delay"][1] == 50 and wear["tanks_on"].tolist() == [1, 0, 1]
    assert ctrl["U_f"][2] == 3.0 and ctrl["k_g"][2] == 0.0
