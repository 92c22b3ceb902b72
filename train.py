#!/usr/bin/env python
"""Train the MyoArm-24 muscle controller with PPO (rsl-rl) on motion clips.

Examples:
    python train.py                                   # shipped synthetic library, CPU, 64 envs
    python train.py --motions synthetic/elbow_flexion --num-envs 32 --max-iterations 200
    python train.py --device cuda --num-envs 8192 --max-iterations 1500 --log-dir runs/gpu
    torchrun --nproc_per_node 2 train.py --device cuda --num-envs 8192   # one process per GPU, 8192 envs each
Prints one line per iteration (dataset RMSE per coordinate in rad), writes atomic checkpoints
LOG_DIR/model_latest.pt and the exported actor LOG_DIR/exported/policy.{pt,onnx}.
"""

import argparse
import sys

from atp_warp.cli import Parser, guarded, out_dir, parse_key_values, positive_int, positive_number, torch_device
from atp_warp.config import BadInput


@guarded
def main(argv=None):
    ap = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motions", default="synthetic", help="clip file, folder of clips, or library name")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--device", type=torch_device, default="cpu", help="cpu or cuda (cuda:N)")
    ap.add_argument("--physics", choices=["batched", "loop"], default=None,
                    help="batched = mujoco-warp; loop = mujoco C worlds in a loop (default: batched on cuda, loop on cpu)")
    ap.add_argument("--max-iterations", type=int, default=100)
    ap.add_argument("--max-minutes", type=positive_number, default=None, help="stop after this wall time (checkpoint + export)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", default=None,
                    help="checkpoint to continue from: model_latest.pt, or a train_state.pt (no optimizer state)")
    ap.add_argument("--init-policy", metavar="POLICY", default=None,
                    help="warm start: the actor of an exported policy.pt (e.g. assets/policy/policy.pt) or of a "
                         "checkpoint; the critic starts fresh (see --critic-warmup)")
    ap.add_argument("--critic-warmup", type=int, default=0, metavar="N",
                    help="train only the critic for the first N iterations (after --init-policy), without value "
                         "clipping")
    ap.add_argument("--critic-warmup-lr", type=float, default=None, metavar="LR",
                    help="learning rate of the critic warm-up (default: the configured one)")
    ap.add_argument("--log-dir", default="runs/muscle")
    ap.add_argument("--export-only", metavar="CKPT", default=None,
                    help="no training: export CKPT's actor to LOG_DIR/exported/policy.{pt,onnx} and its "
                         "resumable state without the optimizer to train_state.pt")
    ap.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (1 avoids oversubscription)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override configs/ppo.yaml, e.g. --set algorithm.num_learning_epochs=1")
    ap.add_argument("--task-set", action="append", metavar="KEY=VALUE", help="override configs/task.yaml fields")
    args = ap.parse_args(argv)
    if args.num_envs < 1 or args.max_iterations < 1:
        raise BadInput("--num-envs and --max-iterations must be >= 1")
    if args.critic_warmup < 0 or (args.critic_warmup_lr is not None and not args.critic_warmup_lr > 0):
        raise BadInput("--critic-warmup must be >= 0 and --critic-warmup-lr > 0")
    out_dir(args.log_dir, "--log-dir")
    import torch

    torch.set_num_threads(args.threads)
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.training import TrainArgs, actor_from_checkpoint, export_policy, load_checkpoint, train

    if args.export_only:
        from pathlib import Path

        state = load_checkpoint(args.export_only)  # BadInput unless a checkpoint of this policy
        paths = export_policy(actor_from_checkpoint(args.export_only, ckpt=state), Path(args.log_dir) / "exported",
                              state)
        print(f"exported {paths['policy.pt']}, {paths['policy.onnx']} and {paths['train_state.pt']}")
        return 0

    clips = resolve_motions(args.motions)
    res = train(TrainArgs(motions=clips, num_envs=args.num_envs, device=args.device, physics=args.physics,
                          max_iterations=args.max_iterations, seed=args.seed, resume=args.resume,
                          init_policy=args.init_policy, critic_warmup=args.critic_warmup,
                          critic_warmup_lr=args.critic_warmup_lr,
                          log_dir=args.log_dir, max_minutes=args.max_minutes, ppo_overrides=parse_key_values(args.set, "--set"),
                          task_overrides=parse_key_values(args.task_set, "--task-set")))
    if res["rank"] == 0:
        print(f"checkpoint {res['checkpoint']}; exported {res['exported']['policy.pt']} and {res['exported']['policy.onnx']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
