"""Deterministic tracking with and without the MeanActivation head (docs/design.md, "mean activation"): the same
actor played twice on the same clips from their first frame (mujoco C, one core, as ``play.py``), once with the
plain MLP mean as its action, once with the head of action std ``--std`` (the actor's std when the policy file
has a head, else this value for every muscle); with ``--sampled`` a third time as PPO trained it, the action
x = mean + std·ε with seeded ε ~ N(0, 1) at every control step (``sampled``). Also per clip: the worst 10-s
window, the share of the excitations at the bounds 0 and 1, and the median |x| of the raw actions; and the µs
per NumpyPolicy call of plain and head (``policy_call_us``, the plain one the baseline, same run).
JSON to stdout / --out.

    python bench/mean_activation.py --policy assets/policy/policy.pt --std 0.519756 --motions synthetic:heldout
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

import numpy as np

from _common import cpu_name, emit, worst_window
from atp_warp.cli import Parser, guarded
from atp_warp.config import policy_label


def _pair(policy_path: str | None, std: float | None):
    """(plain, with head) NumpyPolicy of the policy file; the head's std is the file's own or ``std``."""
    import torch

    from atp_warp.config import BadInput
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.tasks.imitation import OBS_DIM
    from atp_warp.tasks.policy_io import SHIPPED_POLICY, deterministic_jit, load_policy
    from atp_warp.tasks.training import _policy_state_dict, actor_from_checkpoint

    path = policy_path or SHIPPED_POLICY
    load_policy(path)  # BadInput for a file that is not a policy of this shape
    sd = _policy_state_dict(path)
    if "distribution.std_param" not in sd:
        if std is None:
            raise BadInput(f"{path}: has no action std; give --std")
        sd["distribution.std_param"] = torch.full((24,), float(std))
    actor = actor_from_checkpoint(path, ckpt={"actor_state_dict": sd, "obs_dim": OBS_DIM})
    head = NumpyPolicy(deterministic_jit(actor))
    plain = copy.copy(head)
    plain.head = None  # the MLP's mean as the action (what exports without a head do)
    return plain, head, sd["distribution.std_param"].tolist()


def _recording(pol, noise_std=None, seed: int = 0):
    """``pol`` (a NumpyPolicy) that also keeps its raw actions x in ``.x``; with ``noise_std`` [24] it adds
    noise_std·ε, ε ~ N(0, 1) seeded, to every action (the stochastic policy of the training)."""
    from atp_warp.control.torque_ref import NumpyPolicy

    std = None if noise_std is None else np.asarray(noise_std, dtype=float)

    class Recording(NumpyPolicy):
        def __init__(self):
            self.__dict__.update(pol.__dict__)
            self.x, self.rng = [], np.random.default_rng(seed)

        def __call__(self, obs):
            x = NumpyPolicy.__call__(self, obs)
            if std is not None:
                x = x + std * self.rng.standard_normal(x.shape)
            self.x.append(x[0])
            return x

    return Recording()


def _call_us(pols: dict, calls: int = 2000, rounds: int = 5) -> dict:
    """Median µs per call of each NumpyPolicy on one observation (the 200-Hz lane's batch of 1), the policies
    interleaved round by round so that load on the machine hits both alike."""
    from atp_warp.control.torque_ref import single_thread_blas
    from atp_warp.tasks.imitation import OBS_DIM

    single_thread_blas()  # as TorqueReference (the one-core lane)
    obs = np.random.default_rng(0).standard_normal((1, OBS_DIM))
    t = {k: [] for k in pols}
    for _ in range(rounds):
        for k, pol in pols.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                pol(obs)
            t[k].append((time.perf_counter() - t0) / calls * 1e6)
    return {k: float(np.median(v)) for k, v in t.items()}


def compare(policy_path: str | None, std: float | None, motions: str, seconds: float | None,
            sampled: bool = False) -> dict:
    from atp_warp.tasks.imitation import TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.playback import track

    cfg = TaskConfig.from_yaml()
    o, sc = cfg.action_offset, cfg.action_scale
    window = int(round(10.0 / cfg.control_dt))
    plain, head, stds = _pair(policy_path, std)
    call_us = _call_us({"plain": plain, "head": head})
    modes = {"plain": (plain, None), "head": (head, None)} | ({"sampled": (plain, stds)} if sampled else {})
    rows = {}
    for c in resolve_motions(motions):
        row = {}
        for name, (pol, noise) in modes.items():
            rec = _recording(pol, noise)  # sampled: the same noise sequence for every clip
            r = track(c, rec, seconds=seconds, task_cfg=cfg)
            x = np.array(rec.x)
            u = o + sc * x
            row[name] = {"rmse_mean_rad": r["rmse_mean_rad"], "rmse_rad": r["rmse_rad"],
                         "worst_10s_window_rad": worst_window(r["_series"]["q_h"] - r["_series"]["q_ref"], window,
                                                               mean_over_coordinates=True),
                         "u_at_0": float(np.mean(u <= 0.0)), "u_at_1": float(np.mean(u >= 1.0)),
                         "median_abs_x": float(np.median(np.abs(x)))}
        row["seconds"] = r["seconds"]
        rows[c.name] = row
        print(f"{c.name:20s}", *(f"{k} {row[k]['rmse_mean_rad']:.4f}" for k in modes), file=sys.stderr, flush=True)
    mean = {k: float(np.mean([r[k]["rmse_mean_rad"] for r in rows.values()])) for k in modes}
    return {"policy": policy_label(policy_path), "std": stds, "motions": motions, "seconds": seconds,
            "mean_over_clips_rad": mean, "policy_call_us": call_us, "cpu": cpu_name(), "clips": rows}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=None, help="policy file (default: the shipped one)")
    ap.add_argument("--std", type=float, default=None, help="action std for a policy file without a head")
    ap.add_argument("--motions", default="synthetic:heldout")
    ap.add_argument("--seconds", type=float, default=None, help="play at most this long per clip (default: all)")
    ap.add_argument("--sampled", action="store_true", help="also play the stochastic policy (seeded noise)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    emit({"bench": "mean_activation", **compare(args.policy, args.std, args.motions, args.seconds, args.sampled)},
         args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
