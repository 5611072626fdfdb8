"""Train PPO with one policy shared by all UAVs (parameter sharing), the PettingZoo/SB3 way.

:func:`train` builds the vectorised env as PettingZoo's SB3 tutorial does::

    FormationEnv -> ScaledActionEnv (actions in [-1, 1])
      -> supersuit.pettingzoo_env_to_vec_env_v1   (each agent is one SB3 "env")
      -> supersuit.concat_vec_envs_v1(n_envs copies, num_cpus, base_class="stable_baselines3")
      -> VecMonitor (raw J_d episode returns, DIR/monitor.csv)
      -> VecNormalize(norm_obs=False, norm_reward=True)   (optional; rewards span 1e-1 .. 1e3)

and trains SB3's PPO on it with a progress bar, checkpoints, an evaluation
callback on the J_d yardstick (:func:`formation_env.evaluation.run_episode` on a
fixed seed) and csv/stdout (+ TensorBoard when installed) logs.  Timesteps are
*agent*-steps: one env step of ``N`` UAVs in ``n_envs`` copies counts ``N * n_envs``.

Seeding (SPEC 7): SuperSuit's vec envs have no ``seed()``, so neither
``PPO(seed=...)`` nor ``vec.reset(seed=...)`` works.  The copies are also built
by pickling, and :class:`~formation_env.env.FormationEnv` pickles through its
constructor arguments, so a seeded reset before wrapping does not survive the
copy.  :func:`make_vec_env` therefore resets copy ``k`` with ``seed + k``
through the inner vector env (in-process or through the worker pipes, the
same seeds for any ``num_cpus``) and :func:`train` calls SB3's
``set_random_seed(seed)`` before the model is built: the same seed gives the
same rollouts and the same parameters.

Files in ``DIR``: ``model.zip``, ``formation_sb3.json`` (the action scaling and
training settings, read by :class:`baselines.sb3_policy.SB3Policy`),
``best_model.zip`` (best evaluation return), ``checkpoints/``,
``progress.csv`` (SB3 logger), ``monitor.csv``, ``evaluations.json``,
``vecnormalize.pkl`` (reward-normalisation statistics, to resume training),
``training_curve.png``.
"""

from __future__ import annotations

import importlib.util
import json
import multiprocessing
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from stable_baselines3.common.callbacks import BaseCallback

from formation_env.env import FormationEnv

from .sb3_policy import SETTINGS_FILE, SETTINGS_FORMAT, ActionScaling, SB3Policy

EVAL_KEYS = ("return_mean", "inside_fraction", "separation_violations", "min_separation", "reached_target",
             "steps", "uav_obstacle_hits")


# ---------------------------------------------------------------------------
# The ParallelEnv wrapper
# ---------------------------------------------------------------------------

class ScaledActionEnv(ParallelEnv):
    """ParallelEnv wrapper: each agent acts in ``Box(-1, 1, (2,))``, mapped linearly to the env's box.

    It also marks time-limit truncations for SB3 (``infos[agent]["TimeLimit.truncated"]``,
    so that PPO bootstraps the value there) and accumulates the wall time spent
    inside the wrapped ``step`` and ``reset`` (``step_time_s``, ``step_calls``, ``reset_time_s``).
    """

    def __init__(self, env: FormationEnv) -> None:
        self.env = env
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


# ---------------------------------------------------------------------------
# The vectorised env
# ---------------------------------------------------------------------------

def make_vec_env(scenario: Any = "random", n_envs: int = 1, num_cpus: int = 0, seed: int | None = 0,
                 max_cycles: int | None = None, env_kwargs: dict[str, Any] | None = None,
                 prewarm: bool | None = None) -> tuple[Any, ScaledActionEnv]:
    """The SuperSuit/SB3 vec env of ``n_envs`` copies (``n_envs * N`` SB3 envs) and the template wrapper.

    ``prewarm`` plans every layout of the scenario in this process before the
    workers fork, so that they inherit the structure plans (default: when
    ``num_cpus >= 2`` and the start method is ``fork``).
    """
    import supersuit as ss

    kw = dict(env_kwargs or {})
    if max_cycles is not None:
        kw["max_cycles"] = int(max_cycles)
    par = FormationEnv(scenario, **kw)
    par.reset(seed=seed)  # validates the scenario and plans its first layout (cached in-process)
    if prewarm is None:
        prewarm = num_cpus >= 2 and n_envs >= 2 and multiprocessing.get_start_method() == "fork"
    if prewarm:
        prewarm_plans(par)
    wrapped = ScaledActionEnv(par)
    vec = ss.pettingzoo_env_to_vec_env_v1(wrapped)
    vec = ss.concat_vec_envs_v1(vec, n_envs, num_cpus=num_cpus, base_class="stable_baselines3")
    if seed is not None:
        seed_vec_env(vec, seed, n_agents=par.num_uavs)
    return vec, wrapped


def prewarm_plans(env: FormationEnv) -> int:
    """Plan (and cache in-process) every layout a reset of ``env`` can draw; returns how many.

    Only an optimisation: silently does nothing if the env's internals changed.
    """
    from formation_env.scenarios import random_layout
    from formation_env.structure_mpc import plan_structure

    scen = env.scenario
    if not scen.random_pool:
        return 0
    try:
        overrides = dict(env._layout_overrides)
        n = 0
        for s in scen.random_pool:
            layout = random_layout(int(s), scen.num_uavs).with_(**overrides)
            if layout.max_cycles != env.max_cycles:
                layout = layout.with_(max_cycles=int(env.max_cycles))
            plan_structure(layout, env.cfg)
            n += 1
        return n
    except Exception:  # pragma: no cover - internals moved; the workers plan lazily instead
        return 0


def seed_vec_env(vec: Any, seed: int, n_agents: int) -> None:
    """Reset env copy ``k`` with ``seed + k`` (SuperSuit's SB3 wrapper cannot take a seed).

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


def _vec_wrappers(vec: Any) -> list[ScaledActionEnv]:
    """The in-process ScaledActionEnv copies (empty for subprocess workers)."""
    inner = getattr(vec, "venv", vec)
    return [v.par_env for v in getattr(inner, "vec_envs", []) if isinstance(getattr(v, "par_env", None),
                                                                                ScaledActionEnv)]


# ---------------------------------------------------------------------------
# Callbacks
# ---------------------------------------------------------------------------

class FormationEvalCallback(BaseCallback):
    """Every ``eval_freq`` vec steps (and at the end), run one episode of the current policy
    (deterministic) on a fixed seed and log ``eval/*`` (the J_d yardstick) to the SB3 logger."""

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
               **{k: m[k] for k in EVAL_KEYS}}
        for k in EVAL_KEYS:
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
    """Where the wall time goes: inside ``FormationEnv.step``/``reset`` (in-process envs only), rollout
    collection and PPO updates; logged as ``perf/*``."""

    def __init__(self, wrappers: Sequence[ScaledActionEnv], verbose: int = 0) -> None:
        super().__init__(verbose)
        self.wrappers = list(wrappers)
        self.t_start = self._t_mark = time.perf_counter()
        self.env_s = self.reset_s = self.wall_s = 0.0
        self.env0 = self.reset0 = 0.0
        self.collect_s = self.update_s = 0.0

    def _on_training_start(self) -> None:
        self.t_start = self._t_mark = time.perf_counter()
        self.env0 = sum(w.step_time_s for w in self.wrappers)
        self.reset0 = sum(w.reset_time_s for w in self.wrappers)

    def _measure(self) -> None:
        self.wall_s = time.perf_counter() - self.t_start
        self.env_s = sum(w.step_time_s for w in self.wrappers) - self.env0
        self.reset_s = sum(w.reset_time_s for w in self.wrappers) - self.reset0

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
        if self.wrappers:
            self.logger.record("perf/env_step_s", self.env_s)
            self.logger.record("perf/env_share", self.env_s / max(self.wall_s, 1e-9))
            self.logger.record("perf/env_reset_s", self.reset_s)

    def _on_training_end(self) -> None:
        self.update_s += time.perf_counter() - self._t_mark
        self._measure()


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


class RolloutRecorder(BaseCallback):
    """Keep a copy of the first ``n`` rollouts' observations and actions (for tests)."""

    def __init__(self, n: int = 1) -> None:
        super().__init__(0)
        self.n = n
        self.rollouts: list[dict[str, np.ndarray]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if len(self.rollouts) < self.n:
            buf = self.model.rollout_buffer
            self.rollouts.append({"observations": buf.observations.copy(), "actions": buf.actions.copy(),
                                  "rewards": buf.rewards.copy()})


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
    fps: float  # agent-steps per second over the whole learn() call
    env_step_s: float | None  # time inside FormationEnv.step (in-process envs only)
    env_share: float | None
    env_reset_s: float | None  # time inside FormationEnv.reset during learn() (plans uncached layouts)
    collect_s: float = 0.0  # rollout collection (env + policy forward + SB3 wrappers)
    update_s: float = 0.0  # PPO updates (and evaluation/checkpoint callbacks at rollout ends)
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)


def available_log_formats() -> list[str]:
    """stdout + csv, and tensorboard when the ``tensorboard`` package is installed."""
    formats = ["stdout", "csv"]
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append("tensorboard")
    return formats


def progress_bar_available() -> bool:
    return importlib.util.find_spec("tqdm") is not None and importlib.util.find_spec("rich") is not None


def train(
    scenario: Any = "random",
    timesteps: int = 1_000_000,
    out: str | Path = "runs/ppo",
    *,
    seed: int = 0,
    n_envs: int = 16,
    num_cpus: int = 0,
    max_cycles: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    n_steps: int = 256,
    batch_size: int = 2048,
    n_epochs: int = 10,
    learning_rate: float = 3e-4,
    gamma: float = 0.99,
    gae_lambda: float = 0.95,
    clip_range: float = 0.2,
    ent_coef: float = 0.0,
    vf_coef: float = 0.5,
    max_grad_norm: float = 0.5,
    net_arch: Sequence[int] = (128, 128),
    log_std_init: float = -0.5,
    normalize_reward: bool = True,
    checkpoint_every: int = 500_000,
    eval_every: int = 200_000,
    eval_scenario: Any = None,
    eval_seed: int = 0,
    eval_max_cycles: int | None = None,
    progress_bar: bool = True,
    log_formats: Sequence[str] | None = None,
    verbose: int = 1,
    torch_threads: int | None = None,
    time_budget_s: float | None = None,
    callbacks: Sequence[Any] = (),
    save: bool = True,
) -> TrainResult:
    """Train PPO with one policy shared by all agents; save ``out/model.zip`` and return a :class:`TrainResult`.

    ``timesteps``, ``checkpoint_every`` and ``eval_every`` count agent-steps
    (``0`` disables checkpoints / periodic evaluation; a final evaluation always
    runs).  ``n_steps`` is per SB3 env (agent), so a rollout holds
    ``n_steps * n_envs * N`` samples.  ``eval_scenario`` defaults to
    ``scenario``; evaluation episodes use the scenario's full length unless
    ``eval_max_cycles`` is given.  ``num_cpus >= 2`` runs the copies in worker
    processes; the env-time share is measured only in-process.  ``time_budget_s``
    stops training early (at the next vec step) once that much wall time has passed.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    if timesteps < 1:
        raise ValueError("timesteps must be >= 1")
    if n_envs < 1 or num_cpus < 0:
        raise ValueError("n_envs must be >= 1 and num_cpus >= 0")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if torch_threads:
        torch.set_num_threads(int(torch_threads))
    set_random_seed(seed)

    env_kwargs = dict(env_kwargs or {})
    vec, template = make_vec_env(scenario, n_envs, num_cpus, seed, max_cycles, env_kwargs)
    n_agents = len(template.possible_agents)
    n_sb3 = vec.num_envs
    wrappers = _vec_wrappers(vec)
    with warnings.catch_warnings():  # SuperSuit's vec env has no get_attr("render_mode"); it is None anyway
        warnings.filterwarnings("ignore", message="The `render_mode` attribute is not defined")
        vec = VecMonitor(vec, filename=str(out / "monitor.csv"))
        if normalize_reward:
            vec = VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=gamma)

    eval_kw = dict(env_kwargs)
    if eval_max_cycles is not None:
        eval_kw["max_cycles"] = int(eval_max_cycles)
    eval_env = FormationEnv(scenario if eval_scenario is None else eval_scenario, **eval_kw)

    settings = {
        "format": SETTINGS_FORMAT,
        "algo": "PPO",
        "action_scaling": template.scaling.to_dict(),
        "observation_normalization": None,
        "reward_normalization": "VecNormalize (training only; vecnormalize.pkl)" if normalize_reward else None,
        "num_uavs": n_agents,
        "observation_dim": int(np.prod(template.observation_space(template.possible_agents[0]).shape)),
        "scenario": scenario if isinstance(scenario, str) else template.env.scenario.name,
        "max_cycles": max_cycles,
        "env_kwargs": env_kwargs,
        "seed": seed,
        "n_envs": n_envs,
        "timesteps": int(timesteps),
        "ppo": {"n_steps": n_steps, "batch_size": batch_size, "n_epochs": n_epochs, "learning_rate": learning_rate,
                "gamma": gamma, "gae_lambda": gae_lambda, "clip_range": clip_range, "ent_coef": ent_coef,
                "vf_coef": vf_coef, "max_grad_norm": max_grad_norm, "net_arch": list(net_arch),
                "log_std_init": log_std_init},
    }
    settings_json = json.dumps(settings, indent=1, default=str)
    (out / SETTINGS_FILE).write_text(settings_json)

    model = PPO(
        "MlpPolicy", vec, n_steps=n_steps, batch_size=min(batch_size, n_steps * n_sb3), n_epochs=n_epochs,
        learning_rate=learning_rate, gamma=gamma, gae_lambda=gae_lambda, clip_range=clip_range, ent_coef=ent_coef,
        vf_coef=vf_coef, max_grad_norm=max_grad_norm, device="cpu", verbose=verbose,
        policy_kwargs={"net_arch": list(net_arch), "log_std_init": log_std_init},
    )
    formats = list(log_formats) if log_formats is not None else available_log_formats()
    model.set_logger(configure(str(out), formats))

    eval_cb = FormationEvalCallback(eval_env, template.scaling, max(eval_every // n_sb3, 1)
                                                 if eval_every > 0 else 0, eval_seed, out if save else None)
    time_cb = EnvTimeCallback(wrappers)
    cbs: list[Any] = [time_cb, eval_cb, *callbacks]
    if time_budget_s is not None:
        cbs.append(TimeBudgetCallback(time_budget_s))
    if checkpoint_every > 0 and save:
        ck = out / "checkpoints"
        ck.mkdir(exist_ok=True)
        (ck / SETTINGS_FILE).write_text(settings_json)
        cbs.append(CheckpointCallback(max(checkpoint_every // n_sb3, 1), str(ck), name_prefix="ppo"))

    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=int(timesteps), callback=CallbackList(cbs),
                    progress_bar=progress_bar and progress_bar_available())
    finally:
        wall = time.perf_counter() - t0
        vec.close()
    model_path = out / "model.zip"
    settings["trained_timesteps"] = int(model.num_timesteps)
    settings["train_wall_s"] = round(wall, 1)
    settings["time_budget_s"] = time_budget_s
    if save:
        model.save(model_path)
        (out / SETTINGS_FILE).write_text(json.dumps(settings, indent=1, default=str))
        if normalize_reward:
            vec.save(str(out / "vecnormalize.pkl"))
        try:
            plot_training_curve(out, out / "training_curve.png")
        except Exception as e:  # plotting is optional (matplotlib missing, empty monitor)
            print(f"training curve not plotted: {e}")
    env_s = time_cb.env_s if time_cb.wrappers else None
    return TrainResult(
        model=model, out=out, model_path=model_path, timesteps=int(model.num_timesteps), wall_s=wall,
        fps=model.num_timesteps / max(wall, 1e-9), env_step_s=env_s,
        env_share=None if env_s is None else env_s / max(time_cb.wall_s, 1e-9),
        env_reset_s=time_cb.reset_s if time_cb.wrappers else None,
        collect_s=time_cb.collect_s, update_s=time_cb.update_s,
        evaluations=eval_cb.history, settings=settings,
    )


# ---------------------------------------------------------------------------
# Training curve
# ---------------------------------------------------------------------------

def read_monitor(path: str | Path) -> dict[str, np.ndarray]:
    """``monitor.csv`` (VecMonitor: one row per agent-episode) as arrays r, l, t and the cumulative agent-steps."""
    import csv

    with open(path) as f:
        rows = [r for r in csv.DictReader(line for line in f if not line.startswith("#"))]
    r = np.array([float(x["r"]) for x in rows])
    ln = np.array([int(x["l"]) for x in rows])
    t = np.array([float(x["t"]) for x in rows])
    order = np.argsort(t, kind="stable")
    r, ln, t = r[order], ln[order], t[order]
    return {"r": r, "l": ln, "t": t, "timesteps": np.cumsum(ln)}


def plot_training_curve(run_dir: str | Path, path: str | Path, window: int = 50) -> Path:
    """Episode return (per agent, raw J_d reward) vs agent-steps, with its moving mean and the eval returns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir, path = Path(run_dir), Path(path)
    mon = read_monitor(run_dir / "monitor.csv")
    if not len(mon["r"]):
        raise ValueError("no finished episodes in monitor.csv")
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(mon["timesteps"], mon["r"], ".", ms=2, alpha=0.25, color="tab:blue", label="episode return (one agent)")
    w = min(window, len(mon["r"]))
    mean = np.convolve(mon["r"], np.ones(w) / w, mode="valid")
    ax.plot(mon["timesteps"][w - 1:], mean, color="tab:blue", lw=2, label=f"moving mean ({w} agent-episodes)")
    ev = run_dir / "evaluations.json"
    if ev.is_file():
        hist = json.loads(ev.read_text())
        if hist:
            ax.plot([h["timesteps"] for h in hist], [h["return_mean"] for h in hist], "o-", color="tab:red",
                    label="evaluation return_mean (deterministic, fixed seed)")
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("episode return  (sum of -J_d terms)")
    ax.set_yscale("symlog", linthresh=1e3)
    lo, hi = mon["r"].min(), mon["r"].max()
    decades = [10.0**k for k in range(3, 10)]
    ticks = [0.0] + [-d for d in decades if -d >= 10 * min(lo, 0)] + [d for d in decades if d <= 10 * max(hi, 0)]
    ax.set_yticks(sorted(ticks))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("PPO (shared policy) training curve")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
