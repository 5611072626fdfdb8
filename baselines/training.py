"""Train PPO with one policy shared by all UAVs (parameter sharing), on the batched vector env by default.

``train(TrainSettings(...), out)`` builds one of two env stacks:

- ``backend="vector"`` (default)::

      formation_env.vector.FormationVectorEnv(n_envs)      (B sub-envs x N UAVs, one batched step)
        -> baselines.sb3_vec.SB3VecEnv                     (B*N SB3 envs, actions in [-1, 1])
        -> VecMonitor (DIR/monitor.csv: raw return and summed cost per agent-episode)
        -> VecNormalize(norm_obs=False, norm_reward=True)  (optional)

- ``backend="supersuit"``, PettingZoo's SB3 tutorial recipe::

      FormationEnv -> ScaledActionEnv -> supersuit.pettingzoo_env_to_vec_env_v1
        -> supersuit.concat_vec_envs_v1(n_envs copies, num_cpus) -> VecMonitor -> VecNormalize

and trains SB3's PPO on it with checkpoints, an evaluation callback on the
J_d yardstick (:func:`formation_env.evaluation.run_episode` on a fixed seed)
and csv/stdout (+ TensorBoard when installed) logs.  Timesteps are
*agent*-steps: one env step of ``N`` UAVs in ``n_envs`` copies counts ``N * n_envs``.

Speed: the PPO update is the bottleneck (SB3 on a zero-cost dummy env of the
same shape runs at roughly the same rate, see ``scripts/benchmark.py --only
train``), so the defaults use large rollouts and 4096-sample minibatches.
Torch runs on ``torch_threads`` (default 1) intra-op threads: on a busy
2-core machine, 2 OpenMP threads made one update ~60x slower.  Also export
``OMP_NUM_THREADS=1`` before starting Python, so the OpenMP pool itself starts small.

Seeding: sub-env (or SuperSuit copy) ``k`` is reset with ``seed + k`` and SB3's
``set_random_seed(seed)`` runs before the model is built: the same seed gives
the same rollouts and the same parameters.

``imitation`` (:class:`baselines.imitation.ImitationSettings`) first fits the
actor to a teacher, by default the ``mpc`` baseline (behaviour cloning with
DART noise, then DAgger rounds; docs/model.md §Learned policy); with
``timesteps=0`` that is all the training.  The shipped model is made this way.

``cost_penalty`` subtracts ``cost_penalty * info["cost"]`` (the Safety-Gymnasium
cost: near miss closer than d1, UAV inside an obstacle) from the training reward
only; evaluations and ``monitor.csv``'s ``raw_return`` use the env's reward.

Files in ``DIR``: ``model.zip``, ``formation_sb3.json`` (the action scaling and
training settings, read by :class:`baselines.sb3_policy.SB3Policy`),
``best_model.zip`` (best evaluation return), ``checkpoints/``, ``progress.csv``
(and, with imitation, ``imitation.json`` and ``imitation_curve.png``)
(SB3 logger), ``monitor.csv``, ``evaluations.json``, ``vecnormalize.pkl``
(reward-normalisation statistics, to resume training), ``training_curve.png``
and ``training_summary.json`` (``agent_steps_per_s``, ``wall_s``, ``env_share``, ...).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from stable_baselines3.common.callbacks import BaseCallback

from formation_env import FormationEnv

from .imitation import ImitationSettings
from .sb3_policy import SETTINGS_FILE, SETTINGS_FORMAT, ActionScaling, SB3Policy

EVAL_KEYS = ("return_mean", "cost", "inside_fraction", "separation_violations", "min_separation",
             "reached_target", "steps", "uav_obstacle_hits")
BACKENDS = ("vector", "supersuit")
ENCODERS = ("mlp", "slots")
ACTIVATIONS = ("tanh", "relu")
IMITATION_FILE = "imitation.json"
SUMMARY_FILE = "training_summary.json"


# ---------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class PPOSettings:
    """SB3 PPO hyper-parameters.  ``n_steps`` is per SB3 env (agent): a rollout holds
    ``n_steps * n_envs * N`` samples, cut into minibatches of ``batch_size``."""

    n_steps: int = 64
    batch_size: int = 4096
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = -0.5
    normalize_reward: bool = True
    #: "mlp" (SB3's flat MLP) or "slots" (:class:`baselines.encoders.SlotEncoder`, permutation-invariant)
    encoder: str = "mlp"
    activation: str = "tanh"  #: "tanh" (SB3's default) or "relu"
    target_kl: float | None = None  #: SB3's early stop of the epochs of one update

    def __post_init__(self) -> None:
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))
        for name in ("n_steps", "batch_size", "n_epochs"):
            _require(getattr(self, name) >= 1, f"ppo.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("learning_rate", "clip_range", "max_grad_norm"):
            _require(getattr(self, name) > 0, f"ppo.{name} must be > 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            _require(0 < getattr(self, name) <= 1, f"ppo.{name} must be in (0, 1], got {getattr(self, name)}")
        _require(self.ent_coef >= 0 and self.vf_coef >= 0, "ppo.ent_coef and ppo.vf_coef must be >= 0")
        _require(bool(self.net_arch) and min(self.net_arch) >= 1,
                 f"ppo.net_arch must be positive layer sizes, got {self.net_arch}")
        _require(self.encoder in ENCODERS, f"ppo.encoder must be one of {ENCODERS}, got {self.encoder!r}")
        _require(self.activation in ACTIVATIONS,
                 f"ppo.activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        _require(self.target_kl is None or self.target_kl > 0, f"ppo.target_kl must be > 0, got {self.target_kl}")


@dataclass(frozen=True)
class TrainSettings:
    """Everything :func:`train` needs besides the output folder.

    ``timesteps``, ``checkpoint_every`` and ``eval_every`` count agent-steps
    (``0`` disables checkpoints / periodic evaluation; a final evaluation always
    runs).  ``n_envs`` is the number of sub-envs (vector) or env copies
    (SuperSuit); ``num_cpus >= 2`` runs SuperSuit copies in worker processes.
    ``eval_scenario`` defaults to ``scenario``; evaluation episodes use the
    scenario's full length unless ``eval_max_cycles`` is given.
    ``time_budget_s`` stops training at the next vec step once that much wall
    time has passed (the model is still saved).
    ``imitation`` (:class:`baselines.imitation.ImitationSettings`) fits the actor
    to a teacher (behaviour cloning + DAgger) before PPO starts; then
    ``timesteps`` may be 0 (imitation only).  The first ``actor_warmup``
    agent-steps of PPO update the critic only, so that the imitated actor is
    not moved by advantages from an untrained value function.
    """

    scenario: Any = "random"
    timesteps: int = 2_000_000
    seed: int = 0
    backend: str = "vector"
    n_envs: int = 64
    num_cpus: int = 0
    max_cycles: int | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    cost_penalty: float = 0.0
    ppo: PPOSettings = field(default_factory=PPOSettings)
    checkpoint_every: int = 1_000_000
    eval_every: int = 500_000
    eval_scenario: Any = None
    eval_seed: int = 0
    eval_max_cycles: int | None = None
    torch_threads: int = 1
    time_budget_s: float | None = None
    progress_bar: bool = True
    log_formats: tuple[str, ...] | None = None
    verbose: int = 1
    imitation: ImitationSettings | None = None
    actor_warmup: int = 0

    def __post_init__(self) -> None:
        _require(self.backend in BACKENDS, f"backend must be one of {BACKENDS}, got {self.backend!r}")
        _require(self.timesteps >= (0 if self.imitation is not None else 1),
                 f"timesteps must be >= 1 (>= 0 with imitation), got {self.timesteps}")
        _require(self.actor_warmup >= 0, f"actor_warmup must be >= 0, got {self.actor_warmup}")
        _require(self.imitation is None or isinstance(self.imitation, ImitationSettings),
                 f"imitation must be an ImitationSettings or None, got {type(self.imitation).__name__}")
        _require(self.n_envs >= 1, f"n_envs must be >= 1, got {self.n_envs}")
        _require(self.num_cpus >= 0, f"num_cpus must be >= 0, got {self.num_cpus}")
        _require(self.backend == "supersuit" or self.num_cpus <= 1,
                 "num_cpus applies to the supersuit backend only (the vector env steps every sub-env in one call)")
        _require(self.max_cycles is None or self.max_cycles >= 1, f"max_cycles must be >= 1, got {self.max_cycles}")
        _require(np.isfinite(self.cost_penalty) and self.cost_penalty >= 0,
                 f"cost_penalty must be a finite number >= 0, got {self.cost_penalty}")
        _require(self.checkpoint_every >= 0 and self.eval_every >= 0, "checkpoint_every and eval_every must be >= 0")
        _require(self.torch_threads >= 1, f"torch_threads must be >= 1, got {self.torch_threads}")
        _require(self.time_budget_s is None or self.time_budget_s > 0,
                 f"time_budget_s must be > 0, got {self.time_budget_s}")
        _require(isinstance(self.ppo, PPOSettings), f"ppo must be a PPOSettings, got {type(self.ppo).__name__}")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))

    def replace(self, **changes: Any) -> TrainSettings:
        """A copy with ``changes``; ``ppo`` may be given as a dict of PPOSettings fields to change."""
        ppo = changes.pop("ppo", None)
        if isinstance(ppo, Mapping):
            changes["ppo"] = dataclasses.replace(self.ppo, **ppo)
        elif ppo is not None:
            changes["ppo"] = ppo
        imitation = changes.get("imitation")
        if isinstance(imitation, Mapping):
            changes["imitation"] = dataclasses.replace(self.imitation or ImitationSettings(), **imitation)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["ppo"]["net_arch"] = list(self.ppo.net_arch)
        if self.imitation is not None:
            d["imitation"]["team_sizes"] = list(self.imitation.team_sizes)
            sc = self.imitation.scenario
            d["imitation"]["scenario"] = sc if isinstance(sc, str) else getattr(sc, "name", str(sc))
        for k in ("scenario", "eval_scenario"):
            if not (d[k] is None or isinstance(d[k], str)):
                d[k] = getattr(d[k], "name", str(d[k]))
        return d


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


# ---------------------------------------------------------------------------
# The SuperSuit path: a ParallelEnv wrapper and the vectorised env
# ---------------------------------------------------------------------------

class ScaledActionEnv(ParallelEnv):
    """ParallelEnv wrapper: each agent acts in ``Box(-1, 1, (2,))``, mapped linearly to the env's box.

    It also marks time-limit truncations for SB3 (``infos[agent]["TimeLimit.truncated"]``,
    so that PPO bootstraps the value there), subtracts ``cost_penalty * info["cost"]``
    from each reward, and accumulates the wall time spent inside the wrapped
    ``step`` and ``reset`` (``step_time_s``, ``step_calls``, ``reset_time_s``).
    """

    def __init__(self, env: FormationEnv, cost_penalty: float = 0.0) -> None:
        self.env = env
        self.cost_penalty = float(cost_penalty)
        self.metadata = env.metadata
        self.possible_agents = list(env.possible_agents)
        space = env.action_space(self.possible_agents[0])
        for a in self.possible_agents:
            s = env.action_space(a)
            if not (np.array_equal(s.low, space.low) and np.array_equal(s.high, space.high)):
                raise ValueError("ScaledActionEnv needs the same action box for every agent")
        self.scaling = ActionScaling(space.low, space.high)
        box = gymnasium.spaces.Box(-1.0, 1.0, space.shape, np.float32)
        self._act_spaces = {a: box for a in self.possible_agents}
        self.step_time_s = 0.0
        self.reset_time_s = 0.0
        self.step_calls = 0

    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @property
    def render_mode(self) -> str | None:
        return self.env.render_mode

    @property
    def unwrapped(self) -> FormationEnv:
        return self.env

    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        return self.env.observation_space(agent)

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        t0 = time.perf_counter()
        out = self.env.reset(seed=seed, options=options)
        self.reset_time_s += time.perf_counter() - t0
        return out

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        scaled = {a: self.scaling.to_env(u) for a, u in actions.items()}
        t0 = time.perf_counter()
        obs, rew, term, trunc, infos = self.env.step(scaled)
        self.step_time_s += time.perf_counter() - t0
        self.step_calls += 1
        if self.cost_penalty:
            rew = {a: r - self.cost_penalty * infos[a]["cost"] for a, r in rew.items()}
        for a in trunc:
            if trunc[a] and not term[a]:
                infos[a]["TimeLimit.truncated"] = True
        return obs, rew, term, trunc, infos

    def state(self) -> np.ndarray:
        return self.env.state()

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def make_supersuit_vec_env(scenario: Any = "random", n_envs: int = 1, num_cpus: int = 0, seed: int | None = 0,
                           max_cycles: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
                           cost_penalty: float = 0.0) -> tuple[Any, ScaledActionEnv]:
    """The SuperSuit/SB3 vec env of ``n_envs`` copies (``n_envs * N`` SB3 envs) and the template wrapper.

    Worker processes (``num_cpus >= 2``) plan each structure layout they draw themselves.
    """
    import supersuit as ss

    par = FormationEnv(scenario, **_env_kwargs(env_kwargs, max_cycles))
    par.reset(seed=seed)  # validates the scenario before any worker starts
    wrapped = ScaledActionEnv(par, cost_penalty)
    vec = ss.pettingzoo_env_to_vec_env_v1(wrapped)
    vec = ss.concat_vec_envs_v1(vec, n_envs, num_cpus=num_cpus, base_class="stable_baselines3")
    if seed is not None:
        seed_vec_env(vec, seed, n_agents=par.num_uavs)
    return vec, wrapped


def make_vector_vec_env(scenario: Any = "random", n_envs: int = 64, seed: int | None = 0,
                        max_cycles: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
                        cost_penalty: float = 0.0) -> Any:
    """:class:`~baselines.sb3_vec.SB3VecEnv` over ``FormationVectorEnv(n_envs)``; its next reset uses ``seed``."""
    from formation_env.vector import FormationVectorEnv

    from .sb3_vec import SB3VecEnv

    vec = SB3VecEnv(FormationVectorEnv(n_envs, scenario=scenario, **_env_kwargs(env_kwargs, max_cycles)),
                    cost_penalty=cost_penalty)
    vec.seed(seed)
    return vec


def _env_kwargs(env_kwargs: Mapping[str, Any] | None, max_cycles: int | None) -> dict[str, Any]:
    kw = dict(env_kwargs or {})
    if max_cycles is not None:
        kw["max_cycles"] = int(max_cycles)
    return kw


def seed_vec_env(vec: Any, seed: int, n_agents: int) -> None:
    """Reset SuperSuit env copy ``k`` with ``seed + k`` (SuperSuit's SB3 wrapper cannot take a seed).

    Works below the SB3 wrapper: on an in-process ``ConcatVecEnv`` directly, on a
    ``ProcConcatVec`` through each worker's pipe (worker ``p`` gets the seed of
    its first copy; its ``ConcatVecEnv`` adds the copy index), so that copy
    ``k`` gets ``seed + k`` for any ``num_cpus``.  Later resets (SB3's, and the
    automatic ones) pass no seed and continue each copy's generator.
    """
    inner = getattr(vec, "venv", vec)
    pipes = getattr(inner, "pipes", None)
    if pipes is None:
        inner.reset(seed=seed)
        return
    for p, pipe in enumerate(pipes):
        pipe.send(("reset", (seed + inner.idx_starts[p] // n_agents, None)))
    inner._receive_info()


def _supersuit_wrappers(vec: Any) -> list[ScaledActionEnv]:
    """The in-process ScaledActionEnv copies (empty for subprocess workers)."""
    inner = getattr(vec, "venv", vec)
    return [v.par_env for v in getattr(inner, "vec_envs", []) if isinstance(getattr(v, "par_env", None),
                                                                                ScaledActionEnv)]


# ---------------------------------------------------------------------------
# Callbacks
# ---------------------------------------------------------------------------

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
        from .imitation import actor_parameters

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


# ---------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------

@dataclass
class TrainResult:
    model: Any
    out: Path
    model_path: Path
    timesteps: int
    wall_s: float
    agent_steps_per_s: float  # over the whole learn() call
    env_s: float | None  # time inside the env's step/reset (None: SuperSuit worker processes)
    env_share: float | None
    collect_s: float = 0.0  # rollout collection (env + policy forward + SB3 wrappers)
    update_s: float = 0.0  # PPO updates (and evaluation/checkpoint callbacks at rollout ends)
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def available_log_formats() -> list[str]:
    """stdout + csv, and tensorboard when the ``tensorboard`` package is installed."""
    formats = ["stdout", "csv"]
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append("tensorboard")
    return formats


def progress_bar_available() -> bool:
    return importlib.util.find_spec("tqdm") is not None and importlib.util.find_spec("rich") is not None


@dataclass
class _Stack:
    """The wrapped SB3 vec env and what training needs to know about it."""

    vec: Any
    scaling: ActionScaling
    num_uavs: int
    observation_dim: int
    env_time: Callable[[], float] | None


def build_env(s: TrainSettings, out: Path | None) -> _Stack:
    """The SB3 vec env of ``s`` (backend, VecMonitor to ``out/monitor.csv``, optional VecNormalize)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from .sb3_vec import INFO_KEYWORDS

    if s.backend == "vector":
        vec = make_vector_vec_env(s.scenario, s.n_envs, s.seed, s.max_cycles, s.env_kwargs, s.cost_penalty)
        stack = _Stack(vec, vec.scaling, vec.num_agents, int(vec.observation_space.shape[0]),
                       lambda: vec.env_time_s)
        keywords: tuple[str, ...] = INFO_KEYWORDS
    else:
        vec, template = make_supersuit_vec_env(s.scenario, s.n_envs, s.num_cpus, s.seed, s.max_cycles,
                                               s.env_kwargs, s.cost_penalty)
        wrappers = _supersuit_wrappers(vec)
        space = template.observation_space(template.possible_agents[0])
        env_time = (lambda: sum(w.step_time_s + w.reset_time_s for w in wrappers)) if wrappers else None
        stack = _Stack(vec, template.scaling, len(template.possible_agents), int(np.prod(space.shape)), env_time)
        keywords = ()
    with warnings.catch_warnings():  # SuperSuit's vec env has no get_attr("render_mode"); it is None anyway
        warnings.filterwarnings("ignore", message="The `render_mode` attribute is not defined")
        vec = VecMonitor(stack.vec, filename=None if out is None else str(out / "monitor.csv"),
                         info_keywords=keywords)
        if s.ppo.normalize_reward:
            vec = VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=s.ppo.gamma)
    stack.vec = vec
    return stack


def _settings_record(s: TrainSettings, stack: _Stack) -> dict[str, Any]:
    """The ``formation_sb3.json`` content: what SB3Policy needs plus every training setting."""
    return {
        "format": SETTINGS_FORMAT,
        "algo": "PPO",
        "action_scaling": stack.scaling.to_dict(),
        "observation_normalization": None,
        "reward_normalization": "VecNormalize (training only; vecnormalize.pkl)" if s.ppo.normalize_reward else None,
        "num_uavs": stack.num_uavs,
        "observation_dim": stack.observation_dim,
        "training": s.to_dict(),
    }


def policy_kwargs(p: PPOSettings, env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` of the settings: layers, initial log std, activation and encoder."""
    import torch

    kw: dict[str, Any] = {"net_arch": list(p.net_arch), "log_std_init": p.log_std_init,
                          "activation_fn": torch.nn.ReLU if p.activation == "relu" else torch.nn.Tanh}
    if p.encoder == "slots":
        from formation_env.config import CONFIG_KEYS, FormationConfig, UAVWeights

        from .encoders import SlotEncoder

        weights = {f.name for f in dataclasses.fields(UAVWeights)}
        cfg = FormationConfig.from_kwargs(**{k: v for k, v in env_kwargs.items()
                                             if k in CONFIG_KEYS or k in weights or k == "weights"})
        kw.update(features_extractor_class=SlotEncoder, share_features_extractor=False, features_extractor_kwargs={
            "neighbours": cfg.neighbours, "obstacle_slots": cfg.obstacle_slots, "slot_scale": cfg.a0 / cfg.d2})
    return kw


def make_model(s: TrainSettings, vec: Any) -> Any:
    from stable_baselines3 import PPO

    p = s.ppo
    return PPO(
        "MlpPolicy", vec, n_steps=p.n_steps, batch_size=min(p.batch_size, p.n_steps * vec.num_envs),
        n_epochs=p.n_epochs, learning_rate=p.learning_rate, gamma=p.gamma, gae_lambda=p.gae_lambda,
        clip_range=p.clip_range, ent_coef=p.ent_coef, vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm,
        target_kl=p.target_kl, device="cpu", verbose=s.verbose, policy_kwargs=policy_kwargs(p, s.env_kwargs),
    )


def _callbacks(s: TrainSettings, stack: _Stack, out: Path, save: bool, settings_json: str,
               extra: Sequence[Any]) -> tuple[list[Any], EnvTimeCallback, FormationEvalCallback]:
    from stable_baselines3.common.callbacks import CheckpointCallback

    n_sb3 = stack.vec.num_envs
    eval_env = FormationEnv(s.scenario if s.eval_scenario is None else s.eval_scenario,
                            **_env_kwargs(s.env_kwargs, s.eval_max_cycles))
    eval_cb = FormationEvalCallback(eval_env, stack.scaling, max(s.eval_every // n_sb3, 1) if s.eval_every else 0,
                                    s.eval_seed, out if save else None)
    time_cb = EnvTimeCallback(stack.env_time)
    cbs: list[Any] = [time_cb, EpisodeCostCallback(), eval_cb, *extra]
    if s.actor_warmup:
        cbs.append(ActorWarmupCallback(s.actor_warmup))
    if s.time_budget_s is not None:
        cbs.append(TimeBudgetCallback(s.time_budget_s))
    if s.checkpoint_every > 0 and save:
        ck = out / "checkpoints"
        ck.mkdir(exist_ok=True)
        (ck / SETTINGS_FILE).write_text(settings_json)
        cbs.append(CheckpointCallback(max(s.checkpoint_every // n_sb3, 1), str(ck), name_prefix="ppo"))
    return cbs, time_cb, eval_cb


def train(settings: TrainSettings | None = None, out: str | Path = "runs/ppo", *,
          callbacks: Sequence[Any] = (), save: bool = True) -> TrainResult:
    """Train PPO with one policy shared by all agents; save ``out/model.zip`` and return a :class:`TrainResult`."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed

    s = settings or TrainSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(s.torch_threads)
    set_random_seed(s.seed)
    stack = build_env(s, out if save else None)
    record = _settings_record(s, stack)
    settings_json = json.dumps(record, indent=1, default=str)
    if save:
        (out / SETTINGS_FILE).write_text(settings_json)
    model = make_model(s, stack.vec)
    model.set_logger(configure(str(out), list(s.log_formats) if s.log_formats is not None
                               else available_log_formats()))
    cbs, time_cb, eval_cb = _callbacks(s, stack, out, save, settings_json, callbacks)
    t0 = time.perf_counter()
    try:
        imitation = _imitate(s, model, eval_cb, out if save else None)
        t0 = time.perf_counter()
        model.learn(total_timesteps=s.timesteps, callback=CallbackList(cbs),
                    progress_bar=s.progress_bar and progress_bar_available())
    finally:
        wall = time.perf_counter() - t0
        stack.vec.close()
    result = _result(s, model, out, wall, time_cb, eval_cb, record)
    if imitation is not None:
        result.summary["imitation_s"] = round(imitation["wall_s"], 1)
        result.summary["imitation_agent_steps"] = [int(r["agent_steps"]) for r in imitation["rounds"]]
    if save:
        _save(model, stack.vec, out, record, result, s.ppo.normalize_reward)
    return result


def _imitate(s: TrainSettings, model: Any, eval_cb: FormationEvalCallback,
             out: Path | None) -> dict[str, Any] | None:
    """Run the imitation phase into ``model.policy`` (and write ``out/imitation.json``); each
    round is evaluated by ``eval_cb`` and logged as a row at timestep 0."""
    if s.imitation is None:
        return None
    from .imitation import imitate

    eval_cb.init_callback(model)

    def evaluate() -> dict[str, Any]:
        row = eval_cb.evaluate()
        model.logger.dump(0)
        return row

    log = print if s.verbose else (lambda _: None)
    report = imitate(model.policy, s.imitation, seed=s.seed, log=log, env_kwargs=s.env_kwargs, evaluate=evaluate)
    if out is not None:
        (out / IMITATION_FILE).write_text(json.dumps(report, indent=1))
        try:
            plot_imitation_curve(out / IMITATION_FILE, out / "imitation_curve.png")
        except ImportError as e:  # matplotlib is optional
            print(f"imitation curve not plotted: {e}")
    return report


def _result(s: TrainSettings, model: Any, out: Path, wall: float, time_cb: EnvTimeCallback,
            eval_cb: FormationEvalCallback, record: dict[str, Any]) -> TrainResult:
    env_s = time_cb.env_s if time_cb.env_time else None
    rate = model.num_timesteps / max(wall, 1e-9)
    share = None if env_s is None else env_s / max(time_cb.wall_s, 1e-9)
    record["trained_timesteps"] = int(model.num_timesteps)
    record["train_wall_s"] = round(wall, 1)
    summary = {
        "model": str(out / "model.zip"), "backend": s.backend, "timesteps": int(model.num_timesteps),
        "wall_s": round(wall, 2), "agent_steps_per_s": round(rate), "env_share": share and round(share, 3),
        "env_s": env_s and round(env_s, 2), "collect_s": round(time_cb.collect_s, 2),
        "update_s": round(time_cb.update_s, 2), "final_eval": eval_cb.history[-1] if eval_cb.history else None,
    }
    return TrainResult(model=model, out=out, model_path=out / "model.zip", timesteps=int(model.num_timesteps),
                       wall_s=wall, agent_steps_per_s=rate, env_s=env_s, env_share=share,
                       collect_s=time_cb.collect_s, update_s=time_cb.update_s, evaluations=eval_cb.history,
                       settings=record, summary=summary)


def _save(model: Any, vec: Any, out: Path, record: dict[str, Any], result: TrainResult, norm_reward: bool) -> None:
    model.save(out / "model.zip")
    (out / SETTINGS_FILE).write_text(json.dumps(record, indent=1, default=str))
    (out / SUMMARY_FILE).write_text(json.dumps(result.summary, indent=1, default=str))
    if norm_reward:
        vec.save(str(out / "vecnormalize.pkl"))
    try:
        plot_training_curve(out, out / "training_curve.png")
    except Exception as e:  # plotting is optional (matplotlib missing, no finished episode yet)
        print(f"training curve not plotted: {e}")


# ---------------------------------------------------------------------------
# Training curve
# ---------------------------------------------------------------------------

def read_monitor(path: str | Path) -> dict[str, np.ndarray]:
    """``monitor.csv`` (VecMonitor: one row per agent-episode) as arrays r, l, t, the cumulative
    agent-steps, and ``cost`` / ``raw_return`` when the vector backend wrote them."""
    import csv

    with open(path) as f:
        rows = [r for r in csv.DictReader(line for line in f if not line.startswith("#"))]
    order = np.argsort([float(x["t"]) for x in rows], kind="stable")
    rows = [rows[i] for i in order]
    out = {"r": np.array([float(x["r"]) for x in rows]), "l": np.array([int(x["l"]) for x in rows]),
           "t": np.array([float(x["t"]) for x in rows])}
    for key in ("cost", "raw_return"):
        if rows and key in rows[0]:
            out[key] = np.array([float(x[key]) for x in rows])
    out["timesteps"] = np.cumsum(out["l"])
    return out


def _pyplot() -> Any:
    """matplotlib's pyplot on the headless Agg backend (matplotlib is optional: imported here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write (creating the folder) and close a training figure."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
    return path


def _moving_mean(y: np.ndarray, window: int) -> tuple[np.ndarray, int]:
    w = min(window, len(y))
    return np.convolve(y, np.ones(w) / w, mode="valid"), w


def plot_training_curve(run_dir: str | Path, path: str | Path, window: int = 400) -> Path:
    """Episode return (per agent, the env's reward) and, when logged, the summed cost vs agent-steps."""
    plt = _pyplot()
    run_dir, path = Path(run_dir), Path(path)
    mon = read_monitor(run_dir / "monitor.csv")
    if not len(mon["r"]):
        raise ValueError("no finished episodes in monitor.csv")
    has_cost = "cost" in mon
    fig, axes = plt.subplots(2 if has_cost else 1, 1, figsize=(8, 7 if has_cost else 4.5), sharex=True,
                             squeeze=False)
    ax, ts = axes[0, 0], mon["timesteps"]
    ret = mon.get("raw_return", mon["r"])
    ax.plot(ts, ret, ".", ms=2, alpha=0.25, color="tab:blue", label="episode return (one agent)")
    mean, w = _moving_mean(ret, window)
    ax.plot(ts[w - 1:], mean, color="tab:blue", lw=2, label=f"moving mean ({w} agent-episodes)")
    ev = run_dir / "evaluations.json"
    hist = json.loads(ev.read_text()) if ev.is_file() else []
    if hist:
        ax.plot([h["timesteps"] for h in hist], [h["return_mean"] for h in hist], "o-", color="tab:red",
                label="evaluation return_mean (deterministic, fixed seed)")
    ax.set_ylabel("episode return  (sum of -J_d terms)")
    ax.set_yscale("symlog", linthresh=1e3)
    lo, hi = ret.min(), ret.max()
    decades = [10.0**k for k in range(3, 10)]
    ticks = [0.0] + [-d for d in decades if -d >= 10 * min(lo, 0)] + [d for d in decades if d <= 10 * max(hi, 0)]
    ax.set_yticks(sorted(ticks))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("PPO (shared policy) training curve")
    if has_cost:
        cx = axes[1, 0]
        cost, w = _moving_mean(mon["cost"], window)
        cx.plot(ts[w - 1:], cost, color="tab:orange", lw=2, label=f"episode cost, moving mean ({w})")
        cx.set_ylabel("episode cost (one agent)")
        cx.grid(alpha=0.3)
        cx.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("agent-steps")
    return _save_figure(fig, path)


def plot_imitation_curve(report: str | Path, path: str | Path) -> Path:
    """Per imitation round: the evaluation's return and cost, and the holdout MSE over the fit epochs."""
    plt = _pyplot()
    rounds = json.loads(Path(report).read_text())["rounds"]
    steps = np.cumsum([r["agent_steps"] for r in rounds])
    fig, (ax, cx, mx) = plt.subplots(3, 1, figsize=(8, 8))
    ev = [r.get("eval", {}) for r in rounds]
    ax.plot(steps, [e.get("return_mean", np.nan) for e in ev], "o-", color="tab:blue")
    ax.set_ylabel("evaluation return_mean")
    ax.set_title("imitation: evaluation after each round (deterministic, fixed seed)")
    cx.plot(steps, [e.get("cost", np.nan) for e in ev], "o-", color="tab:orange")
    cx.set_ylabel("evaluation cost")
    cx.set_xlabel("agent-steps of teacher-labelled data")
    epochs = [row["holdout_mse"] for r in rounds for row in r["fit"]]
    mx.plot(np.arange(1, len(epochs) + 1), epochs, ".-", color="tab:green")
    mx.set_xlabel("fit epoch (all rounds)")
    mx.set_ylabel("holdout MSE")
    for a in (ax, cx, mx):
        a.grid(alpha=0.3)
    return _save_figure(fig, path)
