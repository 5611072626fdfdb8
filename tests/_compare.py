"""The vector env against its ParallelEnvs, step by step: the comparison loop the seam, vector-env
and communication tests share (``from _compare import step_alongside``).

:func:`step_alongside` builds ``FormationVectorEnv(num_envs, scenario=..., **kw)`` and one
``parallel_env(scenario, **kw)`` per sub-env, resets sub-env ``k`` and its ParallelEnv with
``seed + k``, then steps both with the same uniform random actions.  At the reset and after every
step it asserts, for each sub-env: the observations, every info key, the world state and step, the rewards
and the ending (terminated and truncated each all-or-none over the agents, never both); a
ParallelEnv whose episode ended is reset where the vector env autoresets (next step: zero reward,
no ending).  It returns the episode endings, for the caller's own assertions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

import formation_env
from formation_env.formation_v0 import INFO_KEYS
from formation_env.vector import FormationVectorEnv


@dataclass(frozen=True)
class Ending:
    """One episode's end in sub-env ``env``: ``"terminated"`` or ``"truncated"`` after ``length`` steps."""

    env: int
    kind: str
    length: int


def stack(d: dict[str, Any], agents: list[str]) -> np.ndarray:
    """The per-agent values of ``d`` stacked in ``agents`` order (the vector env's row order)."""
    return np.stack([np.asarray(d[a]) for a in agents])


def _same_state(v: FormationVectorEnv, k: int, e: Any, where: tuple) -> None:
    """Sub-env ``k``'s structure state, UAV states and step equal the ParallelEnv's."""
    for part, (x, y) in enumerate(zip(v.world_state(), (*e.world_state(), e.t), strict=True)):
        assert np.array_equal(x[k], y), (*where, "world_state", part)


def step_alongside(scenario: Any, num_envs: int, seed: int, steps: int, *, action_scale: float = 1.5,
                   action_seed: int = 1, **kw: Any) -> list[Ending]:
    """Step the vector env and its ParallelEnvs ``steps`` times side by side, asserting equality at
    every step (module docstring); the episode endings in the order they happened."""
    v = FormationVectorEnv(num_envs, scenario=scenario, **kw)
    envs = [formation_env.parallel_env(scenario, **kw) for _ in range(num_envs)]
    obs, infos = v.reset(seed=seed)
    for k, e in enumerate(envs):
        o, i = e.reset(seed=seed + k)
        agents = e.possible_agents
        assert np.array_equal(obs[k], stack(o, agents)), ("reset", k)
        for key in INFO_KEYS:
            assert np.array_equal(infos[key][k], [i[a][key] for a in agents]), ("reset", k, key)
        _same_state(v, k, e, ("reset", k))
    rng = np.random.default_rng(action_seed)
    ends: list[Ending] = []
    t_ep = np.zeros(num_envs, int)
    for t in range(steps):
        act = rng.uniform(-action_scale, action_scale, v.action_space.shape).astype(np.float32)
        obs, rew, term, trunc, infos = v.step(act)
        for k, e in enumerate(envs):
            agents = e.possible_agents
            if e.agents:
                o, r, te, tr, i = e.step({a: act[k, j] for j, a in enumerate(agents)})
                assert bool(term[k]) == all(te.values()) == any(te.values()), (t, k)
                assert bool(trunc[k]) == all(tr.values()) == any(tr.values()), (t, k)
                assert not (term[k] and trunc[k]), (t, k)
                assert rew[k].tolist() == [r[a] for a in agents], (t, k)
                t_ep[k] += 1
                if term[k] or trunc[k]:
                    ends.append(Ending(k, "terminated" if term[k] else "truncated", int(t_ep[k])))
                    t_ep[k] = 0
            else:  # the next-step autoreset
                o, i = e.reset()
                assert not term[k] and not trunc[k] and np.all(rew[k] == 0.0), (t, k)
            assert np.array_equal(obs[k], stack(o, agents)), (t, k)
            for key in INFO_KEYS:
                assert np.array_equal(infos[key][k], [i[a][key] for a in agents]), (t, k, key)
            _same_state(v, k, e, (t, k))
    return ends
