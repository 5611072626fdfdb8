"""The compiled clearance (primitives.polygons_clearance, guidance's grid and segment checks) against
its numpy reference (primitives.polygon_distance per polygon, then min / argmin): equal bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_env import guidance as gd
from formation_env.config import FormationConfig
from formation_env.layouts import random_layout
from formation_env.primitives import (
    polygon_distance,
    polygon_edge_table,
    polygons_clearance,
    polygons_clearance_at_least,
    polygons_distances,
)


def _convex(rng: np.random.Generator, centre: np.ndarray, radius: float, n: int) -> np.ndarray:
    ang = np.sort(rng.uniform(0.0, 2 * math.pi, n))
    return centre + radius * np.column_stack([np.cos(ang), np.sin(ang)])  # CCW, convex (on a circle)


def _reference(x, y, polys):
    d = np.stack([polygon_distance(x, y, o) for o in polys])
    return d.min(0), d.argmin(0)


def _hard_points(rng, polys, n):
    """Random points, vertices, points on edges, near edges (1e-9 .. 1 m off) and inside."""
    pts = [rng.uniform(-400, 400, (n, 2))]
    for o in polys:
        w = np.roll(o, -1, 0)
        t = rng.uniform(0, 1, (len(o), 1))
        on = o + t * (w - o)
        normal = np.column_stack([(w - o)[:, 1], -(w - o)[:, 0]])
        normal /= np.hypot(*normal.T)[:, None]
        pts += [o, on, on + 1e-9 * normal, on - 1e-9 * normal, on + rng.uniform(0, 1, (len(o), 1)) * normal,
                o.mean(0, keepdims=True)]
    return np.concatenate(pts)


@pytest.mark.parametrize("seed", range(6))
def test_polygons_clearance_bit_identical(seed):
    rng = np.random.default_rng(seed)
    polys = [_convex(rng, rng.uniform(-300, 300, 2), rng.uniform(5, 150), int(rng.integers(3, 9)))
             for _ in range(int(rng.integers(1, 9)))]
    if seed == 0:  # touching and overlapping polygons, a repeated one and a degenerate segment
        polys += [polys[0] + [1e-9, 0.0], polys[0].copy(), np.array([[0.0, 0.0], [50.0, 0.0]])]
    p = _hard_points(rng, polys, 3000)
    table, starts = polygon_edge_table(polys)
    d, owner = polygons_clearance(p[:, 0], p[:, 1], table, starts)
    rd, rowner = _reference(p[:, 0], p[:, 1], polys)
    assert np.array_equal(d, rd) and np.array_equal(owner, rowner)
    assert (d == 0).any() and (d > 0).any()
    for k in range(0, len(p), 37):  # the early-exit check is min(clearance) >= need
        q = p[k : k + 40]
        for need in (0.0, float(rd[k : k + 40].min()), float(np.nextafter(rd[k : k + 40].min(), np.inf)), 30.0):
            got = polygons_clearance_at_least(q[:, 0], q[:, 1], table, starts, need)
            assert got == bool(_reference(q[:, 0], q[:, 1], polys)[0].min() >= need)


def test_polygons_clearance_shapes_and_errors():
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    table, starts = polygon_edge_table([sq])
    x, y = np.array([[5.0, 13.0], [-3.0, 5.0]]), np.array([[5.0, 14.0], [5.0, 20.0]])  # in, (3, 4) off, left, above
    d, owner = polygons_clearance(x, y, table, starts)
    assert d.shape == owner.shape == (2, 2) and d.tolist() == [[0.0, 5.0], [3.0, 10.0]]
    with pytest.raises(ValueError, match="finite"):
        polygons_clearance(np.array([np.nan]), np.array([0.0]), table, starts)
    with pytest.raises(ValueError, match="one shape"):
        polygons_clearance(np.zeros(2), np.zeros(3), table, starts)
    with pytest.raises(ValueError, match="at least one polygon"):
        polygons_clearance(np.zeros(2), np.zeros(2), *polygon_edge_table([]))
    with pytest.raises(ValueError, match=r"\(V, 2\)"):
        polygon_edge_table([np.zeros(3)])
    assert not polygons_clearance_at_least(np.zeros(1), np.zeros(1), table, starts, math.nan)


@pytest.mark.parametrize("seed", [3, 17, 1001])
def test_guidance_clearance_matches_reference(seed):
    """The grid, the path points and the segment checks of a drawn layout, as the planner calls them."""
    cfg = FormationConfig()
    scen = random_layout(seed)
    grid = gd._Grid(scen, margin=2 * cfg.a0 + gd.pass_width(cfg) / 2)
    got = grid.clearance(scen.obstacles)
    ref = gd._grid_clearance_reference(grid, scen.obstacles)
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    path = gd.reference_path(scen, cfg)
    pts = gd.ReferencePath(path).points_at(np.arange(0.0, gd.ReferencePath(path).length, 3.0))
    assert np.array_equal(gd._clearance_at(pts, scen.obstacles), gd._clearance_at_reference(pts, scen.obstacles))


@pytest.mark.parametrize("widest", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_grid_search_matches_heapq(seed, widest):
    """The array heap pops what heapq pops: the same costs and parents, ties (equal weights) included."""
    rng = np.random.default_rng(seed)
    nx, ny = int(rng.integers(5, 60)), int(rng.integers(5, 60))
    cell = rng.choice([1.0, 1.5, 2.0, np.inf], nx * ny, p=[0.5, 0.2, 0.1, 0.2]) if seed % 2 else \
        1.0 + rng.integers(0, 3, nx * ny) * 0.25
    if widest:
        cell = np.where(np.isinf(cell), 0.0, cell)
    src, dst = np.int64(rng.integers(nx * ny)), np.int64(rng.integers(nx * ny))
    cell[[src, dst]] = 1.0
    got = gd._grid_search(cell, nx, ny, src, dst, gd._MOVES, widest)
    ref = gd._grid_search_heapq(cell, nx, ny, src, dst, gd._MOVES, widest)
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    assert np.isfinite(got[0]).sum() > 1


def test_grid_near_matches_dist_to():
    """_Grid.near is dist_to(p) <= r, at radii on the grid's own distances (ties) and negative ones."""
    cfg = FormationConfig()
    scen = random_layout(5)
    grid = gd._Grid(scen, margin=2 * cfg.a0 + gd.pass_width(cfg) / 2)
    p = np.asarray(scen.start)
    d = grid.dist_to(p)
    for r in (0.0, 95.0, float(d.ravel()[1234]), float(np.nextafter(d.ravel()[777], 0.0)), -1.0, np.inf):
        assert np.array_equal(grid.near(p, r), d <= r)
    assert grid.near(p, 95.0).any() and not grid.near(p, 95.0).all()


@pytest.mark.parametrize("seed", range(3))
def test_polygons_distances_bit_identical(seed):
    rng = np.random.default_rng(100 + seed)
    polys = [_convex(rng, rng.uniform(-300, 300, 2), rng.uniform(5, 150), int(rng.integers(3, 9)))
             for _ in range(int(rng.integers(1, 7)))]
    p = _hard_points(rng, polys, 500)
    got = polygons_distances(p[:, 0], p[:, 1], *polygon_edge_table(polys))
    assert np.array_equal(got, np.stack([polygon_distance(p[:, 0], p[:, 1], o) for o in polys]))
    assert (got == 0).any() and (got > 0).any()
