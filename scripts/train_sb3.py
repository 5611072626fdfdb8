#!/usr/bin/env python
"""Train PPO with one policy shared by all UAVs (SuperSuit + Stable-Baselines3).

    python scripts/train_sb3.py --scenario random --timesteps 2000000 --out runs/ppo --seed 0 --n-envs 16

Timesteps count agent-steps (one env step of N UAVs in K copies = N*K).  Writes
DIR/model.zip (+ formation_sb3.json, the action scaling that SB3Policy reads),
DIR/best_model.zip, DIR/checkpoints/, DIR/progress.csv (+ TensorBoard events
when tensorboard is installed), DIR/monitor.csv, DIR/evaluations.json and
DIR/training_curve.png.  Evaluate with

    python scripts/evaluate.py --policy sb3:DIR/model.zip --scenario paper_passage
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from baselines.training import available_log_formats, progress_bar_available, train  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="random", help="scenario name (random, paper_passage, ...) or JSON path")
    p.add_argument("--timesteps", type=int, default=1_000_000, help="total agent-steps")
    p.add_argument("--out", default="runs/ppo", help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=16, help="env copies (each gives N SB3 envs, one per UAV)")
    p.add_argument("--num-cpus", type=int, default=0, help="worker processes for the copies (0/1: in-process)")
    p.add_argument("--max-cycles", type=int, default=None, help="training episode length (default: scenario's)")
    p.add_argument("--weights", default="default", help="weight preset: default | paper")
    p.add_argument("--n-steps", type=int, default=256, help="rollout steps per agent")
    p.add_argument("--batch-size", type=int, default=2048)
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--net-arch", default="128,128", help="hidden layer sizes, comma-separated")
    p.add_argument("--no-reward-norm", action="store_true", help="do not normalise rewards with VecNormalize")
    p.add_argument("--checkpoint-every", type=int, default=500_000, help="agent-steps between checkpoints (0: off)")
    p.add_argument("--eval-every", type=int, default=200_000, help="agent-steps between evaluations (0: end only)")
    p.add_argument("--eval-scenario", default=None, help="evaluation scenario (default: --scenario)")
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--torch-threads", type=int, default=None)
    p.add_argument("--time-budget", type=float, default=None, metavar="MINUTES",
                   help="stop early after this many minutes of training (the model is still saved)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="no SB3 stdout tables")
    args = p.parse_args(argv)
    if args.timesteps < 1:
        p.error("--timesteps must be >= 1")
    if args.n_envs < 1 or args.num_cpus < 0:
        p.error("--n-envs must be >= 1 and --num-cpus >= 0")
    try:
        net_arch = tuple(int(x) for x in args.net_arch.split(",") if x)
    except ValueError:
        p.error(f"--net-arch must be comma-separated integers, got {args.net_arch!r}")

    formats = available_log_formats()
    if "tensorboard" not in formats:
        print("note: tensorboard is not installed; logging csv + stdout only (pip install tensorboard)")
    if not args.no_progress and not progress_bar_available():
        print("note: tqdm/rich not installed; no progress bar")
    if args.quiet:
        formats = [f for f in formats if f != "stdout"]
    try:
        r = train(
            args.scenario, args.timesteps, args.out, seed=args.seed, n_envs=args.n_envs, num_cpus=args.num_cpus,
            max_cycles=args.max_cycles, env_kwargs={"weights": args.weights}, n_steps=args.n_steps,
            batch_size=args.batch_size, n_epochs=args.n_epochs, learning_rate=args.lr, gamma=args.gamma,
            ent_coef=args.ent_coef, net_arch=net_arch, normalize_reward=not args.no_reward_norm,
            checkpoint_every=args.checkpoint_every, eval_every=args.eval_every, eval_scenario=args.eval_scenario,
            eval_seed=args.eval_seed, progress_bar=not args.no_progress, log_formats=formats,
            verbose=0 if args.quiet else 1, torch_threads=args.torch_threads,
            time_budget_s=None if args.time_budget is None else 60.0 * args.time_budget,
        )
    except (ValueError, FileNotFoundError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    summary = {
        "model": str(r.model_path), "timesteps": r.timesteps, "wall_s": round(r.wall_s, 1), "fps": round(r.fps),
        "env_step_s": None if r.env_step_s is None else round(r.env_step_s, 1),
        "env_share": None if r.env_share is None else round(r.env_share, 3),
        "final_eval": r.evaluations[-1] if r.evaluations else None,
    }
    print(json.dumps(summary, indent=1))
    (Path(args.out) / "train_summary.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
