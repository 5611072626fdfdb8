"""The PettingZoo environment: :class:`FormationEnv` and its factories.

``parallel_env(**kw)`` is the ParallelEnv, ``raw_env(**kw)`` the unwrapped AEC
conversion and ``env(**kw)`` the AEC env with PettingZoo's order-enforcing
wrapper (SPEC 6).
"""

from __future__ import annotations

import dataclasses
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

from .config import CONFIG_KEYS, FormationConfig, check_known_keys
from .costs import UAV_TERMS
from .dynamics import XC, YC, A, B
from .observation import OBS_LIMIT, BlockCache, FastEncoder, block_caches, observation_size
from .scenarios import Scenario, make_scenario, random_layout
from .simulation import StepKernel, StructureStepCache, UAVFacts, structure_step_caches
from .structure_mpc import StructurePlan, plan_structure

FloatArray = NDArray[np.float64]

#: Bound of the world-coordinate entries of :meth:`FormationEnv.state` (finite, generous).
STATE_LIMIT = 1e7
#: Positions kept per UAV for the rendered trails.
TRAIL_LENGTH = 30
RENDER_CAMERAS = ("follow", "overview")
#: Dtypes of stacked actions that take the fast validation path (anything else is checked one by one).
_FAST_ACTION_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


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
    until the episode ends.

    ## Action Space

    Per agent ``Box(-u_max, u_max, (2,), float32)``:

    | index | action | unit | bound (default) |
    |---|---|---|---|
    | 0 | ``u1``, acceleration | m/s^2 | ``u1_max`` (1.0) |
    | 1 | ``u2``, turn rate | rad/s | ``dalpha_max`` (0.3) |

    Finite out-of-bounds actions are clipped to the bounds (the clipped action
    is what is flown and what ``J_u`` charges).  NaN/inf, a wrong shape, a
    non-numeric dtype, a missing or an unknown agent raise before anything
    changes.

    ## Observation Space

    Per agent ``Box(-1e3, 1e3, (D,), float32)``, egocentric (origin at the
    agent, x axis along its heading), lengths / ``a0``, speeds / ``v_max``,
    with ``D = 1 + 8 (HP_uav + 1) + 4 (N - 1)`` (117 for the defaults):

    | index | observation |
    |---|---|
    | 0 | own speed ``v / v_max`` |
    | 1 + 8k + (0, 1) | structure centre at t+k in the agent frame ``dx, dy`` |
    | 1 + 8k + (2, 3) | ``cos, sin(theta - alpha)``: the first axis, relative |
    | 1 + 8k + (4, 5) | semi-axes ``a, b`` |
    | 1 + 8k + (6, 7) | ``cos, sin(alpha_c - alpha)``: the structure's heading, relative |
    | 1 + 8K + 4j + (0, 1) | j-th nearest other UAV: position ``dx, dy`` |
    | 1 + 8K + 4j + (2, 3) | its velocity minus own velocity ``dvx, dvy`` |

    Structure blocks ``k = 0..HP_uav`` (``K = HP_uav + 1``): k = 0 is the
    current state, k >= 1 the structure's prediction made at t.

    :func:`formation_env.observation.decode_observation` turns it back into SI
    units; the UAV MPC baseline acts from it alone.

    ## Rewards

    ``reward_i = -(J_t + J_col + J_n1 + J_n2 + J_u)``, the paper's UAV cost J_d
    evaluated per step on the realized state (SPEC 4, computed by
    :func:`formation_env.costs.uav_cost_terms`).  Each term is in
    ``infos[agent]["cost_terms"]``; ``infos[agent]`` also holds ``inside``
    (``d_M <= 1``), ``d_M``, ``nearest_distance`` [m] and ``in_obstacle``
    (the infos of :meth:`reset` hold these facts, without ``cost_terms``).
    ``g`` (eq. 18) is ``d_M - 1 < 0`` inside the ellipse, so a UAV well inside
    earns a positive reward.

    ## Starting State

    The structure starts at the scenario's start (``a0 = 200 m``,
    ``b0 = 100 m``, long axis across the path); UAVs start from
    ``scenario.uav_states0(rng)`` (a line inside the ellipse or seeded
    scattered positions).  The ``random`` scenario draws one layout of its pool
    per reset.  All randomness comes from ``np.random.default_rng(seed)``.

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

    ## Arguments

    | keyword | default | meaning |
    |---|---|---|
    | ``scenario`` | ``"paper_passage"`` | a name, ``Scenario``, dict or ``.json`` path (1) |
    | ``num_uavs`` | scenario's (8) | number of agents, >= 1 |
    | ``obstacles`` | scenario's | convex polygons (vertex lists or shapely) |
    | ``target`` | scenario's | ``(x, y)`` [m] |
    | ``weights`` | ``"default"`` | weight preset, ``"default"`` or ``"paper"`` |
    | ``max_cycles`` | scenario's (600) | truncation step |
    | ``render_mode`` | ``None`` | ``"human"`` or ``"rgb_array"`` |
    | ``render_camera`` | ``"follow"`` | ``"follow"`` or ``"overview"`` |
    | any config key | Table I | e.g. ``dt``, ``HP_uav``, ``v_max``, ``w_t`` (2) |

    (1) ``"paper_passage"`` (Fig. 7), ``"paper_gathering"`` (Fig. 6) or
    ``"random"``.  (2) Every field of :class:`~formation_env.config.FormationConfig`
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
        render_mode: str | None = None,
        render_camera: str = "follow",
        **config: Any,
    ) -> None:
        EzPickle.__init__(self, scenario, num_uavs=num_uavs, obstacles=obstacles, target=target, weights=weights,
                          max_cycles=max_cycles, render_mode=render_mode, render_camera=render_camera, **config)
        check_known_keys(config, CONFIG_KEYS, "FormationEnv")
        _check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        _check_choice("render_camera", render_camera, RENDER_CAMERAS)
        self.render_mode, self.render_camera = render_mode, render_camera
        self.cfg = FormationConfig.from_kwargs(weights=weights, **config)
        given = {"obstacles": obstacles, "target": target, "max_cycles": max_cycles}
        # Explicit overrides also apply to every layout the random family draws.
        self._layout_overrides = {k: (tuple(v) if k == "obstacles" else v) for k, v in given.items() if v is not None}
        extra = {} if num_uavs is None else {"num_uavs": num_uavs}
        self.scenario = make_scenario(scenario, **extra, **self._layout_overrides)
        self.max_cycles = self.scenario.max_cycles
        n = self.scenario.num_uavs
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._build_spaces(n)
        self._rng: np.random.Generator | None = None
        self._uavs: FloatArray | None = None
        self._renderer: Any = None
        self._encoder = FastEncoder(self.cfg, n)
        self._kernel: StepKernel | None = None
        self._obstacles: FloatArray | None = None
        # Per-step structure constants for the whole plan, built when the plan or the obstacles
        # change (plans are cached and shared by resets: later episodes of a layout reuse them).
        self._step_cache_plan: StructurePlan | None = None
        self._step_cache: list[tuple[StructureStepCache, BlockCache]] = []

    # ------------------------------------------------------------------ spaces
    def _build_spaces(self, n: int) -> None:
        """Create every space once: PettingZoo requires the same object on each call."""
        u_max = np.asarray(self.cfg.uav_u_max, dtype=np.float32)
        D = observation_size(self.cfg, n)
        self._obs_spaces = {
            a: gymnasium.spaces.Box(-OBS_LIMIT, OBS_LIMIT, (D,), np.float32) for a in self.possible_agents
        }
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

    # ------------------------------------------------------------------- reset
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        """Start an episode.  ``options`` is accepted for API compatibility and unused."""
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        self.layout = self._draw_layout(self._rng)
        self.plan: StructurePlan = plan_structure(self.layout, self.cfg)
        obstacles = self.layout.packed_obstacles
        same_obstacles = self._obstacles is not None and np.array_equal(obstacles, self._obstacles)
        if not same_obstacles:
            self._kernel, self._obstacles = StepKernel(self.cfg, self.num_uavs, obstacles), obstacles
        if self.plan is not self._step_cache_plan or not same_obstacles:
            self._step_cache_plan, self._step_cache = self.plan, self._build_step_cache()
        self._t = 0
        self._structure = self.plan.states[0]
        self._kstep = self._kernel.facts(self.layout.uav_states0(self._rng, self.cfg), self._step_cache[0][0])
        self._uavs = self._kstep.states
        self._trails: deque[FloatArray] = deque([self._uavs[:, :2].copy()], maxlen=TRAIL_LENGTH)
        self._extent = _world_extent(self.layout, self._uavs, self.cfg.a0)
        self.agents = list(self.possible_agents)
        self._agent_set = frozenset(self.agents)
        obs = self._observe()
        infos = {a: self._facts_info(i) for i, a in enumerate(self.agents)}
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _draw_layout(self, rng: np.random.Generator) -> Scenario:
        """This episode's scenario; its max_cycles is the env's, so the plan covers the episode
        (``max_cycles`` is a public attribute that PettingZoo's tests overwrite)."""
        scen = self.scenario
        if scen.random_pool:
            seed = int(rng.choice(np.asarray(scen.random_pool)))
            drawn = random_layout(seed, scen.num_uavs)
            # Only the layout is drawn: every other field (start, goal_radius, uav_start, ...) stays.
            scen = dataclasses.replace(scen, name=drawn.name, obstacles=drawn.obstacles, random_pool=())
            scen = scen.with_(**self._layout_overrides)
        if scen.max_cycles != self.max_cycles:
            scen = scen.with_(max_cycles=int(self.max_cycles))
        return scen

    # -------------------------------------------------------------------- step
    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        u = self._validate_actions(actions)
        t = self._t + 1
        # The structure is replayed from the plan.  The UAV step is simulation.step_uavs and
        # uav_facts (B = 1) done by the step kernel, which shares its intermediates with the
        # observation encoder; both give the reference functions' values bit for bit.
        consts = self._step_cache[t]
        k = self._kernel.step(self._kstep, u, consts[0])  # type: ignore[union-attr]
        self._t, self._structure, self._uavs, self._kstep = t, self.plan.states[t], k.states, k
        self._trails.append(k.states[:, :2].copy())
        reached = self.plan.reached_step is not None and t >= self.plan.reached_step
        # The plan ends at max_cycles unless max_cycles grew after reset; never step past it.
        truncated = not reached and t >= min(int(self.max_cycles), self.plan.T)
        agents = self.agents
        obs = self._observe(consts[1])
        rows = list(zip(*[k.terms[name][0].tolist() for name in UAV_TERMS], strict=True))  # type: ignore[index]
        rewards = {a: -sum(row) for a, row in zip(agents, rows, strict=True)}  # -sum(terms.values())
        infos = {
            a: {"cost_terms": _terms_dict(row), "inside": inside, "d_M": d_M, "nearest_distance": near,
                "in_obstacle": in_obs}
            for a, row, inside, d_M, near, in_obs in zip(
                agents, rows, k.inside.tolist(), k.d_M.tolist(), k.nearest_distance.tolist(),
                k.in_obstacle.tolist(), strict=True,
            )
        }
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
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        if actions.keys() == self._agent_set:
            # Fast path: the actions stack into a finite (N, 2) float array.  Anything else (or a
            # failed check) goes through the per-agent checks below, which accept the same actions
            # with the same values and raise the precise error otherwise.
            try:
                u = np.array([actions[a] for a in self.agents])
            except Exception:  # ragged or unconvertible: the per-agent checks name the agent
                u = None
            if u is not None and u.shape == (len(self.agents), 2) and u.dtype in _FAST_ACTION_DTYPES:
                u = u.astype(np.float64)
                if np.logical_and.reduce(np.isfinite(u), axis=None):
                    return u
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown}; agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action(s) for agent(s) {missing}")
        u = np.empty((len(self.agents), 2))
        for a in self.agents:
            u[self._index[a]] = _as_action(a, actions[a])
        return u

    # ------------------------------------------------------------ observations
    def _structure_blocks(self, t: int | None = None) -> FloatArray:
        """Structure state at step t (default: now) and its HP_uav predicted states ``(HP_uav + 1, 7)``."""
        H, plan = self.cfg.HP_uav, self.plan
        t = self._t if t is None else t
        # At the plan's last state there is no prediction made at t: shift the one made at t-1.
        pred = plan.predicted(t, H) if t < plan.T else plan.predicted(plan.T - 1, H + 1)[1:]
        return np.concatenate([plan.states[t][None], pred], 0)

    def _build_step_cache(self) -> list[tuple[StructureStepCache, BlockCache]]:
        """The kernel's and the encoder's constants for the structure at every step of the plan."""
        blocks = np.stack([self._structure_blocks(t) for t in range(self.plan.T + 1)])
        encoder = block_caches(blocks, self.cfg)
        kernel = structure_step_caches(self.plan.states[: self.plan.T + 1], blocks[:, :, [XC, YC]], self._obstacles)
        return list(zip(kernel, encoder, strict=True))

    def _observe(self, blocks: BlockCache | None = None) -> dict[str, NDArray[np.float32]]:
        """``encode_observations`` of the current state (B = 1), one array per agent."""
        k = self._kstep
        blocks = self._step_cache[self._t][1] if blocks is None else blocks
        obs = self._encoder.encode(k.states, k.rot, k.vec, k.dist, blocks)
        return {a: obs[i].copy() for i, a in enumerate(self.possible_agents)}

    @property
    def _facts(self) -> UAVFacts:
        """The current :class:`~formation_env.simulation.UAVFacts` (B = 1)."""
        return self._kstep.uav_facts()

    def _facts_info(self, i: int) -> dict[str, Any]:
        f: UAVFacts = self._facts
        return {
            "inside": bool(f.inside[0, i]),
            "d_M": float(f.d_M[0, i]),
            "nearest_distance": float(f.nearest_distance[0, i]),
            "in_obstacle": bool(f.in_obstacle[0, i]),
        }

    def world_state(self) -> tuple[FloatArray, FloatArray]:
        """The structure state ``(7,)`` and the UAV states ``(N, 4)``, float64 copies (what
        :meth:`state` holds, unclipped and at full precision)."""
        if self._uavs is None:
            raise RuntimeError("call reset() before world_state()")
        return np.array(self._structure, float), np.array(self._uavs, float)

    def state(self) -> NDArray[np.float32]:
        """Global state, layout in the class docstring."""
        if self._uavs is None:
            raise RuntimeError("call reset() before state()")
        s = np.concatenate([self._structure, self._uavs.ravel(), [self._t / self.max_cycles]])
        return np.clip(s, self.state_space.low, self.state_space.high).astype(np.float32)

    # --------------------------------------------------------------- rendering
    def render(self) -> NDArray[np.uint8] | None:
        """Draw the current frame (``rgb_array``: ``(H, W, 3)`` uint8; ``human``: a window, None)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._uavs is None:
            raise RuntimeError("call reset() before render()")
        # Imported here so that pygame loads only when something is drawn.
        from .rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"], camera=self.render_camera)
        return self._renderer.render(self._render_frame())

    def _render_frame(self) -> Any:
        from .rendering import RenderFrame

        s, f = self._structure, self._facts
        return RenderFrame(
            obstacles=list(self.layout.obstacles),
            target=np.asarray(self.layout.target, float),
            structure=s.copy(),
            prediction=self.plan.predicted(min(self._t, self.plan.T - 1), self.cfg.HP_ell),
            uavs=self._uavs.copy(),
            trails=np.stack(list(self._trails), axis=1),
            step=self._t,
            area_ratio=float(np.pi * s[A] * s[B] / self.cfg.A0),
            inside=int(f.inside.sum()),
            min_separation=float(f.nearest_distance.min()),
            extent=self._extent,
        )

    def close(self) -> None:
        """Close the render window; safe to call more than once."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------

def _make_terms_dict() -> Any:
    """``row -> dict(zip(UAV_TERMS, row))`` as a dict display (twice as fast for the per-step infos)."""
    body = ", ".join(f"{k!r}: row[{i}]" for i, k in enumerate(UAV_TERMS))
    return eval(f"lambda row: {{{body}}}")  # built from the constant UAV_TERMS only


_terms_dict = _make_terms_dict()


def _check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def _as_action(agent: str, action: Any) -> FloatArray:
    """One agent's action as a finite float64 ``(2,)``, or an error naming the agent."""
    try:
        arr = np.asarray(action)
    except Exception as e:  # ragged lists and other unconvertible objects
        raise TypeError(f"action for {agent!r} is not a numeric array: {action!r}") from e
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"action for {agent!r} must be numeric, got dtype {arr.dtype} ({action!r})")
    if arr.shape != (2,):
        raise ValueError(f"action for {agent!r} must have shape (2,) = (u1, u2), got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action for {agent!r} must be finite, got {arr.tolist()}")
    return arr


def _world_extent(scen: Scenario, uavs: FloatArray, margin: float) -> tuple[float, float, float, float]:
    """World box (xmin, xmax, ymin, ymax) [m] holding start, target, obstacles and UAVs, for the overview camera."""
    pts = [np.asarray([scen.start, scen.target]), uavs[:, :2], *scen.obstacles]
    p = np.concatenate(pts, 0)
    lo, hi = p.min(0) - margin, p.max(0) + margin
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def parallel_env(scenario: str | Scenario | dict[str, Any] = "paper_passage", **kwargs: Any) -> FormationEnv:
    """The ParallelEnv (see :class:`FormationEnv` for the keywords)."""
    return FormationEnv(scenario, **kwargs)


def raw_env(scenario: str | Scenario | dict[str, Any] = "paper_passage", **kwargs: Any) -> AECEnv:
    """The AEC conversion of :class:`FormationEnv`, without the order-enforcing wrapper."""
    return parallel_to_aec_wrapper(FormationEnv(scenario, **kwargs))


def env(scenario: str | Scenario | dict[str, Any] = "paper_passage", **kwargs: Any) -> AECEnv:
    """The AEC env (PettingZoo's usual ``env()``), with the order-enforcing wrapper."""
    return OrderEnforcingWrapper(raw_env(scenario, **kwargs))
