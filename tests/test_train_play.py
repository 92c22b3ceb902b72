"""train.py and play.py end to end on the CPU (mujoco C loop physics, a few envs, one or two PPO iterations):
checkpoint + history + TorchScript/ONNX export, resume (iteration count, fixed-schedule lr, σ floors), play's
CONTRACTS §2 JSON from the trained checkpoint, and bad input as one line with exit 2."""

import dataclasses
import json

import pytest
import torch

import play
import train
from atp_warp.tasks.imitation import OBS_DIM

CLIP = "synthetic/elbow_flexion_00"
FAST = ["--num-envs", "2", "--motions", CLIP, "--set", "num_steps_per_env=4", "--set", "algorithm.num_mini_batches=1"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    assert train.main([*FAST, "--max-iterations", "1", "--log-dir", str(d), "--seed", "3"]) == 0
    return d


def history(d):
    h = json.loads((d / "history.json").read_text())
    return h if isinstance(h, list) else h["history"]


def test_train_writes_checkpoint_history_and_exports(run):
    ckpt = torch.load(run / "model_latest.pt", weights_only=False)
    assert ckpt["obs_dim"] == OBS_DIM and ckpt["iter"] == 0
    assert [r["iter"] for r in history(run)] == [0]
    assert (run / "exported" / "policy.pt").stat().st_size > 0 and (run / "exported" / "policy.onnx").stat().st_size > 0
    assert not list(run.glob("*.tmp*"))  # atomic writes leave no temporaries
    jit = torch.jit.load(str(run / "exported" / "policy.pt"))
    a = jit(torch.zeros(1, OBS_DIM))
    assert a.shape == (1, 24) and torch.isfinite(a).all()


def test_train_on_the_batched_physics_path(tmp_path):
    """The GPU training path (mujoco-warp backend: Warp observation and evaluation kernels, the compact reset
    batch) inside the real PPO loop, on Warp's CPU device: 20 envs with a reset batch of 16 worlds, against the
    same run on mujoco C worlds in a loop (the CPU path): same seed, same RSI draws and action noise, so the two
    runs' per-joint tracking errors, rewards and terminations agree through the rollouts and the PPO update up
    to float32 physics (measured: 1e-7 relative over two iterations)."""
    args = ["--num-envs", "20", "--motions", CLIP, "--set", "num_steps_per_env=6", "--set",
            "algorithm.num_mini_batches=1", "--max-iterations", "2"]
    for physics in ("batched", "loop"):
        assert train.main([*args, "--physics", physics, "--log-dir", str(tmp_path / physics)]) == 0
    h, ref = history(tmp_path / "batched"), history(tmp_path / "loop")
    assert [r["iter"] for r in h] == [0, 1] and all(r["nan_resets"] == 0 for r in h)
    assert sum(r["terminated"] for r in ref) > 0  # the second iteration's rollout terminates (resets are compared)
    for r, q in zip(h, ref):
        assert r["rmse_rad"] == pytest.approx(q["rmse_rad"], rel=1e-4, abs=1e-6)
        assert r["reward"] == pytest.approx(q["reward"], rel=1e-4) and r["terminated"] == q["terminated"]


def test_resume_continues_with_the_configured_fixed_lr_and_sigma_floors(run, tmp_path):
    out = tmp_path / "resumed"
    rc = train.main([*FAST, "--max-iterations", "1", "--log-dir", str(out), "--resume", str(run / "model_latest.pt"),
                     "--set", "algorithm.schedule=fixed", "--set", "algorithm.learning_rate=2e-4",
                     "--task-set", "sigma_p_min=0.2999", "--task-set", "sigma_v_min=29.99"])
    assert rc == 0
    (rec,) = history(out)
    assert rec["iter"] == 1 and rec["lr"] == pytest.approx(2e-4)  # not the checkpoint's adapted lr
    assert rec["sigma_p"] == pytest.approx(0.2999) and rec["sigma_v"] == pytest.approx(29.99)  # above ē: bind


def test_play_tracks_with_the_trained_checkpoint(run, tmp_path):
    js = tmp_path / "play.json"
    assert play.main(["--motion", CLIP, "--checkpoint", str(run / "model_latest.pt"), "--seconds", "0.5",
                      "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["motion"] == CLIP and d["backend"] == "cpu"
    assert set(d["rmse_rad"]) == {"elv_angle", "shoulder_elv", "shoulder_rot", "elbow_flexion"}
    assert all(v >= 0 for v in d["rmse_rad"].values()) and d["rmse_mean_rad"] >= 0 and d["realtime_factor"] > 0
    assert d["seconds"] == pytest.approx(0.5, abs=0.02) and d["control_dt"] == 0.01
    assert len(d["torque_ref_nm"]["rms"]) == len(d["torque_ref_nm"]["max_abs"]) == 4


@pytest.mark.parametrize("argv, expect", [
    (["--task-set", "no_such_field=1"], "no such task field"),
    (["--task-set", "rsi_noise_rad=abc"], "expected a number"),
    (["--set", "algorithm.no_such_key=1"], "no such key in configs/ppo.yaml"),
    (["--set", "algorithm.learning_rate=fast"], "expected a number"),
    (["--set", "learning_rate"], "expected KEY=VALUE"),
    (["--motions", "no_such_library"], "no_such_library"),
    (["--num-envs", "0"], "--num-envs"),
    (["--device", "tpu"], "--device"),
    (["--bogus-flag"], "unrecognized arguments"),
])
def test_train_bad_input_is_one_line_and_exit_2(argv, expect, tmp_path, capsys):
    assert train.main([*FAST, "--max-iterations", "1", "--log-dir", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and expect in err[0]
    assert not (tmp_path / "x" / "model_latest.pt").exists()


def test_checkpoint_of_the_wrong_shape_is_exit_2(run, tmp_path, capsys):
    ckpt = torch.load(run / "model_latest.pt", weights_only=False)
    wrong_obs = dict(ckpt, obs_dim=OBS_DIM - 1)
    torch.save(wrong_obs, tmp_path / "obs.pt")
    sd = dict(ckpt["actor_state_dict"])
    key = next(k for k, v in sd.items() if v.ndim == 2)
    sd[key] = torch.zeros(sd[key].shape[0] + 1, sd[key].shape[1])
    torch.save(dict(ckpt, actor_state_dict=sd), tmp_path / "shape.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    for bad in ("obs.pt", "shape.pt", "junk.pt"):
        assert play.main(["--motion", CLIP, "--checkpoint", str(tmp_path / bad), "--seconds", "0.1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and bad in err[0]
    assert train.main([*FAST, "--max-iterations", "1", "--log-dir", str(tmp_path / "r"),
                       "--resume", str(tmp_path / "shape.pt")]) == 2
    assert "does not fit" in capsys.readouterr().err


def test_play_bad_motion_is_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q0,q1,q2,q3\n0,0,0,0,nan\n")
    for motion in ("no_such_library/clip", str(bad)):
        assert play.main(["--motion", motion, "--seconds", "0.1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:")


LEARN = ["--num-envs", "16", "--motions", CLIP, "--set", "algorithm.schedule=fixed",
         "--set", "actor.distribution_cfg.init_std=0.5", "--task-set", "sigma_p_min=0.05", "--task-set", "sigma_v_min=5"]


def deterministic_rmse(run_dir):
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.training import evaluate_policy

    policy = torch.jit.load(str(run_dir / "exported" / "policy.pt"))
    return float(evaluate_policy(policy, resolve_motions(CLIP), num_envs=32, steps=100, seed=123).mean())


def test_short_seeded_training_on_elbow_flexion_lowers_tracking_rmse(tmp_path):
    """PPO with the paper's reward (λ_a = 1.5) on one elbow-flexion clip, 160 iterations × 16 envs per seed, lr
    1e-3, initial std 0.5 and σ floors (0.05 rad², 5 (rad/s)²; the paper's σ shrinks with ē and leaves a few
    thousand samples nothing stationary to learn). Tracking: the deterministic policy's RMSE over 32 seeded RSI
    starts × 1 s, against the untrained policy (same seed, lr 0: only the observation normaliser fitted).
    Measured on the dev box for seeds 0, 1, 2: 0.478 → 0.436, 0.616 → 0.443, 0.495 → 0.305 (mean −25 %); four
    other settings (λ_a 0.1, 48 envs, adaptive lr, 80 iterations) gave −13 … −23 % on the seed mean, while single
    seeds moved by +6 … −38 %: the test asserts on the mean of three seeds."""
    base, trained = [], []
    for seed in (0, 1, 2):
        for tag, extra, out in (("base", ["--max-iterations", "1", "--set", "algorithm.learning_rate=0.0"], base),
                                ("trained", ["--max-iterations", "160", "--set", "algorithm.learning_rate=1e-3"],
                                 trained)):
            d = tmp_path / f"{tag}{seed}"
            assert train.main([*LEARN, *extra, "--seed", str(seed), "--log-dir", str(d)]) == 0
            out.append(deterministic_rmse(d))
    b, t = sum(base) / 3, sum(trained) / 3
    assert t < 0.9 * b, (base, trained)


def test_warm_start_from_the_shipped_policy_with_a_critic_warmup(tmp_path):
    """--init-policy loads the exported actor (MLP + observation normaliser) into PPO; during --critic-warmup the
    actor's weights stay exactly the export's and the adaptive schedule's lr stays put (a frozen actor's KL is 0,
    which would raise it); afterwards PPO moves the actor."""
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.policy_io import SHIPPED_POLICY, deterministic_jit
    from atp_warp.tasks.training import TrainArgs, train as run_train

    shipped = torch.jit.load(str(SHIPPED_POLICY))
    ref = {k: v for k, v in shipped.state_dict().items() if k.startswith("mlp.")}
    args = TrainArgs(motions=resolve_motions(CLIP), num_envs=2, max_iterations=1, seed=1, quiet=True,
                     log_dir=str(tmp_path / "w"), init_policy=str(SHIPPED_POLICY), critic_warmup=1,
                     critic_warmup_lr=1e-3,
                     ppo_overrides={"num_steps_per_env": 4, "algorithm.num_mini_batches": 1,
                                    "actor.distribution_cfg.init_std": 0.3})
    res = run_train(args)
    alg = res["runner"].alg
    (rec,) = res["history"]
    head = getattr(shipped, "deterministic_output", None)  # an export's MeanActivation head: its σ wins over init_std
    has_head = head is not None and hasattr(head, "std")
    want_std = float(head.std.max()) if has_head else 0.3
    assert rec["critic_warmup"] and rec["lr"] == pytest.approx(3e-4) and rec["std"] == pytest.approx(want_std)
    assert alg.use_clipped_value_loss and all(g["lr"] == pytest.approx(3e-4) for g in alg.optimizer.param_groups)
    actor = alg.actor.state_dict()
    assert all(torch.equal(actor[k].cpu(), v) for k, v in ref.items())
    obs = torch.randn(16, OBS_DIM)
    with torch.inference_mode():  # the normaliser saw 8 more samples on top of the export's count (~1e8 for the
        # PPO export; 4e4 for a DAgger student's, set by its round-0 labels): outputs move by ~8 / count, not more
        mine = deterministic_jit(alg.get_policy()) if has_head else torch.jit.script(alg.get_policy().as_jit())
        count = float(shipped.obs_normalizer.count)
        assert torch.allclose(mine(obs), shipped(obs), atol=max(1e-4, 20 * 8 / count))
    crit = alg.critic.obs_normalizer.state_dict()
    assert torch.allclose(crit["_mean"], actor["obs_normalizer._mean"])  # the critic's normaliser was seeded

    moved = run_train(dataclasses.replace(args, critic_warmup=0, log_dir=str(tmp_path / "m")))
    actor = moved["runner"].alg.actor.state_dict()
    assert not all(torch.equal(actor[k].cpu(), v) for k, v in ref.items())


def test_init_policy_bad_input_is_exit_2(tmp_path, capsys):
    (tmp_path / "junk.pt").write_bytes(b"junk")
    small = torch.nn.Sequential(torch.nn.Linear(3, 2))
    torch.jit.script(small).save(str(tmp_path / "other.pt"))
    cases = [(["--init-policy", str(tmp_path / "none.pt")], "file not found"),
             (["--init-policy", str(tmp_path / "junk.pt")], "not a training checkpoint"),
             (["--init-policy", str(tmp_path / "other.pt")], "not an actor of this policy's shape"),
             (["--init-policy", str(tmp_path / "junk.pt"), "--resume", str(tmp_path / "junk.pt")], "give one"),
             (["--critic-warmup", "-1"], "--critic-warmup"),
             (["--critic-warmup", "5", "--critic-warmup-lr", "0"], "--critic-warmup-lr")]
    for argv, expect in cases:
        assert train.main([*FAST, "--max-iterations", "1", "--log-dir", str(tmp_path / "x"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expect in err[0], (argv, err)
    assert not (tmp_path / "x").exists()


def test_exported_train_state_resumes_without_the_optimizer(run, tmp_path, capsys):
    """Every export also writes train_state.pt (the checkpoint without the optimizer state: what can live in
    assets/ and continue a run on another machine); --resume takes it with a fresh Adam and continues the
    iteration count, the critic's weights included; --export-only writes it from a checkpoint."""
    state = torch.load(run / "exported" / "train_state.pt", weights_only=False)
    full = torch.load(run / "model_latest.pt", weights_only=False)
    assert "optimizer_state_dict" not in state and state["iter"] == full["iter"] == 0
    assert all(torch.equal(state["critic_state_dict"][k], v) for k, v in full["critic_state_dict"].items())
    assert (run / "exported" / "train_state.pt").stat().st_size < (run / "model_latest.pt").stat().st_size
    out = tmp_path / "cont"
    assert train.main([*FAST, "--max-iterations", "1", "--log-dir", str(out),
                       "--resume", str(run / "exported" / "train_state.pt")]) == 0
    (rec,) = history(out)
    assert rec["iter"] == 1
    assert train.main(["--export-only", str(run / "model_latest.pt"), "--log-dir", str(tmp_path / "e")]) == 0
    assert "train_state.pt" in capsys.readouterr().out
    again = torch.load(tmp_path / "e" / "exported" / "train_state.pt", weights_only=False)
    assert set(again) == set(state) and again["iter"] == 0
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert train.main([*FAST, "--log-dir", str(tmp_path / "j"), "--resume", str(tmp_path / "junk.pt")]) == 2
    assert "not a training checkpoint" in capsys.readouterr().err
