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


@pytest.mark.parametrize("bad", [-1e-3, float("nan"), 0.5])
def test_bad_imu_noise_is_one_error(bad):
    with pytest.raises(BadInput, match="imu_noise_rad must be a std in rad"):
        ExoLoop({**load_config("pipeline"), "imu_noise_rad": bad}, _Recorder(), np.zeros(5))
