"""The observer tank's lagged scale must not overdraw the tank (docs/passivity.md, item 3).

Pair 0 of configs/sweeps/paper_tanks.yaml (5-DoF `exo` gains, fighting wearer, observer tank L = 5 mJ) drains
the observer tank at ~20 W, faster than the 50 ms lag of λ_o. Before the fix the lagged λ_o kept paying through
L down to H_o ≤ 0, then was set to 0 in one sample: the storage H̄ jumped by 1.74 J (margin step −1.74 J at
sample 1972) and H_o reached −4.8 mJ. With the applied λ_o clamped from above by λ_o* the tank stays ≥ L and no
sample moves the margin by more than 0.06 J.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("warp")

STEPS = 2100


def test_observer_tank_never_overdrawn_and_storage_never_jumps():
    from atp_warp.config import load_config
    from atp_warp.sweep.pairs_warp import TRACE_FIELDS, PairBatch
    from atp_warp.sweep.plan import load_sweep, make_plan
    from atp_warp.sweep.wearer import motion_table

    cfg = load_sweep("configs/sweeps/paper_tanks.yaml")
    speed = load_config("wearer").get("motion", {}).get("max_speed_rad_s", 5.0)
    tab = motion_table(cfg.motions, cfg.seconds + 0.2, float(speed))
    pid, _, pair = make_plan(cfg, tab.names).pairs[0]
    assert pid == 0 and pair.tanks.observer.L == 0.005
    tr = PairBatch([pair], tab, device="cpu", log=[0]).run(STEPS).traces[0]
    F = {k: i for i, k in enumerate(TRACE_FIELDS)}
    H_o, lam_o, margin = tr[:, F["H_o"]], tr[:, F["lam_o"]], tr[:, F["margin"]]
    assert np.all(np.isfinite(tr))
    assert lam_o.min() < 0.5  # the observer tank is driven into its transition band (the scenario is active)
    assert H_o.min() >= pair.tanks.observer.L - 1e-4, H_o.min()  # before the fix: −4.8 mJ
    assert np.diff(margin).min() > -0.1, np.diff(margin).min()  # before the fix: −1.74 J in one sample
