"""CPU latency of the anomaly score f_a (score; score + ∂s/∂τ_e) and of the intention predictor, one thread.

Loads the shipped TorchScript files (``assets/anomaly/anomaly.pt``, ``assets/intention/intention.pt``) through
their runtime wrappers (``AnomalyScorer``, ``IntentionPredictor``: numpy in, numpy out, input checks included)
and times one call at a time, as the 100 Hz refiner loop makes them. Baselines measured in the same run: the
eager (non-scripted) modules rebuilt from the same weights, and the constant-velocity predictor in numpy.
Prints one JSON object (median / p90 / p99 in µs, and the share of the 10 ms budget); ``--out`` writes it.

    python bench/anomaly.py --out bench/results/anomaly_cpu.json
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _common import cpu_name, emit
from atp_warp.cli import Parser, guarded


def _time(fn, n: int, warm: int = 50) -> dict:
    for _ in range(warm):
        fn()
    t = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    us = t * 1e6
    return {"median_us": round(float(np.median(us)), 1), "p90_us": round(float(np.quantile(us, 0.9)), 1),
            "p99_us": round(float(np.quantile(us, 0.99)), 1), "calls": n}


@guarded
def main() -> None:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=2000, help="timed calls per case")
    p.add_argument("--out", default=None)
    args = p.parse_args()

    import torch

    torch.set_num_threads(1)
    from atp_warp.control.anomaly.model import AnomalyScorer
    from atp_warp.control.intention import IntentionPredictor

    rng = np.random.default_rng(0)
    sc = AnomalyScorer()
    ip = IntentionPredictor()
    # latency does not depend on the values: a resting pose at the training mean plus sensor-sized noise
    window = (0.01 * rng.standard_normal((sc.window, 21))).astype(np.float32)
    window[:, :4] += sc.module.pose_mean.numpy()
    qw = window[-ip.window:, :5].copy()
    qdw = window[-ip.window:, 5:10].copy()
    h = ip.horizons_s

    eager = {}
    wt = torch.from_numpy(window)
    # eager twins: the scripted modules' own Python classes are gone, so rebuild from the state dicts
    from atp_warp.control.anomaly.model import AnomalyModel, ModelConfig

    am = AnomalyModel(ModelConfig.load())
    am.load_state_dict(sc.module.state_dict())
    am.eval()

    def eager_score():
        with torch.no_grad():
            am(wt[None])

    def eager_grad():
        am.score_and_grad(wt)

    eager["score"] = _time(eager_score, args.n)
    eager["score_and_grad"] = _time(eager_grad, args.n)

    result = {
        "bench": "anomaly + intention CPU latency (one call, one thread)",
        "device": cpu_name(),
        "torch": torch.__version__,
        "rate_hz": sc.rate_hz,
        "anomaly_window": [sc.window, int(window.shape[1])],
        "anomaly_torchscript": {
            "score": _time(lambda: sc.score(window), args.n),
            "score_and_grad": _time(lambda: sc.score_and_grad(window), args.n),
        },
        "anomaly_eager_baseline": eager,
        "intention_torchscript": _time(lambda: ip.predict(qw, qdw), args.n),
        "constant_velocity_numpy_baseline": _time(lambda: qw[-1] + h[:, None] * qdw[-1], args.n),
    }
    per_step = result["anomaly_torchscript"]["score_and_grad"]["median_us"] + result["intention_torchscript"]["median_us"]
    result["score_grad_plus_intention_share_of_10ms"] = round(per_step / 1e4, 4)
    emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
