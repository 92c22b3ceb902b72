"""bench/score_policy.py: the worst-window score by hand, the ship verdict's rule, and a scored run whose numbers
are play.py's rollout and the recovery bench's, clip by clip."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = str(ROOT / "assets" / "policy" / "policy.pt")
sys.path.insert(0, str(ROOT / "bench"))
import recovery  # noqa: E402
from _common import worst_window  # noqa: E402
import score_policy  # noqa: E402

from atp_warp.config import load_config
from atp_warp.control import scenarios as S
from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.studies.emg import primary_changes
from atp_warp.tasks.motions import resolve_motions
from atp_warp.tasks.playback import track
from atp_warp.tasks.policy_io import load_policy


def test_worst_window_by_hand():
    q_ref = np.zeros((7, 4))
    q_h = np.zeros((7, 4))
    q_h[2:4, 1] = 0.3  # window 1 (steps 2, 3) of coordinate 1: RMSE 0.3; step 6 is past the last whole window
    q_h[6, 3] = 5.0
    assert worst_window(q_h - q_ref, 2) == pytest.approx(0.3)
    # shorter than one window: the whole series, per coordinate: sqrt(25 / 7) on coordinate 3
    assert worst_window(q_h - q_ref, 10) == pytest.approx(np.sqrt(25 / 7))
    # the mean over the coordinates of each window (bench/mean_activation's figure): window 1 gives 0.3 / 4
    assert worst_window(q_h - q_ref, 2, mean_over_coordinates=True) == pytest.approx(0.3 / 4)


ATP_SHIPPED = {"task1": {"BB": -51.0}, "task2": {"TB": -96.2}, "task3": {"DELT": -23.2}, "task4": {"BB": -86.2},
               "task5": {"BB": None, "DELT": 9.8}}  # docs/emg.md's re-run of 2026-12-13 (task 5 BB: n = 1 of 4)


def _row(mean, long_rmse, long_window, peak=20.8, p999=18.1, atp=ATP_SHIPPED, collision=0.94, bias=2.5):
    return {"heldout_mean_rad": mean, "emg_atp": atp, "collision": {"drop_ratio_same_motion": collision},
            "singularity": {"mean_bias_along_conditioning_gradient_same_motion": bias},
            "long": {"rmse_mean_rad": long_rmse, "worst_window_rad": long_window, "peak_tau_h_nm": peak,
                     "p999_tau_h_nm": p999}}


@pytest.mark.parametrize("cand, ship", [(_row(0.09, 0.19, 0.44), True),    # better mean, long clip no worse
                                        (_row(0.10, 0.19, 0.44), False),   # mean only equal
                                        (_row(0.05, 0.25, 0.40), False),   # long clip's RMSE worse
                                        (_row(0.05, 0.15, 1.37), False),   # a lost window (DAgger student C)
                                        (_row(0.09, 0.19, 0.44, 41.6, 27.1), True),   # torques at 2x / just within 1.5x
                                        (_row(0.07, 0.11, 0.37, 49.9, 27.1), False),  # peak 2.4x (student G)
                                        (_row(0.09, 0.19, 0.44, 30.0, 27.4), False)])  # 99.9 % 1.51x
def test_verdict(cand, ship):
    v = score_policy.verdict(cand, _row(0.10, 0.19, 0.44))
    assert v["ship"] is ship and len(v) == 9
    assert v["long_peak_tau_h_within_2x"] is (cand["long"]["peak_tau_h_nm"] <= 41.6)


H_ATP = {"task1": {"BB": 3.3}, "task2": {"TB": None}, "task3": {"DELT": 16.0}, "task4": {"BB": 419.2},
         "task5": {"BB": 46.5, "DELT": 54.3}}  # student H as source *and* wearer (the study before session 16)


@pytest.mark.parametrize("atp, ship", [
    (ATP_SHIPPED, True),
    ({**ATP_SHIPPED, "task5": {"BB": 20.0, "DELT": 30.0}}, True),   # the baseline lowered neither in task 5
    ({**ATP_SHIPPED, "task2": {"TB": None}}, False),              # TB silent without the exo: no drop to show
    ({**ATP_SHIPPED, "task3": {"DELT": 0.0}}, False),             # no change is not a drop
    ({**ATP_SHIPPED, "task3": {"DELT": -1.5}}, False),            # nor is one inside the 2 % of noise
    (H_ATP, False),
    ({k: v for k, v in ATP_SHIPPED.items() if k != "task4"}, None)])  # a task missing: no verdict
def test_verdict_asks_the_emg_study_drops(atp, ship):
    from atp_warp.studies.emg import drops_kept

    assert drops_kept(atp, ATP_SHIPPED) is ship
    v = score_policy.verdict(_row(0.09, 0.19, 0.44, atp=atp), _row(0.10, 0.19, 0.44))
    assert v["emg_atp_drops_kept"] is ship and v["ship"] is (ship is True)


@pytest.mark.parametrize("ratio, ship", [(0.94, True),     # the shipped policy with its anomaly model
                                         (0.989, True),
                                         (0.99, False),    # not below the bound
                                         (0.9998, False),  # student H with a model retrained on its loop
                                         (1.013, False),   # student H with the shipped model
                                         (None, False)])   # not measured (a row from before the check)
def test_verdict_asks_the_collision_guidance(ratio, ship):
    from atp_warp.control.scenarios import GUIDANCE_MAX_RATIO

    assert GUIDANCE_MAX_RATIO == 0.99
    v = score_policy.verdict(_row(0.09, 0.19, 0.44, collision=ratio), _row(0.10, 0.19, 0.44))
    assert v["collision_guidance_lowers_tau_d"] is (None if ratio is None else ship) and v["ship"] is ship


@pytest.mark.parametrize("bias, ship", [(2.5, True), (1.01, True), (1.0, False), (-0.3, False), (None, False)])
def test_verdict_asks_the_singularity_guidance(bias, ship):
    from atp_warp.control.scenarios import SINGULARITY_MIN_BIAS

    assert SINGULARITY_MIN_BIAS == 1.0
    v = score_policy.verdict(_row(0.09, 0.19, 0.44, bias=bias), _row(0.10, 0.19, 0.44))
    assert v["singularity_guidance_biases_away"] is (None if bias is None else ship) and v["ship"] is ship


def test_verdict_needs_the_whole_study():
    from atp_warp.studies.emg import drops_kept

    assert drops_kept(ATP_SHIPPED, {"task1": {"BB": 5.0}}) is None  # a baseline without any drop decides nothing
    # a partial study (score_policy --emg-tasks task1) decides nothing either, even where its one task agrees
    part = {"task1": ATP_SHIPPED["task1"]}
    assert drops_kept(part, part) is True and drops_kept(part, part, ["task1", "task2"]) is None
    v = score_policy.verdict(_row(0.09, 0.19, 0.44, atp=part), _row(0.10, 0.19, 0.44, atp=part))
    assert v["emg_atp_drops_kept"] is None and v["ship"] is False


def test_verdict_of_rows_from_before_a_check_existed_does_not_ship():
    """A row written before the 99.9th percentile or the EMG study's result existed (session 13's JSON) leaves that
    comparison None, and ``ship`` false, instead of raising or skipping it."""
    old = json.loads((ROOT / "bench" / "results" / "score_h200_a13.json").read_text())
    v = score_policy.verdict(_row(0.09, 0.19, 0.44), old["baseline"])
    assert v["long_p999_tau_h_within_1.5x"] is None and v["long_peak_tau_h_within_2x"] is True
    assert v["ship"] is False
    cand = {k: val for k, val in _row(0.09, 0.19, 0.44).items() if k != "emg_atp"}
    v = score_policy.verdict(cand, _row(0.10, 0.19, 0.44))
    assert v["emg_atp_drops_kept"] is None and v["ship"] is False


def test_scored_run_is_play_and_recovery(tmp_path, capsys):
    """Candidate: the shipped policy; baseline: the same network with perturbed weights. Each label's numbers are
    its own policy's play.py rollout and bench/recovery.py's run, and the verdict follows from them."""
    import torch

    jit = torch.jit.load(SHIPPED)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in jit.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    other = str(tmp_path / "perturbed.pt")
    torch.jit.save(jit, other)
    clip = "synthetic/elbow_flexion_00"
    out = tmp_path / "score.json"
    assert score_policy.main(["--policy", SHIPPED, "--baseline", other, "--motions", clip, "--long",
                              "elbow_flexion_00", "--seconds", "5", "--window", "1", "--recovery", "--workers", "2",
                              "--emg-tasks", "task1", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    c = resolve_motions(clip)[0]
    for lab, path in (("candidate", SHIPPED), ("baseline", other)):
        r = res[lab]
        want = track(c, NumpyPolicy(load_policy(path)), seconds=5.0)
        s = want["_series"]
        assert r["heldout_mean_rad"] == pytest.approx(want["rmse_mean_rad"], abs=1e-12)
        assert r["short_mean_rad"] is None  # the one clip is the long one
        assert r["long"]["worst_window_rad"] == pytest.approx(worst_window(s["q_h"] - s["q_ref"], 100))
        assert r["long"]["peak_tau_h_nm"] == pytest.approx(np.abs(s["tau_h"]).max())
        per_step = np.sort(np.abs(s["tau_h"]).max(axis=1))  # the 99.9th percentile by hand (linear interpolation)
        k = 0.999 * (len(per_step) - 1)
        lo = int(np.floor(k))
        want_p999 = per_step[lo] + (k - lo) * (per_step[min(lo + 1, len(per_step) - 1)] - per_step[lo])
        assert r["long"]["p999_tau_h_nm"] == pytest.approx(want_p999)
        assert "emg_support" not in r  # the premise belongs to the study's fixed wearer, not to a candidate
        if lab == "candidate":  # the EMG study's ATP condition on task 1 (~40 s), in a worker process
            assert r["emg_atp"] == primary_changes(path, ["task1"])
            # the anomaly scenarios in worker processes, bit for bit (the refiner's grid makes them reproducible)
            cfg = dict(load_config("pipeline"))
            want_c = S.scenario_collision(cfg, S.COLLISION_SECONDS, policy_path=path)[0]
            assert r["collision"] == {k: want_c[k] for k in score_policy.ANOMALY_KEYS["collision"]}
            assert r["collision"]["drop_ratio_same_motion"] < S.GUIDANCE_MAX_RATIO  # the shipped policy keeps it
            # the singularity scenario too (until session 17 made the grid coarser than the solver's tolerance it was
            # not: 3.39 or 3.80 N m for the shipped policy, docs/emg.md "Reproducibility")
            want_s = S.scenario_singularity(cfg, S.SINGULARITY_SECONDS, policy_path=path)[0]
            assert r["singularity"] == {k: want_s[k] for k in score_policy.ANOMALY_KEYS["singularity"]}
            assert r["singularity"]["mean_bias_along_conditioning_gradient_same_motion"] > S.SINGULARITY_MIN_BIAS
        rec = recovery.run(path, clip, list(score_policy.RECOVERY_OFFSETS), **score_policy.RECOVERY)["by_offset"]
        assert r["recovered"] == {k: v["recovered"] for k, v in rec.items()}
    assert res["emg_wearer_policy"] == "assets/wearer/policy.pt"  # repo-relative: the same on every clone
    import hashlib

    assert res["candidate"]["policy"] == "assets/policy/policy.pt" and res["baseline"]["policy"] == str(Path(other).resolve())
    for lab, path in (("candidate", SHIPPED), ("baseline", other)):
        assert res[lab]["policy_sha256"] == hashlib.sha256(Path(path).read_bytes()).hexdigest()

    assert res["emg_wearer_policy_sha256"] == hashlib.sha256((ROOT / "assets" / "wearer" / "policy.pt").read_bytes()).hexdigest()
    assert res["candidate"]["heldout_mean_rad"] != res["baseline"]["heldout_mean_rad"]  # the perturbation shows
    assert res["verdict"] == score_policy.verdict(res["candidate"], res["baseline"])
    assert f"ship: {res['verdict']['ship']}" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--window", "nan"], ["--seconds", "-1"],
                                  ["--baseline", "no_such_policy.pt"],
                                  ["--motions", "synthetic/elbow_flexion_00"],  # --long not among the clips
                                  ["--emg-tasks", "task9"], ["--emg-tasks", ","]])
def test_bad_input(argv, capsys):
    assert score_policy.main(["--policy", SHIPPED, *argv]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
