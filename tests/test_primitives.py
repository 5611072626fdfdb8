"""Each compiled primitive (formation_env.primitives) against its numpy reference, the independent oracle."""

from __future__ import annotations

import numpy as np
import pytest
from shapely import affinity
from shapely.geometry import Point, Polygon

from formation_env import primitives as prim
from formation_env.config import FormationConfig
from formation_env.costs import J_ab, J_abmin, J_constraint, J_n1, J_n2, J_target, J_u, J_v, g
from formation_env.dynamics import structure_step, uav_step, wrap_angle
from formation_env.geometry import f_blend, mahalanobis, unit_disc_polygon_area
from formation_env.observation import closest_points_on_polygons, points_in_convex_polygons

CFG = FormationConfig()
RNG = np.random.default_rng(7)


def _polygon(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random convex CCW polygon (the hull of random points)."""
    pts = rng.normal(size=(40, 2)) * rng.uniform(0.5, 3.0, 2)
    hull = Polygon(pts).convex_hull
    v = np.asarray(hull.exterior.coords)[:-1]
    return v if Polygon(v).exterior.is_ccw else v[::-1].copy()


def test_scalars() -> None:
    x = np.concatenate([RNG.uniform(-30, 30, 200), [np.pi, -np.pi, 0.0, 3 * np.pi, -3 * np.pi]])
    for xi in x:
        assert prim.wrap_angle(xi) == wrap_angle(xi)
        assert prim.clip(xi, -1.0, 2.0) == np.clip(xi, -1.0, 2.0)
    for xi in np.concatenate([RNG.uniform(-2, 6, 300), [1.0, 3.0, 0.5]]):
        assert prim.blend(xi, 1.0, 2.0) == pytest.approx(float(f_blend(xi, 1.0, 2.0)), abs=1e-15)
    assert prim.blend(1.0, 1.0, 2.0) == 1.0 and prim.blend(3.0, 1.0, 2.0) == 0.0 and prim.blend(2.0, 1.0, 2.0) == 0.5


def test_dynamics() -> None:
    for _ in range(100):
        s = np.array([*RNG.uniform(-50, 50, 2), RNG.uniform(0, 20), *RNG.uniform(-4, 4, 2), *RNG.uniform(1, 80, 2)])
        u = RNG.uniform(-3, 3, 5) * np.asarray(CFG.structure_u_max)
        got = prim.structure_step(*s, *u, CFG.dt, CFG.v_c_min, CFG.v_c_max, CFG.axis_min)
        np.testing.assert_array_equal(got, structure_step(s, u, CFG))
        x = np.array([*RNG.uniform(-50, 50, 2), RNG.uniform(0, 25), RNG.uniform(-4, 4)])
        w = RNG.uniform(-2, 2, 2) * np.asarray(CFG.uav_u_max)
        got = prim.uav_step(*x, *w, CFG.dt, CFG.v_min, CFG.v_max)
        np.testing.assert_array_equal(got, uav_step(x, w, CFG))
        # the rotation form of eq. (13) equals the angle form
        np.testing.assert_array_equal(prim.uav_move(*x[:3], np.cos(x[3]), np.sin(x[3]), w[0], CFG.dt, CFG.v_min,
                                                 CFG.v_max), got[:3])


def test_mahalanobis_and_extents() -> None:
    for _ in range(100):
        p, c = RNG.uniform(-20, 20, 2), RNG.uniform(-20, 20, 2)
        a, b, th = *RNG.uniform(0.5, 10, 2), RNG.uniform(-4, 4)
        got = prim.mahalanobis(*p, *c, np.cos(th), np.sin(th), a, b)
        assert got == pytest.approx(float(mahalanobis(p, c, a, b, th)), rel=1e-14)
        hx, hy = prim.ellipse_half_extents(a, b, np.cos(th), np.sin(th))
        bounds = Point(0, 0).buffer(1.0, 256)
        e = affinity.rotate(affinity.scale(bounds, a, b), th, use_radians=True)
        assert hx == pytest.approx((e.bounds[2] - e.bounds[0]) / 2, rel=1e-3)
        assert hy == pytest.approx((e.bounds[3] - e.bounds[1]) / 2, rel=1e-3)


def test_polygons() -> None:
    for _ in range(30):
        poly = _polygon(RNG, 0)
        nv = len(poly)
        padded = np.concatenate([poly, poly[-1:], poly[-1:]])  # padding: the last vertex repeated
        pts = RNG.uniform(-6, 6, (40, 2))
        pts[:3] = poly[:3]  # on vertices
        pts[3] = 0.5 * (poly[0] + poly[1])  # on an edge
        inside_ref = points_in_convex_polygons(pts, poly[None])[:, 0]
        q_ref, d_ref = closest_points_on_polygons(pts, poly[None])
        for i, (px, py) in enumerate(pts):
            assert prim.in_convex_polygon(px, py, poly[None], 0, nv) == inside_ref[i]
            assert prim.in_convex_polygon(px, py, padded[None], 0, nv) == inside_ref[i]
            inside, d2, qx, qy = prim.closest_point_convex(px, py, poly[None], 0, nv)
            assert inside == inside_ref[i]
            assert np.sqrt(d2) == pytest.approx(d_ref[i, 0], abs=1e-12)
            np.testing.assert_allclose([qx, qy], q_ref[i, 0], atol=1e-12)
            assert np.sqrt(d2) == pytest.approx(Polygon(poly).distance(Point(px, py)), abs=1e-9)  # shapely


def test_disc_segment_and_sector() -> None:
    """The per-edge split of the unit-disc area: summed over a polygon's edges as
    geometry._unit_disc_area_xy does, the primitives give the reference's area."""
    for _ in range(50):
        poly = _polygon(RNG, 0) * RNG.uniform(0.2, 1.0) + RNG.uniform(-1, 1, 2)
        total = 0.0
        for m in range(len(poly)):
            a, b = poly[m], poly[(m + 1) % len(poly)]
            d = b - a
            t1, t2 = prim.disc_segment(*a, *d)
            assert 0.0 <= t1 <= t2 <= 1.0
            p1, p2 = a + t1 * d, (b if t2 >= 1 else a + t2 * d)
            s1 = prim.sector(*a, *p1) if t1 > 0 else 0.0
            s2 = prim.sector(*p2, *b) if t2 < 1 else 0.0
            total += s1 + 0.5 * (p1[0] * p2[1] - p1[1] * p2[0]) + s2
        assert total == pytest.approx(float(unit_disc_polygon_area(poly)), abs=1e-12)
        assert total == pytest.approx(Polygon(poly).intersection(Point(0, 0).buffer(1.0, 2048)).area, abs=1e-4)
    assert prim.disc_segment(2.0, 2.0, 1.0, 0.0) == (0.0, 0.0)  # the line misses the circle
    assert prim.disc_segment(0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)  # a zero-length edge


def test_cost_summands() -> None:
    w = CFG.uav_weights
    for _ in range(100):
        d_M, err, v, vref = RNG.uniform(0, 3), RNG.uniform(-10, 10), RNG.uniform(0, 25), RNG.uniform(0, 25)
        assert prim.g(d_M) == float(g(d_M))
        assert prim.j_n1_step(v, vref) == float(J_n1(np.array([v]), 1.0, vref))
        ref = float(J_n2(np.array([d_M]), np.array([err]), w.w_n2, CFG.HP_uav, CFG.l3, CFG.l4)) * CFG.HP_uav / w.w_n2
        assert prim.j_n2_step(d_M, err, CFG.l3, CFG.l4) == pytest.approx(ref, rel=1e-12)
        u = RNG.uniform(-2, 2, 2)
        assert prim.j_u_step(*u) == pytest.approx(float(J_u(u[None], 1)), rel=1e-15)
        c, lim, tw = RNG.uniform(-1, 4), RNG.uniform(0.5, 3), RNG.uniform(0, 1)
        ref = float(J_constraint(np.array([[c]]), lim, 1.0, tw))
        assert prim.constraint_penalty(c, lim, tw) == pytest.approx(ref, rel=1e-15)
        x, y, a, b, gx, gy = *RNG.uniform(-50, 50, 2), *RNG.uniform(1, 80, 2), *RNG.uniform(-50, 50, 2)
        traj = np.zeros((1, 7))
        traj[0, [0, 1, 5, 6]] = x, y, a, b
        ref = (float(J_target(traj, (gx, gy), 1.0)), float(J_v(traj, CFG.area0, 1.0)),
               float(J_ab(traj, CFG.a0, CFG.b0, 1.0)), float(J_abmin(traj, CFG.l1, CFG.l2, 1.0)))
        got = prim.structure_step_terms(x, y, a, b, gx, gy, CFG.area0, CFG.a0, CFG.b0, CFG.l1, CFG.l2)
        np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)


def test_rank_first_equals_nearest_first() -> None:
    """rank_first keeps what nearest_first keeps, in the same order, ties and NaN distances included."""
    rng = np.random.default_rng(5)
    for _ in range(500):
        n, k = int(rng.integers(0, 12)), int(rng.integers(0, 12))
        dist = rng.integers(0, 5, n).astype(float)  # many ties
        if n and rng.random() < 0.2:
            dist[rng.integers(n)] = np.nan
        if n and rng.random() < 0.2:
            dist[rng.integers(n)] = np.inf
        want, got = np.full(max(k, 1), -1, np.int64), np.full(max(k, 1), -1, np.int64)
        assert prim.rank_first(dist, n, k, got) == prim.nearest_first(dist, n, k, want)
        assert np.array_equal(got, want)


def test_nearest_first_and_nearest_insert() -> None:
    """nearest_first keeps what a stable argsort keeps; offering the indices one by one to nearest_insert
    gives the same, and skipping indices that are not kept changes nothing."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n, k = int(rng.integers(0, 12)), int(rng.integers(0, 6))
        dist = rng.integers(0, 5, n).astype(float)  # many ties
        want = np.argsort(dist, kind="stable")[:k]
        order = np.zeros(max(k, 1), np.int64)
        kept = prim.nearest_first(dist, n, k, order)
        assert kept == len(want) and np.array_equal(order[:kept], want)
        order2 = np.zeros(max(k, 1), np.int64)
        kept2 = 0
        skip = rng.random(n) < 0.5
        for j in range(n):
            if skip[j] and j not in want:
                continue
            kept2 = prim.nearest_insert(dist, j, k, order2, kept2)
        assert kept2 == kept and np.array_equal(order2[:kept2], want)
