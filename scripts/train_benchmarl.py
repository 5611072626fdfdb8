#!/usr/bin/env python
r"""Train a BenchMARL algorithm on the batched TorchRL env (one thread, CPU-sized settings).

    OMP_NUM_THREADS=1 .venv-clients/bin/python scripts/train_benchmarl.py --algorithm mappo \
        --scenario random --frames 200000 --out runs/benchmarl

The task is :class:`baselines.benchmarl_policy.FormationTask` over
:class:`formation_env.torchrl_env.FormationTorchRLEnv`: BenchMARL's ``n_envs_per_worker``
is the env's batch, so collection runs at the vector env's speed.  Writes, under DIR:
BenchMARL's own folder (csv logs, its json, config.pkl), ``policy.pt`` and
``benchmarl_settings.json`` (for ``scripts/evaluate.py --policy benchmarl:DIR``),
``summary.json`` (frames, wall s, frames/s, collection and training time, the final
evaluation's return and cost, every setting) and ``learning_curve.png``.
``--checkpoint-every F`` also snapshots the policy every F frames (whole batches) into
``DIR/checkpoints/frames_<frames>/`` (``policy.pt`` + ``benchmarl_settings.json``: each is a
``benchmarl:`` policy of its own).  ``--random-pool K`` trains on the ``random`` family's
training levels 0..K-1 (``num_levels=K``).  BenchMARL's defaults do not learn here; the reference
table's rows add ``--no-tanh-normal --init-std 0.37 --cost-penalty 1500 --gae-lambda 0.95
--minibatch-size 512 --minibatch-iters 5`` (and for MAPPO ``--critic-observations --critic-per-agent``;
``scripts/reference_training.py --row mappo --list`` prints the command; README §Reference results).

Evaluation (BenchMARL's, deterministic actions): ``--eval-episodes`` sub-envs fly one
episode each; the return is the mean over UAVs and episodes of the episode's reward sum,
in the env's unscaled units (divided by ``reward_scale``), the cost likewise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

T_START = time.perf_counter()
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere: baselines/ is beside scripts/
    sys.path.insert(0, str(ROOT))

ON_POLICY = ("mappo", "ippo")
ALGORITHMS = {"mappo": "MappoConfig", "ippo": "IppoConfig", "masac": "MasacConfig", "iddpg": "IddpgConfig"}
#: CPU-sized defaults (docs/model.md §Batched TorchRL env has the measurements behind them): a batch
#: of 256 sub-envs x 24 steps per iteration, 4 passes (epochs) over it in minibatches of 2048, MLPs
#: 128-128 (on-policy); off-policy: 32 gradient steps on 1024-frame samples per 6144 collected frames.
DEFAULTS = {"num_envs": 256, "frames_per_batch": 6144, "minibatch_size": 2048, "minibatch_iters": 4,
            "off_policy_steps": 32, "off_policy_batch": 1024, "memory_size": 300_000, "net_arch": "128,128"}
REWARD_SCALE = 1e-4  # see the README: value targets within the clip range


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    p.add_argument("--scenario", default="random", help="scenario name (random, paper_passage, ...) or JSON")
    p.add_argument("--frames", type=int, default=200_000, help="frames to collect (one frame = one sub-env step)")
    p.add_argument("--out", default="runs/benchmarl", help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=DEFAULTS["num_envs"], help="sub-envs of the training env")
    p.add_argument("--frames-per-batch", type=int, default=DEFAULTS["frames_per_batch"],
                   help="frames collected per iteration")
    p.add_argument("--minibatch-size", type=int, default=DEFAULTS["minibatch_size"], help="on-policy minibatch")
    p.add_argument("--minibatch-iters", type=int, default=DEFAULTS["minibatch_iters"],
                   help="on-policy passes (epochs) over each batch, in minibatches")
    p.add_argument("--off-policy-steps", type=int, default=DEFAULTS["off_policy_steps"],
                   help="off-policy gradient steps per iteration")
    p.add_argument("--off-policy-batch", type=int, default=DEFAULTS["off_policy_batch"],
                   help="off-policy sample size per gradient step")
    p.add_argument("--memory-size", type=int, default=DEFAULTS["memory_size"], help="off-policy replay frames")
    p.add_argument("--max-cycles", type=int, default=None, help="episode length (default: the scenario's)")
    p.add_argument("--reward-scale", type=float, default=REWARD_SCALE)
    p.add_argument("--eval-episodes", type=int, default=8, help="evaluation sub-envs (one episode each)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="frames between evaluations (default: half the run, so 3 evaluations; whole batches)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="FRAMES",
                   help="frames between policy snapshots in DIR/checkpoints/ (0: none; rounded up to whole batches)")
    p.add_argument("--random-pool", type=int, default=None, metavar="K",
                   help="family scenario: train on its levels 0..K-1 (num_levels=K; default: the env's 16)")
    p.add_argument("--net-arch", default=DEFAULTS["net_arch"], help="hidden layer sizes of policy and critic")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--cost-penalty", type=float, default=0.0,
                   help="training reward -= this * cost (unscaled units, as train_sb3.py's; the logged return "
                        "is the env's own)")
    p.add_argument("--init-std", type=float, default=1.0,
                   help="on-policy: the Gaussian policy's initial std (BenchMARL's biased softplus; 1.0: its default)")
    p.add_argument("--entropy-coef", type=float, default=0.0,
                   help="on-policy: entropy bonus (its TanhNormal estimate also penalizes saturated actions)")
    p.add_argument("--no-tanh-normal", action="store_true",
                   help="on-policy: a Gaussian policy (the env clips its actions, as SB3's) instead of "
                        "BenchMARL's TanhNormal")
    p.add_argument("--critic-observations", action="store_true",
                   help="mappo: the centralized critic sees every agent's observation, not the global state "
                        "(SI units, unnormalized)")
    p.add_argument("--critic-per-agent", action="store_true",
                   help="mappo: one critic per agent (a value per agent's own reward) instead of one shared "
                        "network whose single value every agent gets")
    p.add_argument("--gae-lambda", type=float, default=0.9, help="on-policy: GAE lambda (0.9: BenchMARL's default)")
    args = p.parse_args(argv)
    if args.frames < 1 or args.num_envs < 1 or args.frames_per_batch < args.num_envs:
        p.error("--frames and --num-envs must be >= 1 and --frames-per-batch >= --num-envs")
    if args.frames_per_batch % args.num_envs:
        p.error("--frames-per-batch must be a multiple of --num-envs")
    if args.reward_scale <= 0 or args.eval_episodes < 1:
        p.error("--reward-scale must be > 0 and --eval-episodes >= 1")
    if not (args.cost_penalty >= 0 and args.init_std > 0 and 0 < args.gae_lambda <= 1 and args.entropy_coef >= 0):
        p.error("--cost-penalty and --entropy-coef must be >= 0, --init-std > 0 and --gae-lambda in (0, 1]")
    if args.checkpoint_every < 0 or (args.random_pool is not None and args.random_pool < 1):
        p.error("--checkpoint-every must be >= 0 and --random-pool >= 1")
    return args


def experiment_config(args: argparse.Namespace, out: Path) -> Any:
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    batches = -(-args.frames // args.frames_per_batch)
    every = args.eval_every or max(1, batches // 2) * args.frames_per_batch
    every = max(args.frames_per_batch, every // args.frames_per_batch * args.frames_per_batch)
    cfg.max_n_frames, cfg.max_n_iters = batches * args.frames_per_batch, None
    cfg.lr = args.lr
    cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = args.frames_per_batch
    cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = args.num_envs
    cfg.on_policy_minibatch_size = min(args.minibatch_size, args.frames_per_batch)
    cfg.on_policy_n_minibatch_iters = args.minibatch_iters
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_train_batch_size = args.off_policy_steps, args.off_policy_batch
    cfg.off_policy_memory_size = args.memory_size
    cfg.evaluation, cfg.evaluation_interval, cfg.evaluation_episodes = True, every, args.eval_episodes
    cfg.render, cfg.loggers, cfg.create_json = False, ["csv"], True
    cfg.save_folder, cfg.checkpoint_interval, cfg.checkpoint_at_end = str(out), 0, False
    return cfg


#: Flags the summary records outside its "settings" (top level or the env keywords) or not at all (out).
RECORDED_ABOVE = ("algorithm", "scenario", "seed", "frames", "out", "max_cycles", "reward_scale")


def algorithm_config(args: argparse.Namespace) -> Any:
    """BenchMARL's config of ``args.algorithm`` with the on-policy flags applied."""
    import benchmarl.algorithms as algorithms

    algorithm = getattr(algorithms, ALGORITHMS[args.algorithm]).get_from_yaml()
    if args.algorithm in ON_POLICY:
        algorithm.scale_mapping, algorithm.lmbda = f"biased_softplus_{args.init_std}", args.gae_lambda
        algorithm.entropy_coef, algorithm.use_tanh_normal = args.entropy_coef, not args.no_tanh_normal
    if args.algorithm == "mappo":
        algorithm.share_param_critic = not args.critic_per_agent
    return algorithm


def task_config(args: argparse.Namespace, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The env keywords plus the training-only task keys (:class:`FormationTask`)."""
    config = dict(env_kwargs)
    if args.cost_penalty:
        config["cost_penalty"] = args.cost_penalty
    if args.critic_observations:
        config["critic_state"] = False
    return config


def build(args: argparse.Namespace, out: Path, env_kwargs: dict[str, Any], callbacks: list[Any]) -> Any:
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from baselines.benchmarl_policy import FormationTask

    model = MlpConfig.get_from_yaml()
    model.num_cells = [int(x) for x in args.net_arch.split(",") if x]
    return Experiment(task=FormationTask("formation", task_config(args, env_kwargs)),
                      algorithm_config=algorithm_config(args), model_config=model, critic_model_config=model,
                      seed=args.seed, config=experiment_config(args, out), callbacks=callbacks)


def plot_curve(curve: list[dict[str, float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    frames = [c["frames"] for c in curve]
    ax[0].plot(frames, [c["return"] for c in curve], "o-")
    ax[0].set(xlabel="frames", ylabel="evaluation return (per UAV, unscaled)", title=title)
    ax[1].plot(frames, [c["cost"] for c in curve], "o-", color="C3")
    ax[1].set(xlabel="frames", ylabel="evaluation cost (per UAV)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import torch

    torch.set_num_threads(1)
    from baselines.benchmarl_policy import PolicySnapshots, TrainingTimer, save_policy

    env_kwargs: dict[str, Any] = {"scenario": args.scenario, "reward_scale": args.reward_scale}
    if args.max_cycles is not None:
        env_kwargs["max_cycles"] = args.max_cycles
    if args.random_pool is not None:
        env_kwargs["num_levels"] = args.random_pool
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    timer = TrainingTimer(args.reward_scale, args.cost_penalty)
    callbacks: list[Any] = [timer]
    if args.checkpoint_every:
        callbacks.append(PolicySnapshots(out / "checkpoints", args.checkpoint_every, env_kwargs, args.algorithm))
    t_build = time.perf_counter()
    experiment = build(args, out, env_kwargs, callbacks)
    startup_s = time.perf_counter() - T_START
    build_s = time.perf_counter() - t_build
    experiment.run()
    if not timer.curve or timer.curve[-1]["frames"] != experiment.total_frames:
        experiment.evaluate()  # the final policy's evaluation
    wall_s = time.perf_counter() - T_START
    save_policy(experiment.policy, out, env_kwargs, args.algorithm, len(experiment.group_map["uav"]),
                int(experiment.observation_spec["uav", "observation"].shape[-1]))
    frames, s = experiment.total_frames, timer.seconds
    steady = frames - args.frames_per_batch
    summary = {
        "algorithm": args.algorithm, "scenario": args.scenario, "env": env_kwargs, "seed": args.seed,
        "frames": frames, "agent_steps": frames * len(experiment.group_map["uav"]),
        "wall_s": wall_s, "frames_per_s": frames / wall_s,
        "startup_s": startup_s, "experiment_build_s": build_s,
        "collection_s": s["collection"], "training_s": s["training"], "evaluation_s": s["evaluation"],
        "collection_frames_per_s": frames / s["collection"],
        "collection_frames_per_s_after_first_batch": (steady / (s["collection"] - timer.first_batch_s)
                                                      if steady > 0 else None),
        "final_eval_return": timer.curve[-1]["return"], "final_eval_cost": timer.curve[-1]["cost"],
        "curve": timer.curve,
        # every flag not already recorded above (a new flag lands here without being listed)
        "settings": {k: v for k, v in vars(args).items() if k not in RECORDED_ABOVE},
        "checkpoints": [c["frames"] for c in callbacks[-1].saved] if args.checkpoint_every else [],
        "torch_threads": torch.get_num_threads(), "benchmarl_folder": str(experiment.folder_name),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_curve(timer.curve, out / "learning_curve.png", f"BenchMARL {args.algorithm} on {args.scenario}")
    print(json.dumps({k: v for k, v in summary.items() if k not in ("curve", "settings")}, indent=1))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
