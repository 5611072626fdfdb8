"""Scenario families (docs/model.md §Scenarios): named generators of layouts, one per seed.

A family is any object with a ``name`` and a ``draw(seed, cfg) -> Scenario`` method
(:class:`ScenarioFamily`), optionally a ``max_cycles`` attribute (the truncation step that
covers its longest route; default: the first level's ``max_cycles``) and a ``version`` (any text that
changes with the generator's code: then its checked layouts are kept on disk beside the plans).
``draw`` must be a pure
function of ``(seed, cfg)``; ``cfg`` is the env's own config.  With ``guidance="path"`` every level
must be one the structure flies (the contract, :mod:`formation_env.contract`): passable for its
``l1`` (:func:`formation_env.guidance.reference_path`) and its plan, with the layout's own
``max_cycles``, reaching the target within the contract's bounds; the env names the family, the
level and the reason if not.  The built-in families redraw from the seed's stream until both hold.
Register one and every env constructor takes its name::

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

import hashlib
import json
import warnings
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .config import FormationConfig, check_choice, check_int
from .contract import flown_plan
from .drawn import DRAWN_FAMILIES, draw_layout
from .guidance import check_passable, reference_path
from .layouts import family_max_cycles, random_layout
from .plans import CODE_VERSION, atomic_write, cache_dir
from .scenario import Scenario, scenario_from_dict, scenario_to_dict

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
    """A family from a function ``fn(seed, cfg) -> Scenario`` (``max_cycles``: the family's bound;
    ``version``: set it, e.g. with :func:`source_version`, to keep its checked layouts on disk)."""

    name: str
    fn: Callable[[int, FormationConfig], Scenario]
    max_cycles: int | None = None
    version: str | None = None

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario:
        return self.fn(seed, cfg)


def source_version(*modules: str) -> str:
    """A hash of these modules' source files (a family's ``version`` that follows its code)."""
    h = hashlib.sha256()
    for name in modules:
        h.update((Path(__file__).parent / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def flies(scen: Scenario, cfg: FormationConfig) -> bool:
    """Whether the structure flies ``scen`` (:func:`formation_env.contract.flown_plan`, with the layout's
    own ``max_cycles``; the accepted plan stays in memory, where the pool finds it).  The plan is the
    rotation fallback's where only that one flies (docs/model.md §Guidance), so a seed whose earlier
    draws only the fallback flies now serves that draw instead of a later one."""
    if cfg.guidance != "path":
        return True
    try:
        flown_plan(scen, cfg)
    except ValueError:
        return False
    return True


#: Draws a family may see refused by the flight check (each costs a whole plan) before it gives up on a
#: seed: a config under which the structure flies none of the family's layouts fails in bounded time.
FLIGHT_REDRAWS = 8


def _flown_or_count(scen: Scenario, cfg: FormationConfig, refused: int, family: str, seed: int) -> tuple[bool, int]:
    """Whether the structure flies ``scen``; counts the refusals and raises past :data:`FLIGHT_REDRAWS`."""
    if flies(scen, cfg):
        return True, refused
    if refused + 1 >= FLIGHT_REDRAWS:
        raise ValueError(f"family {family!r}: the structure flies none of the {FLIGHT_REDRAWS} passable layouts "
                         f"drawn from seed {seed} with this config (the flight check, formation_env/contract.py)")
    return False, refused + 1


def random_level(seed: int, cfg: FormationConfig, num_uavs: int = 8) -> Scenario:
    """:func:`formation_env.layouts.random_layout`'s stream of seed ``seed``, redrawn until the layout is
    passable for ``cfg`` and the structure flies it: the same layout wherever the first passable draw
    flies (every seed of 1000-1099)."""
    refused = 0

    def flown(scen: Scenario) -> bool:
        nonlocal refused
        ok, refused = _flown_or_count(scen, cfg, refused, "random", seed)
        return ok

    return random_layout(seed, num_uavs, cfg, accept=flown)


class RandomFamily:
    """``random``: gates along a route in any direction (:func:`formation_env.layouts.random_layout`),
    redrawn from the seed's stream until passable with the env's config and flown (:func:`random_level`)."""

    name = "random"
    max_cycles = family_max_cycles()
    #: Drawn layouts are stored in the plan cache under this version (the generator's and the structure's code:
    #: the flight check accepts them).
    version = source_version("layouts", "guidance", "scenario", "geometry", "primitives") + CODE_VERSION

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario:
        return random_level(seed, cfg)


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


def layout_path(family: ScenarioFamily, seed: int, cfg: FormationConfig, root: Path | None) -> Path | None:
    """Where a family with a ``version`` keeps its accepted layout of ``seed`` for ``cfg`` (None: it keeps none)."""
    version = getattr(family, "version", None)
    if root is None or version is None:
        return None
    h = hashlib.sha256(repr((family.name, str(version), int(seed), repr(cfg))).encode()).hexdigest()[:32]
    return Path(root) / f"layout-{h}.json"


def known_layout(family: ScenarioFamily, seed: int, cfg: FormationConfig, root: Path | None) -> bool:
    """Whether :func:`drawn_layout` finds this level without drawing it (in memory, or its file under ``root``)."""
    if (family, int(seed), _token(cfg)) in _DRAWN:
        return True
    path = layout_path(family, seed, cfg, root)
    return path is not None and path.exists()


def remember_layout(family: ScenarioFamily, seed: int, cfg: FormationConfig, scen: Scenario) -> None:
    """Keep a level accepted elsewhere (a planning worker) as :func:`drawn_layout` would."""
    _DRAWN[(family, int(seed), _token(cfg))] = scen
    if len(_DRAWN) > DRAWN_LAYOUTS:
        _DRAWN.popitem(last=False)


def drawn_layout(family: ScenarioFamily, seed: int, cfg: FormationConfig, root: Path | None = None) -> Scenario:
    """``family.draw(seed, cfg)``, checked against the contract for ``cfg`` (``guidance="path"``:
    passable, and flown by its plan with the layout's own ``max_cycles``, :func:`formation_env.contract.flown_plan`,
    whose plan is kept in memory and under ``root``), once per process (least recently used,
    :data:`DRAWN_LAYOUTS`).  A family with a ``version`` attribute also keeps its accepted layouts in
    the plan cache directory ``root``, so that other processes skip the draw and the check."""
    seed = int(seed)
    key = (family, seed, _token(cfg))
    path = layout_path(family, seed, cfg, root)
    scen = _DRAWN.get(key)
    if scen is not None:
        _DRAWN.move_to_end(key)
        if path is not None and not path.exists():  # drawn for another directory
            _store_layout(path, scen)
        return scen
    if path is not None:
        scen = _load_layout(path)
    if scen is None:
        scen = family.draw(seed, cfg)
        if not isinstance(scen, Scenario):
            raise TypeError(f"family {family.name!r}: draw({seed}, cfg) must return a Scenario, "
                            f"got {type(scen).__name__}")
        if cfg.guidance == "path":
            try:
                reference_path(scen, cfg)  # cached: the planner reuses it
            except ValueError as e:
                raise ValueError(f"family {family.name!r}, level {seed} is not passable for this config: {e}") from None
            try:  # the built-in families checked it already: then a lookup in memory.  The pool stores the
                # episodes' plans; the layout's own plan is stored only where no layout file records the check.
                flown_plan(scen, cfg, root if getattr(family, "version", None) is None else None)
            except ValueError as e:
                raise ValueError(f"family {family.name!r}, level {seed} is not flown for this config: {e}") from None
        if path is not None:
            _store_layout(path, scen)
    remember_layout(family, seed, cfg, scen)
    return scen


def _load_layout(path: Path) -> Scenario | None:
    try:
        return scenario_from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError) as e:  # torn or foreign: draw it again
        warnings.warn(f"layout cache file {path} is unreadable ({type(e).__name__}: {e}); drawing it again",
                      RuntimeWarning, stacklevel=4)
        path.unlink(missing_ok=True)
        return None


def _store_layout(path: Path, scen: Scenario) -> None:
    d = scenario_to_dict(scen)
    if isinstance(scen.random_pool, range) or len(scen.random_pool):
        return  # a layout has no levels
    atomic_write(path, json.dumps(d).encode())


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
    first = drawn_layout(family, check_int("random_pool[0]", pool[0], 0, 2**63 - 1), FormationConfig(), cache_dir())
    bound = getattr(family, "max_cycles", None) or first.max_cycles
    pool = pool if isinstance(pool, range) else tuple(pool)
    n = first.num_uavs if num_uavs is None else num_uavs
    if n != first.num_uavs and not isinstance(first.uav_start, str):  # an explicit start fits one team size
        raise ValueError(f"family {name!r} starts {first.num_uavs} UAVs at fixed positions; num_uavs={n} does not fit")
    return replace(first, name=name, random_pool=pool, family=name, max_cycles=bound, num_uavs=n)


register_family(RandomFamily())


#: Truncation step of the drawn families: covers their longest route (a 3 km wall flown round, about
#: 1,400 steps at the speeds flown) with margin; a shorter episode ends at the target.
DRAWN_MAX_CYCLES = 2000
#: Draws from a seed's stream before a drawn family gives up on that seed.
DRAWN_REDRAWS = 50


class DrawnFamily:
    """Hand-drawn-style layouts (:mod:`formation_env.drawn`: bent corridors, narrow gaps, close targets,
    S-bends, blocks near the ends, tilted gates, forests, long walls), one member family picked per draw
    from the seed's stream and redrawn until the structure's contract accepts the layout for the env's
    config (:func:`formation_env.guidance.check_passable`) and the structure flies it (its plan,
    :func:`flies`), so every level is one the structure flies."""

    max_cycles = DRAWN_MAX_CYCLES
    version = source_version("drawn", "guidance", "scenario", "geometry", "primitives") + CODE_VERSION

    def __init__(self, name: str, members: Sequence[str]) -> None:
        unknown = sorted(set(members) - set(DRAWN_FAMILIES))
        if not members or unknown:
            raise ValueError(f"members must be some of {DRAWN_FAMILIES}, got {list(members)}")
        self.name, self.members = name, tuple(members)

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario:
        rng = np.random.default_rng(seed)
        refused = 0
        for _ in range(DRAWN_REDRAWS):
            member = self.members[int(rng.integers(len(self.members)))]
            try:  # an invalid draw (a bent corridor's target inside an earlier wall) is redrawn too
                scen = draw_layout(member, rng).with_(max_cycles=self.max_cycles)
                with warnings.catch_warnings():  # a rule's warning comes with its refusal: the draw is redrawn
                    warnings.simplefilter("ignore", UserWarning)
                    check_passable(scen, cfg)
            except ValueError:
                continue
            ok, refused = _flown_or_count(scen, cfg, refused, self.name, seed)
            if ok:
                return scen
        raise ValueError(f"family {self.name!r}: no layout the structure can fly in {DRAWN_REDRAWS} draws "
                         f"from seed {seed} (members {self.members})")


class MixedFamily:
    """Levels drawn from several families: the family of seed ``s`` is picked from a stream keyed by
    ``s`` alone (``weights``), and that family draws level ``s`` itself."""

    def __init__(self, name: str, parts: Sequence[ScenarioFamily], weights: Sequence[float]) -> None:
        w = np.asarray(weights, float)
        if len(parts) != len(w) or not len(w) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"one non-negative weight per family, not all zero, got {list(weights)}")
        self.name, self.parts, self.p = name, tuple(parts), w / w.sum()
        self.max_cycles = max(getattr(f, "max_cycles", None) or 0 for f in parts) or None
        self.version = "+".join(str(getattr(f, "version", "")) for f in parts)

    def draw(self, seed: int, cfg: FormationConfig) -> Scenario:
        # The part's layout as it drew it, its own max_cycles included: the contract was checked (and the
        # plan made) with that horizon; the pool's episodes run the family's max_cycles.
        k = int(np.random.default_rng([int(seed), 0x4D1]).choice(len(self.parts), p=self.p))
        return self.parts[k].draw(seed, cfg)


register_family(DrawnFamily("drawn", DRAWN_FAMILIES))
for _member in DRAWN_FAMILIES:
    register_family(DrawnFamily(f"drawn_{_member}", (_member,)))
#: Training family covering both generators: half random-family levels, half drawn ones.
register_family(MixedFamily("broad", (get_family("random"), get_family("drawn")), (0.5, 0.5)))
