"""What the exoskeleton delivers of a policy's torque reference in the EMG study's ATP condition, and why.

Per policy (the pipeline's τ_h source) and task (default: the static tasks of configs/emg.yaml), one study trial
(seed 0, repetition 0) under ``atp`` and under ``no_exo``, with the study's simulated wearer (configs/emg.yaml
``wearer_policy``, or ``--wearer-policy``; ``--wearer-policy same`` drives the wearer with each policy itself, as
the study did before session 16), over the trial's EMG window:
- ``tau_h``: the pipeline's anatomical torque reference (TorqueReference inside the pipeline) on the 4 coordinates,
  mean and std over its 200-Hz samples; ``tau_d``: the refined torque on the 5 exo joints (wearer side);
- ``delivered``: the cuffs' mean torque on the wearer's coordinates (what the study calls ``assist_tau_h_nm``);
- ``lam_f``: the torque tank's applied scale λ_f (1: the controller tracks τ_d in full), mean and min, and the
  tank energy's minimum H_f;
- the summed activation of the 24 muscles with the exo (``atp``) and without (``no_exo``).

    python bench/atp_delivery.py --policy assets/policy/policy.pt --out bench/results/atp_delivery.json
"""

from __future__ import annotations

import argparse
import sys
from types import SimpleNamespace

import numpy as np

from _common import emit
from atp_warp.cli import Parser, guarded


def trial(policy_path: str | None, task: str, wearer_path) -> dict:
    from atp_warp.config import load_config
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.studies.emg import condition_alpha, plan, study_assistance, trial_imu_seed
    from atp_warp.studies.wearer import Wearer, run_trial
    from atp_warp.tasks.policy_io import load_policy

    cfg = load_config("emg")
    _, _, _, _, trials = plan(cfg, SimpleNamespace(tasks=task, conditions="atp", seeds="0", repetitions=1))
    tr = trials[0]
    policy = NumpyPolicy(load_policy(policy_path))
    wearer = Wearer(NumpyPolicy(load_policy(wearer_path)))
    assist = study_assistance(cfg, policy)
    lam, energy, loops = [], [], []

    def probe(k, step):
        c = step.loop.ctrl.ctrl
        lam.append(c.lam_f)
        energy.append(c.H_f)
        loops[:] = [step.loop]

    seed = trial_imu_seed(tr)  # as the EMG study (matters only with the pipeline config's imu_noise_rad > 0)
    log = run_trial("atp", wearer, tr.clip, assist, condition_alpha(cfg, "atp"), probe=probe, imu_seed=seed)
    free = run_trial("no_exo", wearer, tr.clip, assist, 1.0, imu_seed=seed)
    lo, hi = tr.window_s
    sel = (log.t >= lo - 1e-9) & (log.t <= hi + 1e-9)
    rec = loops[0].pipeline.records  # the refiner steps (200 Hz)
    t = np.array([r.t for r in rec])
    rs = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    tau_h = np.array([r.tau_h for r in rec])[rs]
    tau_d = np.array([r.tau_d for r in rec])[rs]
    lam, energy = np.array(lam)[sel], np.array(energy)[sel]
    return {"window_s": [lo, hi],
            "tau_h": {"mean": tau_h.mean(0).tolist(), "std": tau_h.std(0).tolist()},
            "tau_d": {"mean": tau_d.mean(0).tolist(), "std": tau_d.std(0).tolist()},
            "delivered": log.tau_h[sel].mean(0).tolist(),
            "lam_f": {"mean": float(lam.mean()), "min": float(lam.min())}, "H_f_min": float(energy.min()),
            "sum_activation": {"atp": float(log.act[sel].sum(1).mean()), "no_exo": float(free.act[sel].sum(1).mean())}}


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[], help="a policy (repeatable; default: the shipped one)")
    ap.add_argument("--wearer-policy", default=None,
                    help="the simulated wearer's policy (default: the study's; 'same': each policy itself)")
    ap.add_argument("--tasks", default=None, help="comma-separated tasks (default: the static ones)")
    ap.add_argument("--out", help="JSON file (default: stdout)")
    a = ap.parse_args(argv)
    from atp_warp.config import file_sha256, load_config, repo_relative
    from atp_warp.studies.emg import select_tasks, static_tasks, wearer_policy
    from atp_warp.tasks.policy_io import SHIPPED_POLICY, load_policy

    cfg = load_config("emg")
    tasks = select_tasks(cfg, a.tasks) or [t.key for t in static_tasks(cfg)]
    policies = a.policy or [None]
    for p in policies:
        load_policy(p)  # a bad file: one line, exit 2, before any trial
    same = a.wearer_policy == "same"
    fixed = None if same else wearer_policy(cfg, a.wearer_policy)
    if fixed is not None:
        load_policy(fixed)

    def sha(p):
        return file_sha256(p or SHIPPED_POLICY)

    res = {p or "shipped": {"sha256": sha(p), "wearer": repo_relative((p or SHIPPED_POLICY) if same else fixed),
                            "wearer_sha256": sha(p) if same else sha(fixed),
                            **{k: trial(p, k, p if same else fixed) for k in tasks}} for p in policies}
    emit({"bench": "atp delivery", "policies": res, "command": "python bench/atp_delivery.py " + " ".join(sys.argv[1:])},
         a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
