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

from baselines.imitation import ImitationSettings
from baselines.training import (
    ACTIVATIONS,
    BACKENDS,
    ENCODERS,
    PPOSettings,
    TrainSettings,
    available_log_formats,
    progress_bar_available,
    train,
)

DEFAULT, PPO_DEFAULT, IMITATION_DEFAULT = TrainSettings(), PPOSettings(), ImitationSettings()
#: argparse dest -> default of the flags that only apply with --imitate
IMITATION_FLAGS = {"team_sizes": ",".join(map(str, IMITATION_DEFAULT.team_sizes)),
                   "imitation_samples": IMITATION_DEFAULT.samples, "dagger_rounds": IMITATION_DEFAULT.dagger_rounds,
                   "dagger_samples": IMITATION_DEFAULT.dagger_samples, "imitation_epochs": IMITATION_DEFAULT.epochs,
                   "dart_noise": IMITATION_DEFAULT.noise}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    a = p.add_argument
    a("--scenario", default="random", help="scenario name (random, paper_passage, ...) or JSON path")
    a("--timesteps", type=int, default=DEFAULT.timesteps, help="total agent-steps")
    a("--out", default="runs/ppo", help="output folder")
    a("--seed", type=int, default=0)
    a("--backend", choices=BACKENDS, default=DEFAULT.backend)
    a("--n-envs", type=int, default=DEFAULT.n_envs, help="sub-envs (each gives N SB3 envs, one per UAV)")
    a("--num-cpus", type=int, default=0, help="supersuit backend: worker processes (0/1: in-process)")
    a("--max-cycles", type=int, default=None, help="training episode length (default: scenario's)")
    a("--weights", default="default", help="weight preset: default | paper")
    a("--cost-penalty", type=float, default=0.0, help="training reward -= this * info['cost'] (safety shaping)")
    a("--n-steps", type=int, default=PPO_DEFAULT.n_steps, help="rollout steps per agent")
    a("--batch-size", type=int, default=PPO_DEFAULT.batch_size)
    a("--n-epochs", type=int, default=PPO_DEFAULT.n_epochs)
    a("--lr", type=float, default=PPO_DEFAULT.learning_rate)
    a("--gamma", type=float, default=PPO_DEFAULT.gamma)
    a("--ent-coef", type=float, default=PPO_DEFAULT.ent_coef)
    a("--net-arch", default=",".join(map(str, PPO_DEFAULT.net_arch)), help="hidden layer sizes, comma-separated")
    a("--log-std-init", type=float, default=PPO_DEFAULT.log_std_init, help="initial log std of the Gaussian policy")
    a("--no-reward-norm", action="store_true", help="do not normalise rewards with VecNormalize")
    a("--encoder", choices=ENCODERS, default=PPO_DEFAULT.encoder, help="slots: permutation-invariant neighbour encoder")
    a("--activation", choices=ACTIVATIONS, default=PPO_DEFAULT.activation)
    a("--target-kl", type=float, default=None, help="SB3 target_kl (early stop of an update's epochs)")
    a("--clip-range", type=float, default=PPO_DEFAULT.clip_range)
    a("--reward-scale", type=float, default=None, help="env reward_scale (default: the env's, 1)")
    a("--random-pool", type=int, default=None, metavar="K",
      help="random family: draw layouts from seeds 0..K-1 only (their structure plans are cached)")
    a("--num-uavs", type=int, default=None, help="team size of the PPO envs (default: the scenario's)")
    g = p.add_argument_group("imitation (behaviour cloning + DAgger of a teacher before PPO)")
    g.add_argument("--imitate", default=None, metavar="TEACHER", help="teacher policy spec, e.g. mpc (off by default)")
    g.add_argument("--team-sizes", default=IMITATION_FLAGS["team_sizes"],
                   help="team sizes drawn for the teacher's episodes")
    g.add_argument("--imitation-samples", type=int, default=IMITATION_DEFAULT.samples, help="agent-steps, round 0")
    g.add_argument("--dagger-rounds", type=int, default=IMITATION_DEFAULT.dagger_rounds)
    g.add_argument("--dagger-samples", type=int, default=IMITATION_DEFAULT.dagger_samples, help="agent-steps per round")
    g.add_argument("--imitation-epochs", type=int, default=IMITATION_DEFAULT.epochs)
    g.add_argument("--dart-noise", type=float, default=IMITATION_DEFAULT.noise)
    g.add_argument("--actor-warmup", type=int, default=0, help="PPO agent-steps that train the critic only")
    a("--checkpoint-every", type=int, default=DEFAULT.checkpoint_every, help="agent-steps between checkpoints (0: off)")
    a("--eval-every", type=int, default=DEFAULT.eval_every, help="agent-steps between evaluations (0: end only)")
    a("--eval-scenario", default=None, help="evaluation scenario (default: --scenario)")
    a("--eval-seed", type=int, default=0)
    a("--torch-threads", type=int, default=DEFAULT.torch_threads)
    a("--time-budget", type=float, default=None, metavar="MINUTES",
      help="stop early after this many minutes of training (the model is still saved)")
    a("--no-progress", action="store_true", help="no progress bar")
    a("--quiet", action="store_true", help="no SB3 stdout tables")
    return p


def settings_from_args(args: argparse.Namespace) -> TrainSettings:
    """The :class:`TrainSettings` of the parsed arguments (ValueError names a bad one)."""
    try:
        net_arch = tuple(int(x) for x in args.net_arch.split(",") if x)
    except ValueError:
        raise ValueError(f"--net-arch must be comma-separated integers, got {args.net_arch!r}") from None
    formats = available_log_formats()
    if args.quiet:
        formats = [f for f in formats if f != "stdout"]
    ppo = PPOSettings(n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs,
                      learning_rate=args.lr, gamma=args.gamma, ent_coef=args.ent_coef, net_arch=net_arch,
                      log_std_init=args.log_std_init, clip_range=args.clip_range, target_kl=args.target_kl,
                      normalize_reward=not args.no_reward_norm, encoder=args.encoder, activation=args.activation)
    env_kwargs: dict = {"weights": args.weights}
    for key, value in (("reward_scale", args.reward_scale), ("num_uavs", args.num_uavs)):
        if value is not None:
            env_kwargs[key] = value
    if args.random_pool is not None:
        if args.random_pool < 1:
            raise ValueError(f"--random-pool must be >= 1, got {args.random_pool}")
        env_kwargs["random_pool"] = range(args.random_pool)
    imitation = None
    given = [f"--{k.replace('_', '-')}" for k, v in IMITATION_FLAGS.items() if getattr(args, k) != v]
    if args.imitate is None and given:
        raise ValueError(f"{', '.join(given)} need --imitate TEACHER")
    if args.imitate is not None:
        try:
            sizes = tuple(int(x) for x in args.team_sizes.split(",") if x)
        except ValueError:
            raise ValueError(f"--team-sizes must be comma-separated integers, got {args.team_sizes!r}") from None
        try:
            imitation = ImitationSettings(
                teacher=args.imitate, scenario=args.scenario, team_sizes=sizes, samples=args.imitation_samples,
                noise=args.dart_noise, dagger_rounds=args.dagger_rounds, dagger_samples=args.dagger_samples,
                epochs=args.imitation_epochs)
        except ValueError as e:
            raise ValueError(f"imitation flags: {e} (--team-sizes, --imitation-samples, --dagger-rounds, "
                             "--dagger-samples, --imitation-epochs, --dart-noise)") from None
    return TrainSettings(
        scenario=args.scenario, timesteps=args.timesteps, seed=args.seed, backend=args.backend, n_envs=args.n_envs,
        num_cpus=args.num_cpus, max_cycles=args.max_cycles, env_kwargs=env_kwargs,
        imitation=imitation, actor_warmup=args.actor_warmup,
        cost_penalty=args.cost_penalty, ppo=ppo, checkpoint_every=args.checkpoint_every,
        eval_every=args.eval_every, eval_scenario=args.eval_scenario, eval_seed=args.eval_seed,
        torch_threads=args.torch_threads, progress_bar=not args.no_progress, log_formats=tuple(formats),
        verbose=0 if args.quiet else 1,
        time_budget_s=None if args.time_budget is None else 60.0 * args.time_budget)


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
