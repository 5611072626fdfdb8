"""Episodes (docs/model.md §Layout pool): the layout of a reset, its structure plan and the UAVs' start.

One :class:`EpisodeFactory` serves :class:`~formation_env.formation_v0.FormationEnv` and, through it,
every sub-env of :class:`~formation_env.vector.FormationVectorEnv`.  A scenario with levels
(``random_pool``) is a *layout pool*: each level is drawn by its family, validated (passable for the
env's config) and keyed once per process; its plan comes from memory, else the disk cache, else the
planner, so a reset only looks its level up and copies arrays.  At the first reset the pool plans
its missing levels in worker processes (:func:`formation_env.plan.plan_many`), with progress when
that takes more than two seconds.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import plans
from .config import FormationConfig
from .families import drawn_layout, get_family
from .guidance import reference_path
from .layouts import apply_layout
from .optim import SamplingSettings
from .plans import StructurePlan, plan_key
from .scenario import Scenario

FloatArray = NDArray[np.float64]
#: Pools of at most this many levels are drawn and planned in full at the first reset; larger ones
#: level by level as resets draw them (fill the cache first: ``python -m formation_env.plan``).
PREPARE_LIMIT = 4096
#: Rough cost of one planned step [s], and the planning time above which worker processes are worth starting [s].
STEP_COST_S, PARALLEL_AFTER_S = 1e-3, 4.0
#: Levels (drawn layout with the env's fields, and plan key) kept per pool, least recently used first out.
POOL_ENTRIES = 4096


class EpisodeFactory:
    """The episodes of one env: ``new(rng, max_cycles)`` -> layout, plan, initial UAV states.

    ``overrides`` (the env's explicit ``obstacles`` / ``target`` / ``max_cycles``) apply to every
    level; ``plan_cache`` is the env keyword (:func:`formation_env.plans.cache_dir`); ``workers`` the
    processes that plan a pool's missing levels (None: one per CPU; 0 or 1: in this process)."""

    def __init__(self, scenario: Scenario, cfg: FormationConfig, overrides: dict[str, Any] | None = None,
                 plan_cache: bool | str | os.PathLike | None = None, workers: int | None = None,
                 settings: SamplingSettings | None = None) -> None:
        from .structure_mpc import StructureMPCSettings

        self.scenario, self.cfg, self.overrides = scenario, cfg, dict(overrides or {})
        self.settings = StructureMPCSettings() if settings is None else settings
        self.root = plans.cache_dir(plan_cache)
        self.workers = workers
        self.family = get_family(scenario.family) if scenario.random_pool else None
        self._levels: OrderedDict[int, tuple[Scenario, str]] = OrderedDict()
        self._max_cycles: int | None = None
        self.prepared = False

    @property
    def levels(self) -> tuple[int, ...] | range:
        return self.scenario.random_pool

    def new(self, rng: np.random.Generator, max_cycles: int) -> tuple[Scenario, StructurePlan, FloatArray]:
        """An episode from ``rng`` only: its level (pools), then the UAVs' start."""
        self._set_max_cycles(max_cycles)
        if self.family is None:
            layout, key = self._entry(-1)
        else:
            if not self.prepared:
                self.prepare()
            layout, key = self._entry(int(rng.integers(len(self.levels))))
        return layout, self.plan(layout, key), np.asarray(layout.uav_states0(rng, self.cfg), float)

    def _set_max_cycles(self, max_cycles: int) -> None:
        # max_cycles is the env's public attribute (PettingZoo's tests change it): it is part of every plan.
        if max_cycles != self._max_cycles:
            self._levels.clear()
            self._max_cycles, self.prepared = int(max_cycles), False

    # ------------------------------------------------------------------ levels
    def _entry(self, i: int) -> tuple[Scenario, str]:
        """Level ``i``'s episode scenario and plan key (``i = -1``: the fixed scenario)."""
        e = self._levels.get(i)
        if e is not None:
            self._levels.move_to_end(i)
            return e
        scen = self.scenario if i < 0 else self._level_scenario(int(self.levels[i]))
        if scen.max_cycles != self._max_cycles:
            scen = scen.with_(max_cycles=self._max_cycles)
        e = self._levels[i] = (scen, plan_key(scen, self.cfg, self.settings))
        if len(self._levels) > POOL_ENTRIES:
            self._levels.popitem(last=False)
        return e

    def _level_scenario(self, seed: int) -> Scenario:
        """The family's layout for ``seed`` with this env's other fields, checked passable."""
        drawn = drawn_layout(self.family, seed, self.cfg, self.root)  # checked passable
        # The drawn route and obstacles replace the base's; every other field (goal_radius, uav_start, ...)
        # stays, and the env's explicit overrides win.
        scen = apply_layout(self.scenario, drawn).with_(**self.overrides)
        if self.cfg.guidance == "path" and ("obstacles" in self.overrides or "target" in self.overrides):
            try:
                reference_path(scen, self.cfg)  # cached: the planner reuses it
            except ValueError as e:
                raise ValueError(f"family {self.family.name!r}, level {seed}: {e}") from None
        return scen

    # ------------------------------------------------------------------- plans
    def plan(self, scen: Scenario, key: str) -> StructurePlan:
        """The plan of ``scen`` (key ``key``): memory, else disk, else planned here (and stored)."""
        plan = plans._CACHE.get(key)
        if plan is None:
            plan = plans._disk_load(key, self.root)
            if plan is None:
                from .structure_mpc import plan_structure

                plan = plan_structure(scen, self.cfg, self.settings, use_cache=False)
                plans._disk_store(key, plan, self.root)
            plans._CACHE.put(key, plan)
        return plan

    def _jobs(self) -> Iterator[tuple[Scenario, str] | None]:
        """Each level drawn in turn: ``(scenario, key)`` if its plan is missing, else None (a plan on
        disk is loaded into memory while the memory cache is less than half full)."""
        for i in range(len(self.levels)):
            scen, key = self._entry(i)
            if plans._CACHE.get(key) is not None:
                yield None
                continue
            path = plans._disk_path(key, self.root)
            if path is None or not path.exists():
                yield scen, key
                continue
            if plans._CACHE.nbytes < plans._memory_limit() // 2:
                plan = plans._disk_load(key, self.root)
                if plan is None:  # unreadable (deleted, with a warning)
                    yield scen, key
                    continue
                plans._CACHE.put(key, plan)
            yield None

    def prepare(self, force: bool = False) -> int:
        """Draw every level and plan the missing ones in worker processes; returns how many were planned.

        Pools beyond :data:`PREPARE_LIMIT` levels are left to the resets unless ``force``."""
        from .plan import plan_many

        self.prepared = True
        if self.family is None or (len(self.levels) > PREPARE_LIMIT and not force):
            return 0
        self._set_max_cycles(self._max_cycles if self._max_cycles is not None else self.scenario.max_cycles)
        self.prepared = True
        n = len(self.levels)
        per_plan = self._max_cycles * STEP_COST_S
        return plan_many(self._jobs(), n, self.cfg, self.settings, self.root, self.workers,
                         on_plan=plans._CACHE.put, what=f"{self.family.name}: {n} levels",
                         min_parallel=math.ceil(PARALLEL_AFTER_S / per_plan))
