"""rerun logging of a MyoArm rollout: the .rrd holds the entities (meshes, tendon paths, activations, joints vs
reference, extra scalars), is complete only after close(), and nothing half-written is left at the final name."""

import numpy as np

from atp_warp.sim import myoarm
from atp_warp.sim.backends import SingleBackend
from atp_warp.viz.rerun_log import RolloutLogger


def test_rollout_rrd(tmp_path):
    s = SingleBackend()
    out = tmp_path / "roll.rrd"
    log = RolloutLogger(s.mjm, out)
    for k in range(5):
        s.step(np.full((1, 24), 0.3))
        log.frame(k * 0.002, s.mjd, q_ref=np.zeros(4), scalars={"tau_h/elbow_flexion": float(k)})
    assert not out.exists()  # written under a temp name until close()
    log.close()
    data = out.read_bytes()
    assert data[:4] == b"RRF2" and len(data) > 100_000  # meshes of the 57 visible geoms
    for entity in ("world/tendons", "joints/elbow_flexion/q_ref", "joints/shoulder_elv/q",
                   f"activation/{myoarm.MUSCLES[0]}", "tau_h/elbow_flexion", "world/geoms/"):
        assert entity.encode() in data, entity
