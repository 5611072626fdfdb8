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

import functools
import math
import os
import pickle
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import plans
from .config import FormationConfig
from .contract import check_flown, served_plan
from .families import ScenarioFamily, drawn_layout, get_family, known_layout, remember_layout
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


class Level(NamedTuple):
    """A level as the env serves it: the episode scenario and its plan key; ``own_key``, the key of the
    same scenario with the drawn layout's own ``max_cycles`` (whose plan the contract checked, and from
    which the episode's plan follows without planning, :func:`formation_env.contract.served_plan`);
    ``check``: the episode differs from the checked layout (the env's obstacles or target, or base
    fields the structure reads), so its own plan is checked when made."""

    scenario: Scenario
    key: str
    own_key: str
    own_max_cycles: int
    check: bool


@dataclass(frozen=True)
class _Pool:
    """What a level depends on (picklable: planning workers draw, check and plan levels with it)."""

    family: ScenarioFamily | None
    base: Scenario
    overrides: dict[str, Any]
    cfg: FormationConfig
    settings: SamplingSettings
    root: Path | None
    max_cycles: int

    def level(self, seed: int) -> tuple[Scenario, Level]:
        """Level ``seed``'s drawn layout (checked by :func:`formation_env.families.drawn_layout`) and entry."""
        drawn = drawn_layout(self.family, seed, self.cfg, self.root)
        return drawn, self.entry(seed, drawn)

    def entry(self, seed: int, drawn: Scenario) -> Level:
        # The drawn route and obstacles replace the base's; every other field (goal_radius, uav_start, ...)
        # stays, and the env's explicit overrides win (max_cycles: below).
        layout = {k: v for k, v in self.overrides.items() if k != "max_cycles"}
        own = apply_layout(self.base, drawn).with_(**layout)
        if self.cfg.guidance == "path" and layout:
            try:
                reference_path(own, self.cfg)  # cached: the planner reuses it
            except ValueError as e:
                raise ValueError(f"family {self.family.name!r}, level {seed}: {e}") from None
        check = self.cfg.guidance == "path" and own.structure_key() != drawn.structure_key()
        return self.fixed(own, check)

    def fixed(self, own: Scenario, check: bool = False) -> Level:
        scen = own.with_(max_cycles=self.max_cycles) if own.max_cycles != self.max_cycles else own
        key = plan_key(scen, self.cfg, self.settings)
        own_key = key if scen is own else plan_key(own, self.cfg, self.settings)
        return Level(scen, key, own_key, own.max_cycles, check)

    def plan(self, lv: Level, seed: int | None = None) -> StructurePlan:
        """The level's plan: memory, else disk, else cut from its own plan (memory or disk), else planned
        here (and stored); a level that differs from its checked layout is checked (ValueError) before
        it enters the memory cache, so a reset that finds it there checks nothing."""
        plan = plans._CACHE.get(lv.key)
        if plan is not None:
            return plan
        plan = plans._disk_load(lv.key, self.root)
        if plan is not None:
            self._check(lv, plan, seed)
        else:  # cut from its own plan, else planned; stored either way (a later process loads it)
            plan = self._from_own(lv)
            if plan is None:
                from .structure_mpc import plan_structure

                plan = plan_structure(lv.scenario, self.cfg, self.settings, use_cache=False)
            self._check(lv, plan, seed)
            plans._disk_store(lv.key, plan, self.root)
        plans._CACHE.put(lv.key, plan)
        return plan

    def _from_own(self, lv: Level) -> StructurePlan | None:
        if lv.own_key == lv.key:
            return None
        own = plans._CACHE.get(lv.own_key)
        if own is None:
            own = plans._disk_load(lv.own_key, self.root)
        from .structure_mpc import plan_structure

        if own is None and self.cfg.guidance == "path":
            # Which plan is served (the first or a fallback's: rotation, narrow passage) is decided on the layout's own
            # max_cycles, where the contract checked it: plan that horizon and cut it, not the episode's.
            own = plan_structure(lv.scenario.with_(max_cycles=lv.own_max_cycles), self.cfg, self.settings,
                                 use_cache=False)
            plans._CACHE.put(lv.own_key, own)
        return None if own is None else served_plan(own, self.max_cycles)

    def _check(self, lv: Level, plan: StructurePlan, seed: int | None) -> None:
        if not lv.check:
            return
        try:  # a caller's shorter max_cycles may end the episode before the target: the bounds still apply
            check_flown(plan, lv.scenario, self.cfg, reach=lv.scenario.max_cycles >= lv.own_max_cycles)
        except ValueError as e:
            raise ValueError(f"family {self.family.name!r}, level {seed} with this env's fields: {e}") from None


def _level_job(pool: _Pool, seed: int) -> tuple[int, Scenario, Level, StructurePlan]:
    """Worker (or this process): draw level ``seed``, check it against the contract, plan it."""
    drawn, lv = pool.level(seed)
    plan = pool.plan(lv, seed)
    _store_once(lv.key, plan, pool.root)  # found in memory (the check's plan): on disk for later processes too
    return seed, drawn, lv, plan


def _store_once(key: str, plan: StructurePlan, root: Path | None) -> None:
    path = plans._disk_path(key, root)
    if path is not None and not path.exists():
        plans._disk_store(key, plan, root)


def _picklable(obj: object) -> bool:
    try:
        pickle.dumps(obj)
    except Exception:  # any failure means: draw in this process
        return False
    return True


class EpisodeFactory:
    """The episodes of one env: ``new(rng, max_cycles)`` -> layout, plan, initial UAV states.

    ``overrides`` (the env's explicit ``obstacles`` / ``target`` / ``max_cycles``) apply to every
    level; ``plan_cache`` is the env keyword (:func:`formation_env.plans.cache_dir`); ``workers`` the
    processes that draw, check and plan a pool's missing levels (None: one per CPU; 0 or 1: in this
    process)."""

    def __init__(self, scenario: Scenario, cfg: FormationConfig, overrides: dict[str, Any] | None = None,
                 plan_cache: bool | str | os.PathLike | None = None, workers: int | None = None,
                 settings: SamplingSettings | None = None) -> None:
        from .structure_mpc import StructureMPCSettings

        self.scenario, self.cfg, self.overrides = scenario, cfg, dict(overrides or {})
        self.settings = StructureMPCSettings() if settings is None else settings
        self.root = plans.cache_dir(plan_cache)
        self.workers = workers
        self.family = get_family(scenario.family) if scenario.random_pool else None
        self._levels: OrderedDict[int, Level] = OrderedDict()
        self._max_cycles: int | None = None
        self._pool: _Pool | None = None
        self.prepared = False

    @property
    def levels(self) -> tuple[int, ...] | range:
        return self.scenario.random_pool

    def new(self, rng: np.random.Generator, max_cycles: int) -> tuple[Scenario, StructurePlan, FloatArray]:
        """An episode from ``rng`` only: its level (pools), then the UAVs' start."""
        self._set_max_cycles(max_cycles)
        if self.family is None:
            i = -1
        else:
            if not self.prepared:
                self.prepare()
            i = int(rng.integers(len(self.levels)))
        fresh = i not in self._levels
        lv = self._entry(i)
        plan = self._pool.plan(lv, None if i < 0 else int(self.levels[i]))
        if fresh and i >= 0:  # a level drawn at this reset (large pools): its check's plan on disk too
            _store_once(lv.key, plan, self.root)
        return lv.scenario, plan, np.asarray(lv.scenario.uav_states0(rng, self.cfg), float)

    def check_fixed(self, max_cycles: int, reach: bool = True) -> StructurePlan:
        """Plan the fixed scenario (cached: the first reset finds it) and check it against the contract
        (:func:`formation_env.contract.check_flown`; ``reach=False``: a ``max_cycles`` the caller chose)."""
        self._set_max_cycles(max_cycles)
        lv = self._entry(-1)
        plan = self._pool.plan(lv)
        check_flown(plan, lv.scenario, self.cfg, reach=reach)
        return plan

    def _set_max_cycles(self, max_cycles: int) -> None:
        # max_cycles is the env's public attribute (PettingZoo's tests change it): it is part of every plan.
        if max_cycles != self._max_cycles:
            self._levels.clear()
            self._max_cycles, self.prepared = int(max_cycles), False
            self._pool = _Pool(self.family, self.scenario, self.overrides, self.cfg, self.settings, self.root,
                               self._max_cycles)

    # ------------------------------------------------------------------ levels
    def _entry(self, i: int) -> Level:
        """Level ``i``'s episode scenario and plan keys (``i = -1``: the fixed scenario)."""
        e = self._levels.get(i)
        if e is not None:
            self._levels.move_to_end(i)
            return e
        e = self._pool.fixed(self.scenario) if i < 0 else self._pool.level(int(self.levels[i]))[1]
        self._remember(i, e)
        return e

    def _remember(self, i: int, e: Level) -> None:
        self._levels[i] = e
        if len(self._levels) > POOL_ENTRIES:
            self._levels.popitem(last=False)

    # ------------------------------------------------------------------- plans
    def plan(self, scen: Scenario, key: str) -> StructurePlan:
        """The plan of the episode scenario ``scen`` (key ``key``): memory, else disk, else planned here."""
        return self._pool.plan(Level(scen, key, key, scen.max_cycles, False))

    def _jobs(self, index: dict[int, int]) -> Iterator[tuple[Scenario, str] | functools.partial | None]:
        """Each level in turn: None if its plan is at hand (a plan on disk is loaded into memory while the
        memory cache is less than half full), ``(scenario, key)`` if only its plan is missing, else a job
        that draws, checks and plans it (``index``: seed -> level, for the results; -1: the plans cut here
        from a level's own plan)."""
        pool = self._pool
        for i in range(len(self.levels)):
            seed = int(self.levels[i])
            if i not in self._levels and not known_layout(self.family, seed, self.cfg, self.root):
                index[seed] = i
                yield functools.partial(_level_job, pool, seed)
                continue
            lv = self._entry(i)
            plan = plans._CACHE.get(lv.key)
            if plan is not None:
                _store_once(lv.key, plan, self.root)  # made for another directory, or as the check's plan
                yield None
                continue
            if lv.check:  # planned and checked together, where it runs
                index[seed] = i
                yield functools.partial(_level_job, pool, seed)
                continue
            path = plans._disk_path(lv.key, self.root)
            if path is None or not path.exists():
                own = pool._from_own(lv)
                if own is None:
                    yield lv.scenario, lv.key
                else:
                    pool._check(lv, own, seed)
                    plans._disk_store(lv.key, own, self.root)
                    plans._CACHE.put(lv.key, own)
                    index[-1] = index.get(-1, 0) + 1  # made here: counted as planned
                    yield None
                continue
            if plans._CACHE.nbytes < plans._memory_limit() // 2:
                plan = plans._disk_load(lv.key, self.root)
                if plan is None:  # unreadable (deleted, with a warning)
                    yield lv.scenario, lv.key
                    continue
                pool._check(lv, plan, seed)
                plans._CACHE.put(lv.key, plan)
            yield None

    def _level_done(self, index: dict[int, int], result: tuple[int, Scenario, Level, StructurePlan]) -> None:
        seed, drawn, lv, plan = result
        remember_layout(self.family, seed, self.cfg, drawn)  # as drawn_layout would have, here
        self._remember(index[seed], lv)
        plans._CACHE.put(lv.key, plan)

    def prepare(self, force: bool = False) -> int:
        """Draw every level, check it against the contract and plan the missing ones, in worker
        processes; returns how many levels were drawn or planned.

        Pools beyond :data:`PREPARE_LIMIT` levels are left to the resets unless ``force``."""
        from .plan import plan_many

        self.prepared = True
        if self.family is None or (len(self.levels) > PREPARE_LIMIT and not force):
            return 0
        self._set_max_cycles(self._max_cycles if self._max_cycles is not None else self.scenario.max_cycles)
        self.prepared = True
        n = len(self.levels)
        # A level still to draw is planned with its own max_cycles (the contract's check): the family's bound.
        per_plan = max(self._max_cycles, self.scenario.max_cycles) * STEP_COST_S
        workers = self.workers if _picklable(self._pool) else 0
        index: dict[int, int] = {}
        n = plan_many(self._jobs(index), n, self.cfg, self.settings, self.root, workers,
                      on_plan=plans._CACHE.put, what=f"{self.family.name}: {n} levels",
                      min_parallel=math.ceil(PARALLEL_AFTER_S / per_plan),
                      on_result=functools.partial(self._level_done, index))
        return n + index.get(-1, 0)
