"""The trained anomaly score inside the whole ATP pipeline (issue 6 items 2 and 4): fig:anom_coli, fig:anom_sing.

Both scenarios run the closed loop (policy τ_h, refiner, passivity controller, exo, wearer) with the shipped model
(assets/anomaly/anomaly.pt) and compare the guided refined torque with the unguided refiner replayed along the same
motion (``*_same_motion``): the policy-driven loop is chaotic, so a second closed-loop run differs by several N m
for any perturbation and cannot isolate the guidance (docs/anomaly.md).
"""

import numpy as np
import pytest
import torch

from atp_warp.config import ASSETS, load_config
from atp_warp.control import scenarios as S

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cfg():
    """The pipeline config (Warp is started for every test by conftest.py: the loop's result depends on it)."""
    assert (ASSETS / "anomaly" / "anomaly.pt").is_file()
    return dict(load_config("pipeline"))


OBSTACLE_AT_S = 1.36  # proposed for configs/pipeline.yaml collision.obstacle_at_s (docs/anomaly.md)


def test_collision_guidance_lowers_refined_torque(cfg):
    """Raise, abrupt reversal, the retreating arm hits an obstacle: the trained score rises from ~0 to tens of
    N m and the guided τ_d drops against the unguided one along the same motion; before the reversal the
    guidance does nothing."""
    cfg = {**cfg, "collision": {**cfg["collision"], "obstacle_at_s": OBSTACLE_AT_S}}
    res, runs = S.scenario_collision(cfg, S.COLLISION_SECONDS)
    g = runs[True]
    assert res["scorer"] == "anomaly_model" and res["obstacle"] is not None
    t = g["t"]
    t0 = cfg["collision"]["reversal_at_s"]
    before, win = (t > 0.5) & (t < t0), (t >= t0) & (t <= t0 + cfg["collision"]["window_s"])
    assert g["s"][before].max() < 1.0 and g["s"][win].max() > 10.0
    assert res["mean_tau_d_norm_unguided_same_motion_nm"] > 5.0
    # measured 0.968 on 2026-12-24; 0.962 with the 2^-20 torque grid of session 17 (0.941 with session 16's 2^-30 grid, with or without
    # Warp initialised; 0.987 / 0.965 before any grid, 0.924 before the tank-scale smoothing of docs/passivity.md item 3); without guidance exactly 1
    assert res["drop_ratio_same_motion"] < S.GUIDANCE_MAX_RATIO, res
    d = np.linalg.norm(g["tau_d"] - g["tau_d_unguided_same_motion"], axis=1)
    assert d[before].mean() < 0.1 and d[win].mean() > 2.0
    # per joint: the guided refiner moves the wearer-side τ_d along the scorer's ∂s/∂τ_e (grad_sign −1, τ_e ≈ −τ_d),
    # on every joint where the gradient is not small; the torque into the obstacle (J1) drops (measured 0.71)
    shift, grad = (g["tau_d"] - g["tau_d_unguided_same_motion"])[win, :4].mean(axis=0), np.array(res["mean_grad_s"])
    np.testing.assert_allclose(res["mean_tau_d_shift_nm"], shift, rtol=1e-12)
    big = np.abs(grad) > 0.2 * np.abs(grad).max()
    assert big.sum() >= 2 and (np.sign(shift[big]) == np.sign(grad[big])).all(), (shift, grad)
    j = int(res["obstacle"]["joint"][1:]) - 1
    by_hand = np.abs(g["tau_d"][win, j]).mean() / np.abs(g["tau_d_unguided_same_motion"][win, j]).mean()
    assert res["drop_ratio_obstacle_joint_same_motion"] == pytest.approx(by_hand, rel=1e-12)
    assert res["drop_ratio_obstacle_joint_same_motion"] < res["drop_ratio_same_motion"] < S.GUIDANCE_MAX_RATIO


def test_singularity_guidance_biases_away_from_singularity(cfg):
    """Arm lowered towards J1 = J2 = 0: the pose term raises the score inside the singular region only, and the
    guided τ_d gets a bias along the conditioning gradient (towards a better-conditioned pose)."""
    res, _ = S.scenario_singularity(cfg, S.SINGULARITY_SECONDS)
    assert res["time_in_region_s"] > 0.5
    assert res["mean_s_in_region"] > 2.0 and res["mean_s_outside"] < 0.3
    assert res["mean_bias_along_conditioning_gradient_same_motion"] > S.SINGULARITY_MIN_BIAS, res
