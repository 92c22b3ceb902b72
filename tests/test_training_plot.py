"""The training-curve tool: histories of a run and its resume are joined in order, bad files exit 2."""

import json


from atp_warp.tasks import training_plot


def _hist(iters, wall0=0.0, rmse=0.2):
    return [{"iter": i, "rmse_rad": [rmse] * 4, "rmse_mean_rad": rmse, "reward": 1.0, "steps_per_s": 100.0,
             "collect_s": 0.9, "learn_s": 0.1, "lr": 3e-4, "std": 1.0, "wall_s": wall0 + 1.0 + k}
            for k, i in enumerate(iters)]


def test_resumed_histories_concatenate(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_hist(range(0, 3), rmse=0.2)))
    b.write_text(json.dumps(_hist(range(3, 5), rmse=0.05)))
    table = training_plot.rows(training_plot.load_histories([a, b]))
    assert [r["iter"] for r in table] == [0, 1, 2, 3, 4]
    assert [r["wall_s"] for r in table] == [1.0, 2.0, 3.0, 4.0, 5.0]  # the resume's clock continues
    assert [r["samples"] for r in table] == [100.0, 200.0, 300.0, 400.0, 500.0]  # steps/s × iteration time
    out = tmp_path / "c.png"
    assert training_plot.main([str(a), str(b), "--out", str(out), "--csv", str(tmp_path / "c.csv")]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "c.csv").read_text().splitlines()[4].startswith("3,400,4,0.05")


def test_bad_history_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"not": "a list"}')
    assert training_plot.main([str(bad), "--out", str(tmp_path / "x.png")]) == 2
    assert "not a train.py history.json" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
    one = tmp_path / "one.json"
    one.write_text(json.dumps(_hist([0])))
    assert training_plot.main([str(one), "--out", str(tmp_path / "x.png")]) == 2  # no curve from one point
    assert "two iterations apart" in capsys.readouterr().err and not list(tmp_path.glob("x.*"))
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_hist(range(3))))
    assert training_plot.main([str(good), "--out", str(tmp_path / "x.txt")]) == 2  # it would write a PNG there
    assert "give a file name ending in .png" in capsys.readouterr().err
    assert training_plot.main([str(good), "--out", str(tmp_path / "x.png"), "--csv", str(tmp_path / "x.txt")]) == 2
    assert "give a file name ending in .csv" in capsys.readouterr().err and not list(tmp_path.glob("x.*"))


def _table(means):
    return [{"iter": i, "mean": m, "wall_s": float(i)} for i, m in enumerate(means)]


def test_a_resumes_single_low_row_is_not_the_crossing():
    # the first iteration after a resume scores low (fresh episodes); the run crosses for good at iteration 30
    means = [0.15] * 10 + [0.09] + [0.15] * 19 + [0.095] * 25
    assert training_plot.first_sustained(_table(means))["iter"] == 30
    assert training_plot.first_sustained(_table([0.2] * 5 + [0.09] * 20))["iter"] == 5
    assert training_plot.first_sustained(_table([0.2] * 5 + [0.09] * 19)) is None  # ends before it holds
    assert training_plot.first_sustained(_table([0.15, 0.09] * 30)) is None
