"""An SB3 ``VecEnv`` over a batched multi-agent Gymnasium vector env: one SB3 env per (sub-env, agent).

:class:`SB3VecEnv` wraps :class:`formation_env.vector.FormationVectorEnv` (or any
``gymnasium.vector.VectorEnv`` with observations ``(B, N, D)``, actions
``(B, N, 2)``, rewards ``(B, N)``, terminations/truncations ``(B,)`` and infos as
``(B, N)`` arrays).  SB3 env ``b * N + i`` is agent ``i`` of sub-env ``b``, so a
single SB3 policy is shared by every UAV (parameter sharing) with no copy of
the data: a step is one ``reshape`` each way.

- Actions: the policy acts in ``[-1, 1]^2``; :class:`~baselines.sb3_policy.ActionScaling`
  maps them linearly (after clipping) to the env's box in SI units, as
  ``ScaledActionEnv`` does for the SuperSuit path.
- Resets follow SB3: a finished sub-env is reset at once (Gymnasium's
  ``reset(options={"reset_mask": ...})``, no seed, so each sub-env continues its
  own generator); its N SB3 envs report ``done``, ``infos[k]["terminal_observation"]``,
  and ``"TimeLimit.truncated"`` when the episode was cut by the time limit (PPO
  bootstraps the value there).  A vector env in ``SameStep`` mode is read from its
  ``final_obs`` instead.
- Seeding: ``seed(s)`` (which ``PPO(seed=s)`` calls) makes the next ``reset()``
  use ``reset(seed=s)``: sub-env ``b`` gets ``s + b``.
- ``cost_penalty``: a training-only reward shaping, ``reward - cost_penalty * info["cost"]``
  (the Safety-Gymnasium cost); the env's own rewards are untouched.
- At each episode end the N SB3 envs' infos carry ``"cost"`` (the episode's summed
  cost) and ``"raw_return"`` (its return without the penalty), which
  ``VecMonitor(info_keywords=INFO_KEYWORDS)`` writes to ``monitor.csv``.
- ``env_time_s`` accumulates the wall time spent inside the vector env's ``step``
  and ``reset`` (for the env share of training time).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from .sb3_policy import ActionScaling

#: Episode-end info keys for ``VecMonitor(info_keywords=...)``.
INFO_KEYWORDS = ("cost", "raw_return")


def _per_agent_box(space: gymnasium.spaces.Box, what: str) -> tuple[np.ndarray, np.ndarray]:
    """The (low, high) of one agent's row of a ``Box((N, d))``; every row must be the same."""
    if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 2:
        raise ValueError(f"single_{what}_space must be a Box of shape (N, d), got {space}")
    low, high = space.low, space.high
    if not (np.all(low == low[:1]) and np.all(high == high[:1])):
        raise ValueError(f"single_{what}_space bounds differ between agents: a shared policy needs one box")
    return low[0], high[0]


class SB3VecEnv(VecEnv):
    """SB3 view of a ``(B, N)`` vector env: ``B * N`` SB3 envs sharing one policy (see the module doc)."""

    def __init__(self, venv: gymnasium.vector.VectorEnv, cost_penalty: float = 0.0) -> None:
        if not np.isfinite(cost_penalty) or cost_penalty < 0:
            raise ValueError(f"cost_penalty must be a finite number >= 0, got {cost_penalty}")
        self.venv = venv
        self.num_sub_envs = int(venv.num_envs)
        self.num_agents = int(venv.single_observation_space.shape[0])
        obs_low, obs_high = _per_agent_box(venv.single_observation_space, "observation")
        act_low, act_high = _per_agent_box(venv.single_action_space, "action")
        if venv.single_action_space.shape[0] != self.num_agents:
            raise ValueError("single_action_space and single_observation_space disagree on the number of agents")
        self.scaling = ActionScaling(act_low, act_high)
        self.cost_penalty = float(cost_penalty)
        mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        self.same_step = AutoresetMode(mode) == AutoresetMode.SAME_STEP
        obs_space = gymnasium.spaces.Box(obs_low, obs_high, dtype=venv.single_observation_space.dtype)
        act_space = gymnasium.spaces.Box(-1.0, 1.0, act_low.shape, np.float32)
        self.render_mode = getattr(venv, "render_mode", None)
        super().__init__(self.num_sub_envs * self.num_agents, obs_space, act_space)
        self.env_time_s = 0.0
        self.last_infos: dict[str, Any] = {}
        self._seed: int | None = None
        self._actions: np.ndarray | None = None
        shape = (self.num_sub_envs, self.num_agents)
        self._ep_cost = np.zeros(shape)
        self._ep_raw = np.zeros(shape)

    # -- SB3 VecEnv API ----------------------------------------------------

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seed = None if seed is None else int(seed)
        return [None if seed is None else int(seed) + b for b in range(self.num_sub_envs)
                for _ in range(self.num_agents)]

    def reset(self) -> np.ndarray:
        t0 = time.perf_counter()
        obs, self.last_infos = self.venv.reset(seed=self._seed)
        self.env_time_s += time.perf_counter() - t0
        self._seed = None
        self._ep_cost[:] = 0.0
        self._ep_raw[:] = 0.0
        return self._flat(obs)

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions).reshape(self.num_sub_envs, self.num_agents, -1)
        self._actions = self.scaling.to_env(a)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        t0 = time.perf_counter()
        obs, rew, term, trunc, infos = self.venv.step(self._actions)
        self._actions = None
        rew = np.asarray(rew, np.float64)
        self._ep_raw += rew
        if "cost" in infos:
            cost = np.asarray(infos["cost"], np.float64)
            self._ep_cost += cost
            if self.cost_penalty:
                rew = rew - self.cost_penalty * cost
        done_b = np.asarray(term, bool) | np.asarray(trunc, bool)
        out_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done_b.any():
            obs = self._finish_episodes(obs, infos, done_b, np.asarray(term, bool), out_infos)
        self.env_time_s += time.perf_counter() - t0
        self.last_infos = infos
        dones = np.repeat(done_b, self.num_agents)
        return self._flat(obs), rew.reshape(-1).astype(np.float32), dones, out_infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name, None)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(f"SB3VecEnv cannot set {attr_name!r} per SB3 env: they share one vector env")

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        raise AttributeError(f"SB3VecEnv has no per-env method {method_name!r}: call it on .venv")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.venv.render()]

    # -- helpers -------------------------------------------------------------

    def _flat(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs).reshape(self.num_envs, -1)

    def _finish_episodes(self, obs: np.ndarray, infos: dict[str, Any], done_b: np.ndarray, term_b: np.ndarray,
                         out_infos: list[dict[str, Any]]) -> np.ndarray:
        """Episode-end infos for the finished sub-envs, and the observations with those sub-envs reset."""
        if self.same_step:
            final = np.asarray(infos["final_obs"], dtype=object)
            terminal = {b: np.asarray(final[b]) for b in np.flatnonzero(done_b)}
        else:
            terminal = {b: np.array(obs[b]) for b in np.flatnonzero(done_b)}
            new_obs, _ = self.venv.reset(options={"reset_mask": done_b})
            obs = np.where(done_b[:, None, None], new_obs, obs)
        n = self.num_agents
        for b, last in terminal.items():
            for i in range(n):
                out_infos[b * n + i] = {"terminal_observation": last[i], "TimeLimit.truncated": not term_b[b],
                                        "cost": float(self._ep_cost[b, i]), "raw_return": float(self._ep_raw[b, i])}
        self._ep_cost[done_b] = 0.0
        self._ep_raw[done_b] = 0.0
        return obs
