"""The observer tank's scale λ_o is part of the storage: a formerly failing sweep pair (docs/passivity.md, item 3).

equ:wholeH holds ½q̃̇̄ᵀMq̃̇̄ with q̃̇̄ = q̇ − λ_o q̂̇; equ:Hdot_final omits the term −λ̇_o q̂̇ᵀMq̃̇̄, which only a control
law using d/dt(λ_o q̂̇) cancels. Pair 80 of the former paper_tanks grid (U_f = 5 J, L_f = 5 mJ, U_o = 1 J,
L_o = 5 mJ, both tanks at 0.1 J, lateral_raise_02, fighting wearer) failed the energy balance by −0.24 J: the
applied λ_o was clamped to the paper's λ_o*, which fell 1 → 0.13 within 8 samples as the 50 mJ band drained at
~14 W, and each uncompensated drop moved H̄ by up to 0.86 J in one sample. Now λ_o is a lagged state with its
rate compensated and a reserve below L (tanks.py); the start-up check requires τ_o > dt and L_o > P_max τ_o.
The same pair with a reserve that satisfies the check keeps the balance; the former tank (reserve violated) and
the paper's instantaneous λ_o* (τ_o ≤ dt) do not. The θ_d prefilter runs at 40 Hz here: at the `exo` set's
20 Hz its lag alone (the term q̃̇̄ᵀS₂ᵀK(θ_d − θ̂_d), docs/passivity.md) costs this pair −0.26 J.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("warp")

STEPS = 4000
TOL_J = 0.05
FORMER = {"controller.set": "exo", "assist.latency_s": 0.03, "disturbance.fight.time_s": 1.0,
          "tanks.torque.H0": 0.1, "tanks.torque.U": 5.0, "tanks.torque.L": 0.005, "tanks.observer.H0": 0.1,
          "tanks.observer.U": 1.0, "tanks.observer.L": 0.005, "motion.clip": "lateral_raise_02",
          "controller.theta_d_filter_hz": 40.0, "tanks.observer.order": 1, "tanks.torque.rise_s": 0.0}
VARIANTS = {
    "reserve": {"tanks.observer.L": 1.5, "tanks.observer.U": 5.0, "tanks.observer.H0": 1.6},  # passes the check
    "former": {},  # observer_reserve violated: L_o = 5 mJ < 20 W × 50 ms
    "paper": {"tanks.observer.tau_s": 0.0},  # observer_lag violated: λ_o = λ_o* at once, nothing compensated
    # configs/tanks.yaml's smoothing: 2nd-order λ_o lag, λ_f rises over >= 10 ms
    "smooth": {"tanks.observer.L": 1.5, "tanks.observer.U": 5.0, "tanks.observer.H0": 1.6, "tanks.observer.order": 2,
               "tanks.torque.rise_s": 0.01},
}


@pytest.fixture(scope="module")
def runs():
    from atp_warp.config import load_config
    from atp_warp.sweep.pairs_warp import TRACE_FIELDS, PairBatch
    from atp_warp.sweep.params import build_pair, gain_violations
    from atp_warp.sweep.wearer import motion_table

    speed = load_config("wearer").get("motion", {}).get("max_speed_rad_s", 5.0)
    tab = motion_table("synthetic:train", STEPS * 1e-3 + 0.2, float(speed))
    pairs = {k: build_pair({**FORMER, **v}, tab.names) for k, v in VARIANTS.items()}
    violated = {k: gain_violations(p.gains, p.tanks) for k, p in pairs.items()}
    res = PairBatch(list(pairs.values()), tab, device="cpu", log=[0, 1, 2, 3]).run(STEPS)
    F = {k: i for i, k in enumerate(TRACE_FIELDS)}
    return {k: (res.traces[i], F, res, i) for i, k in enumerate(pairs)}, violated


def test_start_up_check_names_the_broken_tank_condition(runs):
    _, violated = runs
    assert violated == {"reserve": [], "former": ["observer_reserve (margin -0.995)"],
                        "paper": ["observer_lag (margin -0.001)"], "smooth": []}


def test_formerly_failing_pair_keeps_the_energy_balance_with_a_compensated_observer_scale(runs):
    tr, F, res, i = runs[0]["reserve"]
    m = tr[:, F["margin"]]
    assert np.all(np.isfinite(tr)) and res.flags[i] == 0
    assert tr[:, F["lam_o"]].min() < 0.5  # the observer tank's correction acted (the pair is the releasing one)
    assert tr[:, F["H_o"]].min() > 0.5  # it paid from its band and reserve, never ran empty
    assert m[-1] >= -TOL_J, m[-1]  # the sweep's passivity criterion (before the fix: −0.24 J)
    assert np.diff(m).min() > -0.15, np.diff(m).min()  # no storage jump (before: −0.86 J in one sample)


def test_the_tank_parameters_the_check_rejects_do_break_the_balance(runs):
    former, F, _, _ = runs[0]["former"]
    paper = runs[0]["paper"][0]
    assert np.diff(former[:, F["margin"]]).min() < -1.0  # the reserve is too small: λ_o must drop uncompensated
    assert paper[:, F["margin"]][-1] < -1.0  # the paper's instantaneous λ_o*: H̄ grows with no port power
    assert np.diff(paper[:, F["margin"]]).min() < -1.0


def test_smoothed_tank_scales_keep_the_balance(runs):
    """The exo's tank smoothing (2nd-order λ_o lag, rise-limited λ_f) on the same pair: the compensation stays
    exact (λ̇_o continuous, within −1/τ_o) and the balance holds."""
    tr, F, res, i = runs[0]["smooth"]
    m = tr[:, F["margin"]]
    assert np.all(np.isfinite(tr)) and res.flags[i] == 0
    assert tr[:, F["lam_o"]].min() < 0.5 and tr[:, F["H_o"]].min() > 0.5
    assert m[-1] >= -TOL_J, m[-1]
    assert np.diff(m).min() > -0.15, np.diff(m).min()
