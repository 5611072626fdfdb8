"""Single-agent Gymnasium views of :class:`~formation_env.formation_v0.FormationEnv`.

``gymnasium.make`` cannot return a ParallelEnv (docs/model.md §Environment), so two views are
registered (see :mod:`formation_env.registration`):

- :class:`JointControlEnv`: one controller flies every UAV with one action
  vector; the reward is the mean of the agents' rewards.
- :class:`OneLearnerEnv`: one UAV learns; the others are flown by a
  :class:`~formation_env.policy.Policy` the caller passes (or a factory).
  The registered id builds it with ``baselines.policies.one_learner_env``, whose
  ``others`` keyword names the policy (default ``"mpc"``): this package never
  imports ``baselines`` itself.

Both accept every :class:`FormationEnv` keyword.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.utils import EzPickle
from numpy.typing import NDArray

from .formation_v0 import FormationEnv
from .policy import Policy, PolicyFactory, resolve_policy


class JointControlEnv(gymnasium.Env, EzPickle):
    """All UAVs controlled by one action vector.

    - Action: ``Box((2N,), float32)``, ``(u1_0, u2_0, u1_1, u2_1, ...)`` in agent
      order, each pair as in :class:`FormationEnv` (clipped when out of bounds).
    - Observation: ``Box((N * D,), float32)``, the per-agent egocentric
      observations concatenated in agent order.
    - Reward: mean over agents of the per-agent reward (minus the J_d step cost).
    - ``info``: ``rewards`` and ``costs`` (per agent, ``(N,)``; 0 at reset), ``cost``
      (their sum, the Safety-Gymnasium cost of the joint controller) and ``agents``
      (the per-agent info dicts of :class:`FormationEnv`).
    - Ends when the ParallelEnv ends (termination or truncation for all agents).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "render_fps": FormationEnv.metadata["render_fps"],
    }

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        EzPickle.__init__(self, render_mode=render_mode, **kwargs)
        self.par_env = FormationEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.agents = list(self.par_env.possible_agents)
        act = self.par_env.action_space(self.agents[0])
        obs = self.par_env.observation_space(self.agents[0])
        n = len(self.agents)
        self.action_space = gymnasium.spaces.Box(np.tile(act.low, n), np.tile(act.high, n), dtype=np.float32)
        self.observation_space = gymnasium.spaces.Box(np.tile(obs.low, n), np.tile(obs.high, n), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        return self._flat(obs), self._info(np.zeros(len(self.agents)), infos)

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        a = np.asarray(action)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        actions = {agent: a[2 * i : 2 * i + 2] for i, agent in enumerate(self.agents)}
        obs, rew, term, trunc, infos = self.par_env.step(actions)
        r = np.array([rew[agent] for agent in self.agents])
        return self._flat(obs), float(r.mean()), any(term.values()), any(trunc.values()), self._info(r, infos)

    def _info(self, rewards: NDArray[np.float64], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        costs = np.array([float(infos[agent]["cost"]) for agent in self.agents])
        return {"rewards": rewards, "costs": costs, "cost": float(costs.sum()), "agents": infos}

    def _flat(self, obs: dict[str, NDArray[np.float32]]) -> NDArray[np.float32]:
        return np.concatenate([obs[agent] for agent in self.agents]).astype(np.float32)

    def render(self) -> NDArray[np.uint8] | None:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()


class OneLearnerEnv(gymnasium.Env, EzPickle):
    """One UAV (``learner``) learns; the others are flown by ``others_policy``.

    - Action / observation: the learner's, as in :class:`FormationEnv`.
    - Reward: the learner's reward; ``info`` is the learner's info dict (its
      ``cost`` included) plus ``others_rewards`` (a dict by agent).
    - ``others_policy`` (required): a :class:`~formation_env.policy.Policy`, or a
      factory ``env -> Policy`` called with the inner :class:`FormationEnv`, e.g.
      ``baselines.policies.policy_factory("mpc")`` (picklable, unlike a lambda).
      Wrap a per-agent function ``obs -> action`` in
      :class:`~formation_env.policy.CallablePolicy`.  The policy is reset
      with the episode's seed and sees only the other agents' observations.
    """

    metadata: ClassVar[dict[str, Any]] = JointControlEnv.metadata

    def __init__(
        self, learner: int = 0, others_policy: Policy | PolicyFactory | None = None,
        render_mode: str | None = None, **kwargs: Any
    ) -> None:
        EzPickle.__init__(self, learner=learner, others_policy=others_policy, render_mode=render_mode, **kwargs)
        self.par_env = FormationEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        agents = self.par_env.possible_agents
        if not isinstance(learner, (int, np.integer)) or not 0 <= learner < len(agents):
            raise ValueError(f"learner must be an agent index in [0, {len(agents) - 1}], got {learner!r}")
        self.learner = agents[learner]
        self.others = [a for a in agents if a != self.learner]
        if others_policy is None:
            raise TypeError("OneLearnerEnv needs others_policy (a Policy or a factory env -> Policy), e.g. "
                            "baselines.policies.policy_factory('mpc'); gymnasium.make("
                            "'formation_env/FormationOneLearner-v0') supplies one")
        self.others_policy = resolve_policy(others_policy, self.par_env, "others_policy")
        self.action_space = self.par_env.action_space(self.learner)
        self.observation_space = self.par_env.observation_space(self.learner)
        self._obs: dict[str, NDArray[np.float32]] = {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, infos = self.par_env.reset(seed=seed, options=options)
        self.others_policy.reset(seed)
        return self._obs[self.learner], infos[self.learner]

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self.par_env.agents:
            raise RuntimeError("the episode is over (or reset() was never called): call reset() before step()")
        others = self.others_policy.act({a: self._obs[a] for a in self.others})
        self._obs, rew, term, trunc, infos = self.par_env.step({**others, self.learner: action})
        info = {**infos[self.learner], "others_rewards": {a: rew[a] for a in self.others}}
        return self._obs[self.learner], float(rew[self.learner]), term[self.learner], trunc[self.learner], info

    def render(self) -> NDArray[np.uint8] | None:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()
