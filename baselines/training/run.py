"""Training orchestration: the env stack, the model, the callbacks, :func:`train` and what it writes."""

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

import numpy as np

from formation_env import FormationEnv

from ..learned import observation_layout
from ..sb3_policy import SETTINGS_FILE, SETTINGS_FORMAT, ActionScaling
from .callbacks import (
    ActorWarmupCallback,
    EnvTimeCallback,
    EpisodeCostCallback,
    FormationEvalCallback,
    TimeBudgetCallback,
)
from .plots import plot_imitation_curve, plot_training_curve
from .settings import PPOSettings, TrainSettings
from .supersuit_env import env_kwargs_with, supersuit_stack

IMITATION_FILE = "imitation.json"
SUMMARY_FILE = "training_summary.json"


def make_vector_vec_env(scenario: Any = "random", n_envs: int = 64, seed: int | None = 0,
                        max_cycles: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
                        cost_penalty: float = 0.0) -> Any:
    """:class:`~baselines.sb3_vec.SB3VecEnv` over ``FormationVectorEnv(n_envs)``; its next reset uses ``seed``."""
    from formation_env.vector import FormationVectorEnv

    from ..sb3_vec import SB3VecEnv

    vec = SB3VecEnv(FormationVectorEnv(n_envs, scenario=scenario, **env_kwargs_with(env_kwargs, max_cycles)),
                    cost_penalty=cost_penalty)
    vec.seed(seed)
    return vec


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
    cfg: Any  # the FormationConfig the observations were encoded with


def build_env(s: TrainSettings, out: Path | None) -> _Stack:
    """The SB3 vec env of ``s`` (backend, VecMonitor to ``out/monitor.csv``, optional VecNormalize)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ..sb3_vec import INFO_KEYWORDS

    if s.backend == "vector":
        vec = make_vector_vec_env(s.scenario, s.n_envs, s.seed, s.max_cycles, s.env_kwargs, s.cost_penalty)
        stack = _Stack(vec, vec.scaling, vec.num_agents, int(vec.observation_space.shape[0]),
                       lambda: vec.env_time_s, vec.venv.cfg)
        keywords: tuple[str, ...] = INFO_KEYWORDS
    else:
        vec, template, copies = supersuit_stack(s.scenario, s.n_envs, s.num_cpus, s.seed, s.max_cycles,
                                                s.env_kwargs, s.cost_penalty)
        space = template.observation_space(template.possible_agents[0])
        env_time = (lambda: sum(w.step_time_s + w.reset_time_s for w in copies)) if copies else None
        stack = _Stack(vec, template.scaling, len(template.possible_agents), int(np.prod(space.shape)), env_time,
                       template.env.cfg)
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
        "observation_layout": observation_layout(stack.cfg),
        "training": s.to_dict(),
    }


def policy_kwargs(p: PPOSettings, env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` of the settings: layers, initial log std, activation and encoder."""
    import torch

    kw: dict[str, Any] = {"net_arch": list(p.net_arch), "log_std_init": p.log_std_init,
                          "activation_fn": torch.nn.ReLU if p.activation == "relu" else torch.nn.Tanh}
    if p.encoder == "slots":
        from formation_env.config import CONFIG_KEYS, FormationConfig, UAVWeights

        from ..encoders import SlotEncoder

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
    eval_kwargs = env_kwargs_with(s.env_kwargs, s.eval_max_cycles)
    if s.eval_scenario is not None and s.eval_scenario != s.scenario:
        # The training levels are the training scenario's: with a fixed scenario such as paper_passage
        # the env would make a pool of it (and plan every level of it at the first reset).
        eval_kwargs.pop("random_pool", None)
    eval_env = FormationEnv(s.scenario if s.eval_scenario is None else s.eval_scenario, **eval_kwargs)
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
    if s.init_model is not None:
        load_policy_weights(model, s.init_model)
    model.set_logger(configure(str(out), list(s.log_formats) if s.log_formats is not None
                               else available_log_formats()))
    cbs, time_cb, eval_cb = _callbacks(s, stack, out, save, settings_json, callbacks)
    t0 = time.perf_counter()
    try:
        imitation = _imitate(s, model, eval_cb, out if save else None, settings_json)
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


def load_policy_weights(model: Any, path: str | Path) -> None:
    """Copy the policy weights of the SB3 model zip ``path`` into ``model`` (ValueError if they differ in shape)."""
    from stable_baselines3 import PPO

    if not Path(path).is_file():
        raise FileNotFoundError(f"init_model: no model zip at {path}")
    source = PPO.load(path, device="cpu").policy.state_dict()
    own = model.policy.state_dict()
    bad = sorted(k for k in own if k not in source or source[k].shape != own[k].shape)
    if bad or set(source) - set(own):
        raise ValueError(f"init_model {path}: its policy differs from this one's (net_arch, activation, encoder) "
                         f"in {', '.join(bad or sorted(set(source) - set(own)))}")
    model.policy.load_state_dict(source)


def _imitate(s: TrainSettings, model: Any, eval_cb: FormationEvalCallback,
             out: Path | None, settings_json: str) -> dict[str, Any] | None:
    """Run the imitation phase into ``model.policy`` (and write ``out/imitation.json``); each
    round is evaluated by ``eval_cb``, logged as a row at timestep 0 and, with ``out``, saved as
    ``out/checkpoints/imitation_round<r>.zip``."""
    if s.imitation is None:
        return None
    from ..imitation import imitate

    eval_cb.init_callback(model)
    rounds = 0
    if out is not None:
        (out / "checkpoints").mkdir(exist_ok=True)
        (out / "checkpoints" / SETTINGS_FILE).write_text(settings_json)

    def evaluate() -> dict[str, Any]:
        nonlocal rounds
        row = eval_cb.evaluate()
        model.logger.dump(0)
        if out is not None:
            model.save(out / "checkpoints" / f"imitation_round{rounds}.zip")
        rounds += 1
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

