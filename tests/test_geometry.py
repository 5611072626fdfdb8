"""Geometry tests: eq. (1), (2), (16), the blend f (Fig. 2), and the exact area of
ellipse ∩ convex polygon, with shapely as the oracle.

The exact area is bracketed: the n-gon inscribed in the ellipse is inside it and
the same n-gon scaled by 1/cos(pi/n) about the centre contains it (an affine map
of the regular n-gon inscribed in / circumscribed about the unit circle), so the
true area lies between shapely's areas of those two polygons ∩ the obstacle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from formation_env.geometry import (
    as_convex_polygon,
    characteristic_matrix,
    ellipse_boundary,
    ellipse_polygon_intersection_area,
    ellipse_polygon_intersection_areas,
    f_blend,
    mahalanobis,
    pack_polygons,
    rotation,
    unit_disc_polygon_area,
)

N_RING = 4096


# --------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------

def _to_world(q, c, a, b, theta):
    """Map unit-disc-frame points ``(..., 2)`` to the world frame of the ellipse."""
    q = np.asarray(q, float)
    ct, st_ = math.cos(theta), math.sin(theta)
    x, y = a * q[..., 0], b * q[..., 1]
    return np.stack([c[0] + ct * x - st_ * y, c[1] + st_ * x + ct * y], -1)


def _rings(c, a, b, theta, n=N_RING, scale=1.0):
    """Vectorized ellipse n-gons ``(K, n, 2)``; ``scale`` multiplies the semi-axes."""
    c = np.atleast_2d(np.asarray(c, float))
    a, b, theta = (np.atleast_1d(np.asarray(x, float)) for x in (a, b, theta))
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    u, v = scale * np.cos(t), scale * np.sin(t)
    ct, st_ = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x = c[:, 0:1] + ct * a[:, None] * u - st_ * b[:, None] * v
    y = c[:, 1:2] + st_ * a[:, None] * u + ct * b[:, None] * v
    return np.stack([x, y], -1)


def _bracket(c, a, b, theta, polys, n=N_RING):
    """(lower, upper) bounds on the true areas from the inscribed / circumscribed n-gons."""
    obst = np.array([Polygon(p) for p in polys], dtype=object)
    inner = shapely.polygons(_rings(c, a, b, theta, n))
    outer = shapely.polygons(_rings(c, a, b, theta, n, scale=1.0 / math.cos(math.pi / n)))
    return shapely.area(shapely.intersection(inner, obst)), shapely.area(shapely.intersection(outer, obst))


def _shoelace(p):
    p = np.asarray(p, float)
    return 0.5 * abs(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - p[:, 1] * np.roll(p[:, 0], -1)))


def _random_convex(rng, k, centre, size, thin=1.0):
    """A convex k-gon: stratified angles on the unit circle through a random affine map."""
    ang = (np.arange(k) + rng.uniform(0.15, 0.85, k)) * 2 * np.pi / k + rng.uniform(0, 2 * np.pi)
    q = np.column_stack([np.cos(ang), np.sin(ang)])
    m = size * rotation(rng.uniform(-np.pi, np.pi)) @ np.diag([1.0, thin]) @ rotation(rng.uniform(-np.pi, np.pi))
    return q @ m.T + centre


def _random_cases(rng, n):
    """Random overlapping ellipse/polygon pairs of every scale, shape and orientation."""
    cs, as_, bs, ts, polys = [], [], [], [], []
    for _ in range(n):
        scale = 10.0 ** rng.choice([-3.0, 0.0, 2.0, 5.0])
        a = scale * rng.uniform(0.1, 1.0)
        b = a * (10 ** rng.uniform(-2.5, 0.0) if rng.random() < 0.15 else rng.uniform(0.2, 1.5))
        theta = rng.uniform(-np.pi, np.pi)
        c = scale * rng.uniform(-3, 3, 2)
        k = int(rng.integers(3, 13))
        thin = 10 ** rng.uniform(-3, -1) if rng.random() < 0.15 else rng.uniform(0.3, 1.0)
        size = max(a, b) * 10 ** rng.uniform(-1.5, 0.7)
        pc = _to_world(rng.uniform(-1.3, 1.3, 2), c, a, b, theta)
        p = _random_convex(rng, k, pc, size, thin)
        if rng.random() < 0.5:
            p = p[::-1].copy()  # clockwise
        cs.append(c)
        as_.append(a)
        bs.append(b)
        ts.append(theta)
        polys.append(p)
    return np.array(cs), np.array(as_), np.array(bs), np.array(ts), polys


def _assert_in_bracket(ours, lo, hi, a, b, polys, rel=1e-10):
    slack = rel * (np.pi * np.asarray(a) * np.asarray(b) + np.array([_shoelace(p) for p in polys]))
    assert np.all(ours >= lo - slack), np.max(lo - slack - ours)
    assert np.all(ours <= hi + slack), np.max(ours - hi - slack)


# --------------------------------------------------------------------------
# Exact area vs shapely
# --------------------------------------------------------------------------

def test_area_random_cases_within_shapely_bracket():
    rng = np.random.default_rng(20130401)
    c, a, b, theta, polys = _random_cases(rng, 2500)
    ours = np.array([ellipse_polygon_intersection_area(c[i], a[i], b[i], theta[i], polys[i]) for i in range(len(a))])
    lo, hi = _bracket(c, a, b, theta, polys)
    # The bracket is sharp: its width is ~ (pi/n)^2 of the ellipse area.
    assert np.all(hi - lo <= 1.5 * (math.pi / N_RING) ** 2 * np.pi * a * b + 1e-9 * np.pi * a * b)
    _assert_in_bracket(ours, lo, hi, a, b, polys)
    # The same against the brief's plain tolerance on the 4096-gon.
    assert np.all(np.abs(ours - lo) <= 1e-5 * np.pi * a * b + 1e-12 * np.maximum(a * b, 1.0))
    # Most pairs genuinely overlap and many are partial (neither 0 nor a full shape).
    full = np.minimum(np.pi * a * b, [_shoelace(p) for p in polys])
    partial = (ours > 1e-3 * full) & (ours < (1 - 1e-3) * full)
    assert np.mean(ours > 0) > 0.7 and np.mean(partial) > 0.4


def test_area_orientation_does_not_matter():
    rng = np.random.default_rng(1)
    c, a, b, theta, polys = _random_cases(rng, 300)
    for i in range(len(a)):
        ccw = ellipse_polygon_intersection_area(c[i], a[i], b[i], theta[i], polys[i])
        cw = ellipse_polygon_intersection_area(c[i], a[i], b[i], theta[i], polys[i][::-1])
        rolled = ellipse_polygon_intersection_area(c[i], a[i], b[i], theta[i], np.roll(polys[i], 2, axis=0))
        assert ccw >= 0
        assert cw == pytest.approx(ccw, rel=1e-12, abs=1e-14 * a[i] * b[i])
        assert rolled == pytest.approx(ccw, rel=1e-12, abs=1e-14 * a[i] * b[i])


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e5])
def test_area_exact_values_tangent_and_boundary(scale):
    """Cases with a closed-form answer, mapped through random ellipse affine maps
    (an affine map keeps tangency, containment and area ratios)."""
    rng = np.random.default_rng(int(scale * 1000) % 2**32)
    for _ in range(40):
        a = scale * rng.uniform(0.2, 1.0)
        b = scale * rng.uniform(0.2, 1.0)
        theta = rng.uniform(-np.pi, np.pi)
        c = scale * rng.uniform(-2, 2, 2)
        E = np.pi * a * b
        phi = rng.uniform(-np.pi, np.pi)
        rot = rotation(phi)

        def area(q, c=c, a=a, b=b, theta=theta, rot=rot):
            return ellipse_polygon_intersection_area(c, a, b, theta, _to_world(np.asarray(q) @ rot.T, c, a, b, theta))

        tol = dict(rel=1e-9, abs=1e-12 * E)
        # Rectangle containing the disc with one edge tangent at (1, 0): whole ellipse.
        assert area([[-2, -2], [1, -2], [1, 2], [-2, 2]]) == pytest.approx(E, **tol)
        # Rectangle outside, sharing the tangent line: zero.
        assert area([[1, -2], [3, -2], [3, 2], [1, 2]]) == pytest.approx(0.0, abs=1e-12 * E)
        # Two tangent edges (quarter square): quarter ellipse; vertex (1, 1) outside.
        assert area([[0, 0], [1, 0], [1, 1], [0, 1]]) == pytest.approx(E / 4, **tol)
        # Half plane through the centre.
        assert area([[-2, -2], [0, -2], [0, 2], [-2, 2]]) == pytest.approx(E / 2, **tol)
        # Triangle with two vertices on the boundary and one at the centre.
        assert area([[0, 0], [1, 0], [0, 1]]) == pytest.approx(0.5 * a * b, **tol)
        # Inscribed k-gon (every vertex on the boundary): its own area.
        k = int(rng.integers(3, 13))
        t = np.sort(rng.uniform(0, 2 * np.pi, k))
        t = np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(0, 2 * np.pi) if np.min(np.diff(t)) < 1e-2 else t
        q = np.column_stack([np.cos(t), np.sin(t)])
        assert area(q) == pytest.approx(a * b * _shoelace(q), **tol)
        # Circumscribed regular k-gon (every edge tangent): whole ellipse.
        r = 1.0 / math.cos(math.pi / k)
        t2 = np.linspace(0, 2 * np.pi, k, endpoint=False) + math.pi / k
        assert area(r * np.column_stack([np.cos(t2), np.sin(t2)])) == pytest.approx(E, **tol)
        # Polygon in the corner of the bounding box, outside the ellipse (not skipped by the AABB test).
        assert area([[0.75, 0.75], [1.0, 0.75], [1.0, 1.0], [0.75, 1.0]]) == pytest.approx(0.0, abs=1e-12 * E)


def _strip_area(y0, y1):
    """Area of the unit disc between the lines y = y0 and y = y1 (closed form)."""

    def F(y):
        return y * math.sqrt(max(0.0, 1 - y * y)) + math.asin(max(-1.0, min(1.0, y)))

    return F(y1) - F(y0)


def test_area_polygon_vertex_at_ellipse_centre():
    """A polygon vertex at (or within rounding of) the ellipse centre.

    BUG (geometry.py, _unit_disc_area_xy, lines 149-150): when an edge ends
    inside the disc (t2 clipped to 1), p2 = a + t2*(b - a) is not exactly b;
    if b lies near the origin, the sector between p2 and b is taken between two
    tiny vectors of unrelated directions and adds up to ±pi/2 * a * b.  Here the
    100 m square lies wholly inside the ellipse (area 1e4 m^2), but a 1e-13 m
    offset of the centre gives errors of ~3 % (340 m^2).  Fix: use p1 = a where
    t1 <= 0 and p2 = b where t2 >= 1 (np.where), so those sectors are exactly 0.
    """
    sq = [(1000.0, 0.0), (1100.0, 0.0), (1100.0, 100.0), (1000.0, 100.0)]
    offsets = [(0.0, 0.0), (0.0, 1e-13), (-1.2e-13, 0.0), (-1.2e-13, -1e-13), (1e-9, 1e-13), (-1e-6, 0.0)]
    got = [ellipse_polygon_intersection_area((1000.0 + dx, dy), 200.0, 100.0, 0.3, sq) for dx, dy in offsets]
    np.testing.assert_allclose(got, 1e4, rtol=1e-9)
    # The same in the unit-disc frame: a triangle with a vertex 1e-30 from the centre.
    tri = [(0.0, 1.0), (1.0, 0.0), (1e-30, 1e-30)]
    assert ellipse_polygon_intersection_area((0.0, 0.0), 1.0, 1.0, 0.0, tri) == pytest.approx(0.5, rel=1e-9)


def test_area_thin_slivers_closed_form():
    rng = np.random.default_rng(7)
    for _ in range(300):
        scale = 10.0 ** rng.choice([-3.0, 0.0, 5.0])
        a, b = scale * rng.uniform(0.1, 1.0), scale * rng.uniform(0.1, 1.0)
        theta, c = rng.uniform(-np.pi, np.pi), scale * rng.uniform(-1, 1, 2)
        y0 = rng.uniform(-1.0, 0.999)
        y1 = min(1.5, y0 + 10 ** rng.uniform(-7, -2))
        q = np.array([[-2, y0], [2, y0], [2, y1], [-2, y1]])
        got = ellipse_polygon_intersection_area(c, a, b, theta, _to_world(q, c, a, b, theta))
        want = a * b * _strip_area(y0, y1)
        assert got == pytest.approx(want, rel=1e-6, abs=1e-13 * a * b)
    # A sliver triangle crossing the ellipse, against shapely's bracket.
    c, a, b, theta = np.zeros(2), 3.0, 1.0, 0.3
    sliver = np.array([[-10.0, 0.0], [10.0, 1e-4], [10.0, 2e-4]])
    lo, hi = _bracket(c, a, b, theta, [sliver])
    _assert_in_bracket(np.array([ellipse_polygon_intersection_area(c, a, b, theta, sliver)]), lo, hi, a, b, [sliver])
    assert lo[0] > 0


def test_area_polygon_inside_ellipse_is_polygon_area():
    rng = np.random.default_rng(3)
    for _ in range(300):
        scale = 10.0 ** rng.choice([-3.0, 0.0, 5.0])
        a, b = scale * rng.uniform(0.1, 1.0), scale * rng.uniform(0.1, 1.0)
        theta, c = rng.uniform(-np.pi, np.pi), scale * rng.uniform(-5, 5, 2)
        k = int(rng.integers(3, 13))
        # Convex polygon inside the disc of radius 0.95 in the unit frame.
        q = 0.5 * _random_convex(rng, k, np.zeros(2), 1.0, rng.uniform(0.05, 1.0))
        q += rng.uniform(-0.4, 0.4, 2)
        assert np.all(np.hypot(q[:, 0], q[:, 1]) < 1)
        p = _to_world(q, c, a, b, theta)
        got = ellipse_polygon_intersection_area(c, a, b, theta, p)
        assert got == pytest.approx(_shoelace(p), rel=1e-9)


def test_area_ellipse_inside_polygon_is_ellipse_area():
    rng = np.random.default_rng(4)
    for _ in range(300):
        scale = 10.0 ** rng.choice([-3.0, 0.0, 5.0])
        a, b = scale * rng.uniform(0.1, 1.0), scale * rng.uniform(0.1, 1.0)
        theta, c = rng.uniform(-np.pi, np.pi), scale * rng.uniform(-5, 5, 2)
        k = int(rng.integers(3, 13))
        big = _random_convex(rng, k, c, 10 * max(a, b) / math.cos(math.pi / k), 1.0)
        # Keep only those that really contain the ellipse (checked with the inscribed ring).
        if not Polygon(big).contains(Polygon(_rings(c, a, b, theta, 256, 1.0 / math.cos(math.pi / 256))[0])):
            continue
        assert ellipse_polygon_intersection_area(c, a, b, theta, big) == pytest.approx(np.pi * a * b, rel=1e-9)


def test_area_disjoint_is_zero():
    rng = np.random.default_rng(5)
    for _ in range(200):
        scale = 10.0 ** rng.choice([-3.0, 0.0, 5.0])
        a, b = scale * rng.uniform(0.1, 1.0), scale * rng.uniform(0.1, 1.0)
        theta, c = rng.uniform(-np.pi, np.pi), scale * rng.uniform(-5, 5, 2)
        # A polygon beyond a random tangent line, touching or not.
        phi = rng.uniform(-np.pi, np.pi)
        gap = rng.choice([0.0, 1e-6, 0.3])
        q = np.array([[1 + gap, -3.0], [4.0, -3.0], [4.0, 3.0], [1 + gap, 3.0]]) @ rotation(phi).T
        assert ellipse_polygon_intersection_area(c, a, b, theta, _to_world(q, c, a, b, theta)) == pytest.approx(
            0.0, abs=1e-12 * a * b
        )
        far = _random_convex(rng, 5, c + 50 * max(a, b), max(a, b), 1.0)
        assert ellipse_polygon_intersection_area(c, a, b, theta, far) == 0.0


def test_area_repeated_and_padded_vertices():
    rng = np.random.default_rng(6)
    c, a, b, theta, polys = _random_cases(rng, 200)
    for i in range(len(a)):
        p = polys[i]
        base = ellipse_polygon_intersection_area(c[i], a[i], b[i], theta[i], p)
        dup = np.insert(p, [1, 1, len(p)], p[[0, 0, -1]], axis=0)  # repeated vertices inside the ring
        assert ellipse_polygon_intersection_area(c[i], a[i], b[i], theta[i], dup) == pytest.approx(
            base, rel=1e-12, abs=1e-14 * a[i] * b[i]
        )
    # Polygons of 3 to 12 vertices packed together, for one ellipse and per batch element.
    cc, aa, bb, tt = c[0], a[0], b[0], theta[0]
    rng2 = np.random.default_rng(60)
    group = [_random_convex(rng2, k, _to_world(rng2.uniform(-1, 1, 2), cc, aa, bb, tt), aa, 1.0) for k in range(3, 13)]
    packed = pack_polygons(group)
    assert packed.shape == (10, 12, 2)
    got = ellipse_polygon_intersection_areas(cc, aa, bb, tt, packed)
    want = [ellipse_polygon_intersection_area(cc, aa, bb, tt, p) for p in group]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14 * aa * bb)
    lo, hi = _bracket(np.repeat(cc[None], 10, 0), [aa] * 10, [bb] * 10, [tt] * 10, group)
    _assert_in_bracket(got, lo, hi, [aa] * 10, [bb] * 10, group)
    assert pack_polygons([]).shape[0] == 0
    assert ellipse_polygon_intersection_areas(cc, aa, bb, tt, pack_polygons([])).shape == (0,)


def test_unit_disc_polygon_area_signed():
    sq = np.array([[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]])
    assert unit_disc_polygon_area(sq) == pytest.approx(np.pi, rel=1e-14)
    assert unit_disc_polygon_area(sq[::-1]) == pytest.approx(-np.pi, rel=1e-14)


# --------------------------------------------------------------------------
# Vectorized form
# --------------------------------------------------------------------------

def _scalar_grid(c, a, b, theta, polys):
    """Reference: loop the scalar function over broadcast (..., L)."""
    polys = np.asarray(polys, float)
    batch = np.broadcast_shapes(np.shape(c)[:-1], np.shape(a), np.shape(b), np.shape(theta), polys.shape[:-3])
    L = polys.shape[-3]
    c = np.broadcast_to(c, batch + (2,))
    a, b, theta = (np.broadcast_to(x, batch) for x in (a, b, theta))
    P = np.broadcast_to(polys, batch + polys.shape[-3:])
    out = np.zeros(batch + (L,))
    for idx in np.ndindex(*batch):
        for l in range(L):
            out[idx + (l,)] = ellipse_polygon_intersection_area(c[idx], a[idx], b[idx], theta[idx], P[idx + (l,)])
    return out


def test_vectorized_matches_scalar_shared_polygons():
    rng = np.random.default_rng(11)
    S, H, L = 4, 6, 5
    group = [_random_convex(rng, int(rng.integers(3, 9)), rng.uniform(-150, 150, 2), rng.uniform(20, 150), 0.7)
             for _ in range(L)]
    polys = pack_polygons(group)
    c = rng.uniform(-150, 150, (S, H, 2))
    a, b, theta = rng.uniform(30, 200, (S, H)), rng.uniform(30, 200, (S, H)), rng.uniform(-3, 3, (S, H))
    got = ellipse_polygon_intersection_areas(c, a, b, theta, polys)
    assert got.shape == (S, H, L)
    want = _scalar_grid(c, a, b, theta, polys)
    assert np.count_nonzero(want) > want.size // 3
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    # Scalar a/b/theta broadcast over a (S, H) batch of centres.
    got2 = ellipse_polygon_intersection_areas(c, 120.0, 60.0, 0.4, polys)
    np.testing.assert_allclose(got2, _scalar_grid(c, 120.0, 60.0, 0.4, polys), rtol=1e-12, atol=1e-9)
    # One centre, (H,) semi-axes.
    got3 = ellipse_polygon_intersection_areas(c[0, 0], a[0], 80.0, theta[0, 0], polys)
    assert got3.shape == (H, L)
    np.testing.assert_allclose(got3, _scalar_grid(c[0, 0], a[0], 80.0, theta[0, 0], polys), rtol=1e-12, atol=1e-9)


def test_vectorized_matches_scalar_per_batch_polygons():
    rng = np.random.default_rng(12)
    S, H, L, V = 3, 4, 3, 6
    polys = np.stack([
        pack_polygons([_random_convex(rng, V if l == 0 else int(rng.integers(3, V + 1)), rng.uniform(-100, 100, 2),
                                      90.0, 0.8) for l in range(L)])
        for _ in range(S * H)
    ]).reshape(S, H, L, V, 2)
    c = rng.uniform(-100, 100, (S, H, 2))
    a, b, theta = rng.uniform(30, 150, (S, H)), rng.uniform(30, 150, (S, H)), rng.uniform(-3, 3, (S, H))
    got = ellipse_polygon_intersection_areas(c, a, b, theta, polys)
    assert got.shape == (S, H, L)
    want = _scalar_grid(c, a, b, theta, polys)
    assert np.count_nonzero(want) > 0
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    # Polygons (S, 1, L, V, 2) broadcast against centres (H, 2): batch (S, H).
    p1 = polys[:, :1]
    got2 = ellipse_polygon_intersection_areas(c[0], 100.0, 70.0, 0.2, p1)
    assert got2.shape == (S, H, L)
    np.testing.assert_allclose(got2, _scalar_grid(c[0], 100.0, 70.0, 0.2, p1), rtol=1e-12, atol=1e-9)


def test_vectorized_large_batch_within_bracket():
    """The batched call on many random pairs (one polygon each) agrees with shapely."""
    rng = np.random.default_rng(13)
    c, a, b, theta, polys = _random_cases(rng, 400)
    vmax = max(len(p) for p in polys)
    packed = pack_polygons(polys).reshape(len(polys), 1, vmax, 2)
    got = ellipse_polygon_intersection_areas(c, a, b, theta, packed)[:, 0]
    lo, hi = _bracket(c, a, b, theta, polys)
    _assert_in_bracket(got, lo, hi, a, b, polys)


# --------------------------------------------------------------------------
# Mahalanobis distance and characteristic matrix
# --------------------------------------------------------------------------

def test_characteristic_matrix_eq2():
    rng = np.random.default_rng(21)
    for _ in range(50):
        a, b, th = rng.uniform(1, 300), rng.uniform(1, 300), rng.uniform(-4, 4)
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        np.testing.assert_allclose(characteristic_matrix(a, b, th), R @ np.diag([a * a, b * b]) @ R.T, rtol=1e-12,
                                   atol=1e-9)
    a, b, th = rng.uniform(1, 3, (4, 5)), rng.uniform(1, 3, (4, 5)), rng.uniform(-3, 3, (4, 5))
    M = characteristic_matrix(a, b, th)
    assert M.shape == (4, 5, 2, 2)
    np.testing.assert_allclose(np.linalg.det(M), (a * b) ** 2, rtol=1e-10)


def test_mahalanobis():
    rng = np.random.default_rng(22)
    for _ in range(50):
        c, a, b, th = rng.uniform(-500, 500, 2), rng.uniform(1, 300), rng.uniform(1, 300), rng.uniform(-4, 4)
        ring = ellipse_boundary(c, a, b, th, n=97)
        np.testing.assert_allclose(mahalanobis(ring, c, a, b, th), 1.0, rtol=1e-10)
        assert mahalanobis(c, c, a, b, th) == 0.0
        assert np.all(mahalanobis(c + 0.5 * (ring - c), c, a, b, th) < 1)
        assert np.all(mahalanobis(c + 2.0 * (ring - c), c, a, b, th) > 1)
        p = c + rng.normal(0, 300, (20, 2))
        d = p - c
        Minv = np.linalg.inv(characteristic_matrix(a, b, th))
        want = np.sqrt(np.einsum("ni,ij,nj->n", d, Minv, d))
        np.testing.assert_allclose(mahalanobis(p, c, a, b, th), want, rtol=1e-9)
    # Batched ellipses.
    c, a, b, th = rng.uniform(-5, 5, (3, 4, 2)), rng.uniform(1, 3, (3, 4)), rng.uniform(1, 3, (3, 4)), rng.normal(
        size=(3, 4))
    p = rng.normal(size=(3, 4, 2))
    d = p - c
    want = np.sqrt(np.einsum("...i,...ij,...j->...", d, np.linalg.inv(characteristic_matrix(a, b, th)), d))
    np.testing.assert_allclose(mahalanobis(p, c, a, b, th), want, rtol=1e-9)


def test_ellipse_boundary_points():
    pts = ellipse_boundary((3.0, -2.0), 5.0, 2.0, 0.0, n=4)
    np.testing.assert_allclose(pts, [[8, -2], [3, 0], [-2, -2], [3, -4]], atol=1e-12)
    pts = ellipse_boundary((0.0, 0.0), 5.0, 2.0, np.pi / 2, n=4)
    np.testing.assert_allclose(pts, [[0, 5], [-2, 0], [0, -5], [2, 0]], atol=1e-12)
    ours = _rings(np.array([1.0, 2.0]), 3.0, 1.0, 0.7, 64)[0]
    np.testing.assert_allclose(ellipse_boundary((1.0, 2.0), 3.0, 1.0, 0.7, n=64), ours, atol=1e-12)


# --------------------------------------------------------------------------
# f (Fig. 2)
# --------------------------------------------------------------------------

finite = st.floats(-1e4, 1e4, allow_nan=False)
width = st.floats(1e-3, 1e3, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(x=finite, l1=finite, l2=width)
def test_f_blend_plateaus_and_range(x, l1, l2):
    f = float(f_blend(x, l1, l2))
    assert 0.0 <= f <= 1.0
    if x <= l1:
        assert f == 1.0
    if x >= l1 + l2:
        assert f == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(x1=finite, x2=finite, l1=finite, l2=width)
def test_f_blend_monotone_and_lipschitz(x1, x2, l1, l2):
    lo, hi = min(x1, x2), max(x1, x2)
    f_lo, f_hi = float(f_blend(lo, l1, l2)), float(f_blend(hi, l1, l2))
    assert f_lo >= f_hi
    # Continuous: the cosine blend has slope at most pi / (2 l2); a step would fail.
    assert f_lo - f_hi <= np.pi / (2 * l2) * (hi - lo) + 1e-9


def test_f_blend_shape():
    x = np.linspace(60, 170, 1101)
    f = f_blend(x, 70.0, 90.0)
    assert f.shape == x.shape
    assert np.all(np.diff(f) <= 0)
    assert f_blend(115.0, 70.0, 90.0) == pytest.approx(0.5)
    assert float(f_blend(70.0 + 1e-9, 70.0, 90.0)) == pytest.approx(1.0, abs=1e-9)
    assert float(f_blend(160.0 - 1e-9, 70.0, 90.0)) == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------
# Obstacle validation
# --------------------------------------------------------------------------

SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


def _signed_area(v):
    return 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - v[:, 1] * np.roll(v[:, 0], -1))


@pytest.mark.parametrize(
    "obstacle",
    [
        SQUARE,
        SQUARE[::-1],
        SQUARE + [SQUARE[0]],  # closed ring
        SQUARE[::-1] + [SQUARE[-1]],
        np.array(SQUARE),
        Polygon(SQUARE),
        Polygon(SQUARE[::-1]),
        [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.0, 0.0)],  # closed triangle
    ],
)
def test_as_convex_polygon_accepts(obstacle):
    v = as_convex_polygon(obstacle, "rock")
    assert v.ndim == 2 and v.shape[1] == 2 and len(v) in (3, 4)
    assert _signed_area(v) > 0  # counter-clockwise
    assert Polygon(v).equals(Polygon(np.asarray(Polygon(obstacle).exterior.coords)
                                     if isinstance(obstacle, Polygon) else obstacle))


@pytest.mark.parametrize(
    ("obstacle", "words"),
    [
        ([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], "convex"),  # L shape
        ([(0, 0), (1, 1), (1, 0), (0, 1)], ""),  # bow-tie
        ([(math.cos(2 * np.pi * 2 * k / 5), math.sin(2 * np.pi * 2 * k / 5)) for k in range(5)], "self-intersecting"),
        ([(0, 0), (1, 1), (2, 2), (3, 3)], "zero area"),  # collinear
        ([(0, 0), (1, 1), (2, 2)], "zero area"),
        ([(0, 0), (1, 0)], "3 vertices"),
        ([(0, 0), (1, 0), (float("nan"), 1)], "finite"),
        ([(0, 0), (1, 0), (1, 0), (1, 1), (0, 1)], "repeated"),
        ([(0, 0), (1, 0), (1, 1), (1, 1), (0, 1)], "repeated"),
        (Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (2, 1), (2, 2)]]), "holes"),
    ],
)
def test_as_convex_polygon_rejects(obstacle, words):
    with pytest.raises(ValueError, match="rock 7") as err:
        as_convex_polygon(obstacle, "rock 7")
    assert words in str(err.value)


def test_as_convex_polygon_shapely_star_and_bowtie():
    star = Polygon([(math.cos(2 * np.pi * 2 * k / 5), math.sin(2 * np.pi * 2 * k / 5)) for k in range(5)])
    with pytest.raises(ValueError, match="obstacle"):
        as_convex_polygon(star)
    with pytest.raises(ValueError, match="obstacle"):
        as_convex_polygon(Polygon([(0, 0), (1, 1), (1, 0), (0, 1)]))


def test_as_convex_polygon_keeps_vertex_near_first_at_large_coordinates():
    """An open ring whose last vertex is merely *close* to the first must keep it.

    BUG (geometry.py, as_convex_polygon): ``np.allclose(v[0], v[-1])`` uses the
    default rtol=1e-5, i.e. ~1 m at 1e5 m coordinates (2 cm at 2 km), so a valid
    convex quadrilateral loses its last vertex and the area is silently wrong.
    """
    q = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.5, 0.9]])
    assert len(as_convex_polygon(q)) == 4  # at the origin: fine
    v = as_convex_polygon(q + 1e5)
    assert len(v) == 4
    assert _shoelace(v) == pytest.approx(_shoelace(q), rel=1e-9)


# --------------------------------------------------------------------------
# Property test
# --------------------------------------------------------------------------

coord = st.floats(-100, 100, allow_nan=False)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    pts=st.lists(st.tuples(coord, coord), min_size=3, max_size=12),
    cx=coord, cy=coord,
    a=st.floats(0.5, 150), b=st.floats(0.5, 150), theta=st.floats(-7, 7),
    flip=st.booleans(),
)
def test_property_area_bounds_and_bracket(pts, cx, cy, a, b, theta, flip):
    hull = shapely.MultiPoint(pts).convex_hull
    assume(hull.geom_type == "Polygon" and hull.area > 1e-3)
    try:
        v = as_convex_polygon(hull, "hull")
    except ValueError:
        assume(False)
    if flip:
        v = v[::-1]
    c = np.array([cx, cy])
    got = ellipse_polygon_intersection_area(c, a, b, theta, v)
    assert 0.0 <= got <= min(np.pi * a * b, hull.area) * (1 + 1e-12)
    lo, hi = _bracket(c, a, b, theta, [v], n=1024)
    _assert_in_bracket(np.array([got]), lo, hi, [a], [b], [v])
