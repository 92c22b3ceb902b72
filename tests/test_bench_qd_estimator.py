"""bench/qd_estimator.py: its rows against a direct TorqueReference run, the noise cut the regression formula
predicts on a still pose, the codec's quantum from configs/hw.yaml, and bad flags exit 2."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import qd_estimator  # noqa: E402

from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.tasks.motions import resolve_motions
from atp_warp.tasks.policy_io import load_policy


def test_rows_are_torque_reference_runs_and_the_window_cuts_noise(tmp_path, capsys):
    out = tmp_path / "qd.json"
    assert qd_estimator.main(["--motions", "synthetic/static_hold_01", "--seconds", "1", "--noise", "0", "1e-3",
                              "--windows", "0", "0.04", "--seeds", "1", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["imu_quantum_rad"] == 1e-4 and [(r["noise_rad"], r["qd_window_s"]) for r in d["rows"]] == [
        (0.0, 0.0), (0.0, 0.04), (1e-3, 0.0), (1e-3, 0.04)]
    # the σ = 1e-3, window 0.04 row by hand: the same noise draw through TorqueReference.update
    clip = resolve_motions("synthetic/static_hold_01", fps=200.0)[0]
    n = 201
    rng = np.random.default_rng([0, 0])
    q_imu = np.round((clip.qpos[:n] + 1e-3 * rng.standard_normal((n, 4))) / 1e-4) * 1e-4
    policy = NumpyPolicy(load_policy())
    ideal, noisy = TorqueReference(policy, qd_window=0.0), TorqueReference(policy, qd_window=0.04)
    for tr, q in ((ideal, clip.qpos[:n]), (noisy, q_imu)):
        tr.reset(q[0], clip.qvel[0], 0.0)
    err, qd = [], []
    for k in range(1, n):
        err.append(noisy.update(q_imu[k], k / 200.0) - ideal.update(clip.qpos[k], k / 200.0))
        qd.append(noisy.qd_h - clip.qvel[k])
    row = d["rows"][3]
    np.testing.assert_allclose(row["tau_err_nm"], np.sqrt((np.array([np.zeros(4)] + err) ** 2).mean(0)), rtol=1e-9)
    np.testing.assert_allclose(row["qd_err_rad_s"], np.sqrt((np.array(qd) ** 2).mean(0)), rtol=1e-9)
    # on a (nearly) still pose the noise cut is the regression's: σ√2/dt against σ/(dt √60), a factor √120
    cut = np.array(d["rows"][2]["qd_err_rad_s"]) / np.array(row["qd_err_rad_s"])
    assert np.all(cut > 0.6 * math.sqrt(120.0)), cut
    assert max(d["rows"][0]["tau_err_nm"]) < max(d["rows"][2]["tau_err_nm"])


@pytest.mark.parametrize("flags", [["--noise=-1e-3"], ["--windows=-0.1"], ["--windows", "0.5"], ["--seconds", "0"], ["--seconds", "nan"],
                                   ["--seconds", "0.001"], ["--imu-rate", "inf"], ["--seeds", "0"],
                                   ["--motions", "no/such_clip"]])
def test_bad_flags_exit_2(flags, tmp_path, capsys):
    out = tmp_path / "qd.json"
    assert qd_estimator.main(flags + ["--out", str(out)]) == 2
    assert not out.exists() and capsys.readouterr().err.strip().startswith("error:")
