#!/usr/bin/env python
"""Track a motion with the muscle controller and report the per-joint RMSE and the anatomical torque τ_h.

Examples:
    python play.py                                              # shipped policy, a held-out library clip, CPU
    python play.py --motion synthetic/elbow_flexion --json out/play.json --rrd out/play.rrd
    python play.py --motion my_clip.npz --checkpoint runs/muscle/model_latest.pt --backend cuda
Writes CONTRACTS §2 JSON with --json; prints a table of RMSE per joint (Sh1, Sh2, Sh3, Elb) in rad.
"""

import argparse
import json
import sys

from atp_warp.cli import Parser, guarded, out_file, positive_number
from atp_warp.config import atomic_write


@guarded
def main(argv=None):
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motion", default="synthetic/free_motion_00",
                    help="clip file, folder, or library name (default: the held-out 5-minute free-motion clip)")
    ap.add_argument("--checkpoint", default=None, help="policy.pt (TorchScript) or model_*.pt; default: assets/policy")
    ap.add_argument("--backend", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--seconds", type=positive_number, default=None, help="track at most this long per clip")
    ap.add_argument("--json", default=None, help="write the CONTRACTS §2 JSON here (first clip)")
    ap.add_argument("--rrd", default=None, help="write a rerun recording of the first clip here")
    ap.add_argument("--clip-to-range", action="store_true", help="clip out-of-range angles instead of rejecting")
    args = ap.parse_args(argv)
    out_file(args.json, "--json")
    import torch

    torch.set_num_threads(1)
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.playback import rmse_table, track
    from atp_warp.tasks.policy_io import load_policy

    clips = resolve_motions(args.motion, clip_to_range=args.clip_to_range)
    device = "cuda:0" if args.backend == "cuda" else "cpu"
    policy = load_policy(args.checkpoint, device=device)
    rows = []
    for i, clip in enumerate(clips):
        logger = None
        if args.rrd and i == 0:
            from atp_warp.sim.myoarm import build_model
            from atp_warp.viz.rerun_log import RolloutLogger

            logger = RolloutLogger(build_model(), args.rrd)
        rows.append(track(clip, policy, args.backend, seconds=args.seconds, logger=logger))
        if logger is not None:
            logger.close()
    print(rmse_table(rows))
    if args.json:
        out = {k: v for k, v in rows[0].items() if not k.startswith("_")}
        out["motion"] = args.motion if len(clips) == 1 else f"{args.motion}:{rows[0]['motion']}"
        if len(rows) > 1:  # an addition to CONTRACTS §2: every clip's numbers and their mean
            out["clips"] = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
            out["rmse_mean_over_clips_rad"] = sum(r["rmse_mean_rad"] for r in rows) / len(rows)
        atomic_write(args.json, json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
