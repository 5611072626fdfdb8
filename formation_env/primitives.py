"""The compiled primitives: each formula the numba kernels share, written once.

The simulator's step kernel (:mod:`formation_env.simulator`), the UAV-MPC kernels
(:mod:`baselines.uav_mpc`) and the structure kernel call these scalar functions;
the numpy references (:mod:`formation_env.dynamics`, :mod:`formation_env.geometry`,
:mod:`formation_env.costs`, :mod:`formation_env.observation`) do not: they stay the
independent oracle that tests/test_primitives.py checks each primitive against.

Every primitive is inlined into its caller at numba's IR level (``inline="always"``),
so it is compiled with the caller's flags (the simulator's ``fastmath`` and
``error_model``) and costs no call: switching a kernel to a primitive leaves its
arithmetic, operation by operation, as it was.  Scalars in, scalars (or tuples) out:
no array is allocated.  Units as in the references: m, m/s, rad, s.

The last section holds the numpy form of the convex-polygon geometry (vectorised over points,
not compiled) that the planners and the scenario's validation share: the guidance's clearance
grid, its bottleneck axes and the start/target check (:func:`polygon_edges` and its reductions).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numba as nb
import numpy as np
from numpy.typing import NDArray

_inline = nb.njit(cache=True, inline="always")


# --------------------------------------------------------------------------
# Scalars
# --------------------------------------------------------------------------

@_inline
def clip(x: float, lo: float, hi: float) -> float:
    """``min(max(x, lo), hi)`` (``np.clip`` for one value)."""
    return min(max(x, lo), hi)


@_inline
def wrap_angle(x: float) -> float:
    """``x`` [rad] wrapped to (-pi, pi]: ``pi - (pi - x) mod 2 pi``, as :func:`formation_env.dynamics.wrap_angle`
    (Python's float ``%`` is numpy's ``mod``: the sign of the divisor).  Where ``pi - x`` is already in
    [0, 2 pi) the modulo returns it unchanged, so it is skipped there (the same value, without an fmod)."""
    y = math.pi - x
    if 0.0 <= y < 2.0 * math.pi:
        return math.pi - y
    return math.pi - y % (2.0 * math.pi)


@_inline
def blend(x: float, start: float, width: float) -> float:
    """The weighting function f of Fig. 2 (:func:`formation_env.geometry.f_blend`): 1 for
    ``x <= start``, 0 for ``x >= start + width``, a cosine in between.  The 1 and 0 outside the
    blend are exact (cos 0 = 1 and cos(pi) = -1 in floating point); the branches skip the
    cosine outside the blend: below ``start`` (J_n2's f(d_M, l3, l4)) and beyond it (J_abmin's
    f(a, l1, l2) at the nominal axes) (docs/model.md §Compiled primitives)."""
    s = clip((x - start) / width, 0.0, 1.0)
    if s == 0.0:
        return 1.0
    if s == 1.0:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * s))


# --------------------------------------------------------------------------
# Dynamics: eq. (3) and eq. (13)
# --------------------------------------------------------------------------

@_inline
def structure_step(x: float, y: float, v: float, alpha: float, theta: float, a: float, b: float,
                   u_v: float, u_alpha: float, u_theta: float, u_a: float, u_b: float,
                   dt: float, v_min: float, v_max: float, axis_min: float):
    """One step of eq. (3) (:func:`formation_env.dynamics.structure_step`): the state
    ``(x_c, y_c, v_c, alpha_c, theta, a, b)`` after the inputs ``(u_v, u_alpha, u_theta, u_a, u_b)``;
    ``v_c`` stays in ``[v_min, v_max]``, the semi-axes ``>= axis_min``."""
    return (x + dt * v * math.cos(alpha), y + dt * v * math.sin(alpha), clip(v + dt * u_v, v_min, v_max),
            alpha + dt * u_alpha, theta + dt * u_theta, max(a + dt * u_a, axis_min), max(b + dt * u_b, axis_min))


@_inline
def uav_move(x: float, y: float, v: float, c: float, s: float, u1: float, dt: float, v_min: float,
             v_max: float):
    """Position and speed of eq. (13) for the heading given as ``c, s = cos alpha, sin alpha``
    (a kernel that carries the heading as a rotation calls this; :func:`uav_step` otherwise):
    ``(x + dt v cos alpha, y + dt v sin alpha, clip(v + dt u1, v_min, v_max))``."""
    return x + dt * v * c, y + dt * v * s, clip(v + dt * u1, v_min, v_max)


@_inline
def uav_step(x: float, y: float, v: float, alpha: float, u1: float, u2: float, dt: float, v_min: float,
             v_max: float):
    """One step of eq. (13) (:func:`formation_env.dynamics.uav_step`): ``(x, y, v, alpha)`` after
    ``(u1, u2)``, the speed clipped to ``[v_min, v_max]``, the heading wrapped to (-pi, pi]."""
    x1, y1, v1 = uav_move(x, y, v, math.cos(alpha), math.sin(alpha), u1, dt, v_min, v_max)
    return x1, y1, v1, wrap_angle(alpha + dt * u2)


# --------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------

@_inline
def mahalanobis(px: float, py: float, cx: float, cy: float, c: float, s: float, a: float, b: float) -> float:
    """d_M of eq. (16) (:func:`formation_env.geometry.mahalanobis`) of ``(px, py)`` to the ellipse of
    centre ``(cx, cy)``, semi-axes ``a, b`` and orientation ``c, s = cos theta, sin theta``."""
    dx, dy = px - cx, py - cy
    u = (c * dx + s * dy) / a
    w = (-s * dx + c * dy) / b
    return math.sqrt(u * u + w * w)


@_inline
def ellipse_half_extents(a: float, b: float, c: float, s: float):
    """Half-sizes ``(hx, hy)`` [m] of the axis-aligned bounding box of the ellipse with semi-axes
    ``a, b`` and orientation ``c, s = cos theta, sin theta``."""
    return math.sqrt((a * c) ** 2 + (b * s) ** 2), math.sqrt((a * s) ** 2 + (b * c) ** 2)


@_inline
def edge_cross(vx: float, vy: float, wx: float, wy: float, px: float, py: float) -> float:
    """``(w - v) x (p - v)``: positive when ``p`` is left of the edge ``v -> w`` (inside, for a CCW polygon)."""
    return (wx - vx) * (py - vy) - (wy - vy) * (px - vx)


@_inline
def in_convex_polygon(px: float, py: float, polys, j: int, nv: int) -> bool:
    """Whether ``(px, py)`` lies in (or on) the convex CCW polygon ``polys[j, :nv]`` of packed polygons
    ``(P, V, 2)`` (:func:`formation_env.observation.points_in_convex_polygons`): left of or on every edge."""
    vx, vy = polys[j, nv - 1, 0], polys[j, nv - 1, 1]
    for k in range(nv):
        wx, wy = polys[j, k, 0], polys[j, k, 1]
        if edge_cross(vx, vy, wx, wy, px, py) < 0.0:
            return False
        vx, vy = wx, wy
    return True


@_inline
def segment_closest(px: float, py: float, vx: float, vy: float, ex: float, ey: float):
    """The point of the segment ``v + t e``, ``t`` in [0, 1], closest to ``(px, py)`` (the projection
    clamped; dividing only when it falls inside the segment, so 0 and 1 are exact)."""
    rx, ry = px - vx, py - vy
    ee = ex * ex + ey * ey
    proj = rx * ex + ry * ey
    t = 0.0 if (proj <= 0.0 or ee <= 0.0) else (1.0 if proj >= ee else proj / ee)
    return vx + t * ex, vy + t * ey


@_inline
def closest_point_convex(px: float, py: float, polys, j: int, nv: int):
    """The point of the convex CCW polygon ``polys[j, :nv]`` (packed polygons ``(P, V, 2)``, indexed
    rather than sliced: no array view per call) closest to ``(px, py)``:
    ``(inside, squared distance, qx, qy)`` (inside or on it: the point itself, distance 0), as
    :func:`formation_env.observation.closest_points_on_polygons` (the first of equally close edges wins)."""
    inside, best = True, math.inf
    bx, by = px, py
    vx, vy = polys[j, 0, 0], polys[j, 0, 1]
    for k in range(nv):
        kn = k + 1 if k + 1 < nv else 0
        wx, wy = polys[j, kn, 0], polys[j, kn, 1]
        cross = edge_cross(vx, vy, wx, wy, px, py)
        # Outside a convex polygon the closest point lies on an edge the point is outside of
        # (or on the line of): the edges it is strictly inside of are skipped.
        if cross <= 0.0:
            if cross < 0.0:
                inside = False
            cx, cy = segment_closest(px, py, vx, vy, wx - vx, wy - vy)
            d = (px - cx) ** 2 + (py - cy) ** 2
            if d < best:
                best, bx, by = d, cx, cy
        vx, vy = wx, wy
    if inside:
        return True, 0.0, px, py
    return False, best, bx, by


@_inline
def closest_point_edges(px: float, py: float, edges, j: int, nv: int):
    """What :func:`closest_point_convex` gives for polygon ``j``, from its edge table ``edges[j, :nv]``
    (packed ``(P, V, 4)``: per edge ``v -> w`` the row ``v_x, v_y, e_x, e_y`` with ``e = w - v``, as
    :func:`formation_env.simulator.edge_table` computes it): the same operations on the same values, less
    the edge vector's two subtractions and the next vertex's wrapped index per edge."""
    inside, best = True, math.inf
    bx, by = px, py
    for k in range(nv):
        vx, vy, ex, ey = edges[j, k, 0], edges[j, k, 1], edges[j, k, 2], edges[j, k, 3]
        cross = ex * (py - vy) - ey * (px - vx)  # edge_cross
        if cross <= 0.0:  # as closest_point_convex: only the edges the point is outside of (or on the line of)
            if cross < 0.0:
                inside = False
            cx, cy = segment_closest(px, py, vx, vy, ex, ey)
            d = (px - cx) ** 2 + (py - cy) ** 2
            if d < best:  # strictly: the first of equally close edges wins
                best, bx, by = d, cx, cy
    if inside:
        return True, 0.0, px, py
    return False, best, bx, by


@_inline
def disc_segment(ax: float, ay: float, dx: float, dy: float):
    """Where the segment ``a + t d``, ``t`` in [0, 1], lies in the unit disc: ``(t1, t2)`` clipped to
    [0, 1] (the piece inside is ``t1 < t < t2``), ``(0, 0)`` when its line misses the circle or
    ``d = 0`` (as :func:`formation_env.geometry.unit_disc_polygon_area` splits each edge)."""
    dd = dx * dx + dy * dy
    ad = ax * dx + ay * dy
    disc = ad * ad - dd * (ax * ax + ay * ay - 1.0)
    if not (disc > 0 and dd > 0):
        return 0.0, 0.0
    sq = math.sqrt(disc)
    return clip((-ad - sq) / dd, 0.0, 1.0), clip((-ad + sq) / dd, 0.0, 1.0)


@_inline
def sector(px: float, py: float, qx: float, qy: float) -> float:
    """Signed area of the unit-disc sector between the directions ``p`` and ``q``."""
    return 0.5 * math.atan2(px * qy - py * qx, px * qx + py * qy)


# --------------------------------------------------------------------------
# Per-step cost terms, unweighted (formation_env.costs sums them over the horizon)
# --------------------------------------------------------------------------

@_inline
def g(d_M: float) -> float:
    """Eq. (18), J_t's summand: ``d_M`` outside the ellipse, ``d_M - 1`` inside (:func:`formation_env.costs.g`)."""
    return d_M if d_M > 1.0 else d_M - 1.0


@_inline
def j_n1_step(v: float, v_ref: float) -> float:
    """Eq. (22)'s summand ``(v - v_ref)^2`` [m^2/s^2]."""
    return (v - v_ref) ** 2


@_inline
def j_n2_step(d_M: float, heading_err: float, l3: float, l4: float) -> float:
    """Eq. (23, 24)'s summand ``f(d_M, l3, l4) wrap(alpha - alpha_c)^2`` (``heading_err`` unwrapped)."""
    e = wrap_angle(heading_err)
    return blend(d_M, l3, l4) * e**2


@_inline
def j_u_step(u1: float, u2: float) -> float:
    """Eq. (21)'s summand ``u1^2 + u2^2``."""
    return u1**2 + u2**2


@_inline
def constraint_penalty(clearance: float, limit: float, weight: float) -> float:
    """One entry of :func:`formation_env.costs.J_constraint` (before ``w``): ``weight (1 + depth)``
    when ``clearance < limit``, ``depth = (limit - clearance) / max(limit, 1e-9)``; 0 otherwise."""
    if clearance < limit:
        return weight * (1.0 + (limit - clearance) / max(limit, 1e-9))
    return 0.0


@_inline
def structure_step_terms(x: float, y: float, a: float, b: float, gx: float, gy: float, area0: float,
                         a0: float, b0: float, l1: float, l2: float):
    """The unweighted summands of J_target, J_v, J_ab and J_abmin (eq. 7 to 10) at one predicted
    structure state (centre ``x, y``, semi-axes ``a, b``) with the target point ``(gx, gy)``."""
    dx, dy = x - gx, y - gy
    return (math.sqrt(dx * dx + dy * dy), abs(math.pi * a * b - area0), abs(a - a0) / a0 + abs(b - b0) / b0,
            blend(a, l1, l2) + blend(b, l1, l2))


@_inline
def nearest_insert(dist, j: int, k: int, order, kept: int) -> int:
    """One step of :func:`nearest_first`: offer ``dist[j]`` to the ``kept`` indices in ``order`` (ascending,
    at most ``k``); returns the new count.  Offering ``j = 0 .. n-1`` in turn gives exactly what
    ``nearest_first(dist, n, k, order)`` gives, and an index never offered is as one that is not kept
    (a caller that proves an index cannot be kept skips it: the simulator's obstacle culling)."""
    if k <= 0:
        return 0
    d = dist[j]
    if kept == k and not d < dist[order[k - 1]]:
        return kept  # full, and not nearer than the last kept (ties keep the lower index)
    pos = kept if kept < k else k - 1
    while pos > 0 and d < dist[order[pos - 1]]:
        order[pos] = order[pos - 1]
        pos -= 1
    order[pos] = j
    return kept + 1 if kept < k else kept


@_inline
def nearest_first(dist, n: int, k: int, order) -> int:
    """Indices of the ``min(k, n)`` smallest of ``dist[:n]`` into ``order``, ascending, ties by index
    (what a stable argsort keeps); returns their count (the neighbour and obstacle slots' order)."""
    kept = 0
    if k <= 0:
        return 0
    for j in range(n):
        kept = nearest_insert(dist, j, k, order, kept)
    return kept


@_inline
def rank_first(dist, n: int, k: int, order) -> int:
    """What :func:`nearest_first` gives (the same indices in the same order, the same count), by ranks: each
    index's rank is the count of those nearer or as near with a lower index, and the ranks below ``k`` are
    kept.  No data-dependent branch (the insertion sort mispredicts on every swap; n^2 compares are cheaper
    for the few neighbour slots); a NaN distance (no total order) falls back on :func:`nearest_first`.
    :func:`rank_first_padded` without padding."""
    return rank_first_padded(dist, n, n, k, order)


@_inline
def rank_first_padded(dist, n: int, w: int, k: int, order) -> int:
    """What :func:`rank_first` gives for ``dist[:n]``, where ``dist[n:w]`` hold ``+inf``: the compare loop
    runs over all ``w`` entries (``w`` a multiple of the vector width, so no scalar remainder loop; an
    infinite entry past ``n`` is neither nearer than a distance nor before it in index, so it adds nothing
    to a rank).  A NaN distance falls back on :func:`nearest_first`, as there."""
    if k <= 0:
        return 0
    nan = False
    for j in range(n):
        nan = nan | (not dist[j] == dist[j])
    if nan:
        return nearest_first(dist, n, k, order)
    for j in range(n):
        d = dist[j]
        r = 0
        for m in range(w):
            r += (dist[m] < d) | ((dist[m] == d) & (m < j))
        if r < k:
            order[r] = j
    return min(n, k)


# --------------------------------------------------------------------------
# Convex polygons in numpy, vectorised over points (the planners and the validation)
# --------------------------------------------------------------------------

def polygon_edges(x, y, poly: NDArray[np.float64]) -> Iterator[tuple]:
    """Per edge ``v -> w`` of the convex CCW polygon ``poly`` ``(V, 2)``, seen from the points
    ``(x, y)`` [m] (arrays of one shape, or scalars): ``(v, e, t, cross, dist)``, with ``e = w - v``,
    ``t`` in [0, 1] the projection clamped to the edge (its closest point is ``v + t e``), ``cross``
    as :func:`edge_cross` (> 0 left of the edge: inside for every edge) and ``dist`` [m] the
    distance to that closest point.  The one numpy definition behind the reductions below."""
    for v, w in zip(poly, np.roll(poly, -1, 0), strict=True):
        e = w - v
        rx, ry = x - v[0], y - v[1]
        t = np.clip((rx * e[0] + ry * e[1]) / max(e @ e, 1e-12), 0.0, 1.0)
        yield v, e, t, e[0] * ry - e[1] * rx, np.hypot(rx - t * e[0], ry - t * e[1])


def polygon_distance(x, y, poly: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance [m] of the points ``(x, y)`` to the convex CCW polygon ``poly`` (0 inside or on it)."""
    out = np.full(np.shape(x), np.inf)
    inside = np.ones(np.shape(x), bool)
    for _, _, _, cross, dist in polygon_edges(x, y, poly):
        inside &= cross >= 0
        out = np.minimum(out, dist)
    return np.where(inside, 0.0, out)


def polygon_closest(p: NDArray[np.float64], poly: NDArray[np.float64]) -> NDArray[np.float64]:
    """The point ``(2,)`` of the boundary of the convex CCW polygon ``poly`` closest to ``p`` ``(2,)``
    (the first of equally close edges wins)."""
    best, q = math.inf, p
    for v, e, t, _, _ in polygon_edges(p[0], p[1], poly):
        c = v + t * e
        dist = np.hypot(c[0] - p[0], c[1] - p[1])  # the candidate's own distance: at a vertex both edges tie
        if dist < best:
            best, q = dist, c
    return q


def polygon_contains(p: NDArray[np.float64], poly: NDArray[np.float64]) -> bool:
    """Whether ``p`` ``(2,)`` lies strictly inside the convex CCW polygon ``poly`` (its boundary excluded)."""
    return all(cross > 0 for _, _, _, cross, _ in polygon_edges(p[0], p[1], poly))


# --------------------------------------------------------------------------
# Clearance to many convex polygons, compiled (the guidance's grid, path and segment checks)
# --------------------------------------------------------------------------

def polygon_edge_table(polys: tuple[NDArray[np.float64], ...] | list[NDArray[np.float64]]
                       ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Per edge of every convex CCW polygon: a row ``(v_x, v_y, e_x, e_y, max(e @ e, 1e-12))`` ``(E, 5)``
    (the edge ``v -> v + e``), and the row where each polygon starts ``(L + 1,)``.  The same numpy
    operations as :func:`polygon_edges` (numpy's ``e @ e``, not a recomputed sum), so that
    :func:`polygons_clearance` is :func:`polygon_distance` bit for bit."""
    rows: list[tuple[float, float, float, float, float]] = []
    starts = [0]
    for poly in polys:
        poly = np.asarray(poly, np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 1:
            raise ValueError(f"a polygon must be a (V, 2) array with V >= 1, got shape {poly.shape}")
        for v, w in zip(poly, np.roll(poly, -1, 0), strict=True):
            e = w - v
            rows.append((float(v[0]), float(v[1]), float(e[0]), float(e[1]), float(max(e @ e, 1e-12))))
        starts.append(len(rows))
    return np.array(rows, np.float64).reshape(-1, 5), np.array(starts, np.int64)


#: Squared distances within this relative margin of the smallest may round to the same (or a
#: smaller) hypot: those candidates get their hypot computed; the rest cannot be the minimum
#: (the squared sum is within 3 ulp, the hypot within 1 ulp of the exact value).
_SQ_MARGIN = 1e-9


@nb.njit(cache=True, inline="always")
def _polygon_sq(px, py, table, j0, j1):  # pragma: no cover - compiled
    """``(smallest squared edge distance, inside)`` of the point to one polygon's edges ``j0:j1``."""
    ins = True
    m = np.inf
    for j in range(j0, j1):
        vx, vy, ex, ey, den = table[j, 0], table[j, 1], table[j, 2], table[j, 3], table[j, 4]
        rx, ry = px - vx, py - vy
        t = min(max((rx * ex + ry * ey) / den, 0.0), 1.0)
        if not ex * ry - ey * rx >= 0.0:
            ins = False
        dx, dy = rx - t * ex, ry - t * ey
        m = min(m, dx * dx + dy * dy)
    return m, ins


@nb.njit(cache=True, inline="always")
def _point_clearance(px, py, table, starts, box, scale, osq, inside):  # pragma: no cover - compiled
    """``(distance, owner)`` of the point to the polygons of ``table, starts`` (the first nearest);
    ``box`` ``(L, 4)`` their bounding boxes, ``scale`` the largest coordinate or edge component in
    ``table``, ``osq`` ``(L,)`` and ``inside`` ``(L,)`` scratch.

    The per-edge operations of :func:`polygon_edges`, with the hypot (the costly part) only where the
    squared distance may give the minimum.  A polygon whose bounding box is farther than the nearest
    polygon found so far, by ``_SQ_MARGIN`` relative and ``1e-12 * scale`` absolute (far beyond the
    rounding of a computed distance, a few ulp of the coordinates), is skipped: its distance cannot
    be the smallest, nor 0."""
    L = starts.shape[0] - 1
    slack = 1e-12 * (scale + abs(px) + abs(py))
    first, lb_first = 0, np.inf
    for o in range(L):  # the polygon with the nearest bounding box first: it prunes the most
        dx = max(box[o, 0] - px, 0.0, px - box[o, 1])
        dy = max(box[o, 2] - py, 0.0, py - box[o, 3])
        osq[o] = dx * dx + dy * dy  # the lower bound, until the polygon is measured
        if osq[o] < lb_first:
            first, lb_first = o, osq[o]
    m, ins = _polygon_sq(px, py, table, starts[first], starts[first + 1])
    inside[first] = ins
    best = 0.0 if ins else m
    osq[first] = best
    lim = (math.sqrt(best) * (1.0 + _SQ_MARGIN) + slack) ** 2
    for o in range(L):
        if o == first:
            continue
        if osq[o] > lim:
            osq[o] = np.inf  # skipped: farther than the minimum
            inside[o] = False
            continue
        m, ins = _polygon_sq(px, py, table, starts[o], starts[o + 1])
        inside[o] = ins
        osq[o] = 0.0 if ins else m
        if osq[o] < best:
            best = osq[o]
            lim = (math.sqrt(best) * (1.0 + _SQ_MARGIN) + slack) ** 2
    thr = best * (1.0 + _SQ_MARGIN)
    dist, owner = np.inf, -1
    for o in range(L):
        if osq[o] > thr:
            continue
        if inside[o]:
            d = 0.0
        else:
            d = np.inf
            for j in range(starts[o], starts[o + 1]):
                vx, vy, ex, ey, den = table[j, 0], table[j, 1], table[j, 2], table[j, 3], table[j, 4]
                rx, ry = px - vx, py - vy
                t = min(max((rx * ex + ry * ey) / den, 0.0), 1.0)
                dx, dy = rx - t * ex, ry - t * ey
                if dx * dx + dy * dy <= thr:
                    d = min(d, math.hypot(dx, dy))
        if d < dist or owner < 0:
            dist, owner = d, o
    return dist, owner


@nb.njit(cache=True)
def _boxes(table, starts):  # pragma: no cover - compiled
    L = starts.shape[0] - 1
    box = np.empty((L, 4))
    for o in range(L):
        box[o, 0], box[o, 1] = np.inf, -np.inf
        box[o, 2], box[o, 3] = np.inf, -np.inf
        for j in range(starts[o], starts[o + 1]):
            box[o, 0], box[o, 1] = min(box[o, 0], table[j, 0]), max(box[o, 1], table[j, 0])
            box[o, 2], box[o, 3] = min(box[o, 2], table[j, 1]), max(box[o, 3], table[j, 1])
    return box


@nb.njit(cache=True)
def _clearance_kernel(x, y, table, starts, dist, owner):  # pragma: no cover - compiled
    L = starts.shape[0] - 1
    osq = np.empty(L)
    inside = np.empty(L, np.bool_)
    box = _boxes(table, starts)
    scale = np.abs(table[:, :4]).max()
    for k in range(x.shape[0]):
        dist[k], owner[k] = _point_clearance(x[k], y[k], table, starts, box, scale, osq, inside)


@nb.njit(cache=True)
def _clearance_at_least_kernel(x, y, table, starts, need):  # pragma: no cover - compiled
    L = starts.shape[0] - 1
    osq = np.empty(L)
    inside = np.empty(L, np.bool_)
    box = _boxes(table, starts)
    scale = np.abs(table[:, :4]).max()
    for k in range(x.shape[0]):
        d, _ = _point_clearance(x[k], y[k], table, starts, box, scale, osq, inside)
        if not d >= need:
            return False
    return True


def _edge_args(x, y, table: NDArray[np.float64], starts: NDArray[np.int64]) -> tuple:
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"x and y must have one shape, got {x.shape} and {y.shape}")
    if len(starts) < 2:
        raise ValueError("polygons_clearance needs at least one polygon")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("polygons_clearance needs finite points")
    return np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel()


def polygons_clearance(x, y, table: NDArray[np.float64], starts: NDArray[np.int64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Distance [m] of the finite points ``(x, y)`` (arrays of one shape) to the nearest of the polygons
    of :func:`polygon_edge_table` (0 inside one), and the index of that polygon (the first of equally
    near ones): ``np.min`` and ``np.argmin`` over the polygons of :func:`polygon_distance`, bit for bit
    (its numpy reference, tests/test_guidance.py), compiled."""
    shape = np.shape(x)
    xf, yf = _edge_args(x, y, table, starts)
    dist, owner = np.empty(xf.size), np.empty(xf.size, np.int64)
    _clearance_kernel(xf, yf, table, starts, dist, owner)
    return dist.reshape(shape), owner.reshape(shape)


def polygons_clearance_at_least(x, y, table: NDArray[np.float64], starts: NDArray[np.int64], need: float) -> bool:
    """Whether every point ``(x, y)`` keeps at least ``need`` [m] from the polygons (``need`` NaN: no);
    ``polygons_clearance(x, y, ...)[0].min() >= need`` without the array, stopping at the first point short."""
    xf, yf = _edge_args(x, y, table, starts)
    return bool(_clearance_at_least_kernel(xf, yf, table, starts, float(need)))


@nb.njit(cache=True)
def _distances_kernel(x, y, table, starts, out):  # pragma: no cover - compiled
    for o in range(starts.shape[0] - 1):
        for k in range(x.shape[0]):
            ins = True
            d = np.inf
            for j in range(starts[o], starts[o + 1]):
                vx, vy, ex, ey, den = table[j, 0], table[j, 1], table[j, 2], table[j, 3], table[j, 4]
                rx, ry = x[k] - vx, y[k] - vy
                t = min(max((rx * ex + ry * ey) / den, 0.0), 1.0)
                if not ex * ry - ey * rx >= 0.0:
                    ins = False
                d = min(d, math.hypot(rx - t * ex, ry - t * ey))
            out[o, k] = 0.0 if ins else d


def polygons_distances(x, y, table: NDArray[np.float64], starts: NDArray[np.int64]) -> NDArray[np.float64]:
    """Distances [m] ``(L, n)`` of the finite points ``(x, y)`` (``n`` of them, any shape, flattened) to
    each polygon of :func:`polygon_edge_table`: ``np.stack([polygon_distance(x, y, o) for o in polys])``
    bit for bit (tests/test_p23_clearance.py), compiled."""
    xf, yf = _edge_args(x, y, table, starts)
    out = np.empty((len(starts) - 1, xf.size))
    _distances_kernel(xf, yf, table, starts, out)
    return out
