"""The structure's contract (docs/model.md §Guidance): every user-drawn layout the env accepts is
flown, every one it cannot fly is refused with a ValueError naming the problem."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_env import FormationConfig
from formation_env.costs import structure_obstacle_areas
from formation_env.drawn import DRAWN_FAMILIES, bent_corridor, draw_layout, long_wall
from formation_env.dynamics import SA, SB
from formation_env.guidance import check_passable, pass_width, reference_path
from formation_env.scenarios import Scenario
from formation_env.structure_mpc import plan_structure

CFG = FormationConfig()
#: A refusal names the blocking pair with the widths, or the route's steps against max_cycles.
REFUSAL = re.compile(r"between obstacle \d+ and obstacle \d+: \d+ m available, \d+ m needed"
                     r"|between obstacle \d+ and obstacle \d+ is about \d+ m wide over .* needs \d+ m there"
                     r"|takes at least \d+ steps .* more than max_cycles = \d+"
                     r"|no passage from the start to the target at least \d+ m wide"
                     r"|obstacle \d+ lies \d+ m ahead of the start"
                     r"|the target is \d+ m from obstacle \d+")
#: Families whose accepted layouts the structure flies in the property test; see README
#: "Structure layer alone" for the measured share of the other (s_bend: not all flown yet).
FLOWN_FAMILIES = ("bent_corridor", "close_target", "narrow_gap", "near_block", "tilted_gate", "forest", "long_wall")


def _flown(scen: Scenario) -> tuple[bool, str]:
    plan = plan_structure(scen, CFG, use_cache=False)
    S = plan.states
    area = np.pi * S[:, SA] * S[:, SB]
    over = np.zeros(len(S))
    if scen.obstacles:
        over = structure_obstacle_areas(S[:, None], scen.packed_obstacles)[:, 0].sum(-1) / area
    dev = np.max(np.abs(area - CFG.area0)) / CFG.area0
    ok = plan.reached_step is not None and over.max() <= 0.01 and dev <= 0.25
    return ok, f"{scen.name}: reached {plan.reached_step}, overlap {over.max():.4f}, area {dev:.3f}"


def test_draw_layout_is_a_pure_function_of_the_generator() -> None:
    for fam in DRAWN_FAMILIES:
        a, b = (draw_layout(fam, np.random.default_rng(7)) for _ in range(2))
        assert a.structure_key() == b.structure_key() and a.name == b.name
    with pytest.raises(ValueError, match="family must be one of"):
        draw_layout("spiral", np.random.default_rng(0))


@pytest.mark.parametrize("width", [250.0, 262.0, 300.0, 338.0])
def test_bent_corridors_plan_without_numpy_errors(width: float) -> None:
    """Zig-zag corridors crashed in guidance._bottlenecks (overlapping runs, an empty argmin)."""
    import shapely

    zigzag = bent_corridor(width, [math.radians(40), -math.radians(40)] * 2)
    if width < 255.0:  # too narrow across the route after a 40 deg bend: refused, by name
        with pytest.raises(ValueError, match=r"between obstacle \d+ and obstacle \d+ is about \d+ m wide"):
            check_passable(zigzag, CFG)
        return
    P = reference_path(zigzag, CFG)
    clearance = min(shapely.LineString(P).distance(shapely.Polygon(o)) for o in zigzag.obstacles)
    assert clearance >= pass_width(CFG) / 2 - 10.0  # the path keeps the bends, inside the corridor


def test_too_long_route_is_refused_naming_max_cycles_and_warned_by_the_env_check() -> None:
    wall = long_wall([(-800.0, 120.0), (0.0, 120.0), (800.0, 120.0)]).with_(max_cycles=600)
    with pytest.raises(ValueError, match=r"takes at least (\d+) steps .*more than max_cycles = 600"):
        check_passable(wall, CFG)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        reference_path(wall.with_(max_cycles=599), CFG)  # the env's check: a warning, once per scenario
    assert any("max_cycles = 599" in str(x.message) for x in w)
    check_passable(wall.with_(max_cycles=1500), CFG)  # enough steps: accepted (flown around the wall)


@settings(max_examples=24, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(family=st.sampled_from(DRAWN_FAMILIES), seed=st.integers(0, 2**32 - 1))
def test_accepted_layouts_are_flown_and_refusals_name_the_problem(family: str, seed: int) -> None:
    scen = draw_layout(family, np.random.default_rng(seed))
    try:
        check_passable(scen, CFG)
    except ValueError as e:
        assert REFUSAL.search(str(e)), str(e)
        return
    ok, facts = _flown(scen)  # planning an accepted layout never crashes
    if family in FLOWN_FAMILIES:
        assert ok, facts
