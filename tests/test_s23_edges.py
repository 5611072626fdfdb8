"""closest_point_edges (the step kernel's obstacle closest points, from simulator.edge_table) against the numpy
reference closest_points_on_polygons, and bit for bit against closest_point_convex."""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon

from formation_env import primitives as prim
from formation_env.observation import closest_points_on_polygons, points_in_convex_polygons
from formation_env.simulator import edge_table


def _polygon(rng: np.random.Generator) -> np.ndarray:
    """A random convex CCW polygon (the hull of random points)."""
    hull = Polygon(rng.normal(size=(12, 2)) * rng.uniform(0.5, 3.0, 2)).convex_hull
    v = np.asarray(hull.exterior.coords)[:-1]
    return v if Polygon(v).exterior.is_ccw else v[::-1].copy()


def test_closest_point_edges() -> None:
    rng = np.random.default_rng(23)
    polys = [_polygon(rng) + rng.uniform(-3, 3, 2) for _ in range(30)]
    V = max(len(q) for q in polys) + 1  # one padding row at least
    verts = np.stack([np.concatenate([q, np.repeat(q[-1:], V - len(q), 0)]) for q in polys])
    nverts = np.array([len(q) for q in polys], np.int64)
    edges = edge_table(verts, nverts)
    assert edges.shape == (len(polys), V, 4)
    for j, q in enumerate(polys):
        nv = len(q)
        np.testing.assert_array_equal(edges[j, :nv, :2], q)
        np.testing.assert_array_equal(edges[j, :nv, 2:], np.roll(q, -1, 0) - q)
        pts = rng.uniform(-8, 8, (60, 2))
        pts[:3] = q[:3]  # on vertices
        pts[3] = 0.5 * (q[0] + q[1])  # on an edge
        pts[4] = q.mean(0)  # inside
        inside_ref = points_in_convex_polygons(pts, q[None])[:, 0]
        q_ref, d_ref = closest_points_on_polygons(pts, q[None])
        for i, (px, py) in enumerate(pts):
            got = prim.closest_point_edges(px, py, edges, j, nv)
            assert got == prim.closest_point_convex(px, py, verts, j, nv)  # the same bits
            assert got[0] == inside_ref[i]
            np.testing.assert_allclose(np.sqrt(got[1]), d_ref[i, 0], atol=1e-12)
            np.testing.assert_allclose(got[2:], q_ref[i, 0], atol=1e-12)
