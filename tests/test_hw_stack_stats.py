"""LaneStats keeps a bounded window of times and the all-time maximum; pack_sample's layout is SAMPLE_SLICES."""

import numpy as np

from atp_warp.hw.interface import SensorState
from atp_warp.hw.stack import SAMPLE_LEN, SAMPLE_SLICES, LaneStats, pack_sample


def test_lane_stats_window_is_bounded_and_max_is_all_time():
    s = LaneStats()
    s.work.append(0.5)  # the slowest sample, then WINDOW + 10 fast ones push it out of the window
    for _ in range(LaneStats.WINDOW + 10):
        s.work.append(0.001)
    assert len(s.work) == LaneStats.WINDOW
    out = s.summary()["work_ms"]
    assert out["median"] == 1.0 and out["p99"] == 1.0 and out["max"] == 500.0
    assert s.summary()["latency_ms"] == {}


def test_pack_sample_follows_sample_slices():
    fields = dict(q=np.arange(5.0), qd=10 + np.arange(5.0), theta=20 + np.arange(3.0),
                  theta_dot=30 + np.arange(3.0), tau_e=40 + np.arange(5.0), q_h=50 + np.arange(4.0))
    st = SensorState([])
    for name, v in fields.items():
        setattr(st, name, v)
    x = pack_sample(1.25, st)
    assert x.shape == (SAMPLE_LEN,) and x[SAMPLE_SLICES["t"]][0] == 1.25
    for name, v in fields.items():
        np.testing.assert_array_equal(x[SAMPLE_SLICES[name]], v)
    assert sum(sl.stop - sl.start for sl in SAMPLE_SLICES.values()) == SAMPLE_LEN
