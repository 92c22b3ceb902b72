"""playback.rollout, the clip loop of play.py, the recovery bench, the CMC bench and the DAgger episodes: against
a hand-written loop of TorqueReference calls, and its start, step, stop and clip-end rules."""

import numpy as np

from atp_warp.control.torque_ref import NumpyPolicy, TorqueReference
from atp_warp.tasks.imitation import TaskConfig
from atp_warp.tasks.motions import resolve_motions
from atp_warp.tasks.playback import rollout, track
from atp_warp.tasks.policy_io import load_policy


def _setup():
    cfg = TaskConfig.from_yaml()
    r = resolve_motions("synthetic/elbow_flexion_00")[0].resample(1.0 / cfg.control_dt)
    return cfg, r.qpos, r.qvel, TorqueReference(NumpyPolicy(load_policy()), cfg)


def test_rollout_is_the_hand_written_loop_from_an_offset_start():
    cfg, q, qd, tr = _setup()
    k0, n = 30, 25
    q0 = q[k0] + np.array([0.05, -0.05, 0.02, 0.1])
    tr.reset(q0, qd[k0])
    want = []
    for k in range(k0, k0 + n):
        tr.control_step(q[k + 1], qd[k + 1])
        want.append(tr.q_h)
    got, ks = [], []
    done = rollout(tr, q, qd, n, k0, q0, after=lambda i, k: got.append(tr.q_h) or ks.append((i, k)))
    assert done == n and ks == [(i, k0 + i) for i in range(n)]
    np.testing.assert_array_equal(np.array(got), np.array(want))


def test_rollout_start_stop_and_clip_end():
    cfg, q, qd, tr = _setup()
    steps = []
    # a custom step replaces control_step; the pose after reset is q[k0] when no q0 is given
    done = rollout(tr, q, qd, 10, 5, step=lambda k: steps.append((k, tr.q_h)), after=lambda i, k: i == 3)
    assert done == 4 and [k for k, _ in steps] == [5, 6, 7, 8]
    np.testing.assert_allclose(steps[0][1], q[5], atol=1e-12)  # nothing stepped the simulation
    # past the clip's end: as many steps as there are next frames
    k0 = len(q) - 6
    assert rollout(tr, q, qd, 100, k0, step=lambda k: None) == 5


def test_track_records_every_step_of_its_rollout():
    cfg, q, qd, tr = _setup()
    clip = resolve_motions("synthetic/elbow_flexion_00")[0]
    s = track(clip, tr.policy, seconds=0.3, task_cfg=cfg)["_series"]
    tr.reset(q[0], qd[0])
    for k in range(30):
        tr.control_step(q[k + 1], qd[k + 1])
        np.testing.assert_array_equal(s["q_h"][k], tr.q_h)
        np.testing.assert_array_equal(s["tau_h"][k], tr.tau_h)
    np.testing.assert_array_equal(s["q_ref"], q[1:31])
