"""Named scenarios and custom ones (docs/model.md §Scenarios).

``paper_passage`` (Fig. 7) and ``paper_gathering`` (Fig. 6) are fixed scenarios;
``random`` and every other registered :class:`~formation_env.families.ScenarioFamily`
are families (each reset draws one of their levels); custom scenarios are built in
Python (:class:`Scenario`) or loaded from JSON (:func:`load_scenario`).

The value type lives in :mod:`formation_env.scenario`; its names are re-exported
here so that ``from formation_env.scenarios import Scenario`` keeps working.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .families import family_names, family_scenario
from .layouts import random_layout  # noqa: F401  (re-exported)
from .scenario import (  # noqa: F401  (re-exported: the value type's old home)
    MAX_CYCLES_LIMIT,
    NUM_UAVS_LIMIT,
    OBSTACLE_LIMIT,
    SCATTER_RELAXATIONS,
    SCENARIO_FIELDS,
    UAV_START_MODES,
    VERTEX_LIMIT,
    Scenario,
    _grid,
    _scattered,
    check_obstacles,
    check_point,
    scenario_from_dict,
    scenario_to_dict,
)

PASSAGE_OBSTACLES = (
    ((900.0, 120.0), (1100.0, 120.0), (1100.0, 520.0), (900.0, 520.0)),
    ((900.0, -520.0), (1100.0, -520.0), (1100.0, -120.0), (900.0, -120.0)),
)


def paper_passage(**overrides: Any) -> Scenario:
    """Fig. 7: UAVs in a line inside the ellipse; a 240 m gap between two rectangles."""
    return Scenario(name="paper_passage", obstacles=PASSAGE_OBSTACLES, uav_start="line").with_(**overrides)


def paper_gathering(**overrides: Any) -> Scenario:
    """Fig. 6: scattered UAVs gather inside the ellipse; no obstacles."""
    return Scenario(name="paper_gathering", obstacles=(), uav_start="scattered", scatter=250.0).with_(**overrides)


def random_family(num_uavs: int = 8, pool: Sequence[int] = range(16)) -> Scenario:
    """The ``random`` family over the levels ``pool`` (seeds; any number, each a different layout;
    the env takes the drawn layout's route and obstacles, :func:`formation_env.layouts.apply_layout`)."""
    return family_scenario("random", pool, num_uavs)


#: The fixed scenarios; families (``random`` and those registered later) are in :mod:`formation_env.families`.
NAMED_SCENARIOS = {
    "paper_passage": paper_passage,
    "paper_gathering": paper_gathering,
}


def make_scenario(spec: str | Scenario | Path | dict[str, Any] | None = None, **overrides: Any) -> Scenario:
    """A scenario from a name, a :class:`Scenario`, a JSON path or a dict of fields."""
    if spec is None:
        spec = "paper_passage"
    if isinstance(spec, Scenario):
        scen = spec
    elif isinstance(spec, dict):
        return scenario_from_dict({**spec, **overrides})
    elif isinstance(spec, Path) or (isinstance(spec, str) and spec.endswith(".json")):
        return load_scenario(spec, **overrides)
    elif isinstance(spec, str):
        if spec in NAMED_SCENARIOS:
            scen = NAMED_SCENARIOS[spec]()
        elif spec in family_names():
            # The levels and the team size shape the family's base scenario; the rest are overrides.
            pool = overrides.pop("random_pool", range(16))
            scen = family_scenario(spec, pool, overrides.pop("num_uavs", 8))
        else:
            names = sorted([*NAMED_SCENARIOS, *family_names()])
            raise ValueError(f"unknown scenario {spec!r}; choose one of {names} (families: "
                             f"{sorted(family_names())}) or a .json path")
    else:
        raise TypeError(f"scenario must be a name, Scenario, dict or JSON path, got {type(spec).__name__}")
    return scen.with_(**overrides) if overrides else scen


def load_scenario(path: str | Path, **overrides: Any) -> Scenario:
    """Load a scenario from a JSON object whose keys are :class:`Scenario` fields."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"scenario file not found: {path}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"scenario file {path} is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"scenario file {path} must hold a JSON object, got {type(data).__name__}")
    data.setdefault("name", path.stem)
    return scenario_from_dict({**data, **overrides})
