#!/usr/bin/env python
"""Train PPO with one policy shared by all UAVs (Stable-Baselines3 on the batched vector env).

    OMP_NUM_THREADS=1 python scripts/train_sb3.py --scenario random --timesteps 5000000 --out runs/ppo

Timesteps count agent-steps (one env step of N UAVs in B sub-envs = N*B).
``--backend supersuit`` trains through PettingZoo + SuperSuit instead.  Writes
DIR/model.zip (+ formation_sb3.json, the action scaling that SB3Policy reads),
DIR/best_model.zip, DIR/checkpoints/, DIR/progress.csv (+ TensorBoard events
when tensorboard is installed), DIR/monitor.csv, DIR/evaluations.json,
DIR/training_curve.png and DIR/training_summary.json (agent_steps_per_s,
wall_s, env_share).  Evaluate with

    python scripts/evaluate.py --policy sb3:DIR/model.zip --scenario paper_passage
"""

from __future__ import annotations

import argparse
import json
import sys

from baselines.cli import add_flags, changed_flags, flag_fields, flag_values
from baselines.imitation import ImitationSettings
from baselines.training import PPOSettings, TrainSettings, available_log_formats, progress_bar_available, train


def _parser() -> argparse.ArgumentParser:
    """The flags of every :func:`baselines.cli.setting` field of TrainSettings, PPOSettings and
    ImitationSettings, plus the env options and ``--out``, ``--imitate``, ``--quiet``."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/ppo", help="output folder")
    add_flags(p, TrainSettings, "train")
    add_flags(p.add_argument_group("PPO"), PPOSettings, "ppo")
    env = p.add_argument_group("env (FormationEnv keywords of the training envs)")
    env.add_argument("--weights", default="default", help="weight preset: default | paper")
    env.add_argument("--reward-scale", type=float, default=None, help="env reward_scale (default: the env's, 1)")
    env.add_argument("--random-pool", type=int, default=None, metavar="K",
                     help="random family: draw layouts from seeds 0..K-1 only (their structure plans are cached)")
    env.add_argument("--num-uavs", type=int, default=None, help="team size of the PPO envs (default: the scenario's)")
    g = p.add_argument_group("imitation (behaviour cloning + DAgger of a teacher before PPO)")
    g.add_argument("--imitate", default=None, metavar="TEACHER", help="teacher policy spec, e.g. mpc (off by default)")
    add_flags(g, ImitationSettings, "imitation")
    p.add_argument("--quiet", action="store_true", help="no SB3 stdout tables")
    return p


def settings_from_args(args: argparse.Namespace) -> TrainSettings:
    """The :class:`TrainSettings` of the parsed arguments (ValueError names a bad one)."""
    formats = available_log_formats()
    if args.quiet:
        formats = [f for f in formats if f != "stdout"]
    env_kwargs: dict = {"weights": args.weights}
    for key, value in (("reward_scale", args.reward_scale), ("num_uavs", args.num_uavs)):
        if value is not None:
            env_kwargs[key] = value
    if args.random_pool is not None:
        if args.random_pool < 1:
            raise ValueError(f"--random-pool must be >= 1, got {args.random_pool}")
        env_kwargs["random_pool"] = range(args.random_pool)
    train_kw = flag_values(args, TrainSettings, "train")
    imitation = None
    given = changed_flags(args, ImitationSettings, "imitation")
    if args.imitate is None and given:
        raise ValueError(f"{', '.join(given)} need --imitate TEACHER")
    if args.imitate is not None:
        try:
            imitation = ImitationSettings(teacher=args.imitate, scenario=train_kw["scenario"],
                                          **flag_values(args, ImitationSettings, "imitation"))
        except ValueError as e:
            flags = ", ".join(f for _, f, _ in flag_fields(ImitationSettings))
            raise ValueError(f"imitation flags: {e} ({flags})") from None
    return TrainSettings(**train_kw, env_kwargs=env_kwargs, imitation=imitation,
                         ppo=PPOSettings(**flag_values(args, PPOSettings, "ppo")),
                         log_formats=tuple(formats), verbose=0 if args.quiet else 1)


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    try:
        settings = settings_from_args(args)
    except ValueError as e:
        p.error(str(e))
    if "tensorboard" not in available_log_formats():
        print("note: tensorboard is not installed; logging csv + stdout only (pip install tensorboard)")
    if settings.progress_bar and not progress_bar_available():
        print("note: tqdm/rich not installed; no progress bar")
    try:
        r = train(settings, args.out)
    except (ValueError, FileNotFoundError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(r.summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
