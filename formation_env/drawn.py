"""User-drawn layouts: the shapes a new user draws by hand, by family (docs/model.md §Guidance,
"The structure's contract").

Each family has a deterministic builder (a layout from its parameters, in a route frame whose
start is the origin and whose initial heading is +x, then turned by ``angle`` about the start)
and a sampler (:func:`draw_layout`) that draws the parameters from a passed
``numpy.random.Generator`` only.  The ranges reach past what the structure can fly on purpose:
the env's passability check (:func:`formation_env.guidance.check_passable`) must refuse what it
cannot fly, and the property tests (``tests/test_contract.py``) assert both halves of that
contract.

Families (:data:`DRAWN_FAMILIES`):

- ``bent_corridor``: a corridor of two walls 150 to 350 m apart with 1 to 4 bends of 20 to 60 deg;
- ``narrow_gap``: one wall with a gap 130 to 240 m wide, offset up to 200 m;
- ``close_target``: no obstacles, the target 200 to 500 m away at any bearing from the heading;
- ``s_bend``: two gates 250 to 400 m apart, each gap offset up to 150 m (any pair);
- ``near_block``: a block at any bearing, its nearest point 0 to 150 m from the target or 0 to
  150 m outside the initial ellipse;
- ``tilted_gate``: one gate tilted up to 0.6 rad;
- ``forest``: 10 to 25 convex polygons between the start and the target;
- ``long_wall``: a 3 km wall across the route whose gaps (100 to 220 m) may all be too narrow.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from .scenario import Scenario

FloatArray = NDArray[np.float64]

DRAWN_FAMILIES: tuple[str, ...] = ("bent_corridor", "narrow_gap", "close_target", "s_bend", "near_block",
                                   "tilted_gate", "forest", "long_wall")
WALL = 150.0  #: depth of a gate's or a corridor's wall [m]


def _rot(P: FloatArray, angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.asarray(P, float) @ np.array([[c, -s], [s, c]]).T


def _box(x0: float, x1: float, y0: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _scenario(name: str, target: Sequence[float], obstacles: list[FloatArray], angle: float, num_uavs: int,
              route: float, heading: float | None = 0.0) -> Scenario:
    """The layout turned by ``angle`` about the start (the origin); the initial heading is the
    route frame's +x (``heading`` 0) unless None (towards the target)."""
    return Scenario(name=name, start=(0.0, 0.0), target=tuple(_rot(np.array([target]), angle)[0]),
                    obstacles=tuple(_rot(o, angle) for o in obstacles), num_uavs=num_uavs,
                    heading=None if heading is None else math.remainder(heading + angle, 2 * math.pi),
                    max_cycles=max(600, int(route / 3.0) + 300))


# --------------------------------------------------------------------------
# Builders
# --------------------------------------------------------------------------

def bent_corridor(width: float, bends: Sequence[float], leg: float = 500.0, entry: float = 400.0,
                  wing: float = 1000.0, angle: float = 0.0, num_uavs: int = 8) -> Scenario:
    """A corridor ``width`` m wide entered ``entry`` m ahead of the start: legs of ``leg`` m whose
    heading turns by each of ``bends`` [rad] in turn, walls ``WALL`` m thick (at a bend the inner
    walls end where their inner edges meet, with a filler triangle, and the outer walls run on
    until they overlap), and a wall ``wing`` m long to each side at the entry and at the exit, so
    the route leads through the corridor.  Target 300 m past the exit."""
    heads = np.concatenate([[0.0], np.cumsum(bends)])
    P = [np.array([entry, 0.0])]
    for h in heads:
        P.append(P[-1] + leg * np.array([math.cos(h), math.sin(h)]))
    obs, half = [], width / 2
    turn = np.concatenate([[0.0], np.asarray(bends, float), [0.0]])  # signed turn at each leg end, + = left
    for i, h in enumerate(heads):
        d, n = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        for side in (1.0, -1.0):  # left, right
            ends = []
            for t in (turn[i], turn[i + 1]):
                tan = math.tan(abs(t) / 2)
                ends.append(-half * tan if side * t > 0 else (half + WALL) * tan)  # inner: shorter; outer: longer
            a, b = P[i] - ends[0] * d, P[i + 1] + ends[1] * d
            inner, outer = side * half * n, side * (half + WALL) * n
            obs.append(np.array([a + inner, b + inner, b + outer, a + outer]))
        if i + 1 < len(heads) and turn[i + 1] != 0:  # filler at the inner corner
            side = 1.0 if turn[i + 1] > 0 else -1.0
            q = P[i + 1] - half * math.tan(abs(turn[i + 1]) / 2) * d + side * half * n
            h2 = heads[i + 1]
            n2 = np.array([-math.sin(h2), math.cos(h2)])
            obs.append(np.array([q, q + side * WALL * n, q + side * WALL * n2]))
    for p, h, back in ((P[0], heads[0], 0.0), (P[-1], heads[-1], WALL)):
        d, n = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        for side in (1.0, -1.0):
            a, b = p - back * d, p + (WALL - back) * d
            obs.append(np.array([a + side * half * n, b + side * half * n, b + side * (half + wing) * n,
                                 a + side * (half + wing) * n]))
    target = P[-1] + 300.0 * np.array([math.cos(heads[-1]), math.sin(heads[-1])])
    route = entry + leg * len(heads) + 300.0
    deg = "_".join(f"{math.degrees(b):+.0f}" for b in bends)
    return _scenario(f"drawn:bent_corridor[w={width:.0f},bends={deg}]", target, obs, angle, num_uavs, route)


def gate(width: float, offset: float = 0.0, tilt: float = 0.0, at: float = 1000.0, wall: float = 1500.0,
         target: float | None = None, angle: float = 0.0, num_uavs: int = 8, family: str = "narrow_gap") -> Scenario:
    """Two walls ``WALL`` m deep at ``at`` m leaving a gap ``width`` m wide centred ``offset`` m
    sideways, turned by ``tilt`` [rad] about the gap's centre; target ``target`` (default
    ``at + 1000``) m ahead, on the straight route."""
    pivot = np.array([at + WALL / 2, offset])
    obs = [_rot(_box(at, at + WALL, offset + width / 2, offset + wall) - pivot, tilt) + pivot,
           _rot(_box(at, at + WALL, offset - wall, offset - width / 2) - pivot, tilt) + pivot]
    end = at + 1000.0 if target is None else target
    name = f"drawn:{family}[w={width:.0f},dy={offset:+.0f},tilt={tilt:+.2f}]"
    return _scenario(name, (end, 0.0), obs, angle, num_uavs, end + abs(offset))


def close_target(distance: float, bearing: float, angle: float = 0.0, num_uavs: int = 8) -> Scenario:
    """No obstacles; the target ``distance`` m away at ``bearing`` [rad] from the initial heading."""
    tgt = (distance * math.cos(bearing), distance * math.sin(bearing))
    name = f"drawn:close_target[d={distance:.0f},bearing={math.degrees(bearing):+.0f}deg]"
    return _scenario(name, tgt, [], angle, num_uavs, distance + math.pi * 100.0)


def s_bend(spacing: float, offsets: tuple[float, float], width: float = 240.0, angle: float = 0.0,
           num_uavs: int = 8) -> Scenario:
    """Two gates (``width`` m gaps, offsets ``offsets`` m) ``spacing`` m apart, the first 700 m
    ahead; target 500 m past the second."""
    obs = []
    for i, dy in enumerate(offsets):
        x = 700.0 + i * spacing
        obs += [_box(x, x + WALL, dy + width / 2, 1500.0), _box(x, x + WALL, -1500.0, dy - width / 2)]
    end = 700.0 + spacing + WALL + 500.0
    name = f"drawn:s_bend[spacing={spacing:.0f},dy={offsets[0]:+.0f}/{offsets[1]:+.0f}]"
    return _scenario(name, (end, 0.0), obs, angle, num_uavs, end + abs(offsets[0]) + abs(offsets[1] - offsets[0]))


def near_block(where: str, distance: float, offset: float = 0.0, size: tuple[float, float] = (150.0, 200.0),
               route: float = 1500.0, angle: float = 0.0, num_uavs: int = 8) -> Scenario:
    """A block ``size`` = (along, across) m on the route ``route`` m long, centred ``offset`` m
    sideways: ending ``distance`` m before the target (``where="target"``) or starting
    ``distance`` m after the start (``"start"``)."""
    if where not in ("start", "target"):
        raise ValueError(f"where must be 'start' or 'target', got {where!r}")
    x1 = route - distance if where == "target" else distance + size[0]
    obs = [_box(x1 - size[0], x1, offset - size[1] / 2, offset + size[1] / 2)]
    name = f"drawn:near_block[{where},d={distance:.0f},dy={offset:+.0f},size={size[0]:.0f}x{size[1]:.0f}]"
    return _scenario(name, (route, 0.0), obs, angle, num_uavs, route + 300.0)


def forest(polygons: Sequence[FloatArray], target: float, angle: float = 0.0, num_uavs: int = 8,
           tag: str = "") -> Scenario:
    """Convex ``polygons`` (route frame) between the start and a target ``target`` m ahead."""
    return _scenario(f"drawn:forest[n={len(polygons)}{tag}]", (target, 0.0), list(polygons), angle, num_uavs,
                     target * 1.3, heading=None)


def long_wall(gaps: Sequence[tuple[float, float]], length: float = 3000.0, at: float = 1000.0,
              angle: float = 0.0, num_uavs: int = 8) -> Scenario:
    """A wall ``WALL`` m deep across the route at ``at`` m, ``length`` m long centred on the route,
    with gaps ``(centre, width)`` [m, sideways]; target 1000 m past it."""
    cuts = sorted((c - w / 2, c + w / 2) for c, w in gaps)
    obs, y = [], -length / 2
    for lo, hi in cuts:
        if lo > y:
            obs.append(_box(at, at + WALL, y, lo))
        y = max(y, hi)
    if y < length / 2:
        obs.append(_box(at, at + WALL, y, length / 2))
    tag = ",".join(f"{w:.0f}@{c:+.0f}" for c, w in gaps)
    return _scenario(f"drawn:long_wall[{tag}]", (at + WALL + 1000.0, 0.0), obs, angle, num_uavs,
                     at + 1000.0 + length)


# --------------------------------------------------------------------------
# Sampler
# --------------------------------------------------------------------------

def draw_layout(family: str, rng: np.random.Generator, num_uavs: int = 8) -> Scenario:
    """One layout of ``family`` (one of :data:`DRAWN_FAMILIES`), drawn from ``rng`` only.

    The layout may be one the structure cannot fly: the env then refuses it
    (:func:`formation_env.guidance.check_passable`)."""
    if family not in DRAWN_FAMILIES:
        raise ValueError(f"family must be one of {DRAWN_FAMILIES}, got {family!r}")
    angle = float(rng.uniform(-math.pi, math.pi))
    u = rng.uniform
    if family == "bent_corridor":
        n = int(rng.integers(1, 5))
        bends = [float(u(math.radians(20), math.radians(60)) * rng.choice([-1.0, 1.0])) for _ in range(n)]
        return bent_corridor(float(u(150.0, 350.0)), bends, leg=float(u(400.0, 700.0)), angle=angle,
                             num_uavs=num_uavs)
    if family == "narrow_gap":
        return gate(float(u(130.0, 240.0)), float(u(-200.0, 200.0)), angle=angle, num_uavs=num_uavs)
    if family == "close_target":
        return close_target(float(u(200.0, 500.0)), float(u(-math.pi, math.pi)), angle=angle, num_uavs=num_uavs)
    if family == "s_bend":
        return s_bend(float(u(250.0, 400.0)), (float(u(-150.0, 150.0)), float(u(-150.0, 150.0))),
                      width=float(u(240.0, 300.0)), angle=angle, num_uavs=num_uavs)
    if family == "near_block":
        return _draw_near_block(rng, angle, num_uavs)
    if family == "tilted_gate":
        return gate(float(u(240.0, 360.0)), float(u(-150.0, 150.0)), tilt=float(u(-0.6, 0.6)), angle=angle,
                    num_uavs=num_uavs, family="tilted_gate")
    if family == "forest":
        return _draw_forest(rng, angle, num_uavs)
    n = int(rng.integers(1, 4))
    gaps = [(float(u(-1200.0, 1200.0)), float(u(100.0, 220.0))) for _ in range(n)]
    return long_wall(gaps, angle=angle, num_uavs=num_uavs)


def _draw_near_block(rng: np.random.Generator, angle: float, num_uavs: int) -> Scenario:
    """A block (80 to 250 m by 80 to 300 m) at any bearing from the start or the target whose
    nearest point is 0 to 150 m from the target, or 0 to 150 m outside the initial ellipse
    (semi-axes 200 m across, 100 m along the heading; the block must not overlap it)."""
    route = float(rng.uniform(1000.0, 2000.0))
    size = np.array([rng.uniform(80.0, 250.0), rng.uniform(80.0, 300.0)])
    where = "start" if rng.uniform() < 0.5 else "target"
    phi = float(rng.uniform(-math.pi, math.pi))
    gap = clear = float(rng.uniform(0.0, 150.0))
    box = _box(-size[0] / 2, size[0] / 2, -size[1] / 2, size[1] / 2)
    direction = np.array([math.cos(phi), math.sin(phi)])
    # the box's extent towards the point (its support in -direction), so its near side is at `gap`
    reach = float(np.max(box @ -direction))
    if where == "start":
        import shapely
        from shapely import affinity

        c, s_ = math.cos(phi), math.sin(phi)
        gap += 1.0 / math.sqrt((c / 100.0) ** 2 + (s_ / 200.0) ** 2)  # outside the initial ellipse
        ellipse = affinity.scale(shapely.Point(0.0, 0.0).buffer(1.0, 64), 100.0, 200.0)
        while ellipse.intersects(shapely.Polygon(box + (gap + reach) * direction)):
            gap += 5.0  # the box's corner still meets the ellipse
        centre = (gap + reach) * direction
    else:
        centre = np.array([route, 0.0]) + (gap + reach) * direction
    name = (f"drawn:near_block[{where},d={clear:.0f},bearing={math.degrees(phi):+.0f}deg,"
            f"size={size[0]:.0f}x{size[1]:.0f}]")
    return _scenario(name, (route, 0.0), [box + centre], angle, num_uavs, route + 300.0)


def _draw_forest(rng: np.random.Generator, angle: float, num_uavs: int) -> Scenario:
    """10 to 25 convex polygons (radius 20 to 80 m) in the box 300 m past the start to 300 m
    before the target, at least 10 m apart, none within 260 m of the start or 100 m of the target."""
    import shapely

    n = int(rng.integers(10, 26))
    target = float(rng.uniform(1800.0, 3000.0))
    polys: list[FloatArray] = []
    for _ in range(40 * n):
        if len(polys) == n:
            break
        c = np.array([rng.uniform(300.0, target - 300.0), rng.uniform(-600.0, 600.0)])
        r = float(rng.uniform(20.0, 80.0))
        if np.hypot(*c) < 260.0 + r or np.hypot(c[0] - target, c[1]) < 100.0 + r:
            continue
        k = int(rng.integers(3, 9))
        t = np.sort(rng.uniform(0, 2 * math.pi, k))
        pts = c + r * np.column_stack([np.cos(t), np.sin(t)])
        hull = shapely.MultiPoint(pts).convex_hull
        if hull.geom_type != "Polygon" or hull.area < 0.2 * r * r:
            continue
        if any(shapely.Polygon(p).distance(hull) < 10.0 for p in polys):
            continue
        polys.append(np.asarray(hull.exterior.coords)[:-1])
    return forest(polys, target, angle=angle, num_uavs=num_uavs)
