"""Session-scoped builds shared by all tests (Warp kernels come from ~/.cache/warp after the first run)."""

import warnings

import pytest

warnings.filterwarnings("ignore", message="Attaching a spec")


def pytest_configure(config):
    """Start Warp before any test, so every test sees one numeric environment whatever runs before it: Warp's
    start changes the last bits of some CPU arithmetic, which the chaotic closed loops of the scenario tests
    amplify (docs/anomaly.md: collision drop ratio 0.965 without, 0.987 with; since the refiner's torque grid of
    session 16 both give the same ratio, 0.962 with session 17's grid, 0.968 on 2026-12-24, so this start is kept only as a guard)."""
    import warp as wp

    wp.config.quiet = True
    wp.init()


@pytest.fixture(scope="session")
def myoarm_model():
    from atp_warp.sim.myoarm import build_model

    return build_model()


@pytest.fixture(scope="session")
def batched4():
    """A 4-world mujoco-warp MyoArm-24 on Warp's CPU device (one physics step per call)."""
    from atp_warp.sim.backends import BackendConfig, BatchedBackend

    return BatchedBackend(BackendConfig(nworld=4, device="cpu"))


@pytest.fixture(scope="session")
def batched4_compact():
    """The same with the compact reset batch on: up to 3 resetting worlds get their outputs in a side batch."""
    from atp_warp.sim.backends import BackendConfig, BatchedBackend

    return BatchedBackend(BackendConfig(nworld=4, device="cpu", reset_batch=3))


@pytest.fixture(params=["full", "compact"])
def batched4_any(request, batched4, batched4_compact):
    """Both reset paths of the 4-world backend."""
    return batched4 if request.param == "full" else batched4_compact
