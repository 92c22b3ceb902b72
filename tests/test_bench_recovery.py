"""bench/recovery.py: an on-reference trial is exactly play.py's rollout (playback.track), an off-reference trial
starts where its offset puts it (clamped to q_h's range), and the summary numbers match a hand count."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import recovery  # noqa: E402

from atp_warp.config import BadInput
from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.sim import myoarm
from atp_warp.tasks.imitation import TaskConfig
from atp_warp.tasks.motions import resolve_motions
from atp_warp.tasks.playback import track
from atp_warp.tasks.policy_io import load_policy


def test_trials_against_play_and_the_offset():
    cfg = TaskConfig.from_yaml()
    clip = resolve_motions("synthetic/elbow_flexion_00")[0]
    r = clip.resample(1.0 / cfg.control_dt)
    n, j, range_h = 50, myoarm.INDEPENDENT.index("elbow_flexion"), myoarm.info().range_h
    policy = NumpyPolicy(load_policy())
    tr = TorqueReference(policy, cfg)
    on, d0 = recovery.trial(tr, r.qpos, r.qvel, 0, 0.0, j, n, range_h)
    assert d0 == 0.0
    ref = track(clip, policy, seconds=n * cfg.control_dt, task_cfg=cfg)["_series"]
    np.testing.assert_allclose(on, np.abs(ref["q_h"] - ref["q_ref"]), atol=1e-12)
    k0 = 40
    for delta in (0.4, -0.4, 10.0):  # -0.4 and 10 rad: clamped to the elbow's bounds (0 and 2.27 rad)
        off, d_eff = recovery.trial(tr, r.qpos, r.qvel, k0, delta, j, n, range_h)
        start = np.clip(r.qpos[k0, j] + delta, *range_h[j])
        inside = range_h[j, 0] <= r.qpos[k0, j] + delta <= range_h[j, 1]
        assert d_eff == pytest.approx(start - r.qpos[k0, j]) and inside == (abs(d_eff - delta) < 1e-9)
        # after one 10-ms control step the elbow is still within 0.05 rad of where it started
        assert abs(off[0, j] - abs(start - r.qpos[k0 + 1, j])) < 0.05
        assert np.all(off[0, [0, 1, 2]] < 0.05)  # the other coordinates start on the reference


def test_summary_by_hand():
    dt, tail, tol = 0.1, 2, 0.2  # row k of a series: the error after control step k + 1, at (k + 1)·dt
    e_ok = np.zeros((5, 4))
    e_ok[:, 3] = [0.5, 0.3, 0.15, 0.1, 0.05]  # below tol from row 2 on: t = 0.3 s, recovered
    e_late = np.zeros((5, 4))
    e_late[:, 3] = [0.5, 0.1, 0.3, 0.3, 0.1]  # first below at row 1 (0.2 s), but 0.3 in the last 2 rows
    e_never = np.full((5, 4), 0.0)
    e_never[:, 3] = 0.6
    errs = [e_ok, e_late, e_never]
    s = recovery.summarize(errs, -0.5, [-0.5, -0.2, -0.5], 3, tol, tail, dt)
    assert s["trials"] == 3 and s["recovered"] == pytest.approx(1 / 3)
    assert s["t_recover_s_median"] == pytest.approx(0.3)  # median of 0.3, 0.2, inf
    assert s["err_end_rad_median"] == pytest.approx(0.1)  # median of 0.05, 0.1, 0.6
    rmse = [np.sqrt((e**2).mean(0)).mean() for e in errs]
    assert s["rmse_mean_rad"] == pytest.approx(np.mean(rmse))
    assert s["offset_rad_median"] == pytest.approx(-0.5) and s["clamped_share"] == pytest.approx(1 / 3)
    assert s["recovered_clamped"] == 0.0 and s["recovered_unclamped"] == pytest.approx(0.5)  # e_late; e_ok, e_never
    # more than half never recover: no finite median time (and JSON gets null, not Infinity)
    none = recovery.summarize([e_never, e_never, e_ok], 0.0, [0.0] * 3, 3, tol, tail, dt)
    assert none["t_recover_s_median"] is None and none["recovered_clamped"] is None


@pytest.mark.parametrize("kw", [{"joint": "wrist"}, {"starts": 0}, {"horizon": 1.0}, {"tol": 0.0}])
def test_bad_run_arguments(kw):
    args = {"policy": None, "motions": "synthetic/elbow_flexion_00", "offsets": [0.5], "joint": "elbow_flexion",
            "starts": 1, "horizon": 2.0, "tol": 0.2} | kw
    with pytest.raises(BadInput):
        recovery.run(**args)


@pytest.mark.parametrize("offsets", ["0.5,x", "0.5,nan", "inf", "0.5,0.5"])
def test_bad_offsets(offsets, capsys):
    assert recovery.main(["--offsets", offsets, "--motions", "synthetic/elbow_flexion_00"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
