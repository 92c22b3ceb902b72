"""bench/gpu_session.sh's training chunks as a CPU dry run (DEVICE=cpu), so that the script the scarce GPU calls
run cannot rot unseen: the first chunk warm-starts from the shipped actor (INIT=) with the next training's
arguments, the second continues the first one's kept checkpoint."""

import os
import subprocess
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
TRAIN_ARGS = ("--set num_steps_per_env=4 --set algorithm.num_mini_batches=1 --set algorithm.num_learning_epochs=1 "
              "--set algorithm.schedule=fixed --set algorithm.learning_rate=1.0e-4 "
              "--set actor.distribution_cfg.init_std=0.5 --task-set rsi_noise_rad=0.1 "
              "--task-set rsi_clip_weight=duration --task-set sigma_p0=0.005 --task-set sigma_v0=0.5 "
              "--task-set sigma_p_min=0.005 --task-set sigma_v_min=0.5")


def test_chunks_warm_start_then_continue(tmp_path):
    env = {**os.environ, "DEVICE": "cpu", "TRAIN_S": "2", "NUM_ENVS": "2", "WARMUP": "1",
           "INIT": str(ROOT / "assets" / "policy" / "policy.pt"), "TRAIN_ARGS": TRAIN_ARGS,
           "KEEP": str(tmp_path / "keep")}
    iters = []
    for k in range(2):
        out = tmp_path / f"out{k}"
        r = subprocess.run(["bash", "bench/gpu_session.sh", "chunk"], cwd=ROOT, env={**env, "OUT": str(out)},
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        log = (out / "session.log").read_text()
        assert "error" not in log.lower(), log[-2000:]
        if k == 0:
            assert "== chunk: resume none" in log and "warm start from" in log
        else:
            assert f"== chunk: resume {tmp_path / 'keep'}/run/model_latest.pt" in log and "warm start from" not in log
        ckpt = torch.load(out / "run" / "model_latest.pt", weights_only=False)
        iters.append(ckpt["iter"])
        assert (out / "run" / "history.json").is_file()
        assert (tmp_path / "keep" / "run" / "model_latest.pt").is_file()
        assert not (out / "run" / "exported").exists() and not (tmp_path / "keep" / "run" / "exported").exists()
    assert iters[1] > iters[0]  # the second chunk continued the first one's iterations


def test_a_carried_kernel_cache_is_copied_into_warps_cache_once(tmp_path):
    """The prelude copies each module folder of a carried build/wcache into Warp's kernel cache folder (the one
    Warp reports, here under WARP_CACHE_PATH) whole, keeps what is there, leaves no temporary folder and logs the
    count; an unknown mode then exits 2 with the list of modes."""
    import warp as wp

    src = tmp_path / "build" / "wcache"
    for name in ("wp_mod_a_1234567", "wp_mod_b_89abcde"):
        (src / name).mkdir(parents=True)
        (src / name / f"{name}.sm90.cubin").write_bytes(b"cubin " + name.encode())
        (src / name / f"{name}.meta").write_text("{}")
    cache = tmp_path / "wcache_home"
    env = {**os.environ, "WARP_CACHE_PATH": str(cache), "OUT": str(tmp_path / "out")}
    logs = []
    for _ in range(2):
        r = subprocess.run(["bash", str(ROOT / "bench" / "gpu_session.sh"), "no_such_mode"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and "unknown mode 'no_such_mode'" in r.stderr, r.stderr[-2000:]
        logs.append((tmp_path / "out" / "session.log").read_text())
    dest = cache / wp.config.version  # Warp's kernel_cache_dir: WARP_CACHE_PATH/<version>
    assert sorted(p.name for p in dest.iterdir()) == ["wp_mod_a_1234567", "wp_mod_b_89abcde"]  # no .tmp folder
    assert (dest / "wp_mod_b_89abcde" / "wp_mod_b_89abcde.sm90.cubin").read_bytes() == b"cubin wp_mod_b_89abcde"
    assert f"== warp cache: 2 of 2 prebuilt modules copied into {dest}" in logs[0]
    assert "== warp cache: 0 of 2 prebuilt modules copied" in logs[1]  # the second call keeps what is there
