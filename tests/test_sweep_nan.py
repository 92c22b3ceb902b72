"""The formerly-NaN pairs of the population sweep (docs/sweep.md): pair 302 of configs/sweeps/population.yaml
(a 52 kg wearer with 2x cuff damping on circles_03, whose start pose is 0.034 rad from the exo's gimbal lock
J2 = π/2). The direct-drive loop (equ:u_direct realised with the last applied command in the joint observer:
u_k = u_{k−1} − K_p τ̃ − K_d τ̃̇ + …, an integrator with gains K_p/dt and K_d/dt, docs/passivity.md) goes unstable
through the stiff, damped cuff within ~20 samples; the controller kept sending finite commands of 10³ N m until
the simulated plant overflowed to NaN. Now a command beyond ``u_abort_nm`` (10x the direct drives' limit) is
treated as a diverging loop: safe torque off (u = 0) and flag 4, and the state stays finite."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("warp")

STEPS = 300


@pytest.fixture(scope="module")
def pair_and_table():
    from atp_warp.config import load_config
    from atp_warp.sweep.params import build_pair
    from atp_warp.sweep.plan import assignments, load_sweep
    from atp_warp.sweep.wearer import motion_table

    cfg = load_sweep("configs/sweeps/population.yaml")
    speed = load_config("wearer").get("motion", {}).get("max_speed_rad_s", 5.0)
    tab = motion_table(cfg.motions, cfg.seconds + 0.2, float(speed))
    a = {**assignments(cfg, 303)[302], "motion.clip": "circles_03"}  # the clip it had (pair i takes clip
    pair = build_pair({**cfg.base, **a}, tab.names, 302)  # i mod the train clips; the library grew since)
    assert tab.names[pair.wearer.clip] == "circles_03" and pair.wearer.body_mass_kg < 53
    return pair, tab


def test_formerly_nan_pair_stays_finite_with_the_divergence_guard(pair_and_table):
    from atp_warp.sweep.pairs_warp import PairBatch
    from atp_warp.sweep.single import run_single

    pair, tab = pair_and_table
    unguarded = dataclasses.replace(pair, gains=pair.gains.replace(u_abort_nm=1e30))
    r = PairBatch([pair, unguarded], tab, device="cpu").run(STEPS)
    assert not r.nonfinite[0] and np.isfinite(r.passivity_margin_j[0]) and np.isfinite(r.torque_rmse_nm[0])
    assert r.flags[0] & 4  # the guard fired: safe torque off
    assert r.nonfinite[1]  # without it the same pair overflows (what the sweep counted as NaN)
    s = run_single(pair, tab, STEPS)  # the hardware (numpy) path alike
    assert not s.nonfinite[0] and s.flags[0] & 4 and np.isfinite(s.passivity_margin_j[0])


def test_guard_does_not_fire_on_an_ordinary_pair(pair_and_table):
    from atp_warp.sweep.pairs_warp import PairBatch

    pair, tab = pair_and_table
    calm = dataclasses.replace(pair, wearer=dataclasses.replace(pair.wearer, cuff_d=pair.wearer.cuff_d / 4))
    r = PairBatch([calm], tab, device="cpu").run(STEPS)
    assert r.flags[0] == 0 and not r.nonfinite[0]
