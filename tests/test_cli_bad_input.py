"""Bad input found by session 19's CLI audit: each is one error line and exit 2, before any work is done, and
leaves nothing behind."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from atp_warp.config import BadInput

ROOT = Path(__file__).resolve().parents[1]


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_play_refuses_nan_seconds_and_a_folder_for_json(tmp_path, capsys):
    sys.path.insert(0, str(ROOT))
    import play

    for bad in ("nan", "inf", "-1"):
        assert play.main(["--seconds", bad]) == 2
        assert "--seconds" in _err_line(capsys)
    assert play.main(["--seconds", "0.1", "--json", str(tmp_path)]) == 2
    assert "is a folder" in _err_line(capsys)


def test_train_refuses_bad_flags_before_training(tmp_path, capsys):
    sys.path.insert(0, str(ROOT))
    import train

    f = tmp_path / "file"
    f.write_text("x")
    for argv, key in ((["--device", "gpu"], "--device"), (["--device", "cuda0"], "--device"),
                      (["--threads", "0"], "--threads"), (["--max-minutes", "nan"], "--max-minutes"),
                      (["--log-dir", str(f)], "is a file")):
        assert train.main(argv) == 2, argv
        assert key in _err_line(capsys)
    from atp_warp.tasks.training import ppo_config

    for bad in (-1, 0, 1.5):
        with pytest.raises(BadInput, match="integer >= 1"):
            ppo_config({"algorithm.num_learning_epochs": bad})
    with pytest.raises(BadInput, match="expected a number"):
        ppo_config({"algorithm.num_mini_batches": True})
    assert ppo_config({"algorithm.num_learning_epochs": 1})["algorithm"]["num_learning_epochs"] == 1


def test_table4_anomaly_and_sea1d_refuse_bad_flags(tmp_path, capsys):
    from atp_warp.control.anomaly import train as anomaly_train
    from atp_warp.control.passivity import sea1d
    from atp_warp.tasks import table4

    assert table4.main(["--out", str(tmp_path / "t4"), "--device", "foo"]) == 2
    assert "--device" in _err_line(capsys) and not (tmp_path / "t4").exists()
    assert anomaly_train.main(["--out", str(tmp_path / "m"), "--steps", "-1"]) == 2
    assert "--steps" in _err_line(capsys) and not (tmp_path / "m").exists()
    f = tmp_path / "file"
    f.write_text("x")
    assert sea1d.main(["--out", str(f)]) == 2
    assert "is a file" in _err_line(capsys) and f.read_text() == "x"
    assert sea1d.main(["--out", str(tmp_path / "s"), "--duration", "nan"]) == 2
    assert "--duration" in _err_line(capsys)


def test_training_plot_names_a_missing_key_and_writes_nothing(tmp_path, capsys):
    from atp_warp.tasks import training_plot

    h = tmp_path / "h.json"
    h.write_text(json.dumps([{"iter": 0}]))
    assert training_plot.main([str(h), "--out", str(tmp_path / "a.png")]) == 2
    assert "lack" in _err_line(capsys) and not (tmp_path / "a.png").exists()
    rec = {"iter": 0, "rmse_rad": [0.1] * 4, "rmse_mean_rad": 0.1, "reward": 1.0, "steps_per_s": 1.0,
           "collect_s": 1.0, "learn_s": 0.1, "lr": 3e-4, "std": 1.0, "wall_s": 1.0}
    h.write_text(json.dumps([rec]))
    assert training_plot.main([str(h), "--out", str(tmp_path / "b.png"), "--csv", str(tmp_path)]) == 2
    assert "is a folder" in _err_line(capsys) and not (tmp_path / "b.png").exists()


def test_config_names_and_protocol_values(tmp_path):
    from atp_warp.config import load_config
    from atp_warp.hw.hwconfig import load_hw
    from atp_warp.studies.emg_tasks import parse_protocol

    with pytest.raises(BadInput, match="expected a config name under configs/"):
        load_config("README.md")
    with pytest.raises(BadInput, match="expected a config name under configs/"):
        load_config("/nonexist.yaml")
    with pytest.raises(BadInput, match="expected a name under configs/ or a .yaml file"):
        load_hw(ROOT / "README.md")
    for key in ("static_settle_s", "static_hold_s", "sway_rad"):
        with pytest.raises(BadInput, match="finite"):
            parse_protocol({"protocol": {key: float("nan")}})
    parse_protocol({"protocol": {}})


def test_motions_convert_refuses_an_absurd_fps(tmp_path, capsys):
    from atp_warp.tasks.motions.cli import main

    assert main(["convert", "synthetic/shake_00", str(tmp_path / "c.npz"), "--fps", "1e9"]) == 2
    assert "fps must lie in" in capsys.readouterr().err and not (tmp_path / "c.npz").exists()


def test_a_bench_scripts_usage_error_is_one_line():
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "anomaly.py"), "--bogus-flag"], capture_output=True,
                       text=True, cwd=ROOT)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "unrecognized arguments: --bogus-flag" in lines[0], r.stderr


def test_hw_run_refuses_a_file_that_is_no_policy_before_warp_starts(tmp_path):
    # before: Warp initialised and compiled the exo kernels (10 s, its banner on stdout), then the error line
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "atp_warp.hw.run", "--virtual", "--sim-clock", "--seconds", "0.1",
                        "--policy", str(ROOT / "README.md"), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "README.md" in err[0] and "checkpoint" in err[0], err
    assert not out.exists()


def test_hw_run_refuses_a_policy_that_its_assist_would_ignore(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "atp_warp.hw.run", "--virtual", "--sim-clock", "--seconds", "0.1",
                        "--assist", "gravity", "--policy", str(ROOT / "assets" / "policy" / "policy.pt"),
                        "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and r.stdout == "" and len(err) == 1 and "--assist gravity would ignore it" in err[0], err
    assert not out.exists()
