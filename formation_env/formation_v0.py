"""The PettingZoo environment ``formation_v0``: :class:`FormationEnv` and its factories.

``parallel_env(**kw)`` is the ParallelEnv, ``raw_env(**kw)`` the unwrapped AEC
conversion and ``env(**kw)`` the AEC env with PettingZoo's order-enforcing
wrapper, so ``pettingzoo.test.max_cycles_test(formation_env.formation_v0)`` works.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.utils import EzPickle
from numpy.typing import NDArray
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from .actions import check_action, check_actions
from .config import CONFIG_KEYS, FormationConfig, check_int, check_known_keys
from .costs import UAV_TERMS
from .episodes import EpisodeFactory
from .families import levels
from .guidance import check_passable
from .observation import observation_bounds, observation_size
from .rendering import Renderer, RenderFrame, episode_frame, world_extent  # pygame loads only when drawing
from .scenario import DEFAULT_MAX_CYCLES
from .scenarios import MAX_CYCLES_LIMIT, NAMED_SCENARIOS, Scenario, check_obstacles, make_scenario
from .simulator import Simulator, UAVFacts, structure_blocks

FloatArray = NDArray[np.float64]

#: Bound of the world-coordinate entries of :meth:`FormationEnv.state` (finite, generous).
STATE_LIMIT = 1e7
#: Positions kept per UAV for the rendered trails.
TRAIL_LENGTH = 30
RENDER_CAMERAS = ("follow", "overview")
#: Keys of ``infos[agent]``, at reset and at every step.
INFO_KEYS = (*UAV_TERMS, "cost", "inside", "d_M", "nearest_distance", "in_obstacle")


class FormationEnv(ParallelEnv, EzPickle):
    """Multi-UAV formation flight inside an elliptical virtual structure.

    ## Description

    Kahn, Marzat and Piet-Lahanier (ICNSC 2013): an ellipse (the *virtual
    structure*) is steered towards a target by an upper-layer MPC and deforms
    to pass convex obstacles; N unicycle UAVs (the agents) must stay inside it
    without colliding.  The structure layer never sees the UAVs, so its
    closed-loop trajectory is planned once per scenario
    (:func:`formation_env.structure_mpc.plan_structure`, cached) and replayed
    inside :meth:`step`.  Agents are ``uav_0 ... uav_{N-1}``; all stay alive
    until the episode ends.  The UAVs are the B = 1 case of the compiled
    simulator (:class:`formation_env.simulator.Simulator`);
    :class:`formation_env.vector.FormationVectorEnv` runs B of these envs in
    one call.

    ## Action Space

    Per agent ``Box(-u_max, u_max, (2,), float32)``:

    | index | action | unit | bound (default) |
    |---|---|---|---|
    | 0 | ``u1``, acceleration | m/s^2 | ``u1_max`` (1.0) |
    | 1 | ``u2``, turn rate | rad/s | ``dalpha_max`` (0.3) |

    Finite out-of-bounds actions are clipped to the bounds (the clipped action
    is what is flown and what ``J_u`` charges).  NaN/inf, a wrong shape, a
    dtype that is neither integer nor float (bool included), a missing or an
    unknown agent raise before anything changes.  The AEC env (:func:`env`,
    :func:`raw_env`) checks each action at its own agent's turn.

    ## Observation Space

    Per agent ``Box(low, high, (D,), float32)``, egocentric (origin at the
    agent, x axis along its heading), lengths / ``a0``, speeds / ``v_max``:
    the blocks of :data:`formation_env.observation.OBSERVATION_BLOCKS`, whose
    table (index, content, bounds) is in :mod:`formation_env.observation`,
    generated from that declaration (``D = 136`` for the defaults, for any
    number of UAVs).  Values are clipped to the declared bounds.

    Structure blocks ``k = 0..HP_uav``:
    k = 0 is the current state, k >= 1 the structure's prediction made at t.
    Neighbours and obstacles come nearest first (ties: lower index first);
    empty slots (``N - 1 < J`` or fewer than ``S`` obstacles) are all 0.
    Inside an obstacle its closest point is the agent itself (0, 0, 1).
    :func:`formation_env.observation.decode_observation` turns it back into SI
    units; the UAV MPC baseline acts from it alone.

    ## Rewards

    ``reward_i = -reward_scale * (J_t + J_col + J_n1 + J_n2 + J_u)``, the
    paper's UAV cost J_d evaluated per step on the realized state (H = 1,
    unit time weights; :func:`formation_env.costs.uav_cost_terms`).  J_col
    counts every other UAV, not only the observed neighbours.  ``g`` (eq. 18)
    is ``d_M - 1 < 0`` inside the ellipse, so a UAV well inside earns a
    positive reward.

    ## Info

    ``infos[agent]`` is flat, with the same keys at :meth:`reset` and at
    every step: ``J_t, J_col, J_n1, J_n2, J_u`` (float, unscaled; 0.0 at
    reset), ``cost`` (float, the Safety-Gymnasium convention: 1 if the
    nearest other UAV is closer than ``d1``, plus 1 if the agent is inside an
    obstacle; 0.0 at reset), ``inside`` (bool, ``d_M <= 1``), ``d_M``
    (float), ``nearest_distance`` (float, m; inf when N = 1) and
    ``in_obstacle`` (bool).

    ## Starting State

    The structure starts at the scenario's start (``a0 = 200 m``,
    ``b0 = 100 m``, long axis across the path); UAVs start from
    ``scenario.uav_states0(rng)`` (a line inside the ellipse or seeded
    scattered positions).  A family (``random``, or one registered with
    :func:`formation_env.families.register_family`) draws one of its levels per
    reset (:attr:`episodes`, a layout pool: each level drawn and planned once per
    process).  All randomness comes from ``np.random.default_rng(seed)``.

    ## Episode End

    - Termination (all agents): the structure's centre is within
      ``goal_radius`` of the target.
    - Truncation (all agents): ``max_cycles`` steps.
    - ``agents`` is then empty; :meth:`step` raises ``RuntimeError`` until
      :meth:`reset`.

    ## State

    :meth:`state` is ``float32`` of length ``7 + 4N + 1``:
    ``[x_c, y_c, v_c, alpha_c, theta, a, b, x_0, y_0, v_0, alpha_0, ...,
    x_{N-1}, y_{N-1}, v_{N-1}, alpha_{N-1}, t / max_cycles]`` in world
    coordinates (m, m/s, rad; ``alpha_c`` and ``theta`` unwrapped).
    :meth:`world_state` returns the structure and UAV states unclipped in
    float64; :attr:`t` is the number of steps since :meth:`reset`.

    ## Arguments

    | keyword | default | meaning |
    |---|---|---|
    | ``scenario`` | ``"paper_passage"`` | a name, ``Scenario``, dict or ``.json`` path (1) |
    | ``num_uavs`` | scenario's (8) | number of agents, >= 1 |
    | ``obstacles`` | scenario's | convex polygons (vertex lists or shapely) |
    | ``target`` | scenario's | ``(x, y)`` [m] |
    | ``weights`` | ``"default"`` | weight preset, ``"default"`` or ``"paper"`` |
    | ``max_cycles`` | scenario's (600) | truncation step |
    | ``random_pool`` | scenario's | seeds (levels) each reset draws a layout from (``random``: 16 seeds; any number) |
    | ``num_levels`` | 16 (test: 100) | Procgen-style levels instead of ``random_pool``: this many seeds... |
    | ``start_level`` | 0 | ... from this one ... |
    | ``split`` | ``"train"`` | ... below 1,000,000 (``"train"``) or in the held-out range from it (``"test"``) |
    | ``plan_cache`` | ``None`` | disk plan cache: None (``FORMATION_ENV_PLAN_CACHE``; on), False, True, a directory |
    | ``plan_workers`` | one per CPU | processes that plan a pool's missing levels at the first reset (0/1: none) |
    | ``render_mode`` | ``None`` | ``"human"`` or ``"rgb_array"`` |
    | ``render_camera`` | ``"follow"`` | ``"follow"`` or ``"overview"`` |
    | ``neighbours`` | 7 | nearest other UAVs observed (slots, with a mask) |
    | ``obstacle_slots`` | 4 | nearest obstacles observed (closest points, with a mask) |
    | ``reward_scale`` | 1.0 | factor of the reward (the infos keep the unscaled terms) |
    | any config key | Table I | e.g. ``dt``, ``HP_uav``, ``v_max``, ``w_t`` (2) |

    (1) ``"paper_passage"`` (Fig. 7), ``"paper_gathering"`` (Fig. 6), ``"random"``
    or any registered family.  (2) Every field of :class:`~formation_env.config.FormationConfig`
    and of its weight dataclasses.

    Unknown keywords raise ``TypeError``.  Pickling rebuilds the env from its
    constructor arguments (``EzPickle``): the copy must be reset.

    ## Version History

    - v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "formation_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 20,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario | dict[str, Any] = "paper_passage",
        *,
        num_uavs: int | None = None,
        obstacles: Any = None,
        target: tuple[float, float] | None = None,
        weights: str = "default",
        max_cycles: int | None = None,
        random_pool: Any = None,
        num_levels: int | None = None,
        start_level: int = 0,
        split: str = "train",
        plan_cache: bool | str | os.PathLike | None = None,
        plan_workers: int | None = None,
        render_mode: str | None = None,
        render_camera: str = "follow",
        **config: Any,
    ) -> None:
        EzPickle.__init__(self, scenario, num_uavs=num_uavs, obstacles=obstacles, target=target, weights=weights,
                          max_cycles=max_cycles, random_pool=random_pool, num_levels=num_levels,
                          start_level=start_level, split=split, plan_cache=plan_cache, plan_workers=plan_workers,
                          render_mode=render_mode, render_camera=render_camera, **config)
        check_known_keys(config, CONFIG_KEYS, "FormationEnv")
        _check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        _check_choice("render_camera", render_camera, RENDER_CAMERAS)
        self.render_mode, self.render_camera = render_mode, render_camera
        self.cfg = FormationConfig.from_kwargs(weights=weights, **config)
        given = {"obstacles": obstacles, "target": target, "max_cycles": max_cycles}
        # Explicit overrides also apply to every layout the random family draws.
        # Obstacles are validated (and copied) once here: the caller's list cannot change them later.
        self._layout_overrides = {k: (check_obstacles(v) if k == "obstacles" else v)
                                  for k, v in given.items() if v is not None}
        extra = {} if num_uavs is None else {"num_uavs": num_uavs}
        if (num_levels, start_level, split) != (None, 0, "train"):
            if random_pool is not None:
                raise ValueError("give the levels either as random_pool or as num_levels / start_level / split")
            if isinstance(scenario, str) and scenario in NAMED_SCENARIOS:
                raise ValueError(f"num_levels / start_level / split select a family's levels; {scenario!r} is a "
                                 "fixed scenario")
            random_pool = levels(num_levels, start_level, split)
        elif random_pool is not None and isinstance(scenario, str) and scenario in NAMED_SCENARIOS:
            # A pool's levels are drawn by a family: the named layout would silently give way to random ones.
            raise ValueError(f"random_pool selects a family's levels; {scenario!r} is a fixed scenario")
        if random_pool is not None:  # the seeds each reset draws a layout from (any number, checked by Scenario)
            iterable = hasattr(random_pool, "__iter__") and not isinstance(random_pool, (str, bytes, range))
            extra["random_pool"] = tuple(random_pool) if iterable else random_pool
        self.scenario = make_scenario(scenario, **extra, **self._layout_overrides)
        self.cfg.check_team_size(self.scenario.num_uavs)
        if self.cfg.guidance == "path" and not self.scenario.random_pool:
            # The structure's contract (docs/model.md §Guidance): a layout it cannot fly is refused here,
            # naming the blocking pair or both step counts. A max_cycles the caller chose (keyword or
            # scenario field) is their episode length: a route longer than it only warns.
            default_length = max_cycles is None and self.scenario.max_cycles == DEFAULT_MAX_CYCLES
            check_passable(self.scenario, self.cfg, duration=default_length)
        self.max_cycles = self.scenario.max_cycles
        if plan_workers is not None:
            check_int("plan_workers", plan_workers, 0, 1024)
        #: The episode factory (a layout pool for families), shared with the vector env built on this env.
        self.episodes = EpisodeFactory(self.scenario, self.cfg, self._layout_overrides, plan_cache, plan_workers)
        if self.cfg.guidance == "path" and not self.scenario.random_pool:
            # The flight half of the contract (docs/model.md §Scenarios): the structure's plan (made here,
            # cached, so the first reset finds it) must stay within the overlap and area bounds, and reach
            # the target unless the caller chose the episode length.
            self.episodes.check_fixed(self.max_cycles, reach=default_length)
        n = self.scenario.num_uavs
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._build_spaces(n)
        self._rng: np.random.Generator | None = None
        self._sim = Simulator(self.cfg, n, 1)
        self._started = False
        self._renderer: Any = None

    # ------------------------------------------------------------------ spaces
    def _build_spaces(self, n: int) -> None:
        """Create every space once: PettingZoo requires the same object on each call."""
        u_max = np.asarray(self.cfg.uav_u_max, dtype=np.float32)
        low, high = observation_bounds(self.cfg)
        assert low.shape == (observation_size(self.cfg),)
        self._obs_spaces = {a: gymnasium.spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self._act_spaces = {a: gymnasium.spaces.Box(-u_max, u_max, (2,), np.float32) for a in self.possible_agents}
        high = np.full(7 + 4 * n + 1, STATE_LIMIT, np.float32)
        low = -high
        low[-1], high[-1] = 0.0, 1.0
        self.state_space = gymnasium.spaces.Box(low, high, dtype=np.float32)

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._act_spaces[agent]

    @property
    def num_uavs(self) -> int:
        return len(self.possible_agents)

    @property
    def t(self) -> int:
        """Steps taken since :meth:`reset` (the plan row of the current structure state)."""
        if not self._started:
            raise RuntimeError("call reset() before reading t")
        return self._t

    # ------------------------------------------------------------------- reset
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        """Start an episode.  ``options`` is accepted for API compatibility and unused."""
        if seed is not None:
            check_int("seed", seed, 0, 2**63 - 1)
        # max_cycles is a public attribute (PettingZoo's tests set it): check it where it is used.
        check_int("max_cycles", self.max_cycles, 1, MAX_CYCLES_LIMIT, "steps")
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        self.layout, self.plan, x0 = self.episodes.new(self._rng, self.max_cycles)
        self._t = 0
        self._structure = self.plan.states[0]
        sim = self._sim
        sim.load(0, self.plan, self.layout.obstacles, x0, rng=self._rng)
        sim.run()
        sim.mode[0] = 1  # from now on every run() is a step
        self._started = True
        self._trails: deque[FloatArray] = deque([self._uavs[:, :2].copy()], maxlen=TRAIL_LENGTH)
        self._extent = world_extent(self.layout, self._uavs, self.cfg.a0)
        self.agents = list(self.possible_agents)
        obs = self._observe()
        infos = self._infos()
        if self.render_mode == "human":
            self.render()
        return obs, infos

    # -------------------------------------------------------------------- step
    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        u = self._validate_actions(actions)
        t = self._t + 1
        # The structure is replayed from the plan; the UAVs are the simulator's B = 1 step.
        self._sim.run(u[None])
        self._t, self._structure = t, self.plan.states[t]
        if self.render_mode is not None:  # trails are only drawn
            self._trails.append(self._uavs[:, :2].copy())
        reached = self.plan.reached_step is not None and t >= self.plan.reached_step
        # The plan ends at max_cycles unless max_cycles grew after reset; never step past it.
        truncated = not reached and t >= min(int(self.max_cycles), self.plan.T)
        agents = self.agents
        obs = self._observe()
        rewards = dict(zip(agents, self._sim.out[-1, 0].tolist(), strict=True))
        infos = self._infos()
        terminations = dict.fromkeys(agents, reached)
        truncations = dict.fromkeys(agents, truncated)
        if reached or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _validate_actions(self, actions: Mapping[str, Any]) -> FloatArray:
        """Check every action before anything changes; return them as ``(N, 2)`` float64."""
        if not self.agents:
            raise RuntimeError("the episode is over (or reset() was never called): call reset() before step()")
        return check_actions(actions, self.agents, self._index)

    # ------------------------------------------------------------ observations
    def _structure_blocks(self, t: int | None = None) -> FloatArray:
        """Structure state at step t (default: now) and its HP_uav predicted states ``(HP_uav + 1, 7)``."""
        return structure_blocks(self.plan, self._t if t is None else t, self.cfg.HP_uav)

    @property
    def _uavs(self) -> FloatArray:
        """The UAV states (N, 4) (the simulator's, not a copy)."""
        return self._sim.states[0]

    @property
    def _facts(self) -> UAVFacts:
        """The current facts (B = 1)."""
        out, flags = self._sim.out, self._sim.flags
        return UAVFacts(out[6].copy(), flags[0].copy(), out[7].copy(), flags[1].copy())

    def _observe(self) -> dict[str, NDArray[np.float32]]:
        """The simulator's observations, one array per agent (views of a fresh copy)."""
        obs = self._sim.obs[0].copy()
        return dict(zip(self.possible_agents, obs, strict=True))

    def _infos(self) -> dict[str, dict[str, Any]]:
        """The flat per-agent infos :data:`INFO_KEYS`: each J_d term, the safety cost and the facts
        (the simulator's output columns of those names)."""
        return self._sim.agent_infos(0, self.agents, INFO_KEYS)

    def world_state(self) -> tuple[FloatArray, FloatArray]:
        """The structure state ``(7,)`` and the UAV states ``(N, 4)``, float64 copies (what
        :meth:`state` holds, unclipped and at full precision)."""
        if not self._started:
            raise RuntimeError("call reset() before world_state()")
        return np.array(self._structure, float), np.array(self._uavs, float)

    def state(self) -> NDArray[np.float32]:
        """Global state, layout in the class docstring."""
        if not self._started:
            raise RuntimeError("call reset() before state()")
        s = np.concatenate([self._structure, self._uavs.ravel(), [self._t / self.max_cycles]])
        return np.clip(s, self.state_space.low, self.state_space.high).astype(np.float32)

    # --------------------------------------------------------------- rendering
    def render(self, *args: Any, **kwargs: Any) -> NDArray[np.uint8] | None:
        """Draw the current frame (``rgb_array``: ``(H, W, 3)`` uint8; ``human``: a window, None).

        Extra arguments are accepted and ignored (RLlib's ``ParallelPettingZooEnv.render()`` passes one)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"], camera=self.render_camera)
        return self._renderer.render(self._render_frame())

    def _render_frame(self) -> RenderFrame:
        f = self._facts
        return episode_frame(self.layout, self.plan, self._t, self._uavs, f.inside, f.nearest_distance,
                             self._trails, self._extent, self.cfg)

    def close(self) -> None:
        """Close the render window; safe to call more than once."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------

def _check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def parallel_env(scenario: str | Scenario | dict[str, Any] = "paper_passage", **kwargs: Any) -> FormationEnv:
    """The ParallelEnv (see :class:`FormationEnv` for the keywords)."""
    return FormationEnv(scenario, **kwargs)


class FormationAECEnv(parallel_to_aec_wrapper):
    """PettingZoo's parallel-to-AEC conversion of :class:`FormationEnv`, with each action checked at
    its own agent's turn.

    The stock conversion only collects actions and hands them to the parallel env at the last
    agent's turn, so a NaN action for ``uav_0`` would raise only then.  Here a bad action raises
    at once, naming its agent, and is not stored: the same agent may then act again.
    """

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if action is not None and not (self.terminations[agent] or self.truncations[agent]):
            check_action(agent, action)
        super().step(action)


def raw_env(scenario: str | Scenario | dict[str, Any] = "paper_passage", **kwargs: Any) -> AECEnv:
    """The AEC conversion of :class:`FormationEnv` (actions checked at each turn), without the
    order-enforcing wrapper."""
    return FormationAECEnv(FormationEnv(scenario, **kwargs))


def env(scenario: str | Scenario | dict[str, Any] = "paper_passage", **kwargs: Any) -> AECEnv:
    """The AEC env (PettingZoo's usual ``env()``), with the order-enforcing wrapper."""
    return OrderEnforcingWrapper(raw_env(scenario, **kwargs))
