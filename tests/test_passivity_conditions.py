"""Gain conditions equ:con1–equ:con3, k_g > ζ and our P_r > 0: the paper's single-joint set passes (margins by
hand), sets built to break each one fail naming it; the study CLI exits 2 before simulating. The tank conditions
(observer_lag, observer_reserve) likewise, at load time (the hardware start-up) and in the sweep plan."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from atp_warp.config import BadInput
from atp_warp.control.passivity import conditions
from atp_warp.control.passivity.gains import load_gains, load_tanks


def test_paper_single_joint_set_passes_with_hand_margins():
    g = load_gains("paper_single_joint")
    # the paper's numbers: K_p=0.5, K_d=0.05, K_v=5, K_s=2, K_θ=1, α_θ=5, K_e=4, β_e=30, K=2
    assert (g.K_p[3], g.K_d[3], g.K_v[3], g.K_s[1], g.K_theta[1], g.alpha_theta, g.K_e[1], g.beta_e, g.K[1]) == \
        (0.5, 0.05, 5.0, 2.0, 1.0, 5.0, 4.0, 30.0, 2.0)
    c = {x.name: x for x in conditions.require(g)}
    a = 25 * 5 * 2 + 5 * 5 * 1  # α²K̄_vK_s + αK̄_vK_θ = 275
    assert c["equ:con1"].lhs == a and c["equ:con1"].rhs == 1.0  # ¼K² = 1
    assert c["equ:con2"].lhs == 60.0 and c["equ:con2"].rhs == 1.0  # β_eK_s = 60, ¼K_e = 1
    assert c["equ:con3"].lhs == pytest.approx(4 * 59 * 274) and c["equ:con3"].rhs == pytest.approx(0.25 * 2 * 55 * 4)
    assert c["k_g>zeta"].margin == pytest.approx(0.03)
    # P_r (ours) by hand: [[5, −1, 0], [−1, 55, 5.5], [0, 5.5, 4.25]]
    Pr = conditions.p_realized(g)
    np.testing.assert_allclose(Pr, [[5, -1, 0], [-1, 55, 5.5], [0, 5.5, 4 + 0.05 * 5]])
    assert c["P_r>0"].lhs == pytest.approx(np.linalg.eigvalsh(Pr).min()) and c["P_r>0"].ok
    # the paper's P (equ:Hdot) is positive definite for this set, as the paper states
    assert np.linalg.eigvalsh(conditions.p_matrix(g)).min() > 0


def test_exo_set_passes():
    conditions.require(load_gains("exo"))


@pytest.mark.parametrize("over, name, others_ok", [
    ({"K_v": 0.001}, "equ:con1", False),  # a = 0.055 < 1 (equ:con3 falls with it)
    ({"K_e": 300.0}, "equ:con2", False),  # ¼K_e = 75 > β_eK_s = 60
    ({"K": 30.0}, "equ:con3", True),  # con1: 275 > 225, con2 intact, con3: 11800 < 24750
    ({"k_g": 0.01}, "k_g>zeta", True),
    ({"K_theta": 200.0}, "P_r>0", True),  # (α_θK_s + K_θ)²/4 outgrows (α_θ²K_s + α_θK_θ)(2K_s + Bα_θ)
])
def test_each_condition_can_fail_and_is_named(over, name, others_ok):
    g = load_gains("paper_single_joint").replace(**over)
    conds = {c.name: c for c in conditions.evaluate(g)}
    assert not conds[name].ok
    if others_ok:
        assert all(c.ok for n, c in conds.items() if n != name), {n: c.margin for n, c in conds.items()}
    with pytest.raises(BadInput) as e:
        conditions.require(g)
    msg = str(e.value)
    assert name in msg and "margin" in msg and f"{conds[name].margin:.6g}" in msg and "\n" not in msg


def test_con3_margin_hand_value():
    g = load_gains("paper_single_joint").replace(K=30.0)
    c = {x.name: x for x in conditions.evaluate(g)}["equ:con3"]
    assert c.lhs == pytest.approx(4 * 59 * (275 - 225)) and c.rhs == pytest.approx(0.25 * 2 * 55 * 900)
    assert c.margin == pytest.approx(11800 - 24750)


def _cli(*args, tmp_path):
    return subprocess.run([sys.executable, "-m", "atp_warp.control.passivity.sea1d", "--out", str(tmp_path / "o"),
                           *args], capture_output=True, text=True, timeout=120)


def test_cli_violating_gains_exit_2_before_any_output(tmp_path):
    p = _cli("--gain", "K_v=0.001", tmp_path=tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "equ:con1" in lines[0] and "margin" in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [["--bogus"], ["--gain", "nope=1"], ["--gain", "K_v=abc"], ["--duration", "-1"],
                                  ["--scenario", "nope"], ["--config", "no_such_config"]])
def test_cli_bad_flags_exit_2(tmp_path, args):
    p = _cli(*args, tmp_path=tmp_path)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip()


# --- tank conditions ------------------------------------------------------------------------------------------

def test_configured_tanks_pass_with_hand_margins():
    t = load_tanks()  # the start-up check runs inside load_tanks
    c = {x.name: x for x in conditions.evaluate_tanks(t, 1e-3)}
    assert c["observer_lag"].margin == pytest.approx(0.05 - 1e-3)
    assert c["observer_reserve"].lhs == 1.5 and c["observer_reserve"].rhs == pytest.approx(20.0 * 0.05)  # 1 J


@pytest.mark.parametrize("over, name, margin", [
    ({"L": 0.005, "U": 1.0, "H0": 0.5}, "observer_reserve", 0.005 - 1.0),  # the former default: 5 mJ vs 1 J
    ({"tau_s": 0.001}, "observer_lag", 0.0),  # τ_o ≤ dt: the paper's instantaneous λ_o*, nothing compensated
    ({"P_max_w": 40.0}, "observer_reserve", 1.5 - 2.0),
])
def test_tank_conditions_fail_naming_the_condition_and_margin(over, name, margin):
    with pytest.raises(BadInput) as e:
        load_tanks(observer=over)
    msg = str(e.value)
    assert name in msg and f"margin {margin:.6g}" in msg and "\n" not in msg
    t = load_tanks(observer=over, check=False)
    assert [c.name for c in conditions.evaluate_tanks(t, 1e-3) if not c.ok] == [name]
    assert conditions.evaluate_tanks(dataclasses.replace(t, enabled=False), 1e-3)[1].ok  # ablation: no tanks


def test_sweep_plan_rejects_pairs_breaking_a_tank_condition():
    from atp_warp.sweep.plan import load_sweep, make_plan

    cfg = load_sweep("configs/sweeps/paper_tanks.yaml")
    plan = make_plan(cfg, ["elbow_flexion_00", "reach_02", "lateral_raise_02"], limit=12)
    rej = {r["pair"]: r for r in plan.rejected}
    assert sorted(rej) == [0, 1, 2, 6, 7, 8]  # observer L = 0.1 J (the grid's fastest but one)
    assert all(r["violated"] == ["observer_reserve (margin -0.9)"] for r in rej.values())
    assert [p[0] for p in plan.pairs] == [3, 4, 5, 9, 10, 11]


def test_cli_violating_tanks_exit_2_before_any_output(tmp_path):
    text = open("configs/sea1d.yaml").read()
    assert "observer: {U: 1.0, L: 0.02, P_max_w: 0.3, order: 1}" in text
    (tmp_path / "bad.yaml").write_text(text.replace("P_max_w: 0.3,", "P_max_w: 3.0,"))
    p = _cli("--config", str(tmp_path / "bad"), tmp_path=tmp_path)  # load_config: an absolute name is a path
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "observer_reserve" in lines[0] and "margin -0.13" in lines[0], lines
    assert not (tmp_path / "o").exists()
