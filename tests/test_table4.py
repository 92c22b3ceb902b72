"""The paper's Table IV CLI (``python -m atp_warp.tasks.table4``) end to end at a tiny CPU scale: a joint policy
and one policy per family, each evaluated on the family's clips; table4.json / table4.txt and bad input."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from atp_warp.tasks import table4
from atp_warp.tasks.imitation import OBS_DIM

POLICY = Path(__file__).resolve().parents[1] / "assets" / "policy" / "policy.pt"


ARGS = ["--families", "elbow_flexion", "static_hold", "--iterations", "1", "--num-envs", "2", "--eval-seconds",
        "0.3", "--set", "num_steps_per_env=8", "--set", "algorithm.num_learning_epochs=1"]


def test_table4_trains_joint_and_separate_policies_and_writes_the_table(tmp_path, capsys):
    out = tmp_path / "t4"
    assert table4.main([*ARGS, "--out", str(out)]) == 0
    res = json.loads((out / "table4.json").read_text())
    assert list(res["families"]) == ["elbow_flexion", "static_hold"] and res["iterations"] == 1
    for f, row in res["families"].items():
        for key in ("joint_mean", "joint_std", "separate_mean", "separate_std"):
            assert len(row[key]) == 4 and all(math.isfinite(v) and v >= 0 for v in row[key]), (f, key)
        assert row["ratio"] == pytest.approx(sum(row["joint_mean"]) / sum(row["separate_mean"]), rel=1e-9)
        assert row["minutes"] > 0
    assert {p.name for p in out.iterdir()} >= {"joint", "sep_elbow_flexion", "sep_static_hold", "table4.txt"}
    printed = capsys.readouterr().out
    assert "Jointly trained policy" in printed and "elbow_flexion" in printed
    assert printed.rstrip("\n").endswith((out / "table4.txt").read_text().rstrip("\n"))  # the printed table
    assert res["policies"]["joint"]["samples"] == 1 * 8 * 2 and res["ppo_overrides"]["num_steps_per_env"] == 8

    # a second run with the same settings keeps every policy and row; a changed setting retrains
    assert table4.main([*ARGS, "--out", str(out)]) == 0
    second = capsys.readouterr().out
    assert second.count("kept from an earlier run") == 3 and "evaluating" not in second  # rows kept too
    assert json.loads((out / "table4.json").read_text())["families"] == res["families"]
    assert table4.main([*ARGS, "--eval-seconds", "0.2", "--out", str(out)]) == 0  # rows only: policies kept
    assert capsys.readouterr().out.count("kept from an earlier run") == 3
    rows = json.loads((out / "table4.json").read_text())["families"]
    assert rows != res["families"]
    # a policy whose weights changed (e.g. retrained after its record was lost) has its rows re-evaluated
    joint_pt = out / "joint" / "exported" / "policy.pt"
    m = torch.jit.load(str(joint_pt))
    with torch.no_grad():
        for p in m.parameters():
            p.mul_(0.5)
    m.save(str(joint_pt))
    assert table4.main([*ARGS, "--eval-seconds", "0.2", "--out", str(out)]) == 0
    assert capsys.readouterr().out.count("kept from an earlier run") == 3
    new = json.loads((out / "table4.json").read_text())["families"]
    for f in rows:
        assert new[f]["separate_mean"] == rows[f]["separate_mean"] and new[f]["joint_mean"] != rows[f]["joint_mean"]
    assert table4.main([*ARGS, "--seed", "1", "--out", str(out)]) == 0
    assert "kept from an earlier run" not in capsys.readouterr().out


def test_table4_takes_a_given_policy_as_the_joint_one(tmp_path, capsys):
    out = tmp_path / "t4"
    argv = [*ARGS[:2], *ARGS[3:], "--joint", str(POLICY), "--out", str(out)]  # elbow_flexion only
    assert table4.main(argv) == 0
    res = json.loads((out / "table4.json").read_text())
    assert list(res["families"]) == ["elbow_flexion"] and res["policies"]["joint"]["policy"] == "assets/policy/policy.pt"
    assert res["policies"]["joint"]["sha256"] == __import__("hashlib").sha256(Path(POLICY).read_bytes()).hexdigest()
    assert not (out / "joint").exists() and "joint policy: " in capsys.readouterr().out
    # its row is the shipped policy's own numbers on the family's clips
    from atp_warp.tasks.motions import resolve_motions

    clips = resolve_motions("synthetic/elbow_flexion")
    mine = list(table4.evaluate_iter([(POLICY, c, 0.3) for c in clips], 1))
    assert res["families"]["elbow_flexion"]["joint_mean"] == pytest.approx(np.mean(mine, 0).tolist(), rel=1e-12)
    assert table4.main([*ARGS, "--joint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "y")]) == 2
    assert "policy file not found" in capsys.readouterr().err
    small = tmp_path / "small.pt"  # TorchScript, but not of this observation / action size
    torch.jit.script(torch.nn.Linear(OBS_DIM, 3)).save(str(small))
    assert table4.main([*ARGS, "--joint", str(small), "--out", str(tmp_path / "y")]) == 2
    assert "expected 24" in capsys.readouterr().err
    torch.jit.script(torch.nn.Linear(5, 24)).save(str(small))  # another input size
    assert table4.main([*ARGS, "--joint", str(small), "--out", str(tmp_path / "y")]) == 2
    assert "does not take 162 observations" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_parallel_evaluation_equals_the_serial_one():
    """The evaluations in spawned worker processes give the rows that one process gives (same order)."""
    from atp_warp.tasks.motions import resolve_motions

    clips = resolve_motions("synthetic/elbow_flexion")[:2]
    jobs = [(pt, c, 0.2) for pt in (POLICY, POLICY) for c in clips]
    serial, parallel = list(table4.evaluate_iter(jobs, 1)), list(table4.evaluate_iter(jobs, 2))
    assert len(serial) == 4 and all(r.shape == (4,) and np.isfinite(r).all() for r in serial)
    assert all(np.array_equal(a, b) for a, b in zip(serial, parallel))
    assert not np.array_equal(serial[0], serial[1])  # two different clips: a mixed-up order would show


@pytest.mark.parametrize("argv, expect", [(["--families", "juggling"], "unknown family"),
                                          (["--iterations", "0"], "must be positive"),
                                          (["--eval-seconds", "-1"], "must be positive"),
                                          (["--minutes-per-policy", "0"], "must be positive"),
                                          (["--workers", "0"], "must be positive"),
                                          (["--set", "algorithm.nope=1"], "no such key")])
def test_table4_bad_input_is_exit_2(argv, expect, tmp_path, capsys):
    assert table4.main([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0]
    assert not (tmp_path / "x").exists()
