"""Scenario families (docs/model.md §Scenarios): named generators of layouts, one per seed.

A family is any object with a ``name`` and a ``draw(seed, cfg) -> Scenario`` method
(:class:`ScenarioFamily`), optionally a ``max_cycles`` attribute (the truncation step that
covers its longest route; default: the first level's ``max_cycles``).  ``draw`` must be a pure
function of ``(seed, cfg)``; ``cfg`` is the env's own config (the layout must be passable for its
``l1``: the env checks that with :func:`formation_env.guidance.reference_path` and names the level
if not).  Register one and every env constructor takes its name::

    import numpy as np
    from formation_env import Scenario, parallel_env
    from formation_env.families import FunctionFamily, register_family

    def one_wall(seed, cfg):
        y = np.random.default_rng(seed).uniform(-300, 300)
        return Scenario(name=f"one_wall[{seed}]", target=(2000.0, 0.0), uav_start="scattered",
                        obstacles=[[(900, y + 150), (1100, y + 150), (1100, y + 600), (900, y + 600)]])

    register_family(FunctionFamily("one_wall", one_wall))
    env = parallel_env("one_wall", num_levels=100)

Levels follow Procgen: ``num_levels`` seeds from ``start_level``; ``split="test"`` shifts them into
the held-out range from :data:`TEST_LEVELS_START`, which no training split can reach.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

from .config import FormationConfig, check_choice, check_int
from .layouts import family_max_cycles, random_layout
from .scenario import Scenario

#: First seed of the held-out levels: ``split="train"`` levels lie below it, ``split="test"`` at or above.
TEST_LEVELS_START = 1_000_000
SPLITS = ("train", "test")
#: Levels when ``num_levels`` is not given: the training pool of the README, and a larger test set.
DEFAULT_LEVELS = {"train": 16, "test": 100}
#: Drawn layouts kept per process (a few kB each), least recently used first out.
DRAWN_LAYOUTS = 16_384


@runtime_checkable
class ScenarioFamily(Protocol):
    """A named generator of layouts: ``draw(seed, cfg)`` is a pure function of its arguments."""

    name: str

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario: ...


@dataclass(frozen=True)
class FunctionFamily:
    """A family from a function ``fn(seed, cfg) -> Scenario`` (``max_cycles``: the family's bound)."""

    name: str
    fn: Callable[[int, FormationConfig], Scenario]
    max_cycles: int | None = None

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario:
        return self.fn(seed, cfg)


class RandomFamily:
    """``random``: gates along a route in any direction (:func:`formation_env.layouts.random_layout`),
    redrawn from the seed's stream until passable with the env's config."""

    name = "random"
    max_cycles = family_max_cycles()

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario:
        return random_layout(seed, cfg=cfg)


_FAMILIES: dict[str, ScenarioFamily] = {}


def register_family(family: ScenarioFamily, *, replace: bool = False) -> ScenarioFamily:
    """Make ``family`` available by its name to every env constructor; returns it.

    A name already taken raises unless ``replace=True``; the fixed scenarios' names are reserved."""
    if not isinstance(family, ScenarioFamily):
        raise TypeError(f"a family needs a name and a draw(seed, cfg) method, got {family!r:.80}")
    name = family.name
    if not isinstance(name, str) or not name or name.endswith(".json"):
        raise ValueError(f"a family's name must be a non-empty string not ending in .json, got {name!r}")
    if name in ("paper_passage", "paper_gathering"):
        raise ValueError(f"{name!r} is a fixed scenario's name")
    if name in _FAMILIES and not replace and _FAMILIES[name] is not family:
        raise ValueError(f"a family named {name!r} is already registered (pass replace=True to replace it)")
    _FAMILIES[name] = family
    return family


def get_family(name: str) -> ScenarioFamily:
    """The registered family called ``name``."""
    if name not in _FAMILIES:
        raise ValueError(f"unknown scenario family {name!r}; registered: {sorted(_FAMILIES)} "
                         "(formation_env.families.register_family adds one)")
    return _FAMILIES[name]


def family_names() -> tuple[str, ...]:
    return tuple(_FAMILIES)


def levels(num_levels: int | None = None, start_level: int = 0, split: str = "train") -> range:
    """The seeds of a split: ``num_levels`` from ``start_level`` (Procgen's names), below
    :data:`TEST_LEVELS_START` for ``"train"``, from it for ``"test"``."""
    check_choice("split", split, SPLITS)
    n = DEFAULT_LEVELS[split] if num_levels is None else check_int("num_levels", num_levels, 1, TEST_LEVELS_START)
    start = check_int("start_level", start_level, 0, TEST_LEVELS_START - 1)
    if split == "train" and start + n > TEST_LEVELS_START:
        raise ValueError(f"train levels must lie below the held-out range: start_level + num_levels = {start + n} "
                         f"> TEST_LEVELS_START = {TEST_LEVELS_START}")
    base = TEST_LEVELS_START if split == "test" else 0
    return range(base + start, base + start + n)


_DRAWN: OrderedDict[tuple, Scenario] = OrderedDict()


def drawn_layout(family: ScenarioFamily, seed: int, cfg: FormationConfig) -> Scenario:
    """``family.draw(seed, cfg)``, drawn once per process (least recently used, :data:`DRAWN_LAYOUTS`)."""
    key = (family, int(seed), _token(cfg))
    scen = _DRAWN.get(key)
    if scen is None:
        scen = family.draw(int(seed), cfg)
        if not isinstance(scen, Scenario):
            raise TypeError(f"family {family.name!r}: draw({seed}, cfg) must return a Scenario, "
                            f"got {type(scen).__name__}")
        _DRAWN[key] = scen
        if len(_DRAWN) > DRAWN_LAYOUTS:
            _DRAWN.popitem(last=False)
    else:
        _DRAWN.move_to_end(key)
    return scen


def _token(cfg: FormationConfig) -> Any:
    try:
        hash(cfg)
        return cfg
    except TypeError:  # an unhashable field: its text identifies it
        return repr(cfg)


def family_scenario(name: str, pool: Sequence[int], num_uavs: int = 8) -> Scenario:
    """The base scenario of family ``name`` over the levels ``pool``: its first level (drawn with the
    default config: each reset replaces the route and obstacles), named after the family, with the
    family's ``max_cycles``."""
    family = get_family(name)
    if isinstance(pool, (str, bytes)) or not hasattr(pool, "__len__") or not len(pool):
        raise ValueError(f"random_pool must be a non-empty sequence of seeds, got {pool!r:.80}")
    first = drawn_layout(family, check_int("random_pool[0]", pool[0], 0, 2**63 - 1), FormationConfig())
    bound = getattr(family, "max_cycles", None) or first.max_cycles
    pool = pool if isinstance(pool, range) else tuple(pool)
    n = first.num_uavs if num_uavs is None else num_uavs
    if n != first.num_uavs and not isinstance(first.uav_start, str):  # an explicit start fits one team size
        raise ValueError(f"family {name!r} starts {first.num_uavs} UAVs at fixed positions; num_uavs={n} does not fit")
    return replace(first, name=name, random_pool=pool, family=name, max_cycles=bound, num_uavs=n)


register_family(RandomFamily())
