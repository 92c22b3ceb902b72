"""bench/emg_support_bound.py: the linear programme's least activation really holds the pose still in mujoco's
forward dynamics (with the support's joint forces applied), and no controller beats it: CMC holding the same pose
uses at least as much summed activation, with and without support."""

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import emg_support_bound as esb  # noqa: E402

POSE = np.array([1.4, 0.25, 0.2, 1.57])  # configs/emg.yaml task1


@pytest.mark.parametrize("alpha", [0.0, 0.3])
def test_least_activation_holds_the_pose_and_cmc_needs_more(alpha):
    from atp_warp.sim import myoarm
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.studies.wearer import JointForceMap

    total, a = esb.least_activation(POSE, alpha)
    assert total == pytest.approx(a.sum()) and np.all((a > -1e-9) & (a < 1 + 1e-9))
    m = myoarm.build_model()
    d, G = mujoco.MjData(m), myoarm.info().G
    d.qpos[:] = G @ POSE
    mujoco.mj_forward(m, d)
    d.qfrc_applied[:] = JointForceMap(m)(d, alpha * MyoArmGravity().torque_h(POSE))
    d.act[:] = a
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    assert np.abs(G.T @ M @ d.qacc).max() < 0.05  # N m: held still (mujoco's soft constraints leak a little)
    without = esb.least_activation(POSE, 0.0)[1]
    d.act[:] = without  # and the unsupported hold's activation would be pushed up by the support
    mujoco.mj_forward(m, d)
    if alpha:
        assert np.abs(G.T @ M @ d.qacc).max() > 0.5
    assert total <= esb.cmc_hold(POSE, alpha) + 1e-6
