"""SB3 callbacks of the training: evaluation on the J_d yardstick, where the time goes, episode
costs, the actor warm-up and the time budget."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from formation_env import FormationEnv

from ..sb3_policy import ActionScaling, SB3Policy

#: The evaluation metrics logged as ``eval/*`` and kept in ``evaluations.json``.
EVAL_KEYS = ("return_mean", "cost", "inside_fraction", "separation_violations", "min_separation",
             "reached_target", "steps", "uav_obstacle_hits")


class FormationEvalCallback(BaseCallback):
    """Every ``eval_freq`` vec steps (and at the end), run one episode of the current policy
    (deterministic) on a fixed seed and log ``eval/*`` (the J_d yardstick and the cost) to the SB3 logger."""

    def __init__(self, env: FormationEnv, scaling: ActionScaling, eval_freq: int, seed: int,
                 out: Path | None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.env, self.scaling, self.eval_freq, self.seed, self.out = env, scaling, eval_freq, seed, out
        self.history: list[dict[str, Any]] = []
        self.best = -np.inf
        self._last_eval_step = -1

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.evaluate()
        return True

    def _on_training_end(self) -> None:
        if self._last_eval_step != self.num_timesteps:
            self.evaluate()
            self.logger.dump(self.num_timesteps)

    def evaluate(self) -> dict[str, Any]:
        from formation_env.evaluation import run_episode

        t0 = time.perf_counter()
        policy = SB3Policy.from_model(self.model, self.scaling, deterministic=True)
        m, _ = run_episode(self.env, policy, seed=self.seed)
        row = {"timesteps": int(self.num_timesteps), "wall_s": time.perf_counter() - t0,
               **{k: m[k] for k in EVAL_KEYS if k in m}}
        for k in EVAL_KEYS:
            if k in m:
                self.logger.record(f"eval/{k}", float(m[k]))
        self.history.append(row)
        self._last_eval_step = self.num_timesteps
        if self.out is not None:
            (self.out / "evaluations.json").write_text(json.dumps(self.history, indent=1))
            if m["return_mean"] > self.best:
                self.model.save(self.out / "best_model.zip")
        self.best = max(self.best, m["return_mean"])
        return row


class EnvTimeCallback(BaseCallback):
    """Where the wall time goes: inside the env (``env_time()``: seconds so far, or None when it
    cannot be measured, e.g. SuperSuit workers), rollout collection and PPO updates; logged as ``perf/*``."""

    def __init__(self, env_time: Callable[[], float] | None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.env_time = env_time
        self.t_start = self._t_mark = time.perf_counter()
        self.env_s = self.wall_s = self.env0 = 0.0
        self.collect_s = self.update_s = 0.0

    def _on_training_start(self) -> None:
        self.t_start = self._t_mark = time.perf_counter()
        self.env0 = self.env_time() if self.env_time else 0.0

    def _measure(self) -> None:
        self.wall_s = time.perf_counter() - self.t_start
        if self.env_time:
            self.env_s = self.env_time() - self.env0

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        self.update_s += now - self._t_mark  # the previous update (and logging)
        self._t_mark = now

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        now = time.perf_counter()
        self.collect_s += now - self._t_mark
        self._t_mark = now
        self._measure()
        self.logger.record("perf/collect_s", self.collect_s)
        self.logger.record("perf/update_s", self.update_s)
        if self.env_time:
            self.logger.record("perf/env_s", self.env_s)
            self.logger.record("perf/env_share", self.env_s / max(self.wall_s, 1e-9))

    def _on_training_end(self) -> None:
        self.update_s += time.perf_counter() - self._t_mark
        self._measure()


class EpisodeCostCallback(BaseCallback):
    """Log ``rollout/ep_cost_mean`` and ``rollout/ep_raw_return_mean`` (per agent-episode, the
    last ``window`` finished ones) from the infos that :class:`~baselines.sb3_vec.SB3VecEnv` fills."""

    def __init__(self, window: int = 400) -> None:
        super().__init__(0)
        self.window = window
        self.costs: list[float] = []
        self.returns: list[float] = []

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is not None and dones.any():
            infos = self.locals["infos"]
            for k in np.flatnonzero(dones):
                if "raw_return" in infos[k]:
                    self.costs.append(infos[k]["cost"])
                    self.returns.append(infos[k]["raw_return"])
            del self.costs[:-self.window], self.returns[:-self.window]
        return True

    def _on_rollout_end(self) -> None:
        if self.costs:
            self.logger.record("rollout/ep_cost_mean", float(np.mean(self.costs)))
            self.logger.record("rollout/ep_raw_return_mean", float(np.mean(self.returns)))


class ActorWarmupCallback(BaseCallback):
    """Keep the actor (and ``log_std``) frozen while fewer than ``steps`` agent-steps were trained:
    the PPO updates of those rollouts fit the critic only."""

    def __init__(self, steps: int) -> None:
        super().__init__(0)
        self.steps = int(steps)

    def _freeze(self, frozen: bool) -> None:
        from ..imitation import actor_parameters

        for p in [*actor_parameters(self.model.policy), self.model.policy.log_std]:
            p.requires_grad_(not frozen)
        self.logger.record("train/actor_frozen", float(frozen))

    def _on_rollout_start(self) -> None:
        # Decided before the rollout is counted: the update that follows uses its data.
        self._freeze(self.num_timesteps < self.steps)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self._freeze(False)


class TimeBudgetCallback(BaseCallback):
    """Stop training once ``budget_s`` seconds of wall time have passed since training started."""

    def __init__(self, budget_s: float) -> None:
        super().__init__(0)
        self.budget_s = float(budget_s)
        self.t_start = time.perf_counter()
        self.stopped = False

    def _on_training_start(self) -> None:
        self.t_start = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self.t_start > self.budget_s:
            self.stopped = True
            return False
        return True

