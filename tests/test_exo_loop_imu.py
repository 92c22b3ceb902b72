"""ExoLoop's simulated IMU (configs/pipeline.yaml ``imu_noise_rad``): the pipeline gets the exact pose without
noise, and with it a reading on the IMU codec's grid whose error has the configured std; bad values are one error."""

import numpy as np
import pytest

from atp_warp.config import BadInput, load_config
from atp_warp.control.exo_loop import ExoLoop


class _Recorder:
    """A pipeline stand-in: records the q_h of every step and never refines."""

    dt, refined, tau_d = 0.01, 0, np.zeros(5)

    def __init__(self):
        self.q_h = []

    def step(self, t, q, qd, theta, theta_dot, tau_e, q_h=None):
        self.q_h.append(None if q_h is None else np.array(q_h))


def _readings(noise, n=2000, seed=0):
    cfg = {**load_config("pipeline"), "imu_noise_rad": noise}
    pipe = _Recorder()
    loop = ExoLoop(cfg, pipe, np.zeros(5), imu_seed=seed)
    q_h = np.array([0.31234567, 0.9, -0.123456789, 1.2])
    for _ in range(n):
        loop.step(np.zeros(5), q_h=q_h)
    return q_h, np.array(pipe.q_h)


def test_no_noise_passes_the_exact_pose():
    assert load_config("pipeline")["imu_noise_rad"] == 0.0  # the simulations' default: the exact pose
    q_h, got = _readings(0.0, n=50)
    assert len(got) == 10 and np.array_equal(got, np.tile(q_h, (10, 1)))  # 200 Hz samples of the 1 kHz loop


def test_noisy_reading_is_on_the_codec_grid_with_the_configured_std():
    from atp_warp.hw.hwconfig import imu_quantum_rad

    quantum = imu_quantum_rad()
    assert quantum == 1e-4
    q_h, got = _readings(1e-3)
    assert len(got) == 400
    k = got / quantum
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)  # on the grid
    err = got - q_h
    np.testing.assert_allclose(err.std(0), np.sqrt(1e-3**2 + quantum**2 / 12), rtol=0.12)  # noise + rounding
    assert np.all(np.abs(err.mean(0)) < 4 * 1e-3 / np.sqrt(400))
    assert not np.array_equal(_readings(1e-3, n=20, seed=1)[1], got[:4])  # the seed draws the noise


@pytest.mark.parametrize("bad", [-1e-3, float("nan"), 0.5, "abc", None, True])
def test_bad_imu_noise_is_one_error(bad):
    with pytest.raises(BadInput, match="imu_noise_rad must be a std in rad"):
        ExoLoop({**load_config("pipeline"), "imu_noise_rad": bad}, _Recorder(), np.zeros(5))


def test_emg_trials_draw_their_own_imu_noise_and_conditions_share_it():
    """Each trial (seed, task, repetition) seeds its own noise; the conditions of one trial get the same seed
    (run_trial's imu_seed), so paired trials differ by the condition, not by the draw."""
    from types import SimpleNamespace

    from atp_warp.studies.emg import trial_imu_seed

    trials = [SimpleNamespace(seed=s, task=t, rep=r) for s in (0, 1) for t in ("task1", "task2") for r in (0, 1)]
    seeds = [trial_imu_seed(t) for t in trials]
    assert len(set(seeds)) == len(trials)
    assert seeds == [trial_imu_seed(SimpleNamespace(**vars(t))) for t in trials]  # deterministic


def test_open_loop_condition_reads_the_simulated_imu(monkeypatch):
    """The open-loop condition's τ_r source gets the SimulatedImu reading, not the exact pose."""
    from atp_warp.control import exo_loop
    from atp_warp.studies import wearer as W

    seen = []
    real = exo_loop.SimulatedImu

    class Spy(real):
        def __call__(self, q_h):
            out = super().__call__(q_h)
            seen.append((np.array(q_h), out))
            return out

    monkeypatch.setattr(exo_loop, "SimulatedImu", Spy)
    src_q = []
    assist = SimpleAssist({**load_config("pipeline"), "imu_noise_rad": 1e-3}, lambda t, q: src_q.append(q) or np.zeros(5))
    wr = SimpleWearer()
    step = W._open_loop(wr, assist, np.zeros(4), 1.0, 7)
    step(0.0)
    assert seen and src_q and np.array_equal(src_q[0], seen[0][1]) and not np.array_equal(seen[0][1], seen[0][0])


class SimpleAssist:
    def __init__(self, cfg, src):
        self.pipeline_cfg, self._src = cfg, src

    def source(self, kind, q_h0):
        return self._src


class SimpleWearer:
    """A still wearer stand-in for the open-loop stepper."""

    q_h = np.array([0.3, 0.8, 0.1, 1.1])
    cfg = type("C", (), {"physics_dt": 0.002, "nsubsteps": 5})()

    def physics_step(self, tau_h):
        pass


def test_a_pipeline_configs_qd_window_reaches_its_policy_source():
    """The window comes from the pipeline config a simulation runs with (scenarios, the EMG study), not from the
    file on disk; None there falls back to the file (configs/pipeline.yaml qd_window_s)."""
    from atp_warp.control import scenarios as S
    from atp_warp.control.pipeline import ZeroScorer
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.studies.wearer import Assistance
    from atp_warp.tasks.policy_io import load_policy

    cfg = {**load_config("pipeline"), "qd_window_s": 0.02}
    assert S.build_pipeline(cfg, guidance=False, scorer=ZeroScorer()).source.ref.qd_window == 0.02
    src = Assistance(cfg, NumpyPolicy(load_policy())).source("policy", np.array([0.3, 0.8, 0.1, 1.1]))
    assert src.ref.qd_window == 0.02
    no_key = {k: v for k, v in cfg.items() if k != "qd_window_s"}
    assert S.build_pipeline(no_key, guidance=False, scorer=ZeroScorer()).source.ref.qd_window == float(
        load_config("pipeline")["qd_window_s"])
