"""Session-scoped builds shared by all tests (Warp kernels come from ~/.cache/warp after the first run)."""

import warnings

import pytest

warnings.filterwarnings("ignore", message="Attaching a spec")


@pytest.fixture(scope="session")
def myoarm_model():
    from atp_warp.sim.myoarm import build_model

    return build_model()


@pytest.fixture(scope="session")
def batched4():
    """A 4-world mujoco-warp MyoArm-24 on Warp's CPU device (one physics step per call)."""
    from atp_warp.sim.backends import BackendConfig, BatchedBackend

    return BatchedBackend(BackendConfig(nworld=4, device="cpu"))
