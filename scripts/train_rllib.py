#!/usr/bin/env python
"""Train PPO on Ray RLlib's new API stack.

    python scripts/train_rllib.py --scenario paper_passage --iterations 50 --out runs/rllib --num-env-runners 2

Two routes.  ``--route pettingzoo`` (default): the PettingZoo ParallelEnv through RLlib's
``ParallelPettingZooEnv``, every agent mapped to the module ``shared`` (what ``rllib:DIR``
evaluates).  ``--route vector``: each env runner steps ``--envs-per-runner`` sub-envs of the
native :class:`~formation_env.vector.FormationVectorEnv` in one call
(``gym_env_vectorize_mode="vector_entry_point"``), the team as one agent (observations of all
UAVs side by side, mean reward): RLlib's per-agent bookkeeping is what limits the first route,
so this one samples more than 10x faster (README).  Writes DIR/checkpoint_NNNNNN/
(``Algorithm.save_to_path``; every ``--checkpoint-every`` iterations and at the
end), DIR/formation_rllib.json (what :class:`baselines.rllib_policy.RLlibPolicy`
needs) and DIR/progress.jsonl (one line per iteration).  Without ``--address``
a local Ray instance is started; ``--address auto`` or ``--address HOST:6379``
joins a running cluster (``ray start --head`` on one machine, ``ray start
--address HOST:6379`` on the others; formation_env must be installed on each).
Evaluate with

    python scripts/evaluate.py --policy rllib:DIR --scenario paper_passage
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from baselines.rllib_policy import CHECKPOINT_PREFIX, MODULE_ID, write_settings

ENV_NAME = "formation_v0"
DEFAULT_MODULE_ID = "default_policy"  #: RLlib's module id for a single-agent env (the vector route)
VECTOR_ENV_NAME = "formation_team_vector"
ROUTES = ("vector", "pettingzoo")
#: Per-UAV-step rewards are ~-600 for random actions and ~+40 for the MPC.  1e-4 keeps the value
#: targets (gamma 0.99) within PPO's default vf_clip_param = 10: measured explained variance 0.5-0.8
#: in 10 iterations; at 1 or 1e-3 the clipped value loss sits at 10 and the explained variance near 0.
DEFAULT_REWARD_SCALE = 1e-4


def make_env(env_config: dict[str, Any]) -> Any:
    """RLlib env creator (runs inside every env runner, also on remote nodes)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import formation_env

    return ParallelPettingZooEnv(formation_env.parallel_env(**env_config))


def make_team_vector_env(env_config: dict[str, Any]) -> Any:
    """RLlib vector-env creator (``gym_env_vectorize_mode="vector_entry_point"``): RLlib passes
    ``num_envs`` in the config."""
    config = dict(env_config)
    return TeamVectorEnv(int(config.pop("num_envs", 1)), **config)


class TeamVectorEnv:
    """:class:`~formation_env.vector.FormationVectorEnv` with the team as one RLlib agent: observations
    ``(B, N * D)`` (the UAVs' rows side by side), actions ``(B, N * 2)``, reward the mean over UAVs,
    no infos (docs/model.md §Batched TorchRL env).  Built as a gymnasium VectorEnv subclass on first use."""

    def __new__(cls, num_envs: int, **kwargs: Any) -> Any:
        return _team_vector_class()(num_envs, **kwargs)


def _team_vector_class() -> type:
    import gymnasium
    import numpy as np
    from gymnasium.vector import VectorEnv
    from gymnasium.vector.utils import batch_space

    from formation_env.vector import FormationVectorEnv

    class _TeamVectorEnv(VectorEnv):
        def __init__(self, num_envs: int, **kwargs: Any) -> None:
            self.env = FormationVectorEnv(num_envs, **kwargs)
            self.num_envs, self.metadata = num_envs, dict(self.env.metadata)
            obs, act = self.env.single_observation_space, self.env.single_action_space
            self.single_observation_space = gymnasium.spaces.Box(obs.low.ravel(), obs.high.ravel(), dtype=np.float32)
            self.single_action_space = gymnasium.spaces.Box(act.low.ravel(), act.high.ravel(), dtype=np.float32)
            self.observation_space = batch_space(self.single_observation_space, num_envs)
            self.action_space = batch_space(self.single_action_space, num_envs)
            self._act_shape = (num_envs, *act.shape)

        def reset(self, *, seed: Any = None, options: Any = None) -> tuple[Any, dict]:
            obs, _ = self.env.reset(seed=seed, options=options)
            return obs.reshape(self.num_envs, -1), {}

        def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict]:
            obs, r, term, trunc, _ = self.env.step(np.asarray(actions, np.float32).reshape(self._act_shape))
            return obs.reshape(self.num_envs, -1), r.mean(1), term, trunc, {}

        def close_extras(self, **kwargs: Any) -> None:
            self.env.close()

    return _TeamVectorEnv


def build_config(args: argparse.Namespace, env_kwargs: dict[str, Any]) -> Any:
    """The PPOConfig, local learner, ``args.num_env_runners`` sampling actors.  Route ``vector``: the
    native vector env, ``--envs-per-runner`` sub-envs per runner, the team as one agent; route
    ``pettingzoo``: the ParallelEnv through ``ParallelPettingZooEnv``, one module shared by all UAVs."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    hidden = [int(x) for x in args.net_arch.split(",") if x]
    model = DefaultModelConfig(fcnet_hiddens=hidden)
    if args.route == "vector":
        config = (
            PPOConfig()
            .environment(VECTOR_ENV_NAME, env_config=env_kwargs, normalize_actions=True, clip_actions=False)
            .rl_module(rl_module_spec=RLModuleSpec(model_config=model))
            .env_runners(num_env_runners=args.num_env_runners, num_envs_per_env_runner=args.envs_per_runner,
                         gym_env_vectorize_mode="vector_entry_point", rollout_fragment_length="auto",
                         num_cpus_per_env_runner=1)
        )
    else:
        config = (
            PPOConfig()
            .environment(ENV_NAME, env_config=env_kwargs, normalize_actions=True, clip_actions=False)
            .multi_agent(policies={MODULE_ID}, policy_mapping_fn=lambda agent_id, episode, **kw: MODULE_ID)
            .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: RLModuleSpec(model_config=model)}))
            .env_runners(num_env_runners=args.num_env_runners, num_envs_per_env_runner=args.envs_per_runner,
                         rollout_fragment_length="auto", num_cpus_per_env_runner=1)
        )
    return (
        config
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=args.train_batch_size, minibatch_size=args.minibatch_size,
                  num_epochs=args.num_epochs, lr=args.lr, gamma=args.gamma, vf_clip_param=args.vf_clip)
        .debugging(seed=args.seed, log_level="WARN")
    )


def summary(i: int, result: dict[str, Any], wall: float) -> dict[str, Any]:
    """The numbers worth a line per iteration (None where RLlib reported none yet)."""
    runners, learners = result.get("env_runners", {}), result.get("learners", {})
    learner = learners.get(MODULE_ID) or learners.get(DEFAULT_MODULE_ID, {})
    sample_s = _number(result.get("timers", {}).get("env_runner_sampling_timer"))
    row = {"iteration": i, "env_steps": _number(runners.get("num_env_steps_sampled")),
           "episode_return_mean": _number(runners.get("episode_return_mean")),
           "episode_len_mean": _number(runners.get("episode_len_mean")),
           **{k: _number(learner.get(k)) for k in ("vf_loss", "vf_explained_var", "policy_loss", "entropy")},
           "sample_s": sample_s, "iteration_s": wall}
    # RLlib's sampling timer is smoothed over iterations (with remote runners it carries their start-up
    # for a while); steps over the whole iteration, the PPO update included, is the conservative rate.
    row["env_steps_per_s"] = row["env_steps"] / sample_s if row["env_steps"] and sample_s else None
    row["env_steps_per_iteration_s"] = row["env_steps"] / wall if row["env_steps"] and wall else None
    return row


def _number(v: Any) -> float | None:
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper_passage", help="scenario name (random, paper_passage, ...) or JSON")
    p.add_argument("--iterations", type=int, default=10, help="PPO iterations (algo.train() calls)")
    p.add_argument("--out", default="runs/rllib", help="output folder (checkpoints, settings, progress)")
    p.add_argument("--num-env-runners", type=int, default=0, help="sampling actors (0: sample in the driver)")
    p.add_argument("--route", choices=ROUTES, default="pettingzoo",
                   help="pettingzoo: one module shared by the UAVs (what rllib:DIR evaluates); "
                        "vector: the native vector env, the team as one agent (samples >10x faster)")
    p.add_argument("--envs-per-runner", type=int, default=None,
                   help="sub-envs per env runner (default: 64 on the vector route, 1 on pettingzoo)")
    p.add_argument("--address", default=None, help="join this Ray cluster (auto | HOST:PORT); default: local Ray")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reward-scale", type=float, default=DEFAULT_REWARD_SCALE, help="env reward_scale")
    p.add_argument("--max-cycles", type=int, default=None, help="training episode length (default: scenario's)")
    p.add_argument("--weights", default="default", help="weight preset: default | paper")
    p.add_argument("--train-batch-size", type=int, default=4000, help="steps per iteration (RLlib counts)")
    p.add_argument("--minibatch-size", type=int, default=1000)
    p.add_argument("--num-epochs", type=int, default=5)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--vf-clip", type=float, default=10.0, help="PPO vf_clip_param (in reward units)")
    p.add_argument("--net-arch", default="128,128", help="hidden layer sizes, comma-separated")
    p.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints (0: end only)")
    args = p.parse_args(argv)
    if args.iterations < 1 or args.num_env_runners < 0 or args.checkpoint_every < 0:
        p.error("--iterations must be >= 1, --num-env-runners and --checkpoint-every >= 0")
    if args.reward_scale <= 0:
        p.error("--reward-scale must be > 0")
    if args.envs_per_runner is None:
        args.envs_per_runner = 64 if args.route == "vector" else 1
    if args.envs_per_runner < 1:
        p.error("--envs-per-runner must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import ray
    from ray.tune.registry import register_env

    env_kwargs: dict[str, Any] = {"scenario": args.scenario, "weights": args.weights,
                                  "reward_scale": args.reward_scale}
    if args.max_cycles is not None:
        env_kwargs["max_cycles"] = args.max_cycles
    make_env(env_kwargs).close()  # a bad scenario or keyword fails here, before Ray starts
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        # "local": a fresh instance even where a `ray start` left its address behind.
        ray.init(address="local", num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    register_env(ENV_NAME, make_env)
    register_env(VECTOR_ENV_NAME, make_team_vector_env)
    config = build_config(args, env_kwargs)
    settings = write_settings(out, env_kwargs, config.normalize_actions, config.clip_actions)
    if args.route == "vector":  # the team module: rllib:DIR cannot fly it yet (it acts per UAV)
        written = json.loads(settings.read_text())
        settings.write_text(json.dumps({**written, "module_id": DEFAULT_MODULE_ID, "route": "vector"}, indent=2))
    algo = config.build_algo()
    try:
        with open(out / "progress.jsonl", "a") as log:
            for i in range(1, args.iterations + 1):
                t0 = time.perf_counter()
                row = summary(i, algo.train(), time.perf_counter() - t0)
                log.write(json.dumps(row) + "\n")
                log.flush()
                print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                      flush=True)
                if i == args.iterations or (args.checkpoint_every and i % args.checkpoint_every == 0):
                    path = algo.save_to_path(str(out / f"{CHECKPOINT_PREFIX}{i:06d}"))
                    print(f"checkpoint: {path}")
    finally:
        algo.stop()
        ray.shutdown()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # torch threads fight over small CPUs (see the README)
    sys.exit(main())
