"""Ellipse geometry: eq. (1), (2), (16), the blend function f (Fig. 2), and the
exact area of an ellipse intersected with a convex polygon.

All functions broadcast over leading batch dimensions.  Ellipses are given by
centre ``(..., 2)`` [m], semi-axes ``a, b`` [m] and orientation ``theta`` [rad]
of the first axis from the x axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def rotation(theta: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 2, 2)`` for angles ``theta`` [rad]."""
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def characteristic_matrix(a: ArrayLike, b: ArrayLike, theta: ArrayLike) -> FloatArray:
    """M = R diag(a^2, b^2) R^T, eq. (2), shape ``(..., 2, 2)`` [m^2]."""
    r = rotation(theta)
    d = np.stack([np.asarray(a, float) ** 2, np.asarray(b, float) ** 2], -1)
    return (r * d[..., None, :]) @ np.swapaxes(r, -1, -2)


def mahalanobis(p: ArrayLike, center: ArrayLike, a: ArrayLike, b: ArrayLike, theta: ArrayLike) -> FloatArray:
    """d_M(p) = sqrt((p - p_c)^T M^-1 (p - p_c)), eq. (16) with M^-1 (docs/model.md §UAV layer).

    Dimensionless: 1 on the ellipse boundary, < 1 inside.  Computed in the
    ellipse frame (rotate by -theta, scale by 1/a, 1/b), where the ellipse is the unit circle.
    """
    p, center = np.asarray(p, float), np.asarray(center, float)
    dx, dy = p[..., 0] - center[..., 0], p[..., 1] - center[..., 1]
    c, s = np.cos(theta), np.sin(theta)
    u = (c * dx + s * dy) / a
    v = (-s * dx + c * dy) / b
    return np.sqrt(u * u + v * v)


def f_blend(x: ArrayLike, l_start: ArrayLike, l_width: ArrayLike) -> FloatArray:
    """The weighting function f of Fig. 2: 1 for x <= l_start, 0 for x >= l_start + l_width,
    a cosine blend in between (C1-continuous)."""
    s = np.minimum(np.maximum((np.asarray(x, float) - l_start) / l_width, 0.0), 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * s))


# --------------------------------------------------------------------------
# Polygons
# --------------------------------------------------------------------------

def as_convex_polygon(obstacle: Any, name: str = "obstacle") -> FloatArray:
    """Validate one convex obstacle and return its vertices ``(V, 2)``, counter-clockwise.

    Accepts a vertex list/array or a shapely Polygon.  Raises ``ValueError``
    naming the obstacle when it is degenerate, self-intersecting or non-convex:
    the exact area below is only used for convex obstacles (paper, Section II.C).
    """
    if hasattr(obstacle, "exterior"):  # shapely Polygon
        if len(obstacle.interiors):
            raise ValueError(f"{name}: polygons with holes are not supported")
        obstacle = np.asarray(obstacle.exterior.coords)[:-1]
    v = np.asarray(obstacle, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
        raise ValueError(f"{name}: expected at least 3 vertices of shape (V, 2), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: vertices must be finite")
    if len(v) > 3 and np.array_equal(v[0], v[-1]):
        v = v[:-1]  # explicitly closed ring
    e = np.roll(v, -1, axis=0) - v
    if np.any(np.hypot(e[:, 0], e[:, 1]) == 0):
        raise ValueError(f"{name}: repeated consecutive vertices")
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    area2 = np.sum(v[:, 0] * np.roll(v, -1, 0)[:, 1] - v[:, 1] * np.roll(v, -1, 0)[:, 0])
    scale = np.max(np.abs(e)) ** 2
    if abs(area2) <= 1e-12 * scale * len(v):
        raise ValueError(f"{name}: polygon has zero area")
    sign = np.sign(area2)
    if np.any(cross * sign < -1e-12 * scale):
        raise ValueError(f"{name}: polygon is not convex (or its vertices are not in boundary order)")
    # Every turn has the same sign; winding more than once means a star (self-intersecting).
    heading = np.arctan2(e[:, 1], e[:, 0])
    total_turn = np.sum(np.abs(np.angle(np.exp(1j * (np.roll(heading, -1) - heading)))))
    if total_turn > 2 * np.pi + 1e-6:
        raise ValueError(f"{name}: polygon is self-intersecting")
    return v if sign > 0 else v[::-1].copy()


def pack_polygons(polygons: Sequence[ArrayLike]) -> FloatArray:
    """Stack polygons with different vertex counts into ``(L, Vmax, 2)``.

    Short polygons are padded by repeating their last vertex: the padding adds
    zero-length edges, which contribute nothing to any area below.
    """
    if len(polygons) == 0:
        return np.zeros((0, 3, 2))
    vmax = max(len(p) for p in polygons)
    out = np.empty((len(polygons), vmax, 2))
    for i, p in enumerate(polygons):
        p = np.asarray(p, float)
        out[i, : len(p)] = p
        out[i, len(p):] = p[-1]
    return out


# --------------------------------------------------------------------------
# Exact area of ellipse ∩ polygon
# --------------------------------------------------------------------------

def _sector(px: FloatArray, py: FloatArray, qx: FloatArray, qy: FloatArray) -> FloatArray:
    """Signed area of the unit-disc sector between directions p and q."""
    return 0.5 * np.arctan2(px * qy - py * qx, px * qx + py * qy)


def unit_disc_polygon_area(vertices: FloatArray) -> FloatArray:
    """Signed area of (unit disc ∩ polygon) for polygons ``(..., V, 2)``.

    Sums, over the edges, the signed area of the disc ∩ triangle (origin, A, B):
    each edge is split where it crosses the circle; pieces inside contribute a
    triangle, pieces outside a circular sector.  Exact for any simple polygon.
    """
    return _unit_disc_area_xy(vertices[..., 0], vertices[..., 1])


def _unit_disc_area_xy(ax: FloatArray, ay: FloatArray) -> FloatArray:
    # Components kept apart: sums over a length-2 axis are slow in numpy.
    bx, by = np.roll(ax, -1, axis=-1), np.roll(ay, -1, axis=-1)
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    ad = ax * dx + ay * dy
    disc = ad * ad - dd * (ax * ax + ay * ay - 1.0)
    # inv = 0 where the line misses the circle: then t1 = t2 = 0 and the edge is one sector.
    sq = np.sqrt(np.maximum(disc, 0.0))
    inv = np.divide(1.0, dd, out=np.zeros_like(dd), where=(disc > 0) & (dd > 0))
    t1 = np.clip((-ad - sq) * inv, 0.0, 1.0)
    t2 = np.clip((-ad + sq) * inv, 0.0, 1.0)
    # t1 = 0 gives p1 = a exactly (so the first sector is exactly 0), but t2 = 1 does not give
    # b exactly: use b itself, which matters for the sector when b is near the centre.
    p1x, p1y = ax + t1 * dx, ay + t1 * dy
    p2x, p2y = np.where(t2 >= 1, bx, ax + t2 * dx), np.where(t2 >= 1, by, ay + t2 * dy)
    # The last sector only for non-empty pieces: atan2 of two (near-)zero vectors is arbitrary.
    s2 = np.where((t2 < 1) & (dd > 0), _sector(p2x, p2y, bx, by), 0.0)
    area = _sector(ax, ay, p1x, p1y) + 0.5 * (p1x * p2y - p1y * p2x) + s2
    return np.sum(area, -1)


def ellipse_polygon_intersection_areas(
    center: ArrayLike, a: ArrayLike, b: ArrayLike, theta: ArrayLike, polygons: ArrayLike
) -> FloatArray:
    """Exact intersection areas [m^2] of ellipses with polygons, vectorized.

    ``center`` is ``(..., 2)`` and ``a, b, theta`` broadcast to ``(...)``;
    ``polygons`` is ``(L, V, 2)`` (shared by every ellipse; see
    :func:`pack_polygons`) or ``(..., L, V, 2)``.  Returns ``(..., L)``.
    Pairs whose axis-aligned bounding boxes do not meet are skipped (area 0).
    """
    center = np.asarray(center, float)
    polys = np.asarray(polygons, float)
    batch = np.broadcast_shapes(center.shape[:-1], np.shape(a), np.shape(b), np.shape(theta), polys.shape[:-3])
    L, V = polys.shape[-3], polys.shape[-2]
    out = np.zeros(batch + (L,))
    if L == 0 or out.size == 0:
        return out
    shape = batch + (L,)
    cx = np.broadcast_to(center[..., 0, None], shape).reshape(-1)
    cy = np.broadcast_to(center[..., 1, None], shape).reshape(-1)
    aa = np.broadcast_to(np.asarray(a, float)[..., None], shape).reshape(-1)
    bb = np.broadcast_to(np.asarray(b, float)[..., None], shape).reshape(-1)
    tt = np.broadcast_to(np.asarray(theta, float)[..., None], shape).reshape(-1)
    c, s = np.cos(tt), np.sin(tt)
    hx, hy = np.hypot(aa * c, bb * s), np.hypot(aa * s, bb * c)  # ellipse AABB half-sizes
    lo = np.broadcast_to(polys.min(axis=-2), shape + (2,)).reshape(-1, 2)
    hi = np.broadcast_to(polys.max(axis=-2), shape + (2,)).reshape(-1, 2)
    near = (cx + hx > lo[:, 0]) & (cx - hx < hi[:, 0]) & (cy + hy > lo[:, 1]) & (cy - hy < hi[:, 1])
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return out
    # Every pair near (typical in a batch of overlapping candidates): slices, no gathers.
    sel: slice | NDArray[np.intp] = slice(None) if idx.size == near.size else idx
    if polys.ndim == 3:
        vx, vy = polys[..., 0][idx % L], polys[..., 1][idx % L]
    else:
        flat = np.broadcast_to(polys, shape + (V, 2)).reshape(-1, V, 2)
        vx, vy = flat[sel, :, 0], flat[sel, :, 1]
    ci, si, ai, bi = c[sel, None], s[sel, None], aa[sel, None], bb[sel, None]
    px, py = vx - cx[sel, None], vy - cy[sel, None]
    u = (ci * px + si * py) / ai
    v = (ci * py - si * px) / bi
    out.reshape(-1)[sel] = aa[sel] * bb[sel] * np.abs(_unit_disc_area_xy(u, v))
    return out


def ellipse_polygon_intersection_area(
    center: ArrayLike, a: float, b: float, theta: float, vertices: ArrayLike
) -> float:
    """Exact area [m^2] of the ellipse (centre, semi-axes a, b, orientation theta)
    intersected with one convex polygon given by its vertices ``(V, 2)``."""
    poly = np.asarray(vertices, float)[None]
    return float(ellipse_polygon_intersection_areas(center, a, b, theta, poly)[..., 0])


def ellipse_boundary(center: ArrayLike, a: float, b: float, theta: float, n: int = 64) -> FloatArray:
    """``n`` points on the ellipse boundary ``(n, 2)`` [m], for drawing and tests."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    local = np.stack([a * np.cos(t), b * np.sin(t)], -1)
    return local @ rotation(theta).T + np.asarray(center, float)
