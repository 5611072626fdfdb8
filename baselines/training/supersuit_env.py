"""The SuperSuit path: PettingZoo's SB3 recipe over :class:`formation_env.FormationEnv`.

    FormationEnv -> ScaledActionEnv (copy k: first reset seeded with seed + k)
      -> supersuit.vector.MarkovVectorEnv (what pettingzoo_env_to_vec_env_v1 builds)
      -> supersuit.vector.MakeCPUAsyncConstructor(num_cpus) (what concat_vec_envs_v1 builds)
      -> SB3VecEnvWrapper (what concat_vec_envs_v1(base_class="stable_baselines3") returns)

The copies are built one by one instead of cloned by ``concat_vec_envs_v1``, so that
each carries its own seed into its first reset: SuperSuit's own ``reset(seed)`` hands
worker ``p`` the seed ``seed + p`` and its copies ``seed + p + j``, which repeats
seeds across workers.  Only SuperSuit's public classes are used.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from formation_env import FormationEnv

from ..sb3_policy import ActionScaling


class ScaledActionEnv(ParallelEnv):
    """ParallelEnv wrapper: each agent acts in ``Box(-1, 1, (2,))``, mapped linearly to the env's box.

    It also marks time-limit truncations for SB3 (``infos[agent]["TimeLimit.truncated"]``,
    so that PPO bootstraps the value there), subtracts ``cost_penalty * info["cost"]``
    from each reward, and accumulates the wall time spent inside the wrapped
    ``step`` and ``reset`` (``step_time_s``, ``step_calls``, ``reset_time_s``).
    ``seed`` seeds the first reset that is given none (SuperSuit's SB3 wrapper resets
    without a seed); later unseeded resets continue the env's generator.
    """

    def __init__(self, env: FormationEnv, cost_penalty: float = 0.0, seed: int | None = None) -> None:
        self.env = env
        self.cost_penalty = float(cost_penalty)
        self.first_seed = seed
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
        if seed is None:
            seed, self.first_seed = self.first_seed, None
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


class _Copies:
    """Builds env copy ``k`` (seeded ``seed + k``); remembers the copies built in this process."""

    def __init__(self, scenario: Any, env_kwargs: dict[str, Any], cost_penalty: float, seed: int | None) -> None:
        self.scenario, self.env_kwargs, self.cost_penalty, self.seed = scenario, env_kwargs, cost_penalty, seed
        self.built: list[ScaledActionEnv] = []

    def wrapper(self, k: int) -> ScaledActionEnv:
        env = FormationEnv(self.scenario, **self.env_kwargs)
        w = ScaledActionEnv(env, self.cost_penalty, None if self.seed is None else self.seed + k)
        self.built.append(w)
        return w

    def vec(self, k: int) -> Any:
        from supersuit.vector import MarkovVectorEnv

        return MarkovVectorEnv(self.wrapper(k))

    def __getstate__(self) -> dict[str, Any]:  # worker processes start with no copies
        return {**self.__dict__, "built": []}


def make_supersuit_vec_env(scenario: Any = "random", n_envs: int = 1, num_cpus: int = 0, seed: int | None = 0,
                           max_cycles: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
                           cost_penalty: float = 0.0) -> tuple[Any, ScaledActionEnv]:
    """The SuperSuit/SB3 vec env of ``n_envs`` copies (``n_envs * N`` SB3 envs) and a template wrapper.

    Copy ``k`` is reset with ``seed + k`` on its first reset; worker processes plan each
    structure layout they draw themselves.
    """
    vec, template, _ = supersuit_stack(scenario, n_envs, num_cpus, seed, max_cycles, env_kwargs, cost_penalty)
    return vec, template


def supersuit_stack(scenario: Any, n_envs: int, num_cpus: int, seed: int | None, max_cycles: int | None,
                    env_kwargs: Mapping[str, Any] | None,
                    cost_penalty: float) -> tuple[Any, ScaledActionEnv, list[ScaledActionEnv]]:
    """:func:`make_supersuit_vec_env` and the in-process copies (none with worker processes, whose
    env time cannot be read)."""
    from supersuit.vector import MakeCPUAsyncConstructor
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    copies = _Copies(scenario, env_kwargs_with(env_kwargs, max_cycles), cost_penalty, seed)
    template = ScaledActionEnv(FormationEnv(scenario, **copies.env_kwargs), cost_penalty)
    template.env.reset(seed=seed)  # validates the scenario before any worker starts
    agent = template.possible_agents[0]
    num_cpus = min(num_cpus, n_envs)
    fns = [functools.partial(copies.vec, k) for k in range(n_envs)]
    vec = MakeCPUAsyncConstructor(num_cpus)(fns, template.observation_space(agent), template.action_space(agent))
    in_process = copies.built if num_cpus <= 1 else []
    return SB3VecEnvWrapper(vec), template, in_process


def env_kwargs_with(env_kwargs: Mapping[str, Any] | None, max_cycles: int | None) -> dict[str, Any]:
    """``env_kwargs`` with ``max_cycles`` set when given."""
    kw = dict(env_kwargs or {})
    if max_cycles is not None:
        kw["max_cycles"] = int(max_cycles)
    return kw
