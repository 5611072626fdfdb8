"""A native Gymnasium vector env: ``num_envs`` formation envs stepped by one compiled call.

:class:`FormationVectorEnv` is a :class:`gymnasium.vector.VectorEnv` over the simulator of
:mod:`formation_env.simulator`.  Each sub-env is the env of :func:`formation_env.parallel_env`
with the same keywords, its agents stacked: sub-env ``k`` after ``reset(seed=s)`` behaves
exactly as ``parallel_env(**same keywords).reset(seed=s + k)`` under the same actions,
episode after episode (each draws its own layout from the scenario family).

``gymnasium.make_vec("formation_env/FormationJoint-v0", num_envs=B,
vectorization_mode="vector_entry_point", scenario=...)`` returns it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from .actions import check_batch_actions
from .formation_v0 import INFO_KEYS, TRAIL_LENGTH, FormationEnv, Scenario
from .plans import StructurePlan
from .rendering import Renderer, episode_frame, world_extent
from .simulator import FLAG_COLUMNS, OUT_COLUMNS, Simulator

FloatArray = NDArray[np.float64]
_INFO_SOURCES = {k: (0, OUT_COLUMNS.index(k)) if k in OUT_COLUMNS else (1, FLAG_COLUMNS.index(k)) for k in INFO_KEYS}
_REWARD = OUT_COLUMNS.index("reward")
_INSIDE, _NEAREST = FLAG_COLUMNS.index("inside"), OUT_COLUMNS.index("nearest_distance")
_NEVER = np.iinfo(np.int64).max


class FormationVectorEnv(VectorEnv):
    """``num_envs`` formation envs, batch-first.

    - ``single_observation_space``: ``Box((N, D))`` float32 (rows: the agents of
      :class:`~formation_env.formation_v0.FormationEnv`, same bounds);
      ``single_action_space``: ``Box((N, 2))`` float32.
    - ``reset(seed=s)`` -> obs ``(B, N, D)`` float32, infos; ``step(actions (B, N, 2))`` -> obs,
      rewards ``(B, N)``, terminations ``(B,)``, truncations ``(B,)``, infos.
    - infos: the keys of the env's ``infos[agent]`` (each J_d term, ``cost`` and the facts),
      each an array ``(B, N)``.
    - Autoreset is Gymnasium's next-step mode: the step after a sub-env ends resets it (its
      actions are ignored) and returns its first observation, reward 0 and no end flags.
    - ``render()`` (``render_mode="rgb_array"``) draws sub-env 0.

    Actions must be numeric (not bool) and finite, shape ``(B, N, 2)``; out-of-bounds values are
    clipped as in the env.  A bad batch raises before anything changes.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array"],
        "render_fps": 20,
    }

    def __init__(self, num_envs: int, scenario: str | Scenario | dict[str, Any] = "paper_passage",
                 render_mode: str | None = None, **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            modes = [None, *self.metadata["render_modes"]]
            raise ValueError(f"render_mode must be one of {modes}, got {render_mode!r}")
        kwargs.pop("max_episode_steps", None)  # gymnasium.make_vec may add it; max_cycles is the env's limit
        # The template env validates the keywords, draws the layouts and draws sub-env 0.
        self._env = FormationEnv(scenario, render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.num_envs = B = int(num_envs)
        self.cfg, self.num_uavs = self._env.cfg, self._env.num_uavs
        agent0 = self._env.possible_agents[0]
        obs1, act1 = self._env.observation_space(agent0), self._env.action_space(agent0)
        N = self.num_uavs
        self.single_observation_space = gymnasium.spaces.Box(
            np.broadcast_to(obs1.low, (N, *obs1.shape)), np.broadcast_to(obs1.high, (N, *obs1.shape)), dtype=np.float32
        )
        self.single_action_space = gymnasium.spaces.Box(
            np.broadcast_to(act1.low, (N, 2)), np.broadcast_to(act1.high, (N, 2)), dtype=np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, B)
        self.action_space = batch_space(self.single_action_space, B)
        self._sim = Simulator(self.cfg, N, B)
        self._rngs: list[np.random.Generator] = []
        self._layouts: list[Scenario | None] = [None] * B
        self._plans: list[StructurePlan | None] = [None] * B
        self._reach = np.full(B, _NEVER, np.int64)
        self._limit = np.zeros(B, np.int64)
        self._needs_reset = np.zeros(B, bool)
        self._started = False
        self._trails: deque[FloatArray] = deque(maxlen=TRAIL_LENGTH)
        self._extent = (0.0, 1.0, 0.0, 1.0)  # sub-env 0's overview box, set at each of its starts
        self._renderer: Renderer | None = None

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | Sequence[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        """Reset every sub-env; sub-env k uses ``np.random.default_rng(seed + k)`` (or ``seed[k]``
        for a list of seeds).  ``options={"reset_mask": m}`` (Gymnasium's) resets only the sub-envs
        with ``m[b]`` True, reseeding only those when a seed is given; the others are left as they are."""
        B = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * B
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + k for k in range(B)]
        else:
            seeds = list(seed)
            if len(seeds) != B:
                raise ValueError(f"expected {B} seeds, got {len(seeds)}")
        mask = (options or {}).get("reset_mask")
        if mask is not None:
            return self._reset_masked(np.asarray(mask), seeds)
        if seed is not None or not self._rngs:
            self._rngs = [np.random.default_rng(s) for s in seeds]
        self._sim.mode[:] = 0
        for b in range(B):
            self._load(b)
        self._sim.run(fresh=True)
        self._needs_reset[:] = False
        self._started = True
        self._record_trail()
        return self._sim.obs, self._infos()

    def _reset_masked(self, mask: NDArray, seeds: list[int | None]) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                             f"got dtype {mask.dtype} shape {mask.shape}")
        if not self._started:
            raise RuntimeError("call reset() without a reset_mask first")
        self._sim.mode[:] = 0  # untouched: neither stepped nor observed again
        for b in np.flatnonzero(mask).tolist():
            if seeds[b] is not None:
                self._rngs[b] = np.random.default_rng(seeds[b])
            self._load(b)
        self._sim.run(fresh=True)
        self._needs_reset[mask] = False
        self._record_trail()
        return self._sim.obs, self._infos()

    def _load(self, b: int) -> None:
        """Start a new episode in sub-env b (observed by the next kernel run)."""
        layout, plan, x0 = self._env.episodes.new(self._rngs[b], self._env.max_cycles)
        self._layouts[b], self._plans[b] = layout, plan
        self._sim.load(b, plan, layout.obstacles, x0, rng=self._rngs[b])
        self._reach[b] = _NEVER if plan.reached_step is None else plan.reached_step
        self._limit[b] = min(int(self._env.max_cycles), plan.T)

    # ------------------------------------------------------------------- step
    def step(self, actions: Any) -> tuple[NDArray[np.float32], FloatArray, NDArray[np.bool_], NDArray[np.bool_],
                                          dict[str, NDArray]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u = check_batch_actions(actions, self.action_space.shape)
        sim = self._sim
        sim.mode[:] = 1
        for b in np.flatnonzero(self._needs_reset).tolist():
            self._load(b)  # mode 2: observed, not stepped
        stepped = sim.mode == 1
        sim.run(u, fresh=True)  # the returned arrays are the simulator's new ones: no copies
        t = sim.t
        terminated = stepped & (t >= self._reach)
        truncated = stepped & ~terminated & (t >= self._limit)
        self._needs_reset = terminated | truncated
        self._record_trail()
        return sim.obs, sim.out[_REWARD], terminated, truncated, self._infos()

    def world_state(self) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        """Each sub-env's structure state ``(B, 7)``, UAV states ``(B, N, 4)`` and step ``(B,)``
        (copies; as :meth:`FormationEnv.world_state` and :attr:`FormationEnv.t` per sub-env)."""
        if not self._started:
            raise RuntimeError("call reset() before world_state()")
        t = self._sim.t
        structure = np.stack([plan.states[k] for plan, k in zip(self._plans, t.tolist(), strict=True)])
        return structure, self._sim.states.astype(float), t.copy()

    def _infos(self) -> dict[str, NDArray]:
        sources = (self._sim.out, self._sim.flags)
        return {k: sources[src][col] for k, (src, col) in _INFO_SOURCES.items()}

    # -------------------------------------------------------------- rendering
    def _record_trail(self) -> None:
        if self.render_mode is None:
            return
        if self._sim.mode[0] == 2 or not self._trails:  # sub-env 0 (re)started
            self._trails.clear()
            self._extent = world_extent(self._layouts[0], self._sim.states[0], self.cfg.a0)
        self._trails.append(self._sim.states[0, :, :2].copy())

    def render(self) -> NDArray[np.uint8] | None:
        """Sub-env 0's frame (``rgb_array``), or None without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        sim = self._sim
        frame = episode_frame(self._layouts[0], self._plans[0], int(sim.t[0]), sim.states[0], sim.flags[_INSIDE, 0],
                              sim.out[_NEAREST, 0], self._trails, self._extent, self.cfg)
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"], camera=self._env.render_camera)
        return self._renderer.render(frame)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._env.close()
