"""The random family: deterministic, passable, as broad as promised."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import FormationConfig, Scenario
from formation_env.guidance import reference_path
from formation_env.layouts import LAYOUT_FIELDS, apply_layout, random_layout
from formation_env.scenarios import random_layout as random_layout_from_scenarios


def test_layouts_are_pure_functions_of_the_seed() -> None:
    a, b, c = random_layout(5), random_layout(5), random_layout(6)
    assert a.target == b.target and all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles, strict=True))
    assert a.target != c.target
    assert random_layout_from_scenarios(5, 3).num_uavs == 3


def test_family_covers_headings_gates_offsets_and_polygons() -> None:
    layouts = [random_layout(s) for s in range(40)]
    headings = [np.arctan2(L.target[1] - L.start[1], L.target[0] - L.start[0]) for L in layouts]
    assert np.histogram(headings, bins=4, range=(-np.pi, np.pi))[0].min() >= 4  # every quadrant
    vertices = {len(o) for L in layouts for o in L.obstacles}
    assert vertices == set(range(3, 9))
    assert any(len(L.obstacles) % 2 for L in layouts)  # some have a block near the start or target
    assert {len(random_layout(s, near_end_block=0.0).obstacles) // 2 for s in range(20)} == {1, 2, 3, 4}
    cfg = FormationConfig()
    for L in layouts[:10]:
        P = reference_path(L, cfg)  # passable by construction
        assert np.allclose(P[[0, -1]], [L.start, L.target])


def test_options_shape_the_family_and_unknown_ones_are_named() -> None:
    L = random_layout(1, gates=(4, 4), near_end_block=0.0, heading=(0.0, 0.0))
    assert len(L.obstacles) == 8 and L.target[1] == 0.0 and L.target[0] > 2000
    with pytest.raises(TypeError, match="gatez"):
        random_layout(1, gatez=(1, 2))


def test_apply_layout_takes_route_and_obstacles_and_keeps_the_rest() -> None:
    base = Scenario(goal_radius=50.0, uav_start="line", num_uavs=4, random_pool=(1, 2))
    drawn = random_layout(2, 4)
    out = apply_layout(base, drawn)
    for k in LAYOUT_FIELDS:
        got, want = getattr(out, k), getattr(drawn, k)
        assert all(np.array_equal(p, q) for p, q in zip(got, want, strict=True)) if k == "obstacles" else got == want
    assert out.goal_radius == 50.0 and out.uav_start == "line" and out.random_pool == ()
