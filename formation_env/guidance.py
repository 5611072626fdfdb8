"""Guidance of the structure layer: a reference path through free space and the
look-ahead point J_target aims at (``cfg.guidance = "path"``, docs/model.md §Guidance).

Eq. (7) pulls the centre straight at the target, so a gap off the straight line
is found only if J_c happens to push the ellipse into it; usually the ellipse
slides along the wall instead.  Here a path is planned once per scenario:

- free space is a grid (``GRID_STEP`` m, coarser for huge layouts) over the
  layout's bounding box plus a margin; a cell is free when its clearance
  (distance to the nearest obstacle) is at least ``r_min = cfg.l1``, the
  half-width below which J_abmin is at its maximum: the obstacles are inflated
  by the structure's smallest reasonable half-width, so a usable gap is at
  least ``2 * l1`` wide (140 m by default).  Cells within ``r_min`` of the
  start or the target are free unless inside an obstacle, so obstacles near
  them do not block;
- a shortest path over 16-connected cells whose length is weighted by
  ``1 + CLEARANCE_WEIGHT * max(0, 1 - clearance / cfg.a0)^2`` keeps to the
  middle of gaps and well clear of corners (Dijkstra, compiled with numba);
- the grid path is shortened into a polyline by string pulling: straight
  segments replace runs of it wherever they keep its clearance.

:class:`ReferencePath` projects the centre onto the path (monotone progress,
searched in a window after the previous projection) and returns the point
``cfg.lookahead`` m further along it, clamped at the target.

Along the path, :func:`speed_ceiling` (slow before gaps and in bends, reachable at
``u_v_max``) and :func:`shape_reference` (J_ab's first semi-axis: narrow before a
gap and between close gates) give the MPC what its 30-step horizon cannot see.
"""

from __future__ import annotations

import heapq
import itertools
import math
import warnings
from collections import OrderedDict

import numba
import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .primitives import (
    polygon_closest,
    polygon_distance,
    polygon_edge_table,
    polygons_clearance,
    polygons_clearance_at_least,
    polygons_distances,
)
from .scenario import Scenario

FloatArray = NDArray[np.float64]

GRID_STEP = 10.0  #: grid cell size [m]
MAX_CELLS = 400_000  #: the cell size grows beyond this many cells
CLEARANCE_WEIGHT = 4.0  #: extra cost per metre where clearance is 0 (falls to 0 at clearance a0)
LEAD = 200.0  #: straight lead-in and lead-out at each bottleneck [m] (100 and 150 did worse in calibration)
MAX_LEG_ANGLE = math.radians(35.0)  #: steepest leg between leads, to the bottleneck's axis
TURN_WINDOW = 200.0  #: path length over which the speed ceiling measures the heading change [m]
TURN_SAFETY = 2.0  #: the structure lags a pure-pursuit aim: it gets twice the time the turns need
_SEARCH_BACK, _SEARCH_AHEAD = 20.0, 300.0  # projection window around the previous progress [m]


class ReferencePath:
    """A polyline ``points`` ``(P, 2)`` from the start to the target, with arc length."""

    def __init__(self, points: FloatArray) -> None:
        self.points = np.asarray(points, float)
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])

    def point_at(self, s: float) -> FloatArray:
        """The point at arc length ``s`` [m] (clamped to the ends)."""
        if s >= self.length:
            return self.points[-1].copy()
        i = int(np.searchsorted(self.cum, max(s, 0.0), side="right")) - 1
        f = (max(s, 0.0) - self.cum[i]) / self.seg_len[i]
        return self.points[i] + f * (self.points[i + 1] - self.points[i])

    def project(self, p: FloatArray, s_prev: float = 0.0) -> float:
        """Arc length of the closest point to ``p`` among the segments within
        ``[s_prev - 20, s_prev + 300]`` m (so progress never jumps to another branch)."""
        lo = int(np.searchsorted(self.cum, s_prev - _SEARCH_BACK, side="right")) - 1
        hi = int(np.searchsorted(self.cum, s_prev + _SEARCH_AHEAD, side="left"))
        lo, hi = max(lo, 0), min(max(hi, lo + 1), len(self.seg_len))
        a, d, L = self.points[lo:hi], np.diff(self.points[lo : hi + 1], axis=0), self.seg_len[lo:hi]
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(L * L, 1e-12), 0.0, 1.0)
        q = a + t[:, None] * d
        k = int(np.argmin(np.hypot(q[:, 0] - p[0], q[:, 1] - p[1])))
        return float(max(self.cum[lo + k] + t[k] * L[k], s_prev - _SEARCH_BACK))

    def lookahead(self, p: FloatArray, s_prev: float, distance: float) -> tuple[FloatArray, float]:
        """The look-ahead point and the new progress for a centre at ``p``."""
        s = self.project(p, s_prev)
        return self.point_at(s + distance), s

    def carrots(self, p: FloatArray, s_prev: float, distance: float, spacing: float,
                n: int) -> tuple[FloatArray, float]:
        """Points ``(n, 2)`` at ``distance + k * spacing`` (k = 1..n) ahead of the projection
        of ``p``, clamped at the end, and the new progress.

        Compiled (:func:`_carrots`, once per structure solve); :meth:`project` and
        :meth:`points_at` are its numpy reference, equal bit for bit (tests/test_guidance.py)."""
        out = np.empty((n, 2))
        s = _carrots(self.points, self.cum, self.seg_len, float(p[0]), float(p[1]), float(s_prev),
                     float(distance), float(spacing), out)
        return out, s

    def points_at(self, arc: FloatArray) -> FloatArray:
        """The points ``(n, 2)`` at arc lengths ``arc`` (clamped to the ends)."""
        arc = np.clip(arc, 0.0, self.length)
        if not len(self.seg_len):  # a one-point path (start on the target): every arc is that point
            return np.repeat(self.points[:1], len(arc), axis=0)
        i = np.clip(np.searchsorted(self.cum, arc, side="right") - 1, 0, len(self.seg_len) - 1)
        f = ((arc - self.cum[i]) / np.maximum(self.seg_len[i], 1e-12))[:, None]
        return self.points[i] + f * (self.points[i + 1] - self.points[i])


@numba.njit(cache=True)
def _carrots(points, cum, seg_len, px, py, s_prev, distance, spacing, out):  # pragma: no cover - compiled
    """:meth:`ReferencePath.carrots` into ``out`` ``(n, 2)``, returning the progress: the numpy
    methods' operations one by one (the same roundings; ties in the projection go to the first
    segment, as ``np.argmin``), without their per-call arrays."""
    nseg = seg_len.shape[0]
    # ReferencePath.project
    lo = np.searchsorted(cum, s_prev - _SEARCH_BACK, side="right") - 1
    hi = np.searchsorted(cum, s_prev + _SEARCH_AHEAD, side="left")
    lo = max(lo, 0)
    hi = min(max(hi, lo + 1), nseg)
    best, bk, bt = np.inf, -1, 0.0
    for j in range(lo, hi):
        ax, ay = points[j, 0], points[j, 1]
        dx, dy = points[j + 1, 0] - ax, points[j + 1, 1] - ay
        L = seg_len[j]
        t = min(max(((px - ax) * dx + (py - ay) * dy) / max(L * L, 1e-12), 0.0), 1.0)
        h = math.hypot(ax + t * dx - px, ay + t * dy - py)
        if bk < 0 or h < best or (h != h and best == best):  # np.argmin: the first minimum (or NaN)
            best, bk, bt = h, j, t
    if bk < 0:  # an empty window (a one-point path): np.argmin raises, so does this
        raise ValueError("attempt to get argmin of an empty sequence")
    s = max(cum[bk] + bt * seg_len[bk], s_prev - _SEARCH_BACK)
    # ReferencePath.points_at(s + distance + spacing * (1..n))
    length = cum[cum.shape[0] - 1]
    base = s + distance
    for k in range(out.shape[0]):
        arc = min(max(base + spacing * float(k + 1), 0.0), length)
        i = min(max(np.searchsorted(cum, arc, side="right") - 1, 0), nseg - 1)
        f = (arc - cum[i]) / max(seg_len[i], 1e-12)
        out[k, 0] = points[i, 0] + f * (points[i + 1, 0] - points[i, 0])
        out[k, 1] = points[i, 1] + f * (points[i + 1, 1] - points[i, 1])
    return s


# --------------------------------------------------------------------------
# Planning
# --------------------------------------------------------------------------

def reference_path(scenario: Scenario, cfg: FormationConfig) -> FloatArray:
    """The reference path ``(P, 2)`` [m] from the start to the target (the env's passability check).

    Raises ValueError when no gap is at least :func:`pass_width` wide, naming the narrowest opening
    of the widest route, its width and the width needed (docs/model.md §Guidance, "The structure's
    contract").  Warns (``UserWarning``, once per scenario and config) where :func:`check_passable`
    refuses for its other rules (an obstacle met after the start, a target too close to obstacles,
    a corridor too narrow across the route, a route longer than ``max_cycles`` allows): short
    episodes and deliberately crowded set-ups stay possible in the env.
    Deterministic; cached per scenario and config, refusals included.
    """
    path, _, _ = _checked(scenario, cfg)
    return path.copy()


def check_passable(scenario: Scenario, cfg: FormationConfig, *, duration: bool = True) -> None:
    """Raise ValueError when the structure cannot fly ``scenario`` to its target: no passage wide
    enough (as :func:`reference_path`), an obstacle it meets straight after the start, a target
    with less than ``l1`` clearance or no 75 %-area fit, a corridor too narrow across the route,
    or (with ``duration``) a route longer than ``max_cycles`` allows (naming both numbers).
    ``guidance="literal"`` (eq. 7) has no path and is not checked."""
    if cfg.guidance != "path":
        return
    _, layout, too_long = _checked(scenario, cfg)
    if layout or (duration and too_long):
        raise ValueError(layout or too_long)


def _checked(scenario: Scenario, cfg: FormationConfig) -> tuple[FloatArray, str, str]:
    """The path, the refusal of the layout rules ('' if none) and of the duration rule."""
    found = _entry(scenario, cfg)
    if isinstance(found, ValueError):
        raise ValueError(str(found))
    return found[:3]


def route_note(scenario: Scenario, cfg: FormationConfig) -> str:
    """Why the path passes openings narrower than :func:`pass_width` ('' when it does not): the
    route keeping ``pass_width`` is missing or too long for ``max_cycles`` (the flight check's
    refusal then says so)."""
    found = _entry(scenario, cfg)
    return "" if isinstance(found, ValueError) else found[3]


def _entry(scenario: Scenario, cfg: FormationConfig) -> tuple[FloatArray, str, str, str] | ValueError:
    key = (scenario.structure_key(), cfg.l1, cfg.a0, cfg.b0, cfg.dt, cfg.v_c_min, cfg.v_c_max, cfg.u_v_max,
           cfg.u_alpha_max)
    if key not in _PATHS:
        try:
            path, too_long, note = _route(scenario, cfg)
            try:  # the contract's other rules: refused by check_passable, warned by reference_path
                _check_ends(scenario, cfg)
                _check_corridors(scenario, cfg, path)
                layout = ""
            except ValueError as e:
                layout = str(e)
            out: tuple[FloatArray, str, str, str] | ValueError = (path, layout, too_long, note)
            if layout or too_long:
                warnings.warn(layout or too_long, UserWarning, stacklevel=5)
        except ValueError as e:
            out = ValueError(str(e))  # the message only: the traceback's frames hold the grid arrays
        _PATHS[key] = out
        if len(_PATHS) > 256:
            _PATHS.popitem(last=False)
    return _PATHS[key]


def _route(scenario: Scenario, cfg: FormationConfig) -> tuple[FloatArray, str, str]:
    """The path keeping :func:`pass_width`; where there is none, or it is too long for ``max_cycles``
    while the path through openings down to :func:`narrow_pass_width` is not, that one, with why (for
    the flight check's message).  So a layout the wide rule accepts keeps its plan.  Raises the
    narrow search's refusal when neither path exists.  Returns the path, its duration refusal
    (:func:`_duration_message`, '' if none) and the note."""
    try:
        path = _plan(scenario, cfg)
    except ValueError:
        path = None
    wide_long = "" if path is None else _duration_message(scenario, cfg, path)
    if path is not None and not wide_long:
        return path, "", ""  # the usual case: no second search
    try:
        narrow = _plan(scenario, cfg, narrow_pass_width(cfg))
    except ValueError:
        if path is None:
            raise
        return path, wide_long, ""  # only the long route: the duration rule refuses it
    narrow_long = _duration_message(scenario, cfg, narrow)
    if path is not None and narrow_long:
        return path, wide_long, ""  # both too long: refused for the route keeping pass_width, as before
    pw = pass_width(cfg)
    why = (f"no route keeps {pw:g} m" if path is None else f"the route keeping {pw:g} m is "
           f"{ReferencePath(path).length:.0f} m long, too long for max_cycles = {scenario.max_cycles}")
    note = (f"its route passes openings narrower than {pw:g} m (2 (l1 + {PASS_MARGIN:g} m)), down to "
            f"{narrow_pass_width(cfg):g} m (2 l1), because {why}")
    return narrow, narrow_long, note


_PATHS: OrderedDict[tuple, tuple[FloatArray, str, str, str] | ValueError] = OrderedDict()

PASS_MARGIN = 25.0  #: the narrowest gap flown is 2 * (l1 + PASS_MARGIN) [m] (measured: 176 to 240 m pass)


def pass_width(cfg: FormationConfig) -> float:
    """Width [m] of the narrowest gap the structure is planned through, ``2 (l1 + PASS_MARGIN)``:
    190 m by default.  Between ``2 l1`` and about 175 m the MPC failed erratically (it arrives
    with ``a`` near 117 m, then shrinks ``b`` to ``axis_min`` in front of the wall)."""
    return 2.0 * (cfg.l1 + PASS_MARGIN)


def narrow_pass_width(cfg: FormationConfig) -> float:
    """Width [m] of the narrowest gap the structure is planned through where the route keeping
    :func:`pass_width` is missing or too long for ``max_cycles``: ``2 l1`` (140 m by default).
    The flight check decides (measured on single gates 140 to 190 m wide, 2 m steps: 144, 150, 162
    to 166, 170 and 172 m not flown, the other 18 flown)."""
    return 2.0 * cfg.l1


def flight_steps(scenario: Scenario, cfg: FormationConfig, path: FloatArray) -> int:
    """A lower bound on the steps the structure needs to fly ``path`` to within the goal radius:
    at its speed ceiling (:func:`speed_ceiling`, never exceeded), accelerating from ``v_c0`` at
    most at ``u_v_max``."""
    ref = ReferencePath(path)
    s = _samples(ref)
    v = speed_ceiling(ref, scenario.obstacles, cfg, heading=scenario.alpha_c0)
    v0 = min(max(scenario.v_c0, cfg.v_c_min), cfg.v_c_max)
    v = np.clip(np.minimum(v, np.sqrt(v0 * v0 + 2.0 * cfg.u_v_max * s)), cfg.v_c_min, cfg.v_c_max)
    v = np.maximum(v, 1e-6)  # v_c_min may be 0: a huge (finite) count, not a division by zero
    n = int(np.searchsorted(s, max(ref.length - scenario.goal_radius, 0.0)))
    return min(math.ceil(float(np.sum(SPEED_STEP / v[:n])) / cfg.dt), 10**12)


OVERLAP_EPS = 1.0  #: overlap areas below this are rounding [m^2]
SWEEP_MAX = 1000.0  #: longest straight sweep after the start [m] (a tiny u_alpha_max gives a huge radius)
AREA_KEPT = 0.75  #: the contract's area: the structure flies with at least this share of pi a0 b0


def _check_ends(scenario: Scenario, cfg: FormationConfig) -> None:
    """Refuse an obstacle the structure cannot avoid after the start, and a target too close to
    obstacles for the structure to fit there (docs/model.md §Guidance, "The structure's contract")."""
    from .costs import structure_obstacle_areas

    if not scenario.obstacles:
        return
    # The nominal ellipse flown straight on from the start: it must not meet an obstacle within
    # the turn radius at its initial speed (v_c0 / u_alpha_max): it can neither turn away nor
    # deform (u_a_max, u_b_max) in less (measured: blocks 20 to 50 m ahead of its nose failed).
    # Meanwhile it may shrink both axes at u_a_max, u_b_max down to AREA_KEPT of the area; an
    # overlap counts beyond the contract's 1 % of the ellipse's area.
    s0 = scenario.structure_state0(cfg)
    v0 = max(scenario.v_c0, cfg.v_c_min)
    sweep = min(v0 / max(cfg.u_alpha_max, 1e-9), SWEEP_MAX)
    t = np.arange(0.0, sweep + GRID_STEP, GRID_STEP)
    states = np.tile(s0, (len(t), 1))
    states[:, 0] += t * math.cos(s0[3])
    states[:, 1] += t * math.sin(s0[3])
    floor = math.sqrt(AREA_KEPT)
    states[:, 5] *= np.maximum(floor, 1.0 - cfg.u_a_max * t / v0 / cfg.a0)
    states[:, 6] *= np.maximum(floor, 1.0 - cfg.u_b_max * t / v0 / cfg.b0)
    over = structure_obstacle_areas(states[:, None, :], scenario.packed_obstacles)[:, 0]  # (T, L)
    over[:, over[0] > OVERLAP_EPS] = 0.0  # overlapping at the start already: the user's set-up, not ahead
    hit = np.flatnonzero(over.sum(-1) > 0.01 * math.pi * states[:, 5] * states[:, 6])
    if len(hit):
        k, i = int(hit[0]), int(np.argmax(over[hit[0]]))
        raise ValueError(
            f"scenario {scenario.name!r}: obstacle {i} lies {t[k]:.0f} m ahead of the start on the initial heading: "
            f"the structure (semi-axes {cfg.a0:g} x {cfg.b0:g} m, shrinking at u_a_max, u_b_max to "
            f"{100 * AREA_KEPT:.0f} % of its area) meets it before it can turn away or deform "
            f"(turn radius v_c0 / u_alpha_max = {sweep:.0f} m); move it, the start or the heading")
    # At the target: semi-axes of at least l1 (J_abmin's floor) and at least AREA_KEPT of the area.
    d = polygons_distances(np.array(scenario.target[:1]), np.array(scenario.target[1:]),
                           *_edges(scenario.obstacles))[:, 0]
    i = int(np.argmin(d))
    if d[i] < cfg.l1:
        raise ValueError(
            f"scenario {scenario.name!r}: the target is {d[i]:.0f} m from obstacle {i}: the structure needs "
            f"l1 = {cfg.l1:g} m of clearance there (its smallest half-width); move the target or the obstacle")
    fit = end_shape(scenario, cfg)
    if fit is not None and fit[0] * fit[1] < AREA_KEPT * cfg.a0 * cfg.b0:
        raise ValueError(
            f"scenario {scenario.name!r}: the target is {d[i]:.0f} m from obstacle {i}: the largest ellipse that fits "
            f"there (a = {fit[0]:.0f} m, b = {fit[1]:.0f} m) keeps less than {100 * AREA_KEPT:.0f} % of the nominal "
            "area; move the target or the obstacle")


CORRIDOR_LEN = 350.0  #: a narrow stretch this long must hold the ellipse across it [m] (a tilted gate: 250 m)
CORRIDOR_MARGIN = 10.0  #: clearance kept there beyond the ellipse's half-width [m]


def _across_half_width(cfg: FormationConfig, delta: FloatArray) -> FloatArray:
    """The smallest half-width [m] across a route at ``delta`` [rad] to the ellipse's second axis
    of an ellipse with ``a, b >= l1`` and at least ``AREA_KEPT`` of the nominal area."""
    K = AREA_KEPT * cfg.a0 * cfg.b0
    lo = max(cfg.l1, cfg.axis_min, 1e-6)
    a = np.linspace(lo, max(K / lo, lo), 200)
    b = K / a
    grid = np.linspace(0.0, math.pi / 2, 91)  # by symmetry |delta| mod pi folded into [0, pi/2], 1 deg steps
    c, s = np.cos(grid)[:, None], np.sin(grid)[:, None]
    table = np.sqrt(a * a * c * c + b * b * s * s).min(1)
    folded = np.abs(np.remainder(np.asarray(delta, float) + math.pi / 2, math.pi) - math.pi / 2)
    return np.interp(folded, grid, table)


def _check_corridors(scenario: Scenario, cfg: FormationConfig, path: FloatArray) -> None:
    """Refuse a long narrow stretch (a corridor leg) too narrow for the non-rotating ellipse at the
    route's direction there: its half-width across the route mixes ``a`` and ``b`` once the route
    has turned (docs/model.md §Guidance).  Only with ``u_theta_max = 0`` and obstacles."""
    if not scenario.obstacles or cfg.u_theta_max > 0 or len(path) < 2:
        return
    ref = ReferencePath(path)
    s = _samples(ref)
    p = ref.points_at(s)
    if len(scenario.obstacles) < 2:
        return
    d_all = np.sort(polygons_distances(p[:, 0], p[:, 1], *_edges(scenario.obstacles)), 0)
    c, c2 = d_all[0], d_all[1]  # a corridor has walls on both sides: the two nearest obstacles
    heading = np.arctan2(*np.diff(ref.points_at(np.append(s, s[-1] + SPEED_STEP)), axis=0)[:, ::-1].T)
    theta = scenario.structure_state0(cfg)[4]
    delta = heading + math.pi / 2 - theta  # across the route, from the first axis
    need = _across_half_width(cfg, delta)
    bad = (c2 < need + CORRIDOR_MARGIN) & (s < ref.length - scenario.goal_radius)
    run = int(CORRIDOR_LEN / SPEED_STEP)
    # too narrow over CORRIDOR_LEN on end: a corridor leg (a gate's slot is shorter, and the
    # ellipse may bulge out beyond its ends)
    long_bad = np.convolve(bad.astype(float), np.ones(run), "same") >= run - 0.5
    hit = np.flatnonzero(long_bad)
    if not len(hit):
        return
    k = int(hit[np.argmax(need[hit] - c2[hit])])
    d = polygons_distances(p[k : k + 1, 0], p[k : k + 1, 1], *_edges(scenario.obstacles))[:, 0]
    i, j = sorted(int(m) for m in np.argsort(d)[:2]) if len(d) > 1 else (0, 0)
    raise ValueError(
        f"scenario {scenario.name!r}: the passage between obstacle {i} and obstacle {j} is about "
        f"{c[k] + c2[k]:.0f} m wide "
        f"over more than {CORRIDOR_LEN:g} m, at {math.degrees(abs(math.remainder(delta[k], math.pi))):.0f} deg to "
        f"the structure's initial course: a non-rotating ellipse keeping {100 * AREA_KEPT:.0f} % of its area needs "
        f"{2 * (need[k] + CORRIDOR_MARGIN):.0f} m there (u_theta_max = 0)")


def _duration_message(scenario: Scenario, cfg: FormationConfig, path: FloatArray) -> str:
    """Empty when ``max_cycles`` covers :func:`flight_steps`, else what is wrong with both numbers."""
    need = flight_steps(scenario, cfg, path)
    if need <= scenario.max_cycles:
        return ""
    return (f"scenario {scenario.name!r}: the route is {ReferencePath(path).length:.0f} m long and takes at least "
            f"{need} steps at the structure's speed ceiling (v_c_max = {cfg.v_c_max:g} m/s, slower at gaps and "
            f"turns), more than max_cycles = {scenario.max_cycles}: episodes end before the target; raise "
            f"max_cycles to at least {need} (about {int(1.3 * need)} leaves room for the MPC's lag)")


def _plan(scenario: Scenario, cfg: FormationConfig, width: float | None = None) -> FloatArray:
    """The path through openings at least ``width`` (default :func:`pass_width`) wide."""
    start, target = np.asarray(scenario.start), np.asarray(scenario.target)
    if not scenario.obstacles:
        return _turn_in(np.stack([start, target]), scenario, cfg)
    r_min = (pass_width(cfg) if width is None else width) / 2
    grid = _Grid(scenario, margin=2 * cfg.a0 + r_min)
    clear, owner = grid.clearance(scenario.obstacles)
    near_ends = grid.near(start, r_min) | grid.near(target, r_min)
    free = (clear >= r_min - grid.h / 2) | (near_ends & (clear > 0))
    weight = 1.0 + CLEARANCE_WEIGHT * np.maximum(0.0, 1.0 - clear / cfg.a0) ** 2
    i0, i1 = grid.index(start), grid.index(target)
    free.flat[[i0, i1]] = True
    dist, parent = _dijkstra(free.ravel(), weight.ravel(), grid.nx, grid.ny, i0, i1)
    if not np.isfinite(dist[i1]):
        rule = f"2 (l1 + {PASS_MARGIN:g} m)" if width is None else "2 l1"
        raise ValueError(_blocked_message(scenario, grid, free, np.isfinite(dist), owner, clear, near_ends,
                                          r_min, i0, i1, rule))
    cells = [i1]
    while cells[-1] != i0:
        cells.append(int(parent[cells[-1]]))
    pts = grid.centre(np.array(cells[::-1]))
    pts[0], pts[-1] = start, target
    try:
        out = _with_lead_ins(pts, scenario.obstacles, cfg, grid.h)
    except (ValueError, IndexError):  # never a numpy error from planning: the plain string-pulled path
        out = _pull_string(pts, _clearance_at(pts, scenario.obstacles), scenario.obstacles, cfg.a0, grid.h)
    out = _turn_in(out, scenario, cfg, r_min)
    return out if len(out) >= 2 else np.stack([start, target])  # start on the target: a zero-length leg


TURN_IN_MIN = math.radians(20.0)  #: initial heading this far off the path's first leg: a turn-in arc [rad]
TURN_IN_RADIUS = 1.5  #: radius of the turn-in arc, in units of the slowest turn radius v_c_min / u_alpha_max


def _turn_in(pts: FloatArray, scenario: Scenario, cfg: FormationConfig, r_min: float | None = None) -> FloatArray:
    """The path with its start replaced by an arc tangent to the initial heading, of radius
    ``TURN_IN_RADIUS * v_c_min / u_alpha_max``, then the tangent to the first vertex at least two
    radii away: the structure cannot turn on the spot (a close target off the heading was orbited).
    The arc turns towards that vertex, or away from it when the vertex lies inside that circle;
    unchanged when the heading is within ``TURN_IN_MIN`` of the first leg, or when no arc keeps
    ``r_min`` clearance."""
    if cfg.u_alpha_max <= 0 or TURN_IN_RADIUS * cfg.v_c_min > SWEEP_MAX * cfg.u_alpha_max:
        return pts  # no turning, or a radius beyond any layout: the path as planned
    R = TURN_IN_RADIUS * cfg.v_c_min / cfg.u_alpha_max
    p0, h = pts[0], scenario.alpha_c0
    far = np.flatnonzero(np.hypot(*(pts - p0).T) >= 2 * R)
    k = int(far[0]) if len(far) else len(pts) - 1
    q = pts[k]
    off = math.remainder(math.atan2(q[1] - p0[1], q[0] - p0[0]) - h, 2 * math.pi)
    if abs(off) < TURN_IN_MIN or np.hypot(*(q - p0)) < 1e-6:
        return pts
    normal = np.array([-math.sin(h), math.cos(h)])
    for side in (math.copysign(1.0, off), -math.copysign(1.0, off)):
        c = p0 + side * R * normal
        d = float(np.hypot(*(q - c)))
        if d <= R * 1.001:
            continue
        beta = math.atan2(q[1] - c[1], q[0] - c[0])
        phi = beta - side * math.acos(R / d)
        phi0 = math.atan2(p0[1] - c[1], p0[0] - c[0])
        sweep = ((phi - phi0) * side) % (2 * math.pi)
        n = max(2, math.ceil(R * sweep / GRID_STEP))
        ang = phi0 + side * sweep * np.arange(n + 1) / n
        arc = c + R * np.column_stack([np.cos(ang), np.sin(ang)])
        out = np.concatenate([arc, pts[k:]])
        if r_min is None or all(_segment_ok(a, b, r_min - GRID_STEP, scenario.obstacles, GRID_STEP)
                                for a, b in itertools.pairwise(out)):
            return out
    return pts


SPEED_STEP = 5.0  #: spacing of the speed ceiling's samples along the path [m]
NECK_AHEAD = 300.0  #: the gap rule holds from this far [m] before the gap
SHAPE_MARGIN = 20.0  #: reference first semi-axis: the path's clearance less this [m]
SHAPE_AHEAD, SHAPE_BEHIND = 250.0, 150.0  #: window of the reference shape around the centre [m]


def speed_ceiling(path: ReferencePath, obstacles: tuple[FloatArray, ...], cfg: FormationConfig,
                  heading: float | None = None) -> FloatArray:
    """Speed ceiling ``(n,)`` [m/s] at arc lengths ``0, SPEED_STEP, ...`` (docs/model.md §Guidance).

    - gaps: where the path's clearance ``c`` is below ``a0`` the ceiling falls linearly from
      ``v_c_max`` at ``c = a0`` to ``v_c_min`` at ``c = l1``: the narrower the gap, the more the
      ellipse must deform and the less lateral error it can afford on arrival;
    - turns: turning the path's total heading change over any ``TURN_WINDOW`` m at
      ``u_alpha_max`` takes no longer than flying that window;
    - it falls no faster ahead than ``u_v_max`` can slow the structure.

    ``heading`` [rad], the structure's initial heading: its difference to the path's first
    segment counts as a turn at arc length 0.
    """
    s = _samples(path)
    v_lo, v_hi = cfg.v_c_min, cfg.v_c_max
    v = np.full(len(s), v_hi)
    if obstacles:
        c = _clearance_at(path.points_at(s), obstacles)
        gap = v_lo + (v_hi - v_lo) * np.clip((c - cfg.l1) / max(cfg.a0 - cfg.l1, 1e-9), 0.0, 1.0)
        v = np.minimum(v, _window_min(gap, 0, int(NECK_AHEAD / SPEED_STEP)))  # the slowest gap ahead
    if len(path.points) > 2 or heading is not None:
        seg = np.arctan2(*np.diff(path.points, axis=0)[:, ::-1].T)
        at = path.cum[1:-1]  # the inner vertices, where the heading changes
        if heading is not None:
            seg, at = np.concatenate([[heading], seg]), np.concatenate([[0.0], at])
        csum = np.concatenate([[0.0], np.cumsum(np.abs(np.angle(np.exp(1j * np.diff(seg)))))])
        half = TURN_WINDOW / 2
        turn = csum[np.searchsorted(at, s + half, side="right")] - csum[np.searchsorted(at, s - half)]
        v = np.minimum(v, cfg.u_alpha_max * TURN_WINDOW / (TURN_SAFETY * np.maximum(turn, 1e-12)))
    # v_i^2 <= min_{j >= i} v_j^2 + 2 u_v_max (s_j - s_i): a suffix minimum.
    ramp = 2.0 * cfg.u_v_max * SPEED_STEP * np.arange(len(s))
    v2 = np.clip(v, v_lo, v_hi) ** 2 + ramp
    return np.sqrt(np.maximum(np.minimum.accumulate(v2[::-1])[::-1] - ramp, 0.0))


END_WINDOW = 300.0  #: the end shape applies over the path's last this many metres [m]
END_MARGIN = 15.0  #: the end shape fits at the target with its semi-axes this much longer [m]


def end_shape(scenario: Scenario, cfg: FormationConfig) -> tuple[float, float] | None:
    """Reference semi-axes ``(a, b)`` [m] for the approach to a target near obstacles, or None when
    the nominal ellipse fits there (docs/model.md §Guidance): of a grid of shapes at the target
    (orientation ``theta0``) whose semi-axes ``END_MARGIN`` m longer overlap no obstacle, the one
    closest to the nominal area, then to ``(a0, b0)``.  Without it the reference shape of the
    detour stretched ``b`` to about 230 m, which cannot reach a target 100 m past a block."""
    from .costs import structure_obstacle_areas

    if not scenario.obstacles:
        return None
    s0 = scenario.structure_state0(cfg)
    a = np.linspace(cfg.axis_min + 10.0, 1.25 * cfg.a0, 24)
    b = np.linspace(cfg.axis_min + 10.0, 2.0 * cfg.b0, 24)
    A, B = (x.ravel() for x in np.meshgrid(a, b, indexing="ij"))
    states = np.tile(s0, (len(A) + 1, 1))
    states[:, 0:2] = scenario.target
    states[:, 5], states[:, 6] = np.append(A, cfg.a0) + END_MARGIN, np.append(B, cfg.b0) + END_MARGIN
    over = structure_obstacle_areas(states[:, None, :], scenario.packed_obstacles)[:, 0].sum(-1)
    if over[-1] <= OVERLAP_EPS:
        return None
    ok = over[:-1] <= OVERLAP_EPS
    if not ok.any():
        return None
    area = np.minimum(A * B / (cfg.a0 * cfg.b0), 1.0)
    score = np.where(ok, area - 1e-3 * (np.abs(A - cfg.a0) / cfg.a0 + np.abs(B - cfg.b0) / cfg.b0), -np.inf)
    k = int(np.argmax(score))
    return float(A[k]), float(B[k])


def _samples(path: ReferencePath) -> FloatArray:
    return np.arange(0.0, path.length + SPEED_STEP, SPEED_STEP)


def _window_min(x: FloatArray, back: int, ahead: int) -> FloatArray:
    """``min(x[i - back : i + ahead + 1])`` for every ``i`` (clipped at the ends)."""
    padded = np.concatenate([np.full(back, np.inf), x, np.full(ahead, np.inf)])
    return np.lib.stride_tricks.sliding_window_view(padded, back + ahead + 1).min(1)


def shape_reference(path: ReferencePath, obstacles: tuple[FloatArray, ...], cfg: FormationConfig) -> FloatArray:
    """Reference first semi-axis ``(n,)`` [m] at arc lengths ``0, SPEED_STEP, ...``, for a first
    axis across the path (docs/model.md §Guidance): the path's clearance less ``SHAPE_MARGIN``,
    at most ``a0`` and at least ``l1``, its smallest value from ``SHAPE_BEHIND`` m behind to
    ``SHAPE_AHEAD`` m ahead, so the ellipse narrows before a gap (J_ab pulls it there beyond the
    prediction horizon) and stays narrow between close gates."""
    s = _samples(path)
    if not obstacles:
        return np.full(len(s), cfg.a0)
    need = np.clip(_clearance_at(path.points_at(s), obstacles) - SHAPE_MARGIN, cfg.l1, cfg.a0)
    return _window_min(need, int(SHAPE_BEHIND / SPEED_STEP), int(SHAPE_AHEAD / SPEED_STEP))


NARROW_MARGIN = 15.0  #: narrow-passage mode: reference first semi-axis = the path's clearance less this [m]
NARROW_AHEAD, NARROW_BEHIND = 400.0, 150.0  #: its window around the centre's progress [m]
NARROW_W_AB = 3.0  #: J_ab's weight times this where the mode applies


def narrow_passage(path: ReferencePath, obstacles: tuple[FloatArray, ...],
                   cfg: FormationConfig) -> tuple[FloatArray, NDArray[np.bool_]] | None:
    """The narrow-passage mode (docs/model.md §Guidance, "The narrow-passage mode"): the reference
    first semi-axis ``(n,)`` [m] at arc lengths ``0, SPEED_STEP, ...`` and where the mode applies
    ``(n,)``, or None where the path's clearance never falls below ``pass_width / 2``.

    Where the path passes an opening narrower than :func:`pass_width`, the reference is the clearance
    less ``NARROW_MARGIN`` (floored at ``axis_min``, not at ``l1`` as :func:`shape_reference`), its
    smallest value from ``NARROW_BEHIND`` m behind to ``NARROW_AHEAD`` m ahead, so the ellipse is
    thin before J_c sees the walls; J_ab's weight is ``NARROW_W_AB`` times the configured one over
    that window, so J_abmin's pull towards ``a >= l1 + l2`` no longer balances J_ab there."""
    if not obstacles:
        return None
    s = _samples(path)
    c = _clearance_at(path.points_at(s), obstacles)
    narrow = c < pass_width(cfg) / 2
    if not narrow.any():
        return None
    back, ahead = int(NARROW_BEHIND / SPEED_STEP), int(NARROW_AHEAD / SPEED_STEP)
    where = _window_min(np.where(narrow, 0.0, 1.0), back, ahead) == 0.0
    need = _window_min(np.clip(c - NARROW_MARGIN, cfg.axis_min, cfg.a0), back, ahead)
    shape = shape_reference(path, obstacles, cfg)
    return np.where(where, np.minimum(shape, need), shape), where


def _bottlenecks(clear: FloatArray, a0: float, window: int) -> list[tuple[int, int]]:
    """Runs ``(first, last)`` of grid-path indices at a local clearance minimum below ``a0``
    (within 2 m of it): the places where the structure must deform to pass."""
    n, out = len(clear), []
    for i in range(1, n - 1):
        c = clear[i]
        if c >= a0 or c > clear[max(0, i - window) : i + window + 1].min() or (out and i <= out[-1][1]):
            continue
        lo, hi = i, i
        while lo > 0 and clear[lo - 1] <= c + 2.0:
            lo -= 1
        while hi < n - 1 and clear[hi + 1] <= c + 2.0:
            hi += 1
        if out and lo <= out[-1][1]:  # lo ran back into the previous run (a constant-width stretch): merge
            out[-1] = (out[-1][0], max(hi, out[-1][1]))
        else:
            out.append((lo, hi))
    return out


def _with_lead_ins(pts: FloatArray, obstacles: tuple[FloatArray, ...], cfg: FormationConfig, h: float) -> FloatArray:
    """The string-pulled path, straight through each bottleneck and for up to
    ``LEAD`` m before and after it, so the structure arrives aligned with the gap."""
    clear = _clearance_at(pts, obstacles)
    necks = _bottlenecks(clear, cfg.a0, max(1, int(LEAD / h)))
    axes = [_axis(pts, e, x, obstacles, h) for e, x in necks]
    room = _lead_room(pts, necks, axes)
    out, prev_pt, prev_i = [], pts[0], 0
    for k, (e, x) in enumerate(necks):
        d = axes[k]
        d_in = _lead(pts[e], -d, room[k], obstacles, cfg.l1)
        d_out = _lead(pts[x], d, room[k + 1], obstacles, cfg.l1)
        lead_in, lead_out = pts[e] - d_in * d, pts[x] + d_out * d
        prev_i = min(prev_i, e)  # the previous lead-out may project past this neck's entry
        j = prev_i + int(np.argmin(np.hypot(*(pts[prev_i : e + 1] - lead_in).T)))
        out += _piece(prev_pt, pts[prev_i + 1 : j], lead_in, clear[prev_i + 1 : j], obstacles, cfg.a0, h)[:-1]
        out += [lead_in, pts[e]]
        if x > e:  # a long neck (a bent corridor) keeps its bends: string-pulled unless straight is clear
            straight = _segment_ok(pts[e], pts[x], min(clear[e : x + 1].min() - 1.0, cfg.a0), obstacles, h)
            out += [pts[x]] if straight else _piece(pts[e], pts[e + 1 : x], pts[x], clear[e + 1 : x], obstacles,
                                                     cfg.a0, h)[1:]
        prev_pt = lead_out
        prev_i = x + int(np.argmin(np.hypot(*(pts[x:] - lead_out).T)))
    out += _piece(prev_pt, pts[prev_i + 1 : -1], pts[-1], clear[prev_i + 1 : -1], obstacles, cfg.a0, h)
    P = np.array(out)
    keep = np.concatenate([[True], np.hypot(*np.diff(P, axis=0).T) > 1e-6])
    return P[keep]


def _lead_room(pts: FloatArray, necks: list[tuple[int, int]], axes: list[FloatArray]) -> list[float]:
    """Lead lengths before neck 0, between consecutive necks (shared) and after the last.

    Between two necks the leads leave a connecting leg no steeper than ``MAX_LEG_ANGLE``
    to the axis: a gate offset sideways from the previous one needs room to turn."""
    if not necks:
        return []
    ends = [(0, None)] + [(e, x) for e, x in necks] + [(len(pts) - 1, None)]
    room = []
    for k in range(len(necks) + 1):
        p = pts[ends[k][1] if ends[k][1] is not None else ends[k][0]]
        q = pts[ends[k + 1][0]]
        d = axes[0] if k == 0 else axes[k - 1]
        along, across = _split_along(q - p, d)
        share = 0.5 if 0 < k < len(necks) else 1.0
        room.append(min(LEAD, share * max(0.0, along - across / math.tan(MAX_LEG_ANGLE))))
    return room


def _split_along(w: FloatArray, d: FloatArray) -> tuple[float, float]:
    return float(w @ d), float(abs(w[0] * d[1] - w[1] * d[0]))


def _axis(pts: FloatArray, e: int, x: int, obstacles: tuple[FloatArray, ...], h: float) -> FloatArray:
    """Unit direction through a bottleneck: across the line joining the closest points of the
    two nearest obstacles (the gap's own axis, free of grid artefacts), oriented along the
    path; along the path over ``LEAD`` m each side when only one obstacle is near."""
    w = max(2, int(LEAD / h))
    along = pts[min(x + w, len(pts) - 1)] - pts[max(e - w, 0)]
    along = along / max(np.hypot(*along), 1e-12)
    mid = 0.5 * (pts[e] + pts[x])
    closest = [polygon_closest(mid, o) for o in obstacles]
    near = sorted((float(np.hypot(*(q - mid))), i, q) for i, q in enumerate(closest))
    if len(near) < 2 or near[1][0] > 1.5 * near[0][0] + h:
        return along
    cross = near[1][2] - near[0][2]
    d = np.array([-cross[1], cross[0]]) / max(np.hypot(*cross), 1e-12)
    return d if d @ along >= 0 else -d


def _lead(p: FloatArray, d: FloatArray, length: float, obstacles: tuple[FloatArray, ...], r_min: float) -> float:
    """The longest of ``length``, halved up to 4 times, whose segment from ``p`` along ``d``
    keeps ``r_min`` clearance (0 if none does)."""
    for _ in range(5):
        if length <= 0:
            return 0.0
        if _segment_ok(p, p + length * d, r_min, obstacles, 5.0):
            return length
        length *= 0.5
    return 0.0


def _piece(p: FloatArray, mid: FloatArray, q: FloatArray, mid_clear: FloatArray, obstacles: tuple[FloatArray, ...],
           r_pref: float, h: float) -> list[FloatArray]:
    """String-pulled polyline from ``p`` to ``q`` along the grid points ``mid``."""
    pts = np.concatenate([p[None], mid, q[None]])
    clear = np.concatenate([_clearance_at(p[None], obstacles), mid_clear, _clearance_at(q[None], obstacles)])
    return list(_pull_string(pts, clear, obstacles, r_pref, h))


class _Grid:
    """Cell centres over the layout's bounding box plus ``margin``."""

    def __init__(self, scenario: Scenario, margin: float) -> None:
        pts = np.concatenate([np.array([scenario.start, scenario.target]), *scenario.obstacles])
        lo, hi = pts.min(0) - margin, pts.max(0) + margin
        area = float(np.prod(hi - lo))
        self.h = max(GRID_STEP, math.sqrt(area / MAX_CELLS))
        self.nx, self.ny = (np.ceil((hi - lo) / self.h).astype(int) + 1).tolist()
        self.lo = lo
        gx, gy = np.meshgrid(lo[0] + self.h * np.arange(self.nx), lo[1] + self.h * np.arange(self.ny), indexing="ij")
        self.x, self.y = gx, gy

    def index(self, p: FloatArray) -> int:
        i, j = np.clip(np.rint((p - self.lo) / self.h).astype(int), 0, [self.nx - 1, self.ny - 1])
        return int(i * self.ny + j)

    def centre(self, idx: NDArray[np.intp]) -> FloatArray:
        i, j = np.divmod(idx, self.ny)
        return np.column_stack([self.lo[0] + self.h * i, self.lo[1] + self.h * j])

    def dist_to(self, p: FloatArray) -> FloatArray:
        return np.hypot(self.x - p[0], self.y - p[1])

    def near(self, p: FloatArray, r: float) -> NDArray[np.bool_]:
        """``dist_to(p) <= r`` (compiled: the hypot only where the squared distance is within
        ``_NEAR_MARGIN`` of ``r^2``; elsewhere it cannot round across ``r``)."""
        out = np.empty(self.x.shape, np.bool_)
        _near(self.x.ravel(), self.y.ravel(), float(p[0]), float(p[1]), float(r), out.ravel())
        return out

    def clearance(self, obstacles: tuple[FloatArray, ...]) -> tuple[FloatArray, NDArray[np.intp]]:
        """Distance [m] of each cell to the nearest obstacle (0 inside), and that obstacle (compiled:
        :func:`_grid_clearance_reference` is its numpy form)."""
        return polygons_clearance(self.x, self.y, *_edges(obstacles))


_NEAR_MARGIN = 1e-9


@numba.njit(cache=True)
def _near(x, y, px, py, r, out):  # pragma: no cover - compiled
    if r < 0.0:
        out[:] = False
        return
    lo, hi = r * r * (1.0 - _NEAR_MARGIN), r * r * (1.0 + _NEAR_MARGIN)
    for k in range(x.shape[0]):
        dx, dy = x[k] - px, y[k] - py
        q = dx * dx + dy * dy
        out[k] = q <= lo or (q <= hi and math.hypot(dx, dy) <= r)


def _grid_clearance_reference(grid: _Grid, obstacles: tuple[FloatArray, ...]) -> tuple[FloatArray, NDArray[np.intp]]:
    """:meth:`_Grid.clearance` in numpy (the test's reference)."""
    d = np.stack([polygon_distance(grid.x, grid.y, o) for o in obstacles])
    return d.min(0), d.argmin(0)


_MOVES = np.array([(di, dj) for di in range(-2, 3) for dj in range(-2, 3)
                   if (di, dj) != (0, 0) and math.gcd(abs(di), abs(dj)) == 1], dtype=np.int64)


@numba.njit(cache=True, inline="always")
def _before(c1, u1, c2, u2):  # pragma: no cover - compiled
    """The order of the tuples ``(c1, u1) < (c2, u2)`` (heapq's; costs are never NaN)."""
    return c1 < c2 or (c1 == c2 and u1 < u2)


@numba.njit(cache=True)
def _grid_search(cell, nx, ny, src, dst, moves, widest):  # pragma: no cover - compiled
    """Best-first search over the 16-connected grid from ``src`` until ``dst`` is settled: ``(cost, parent)``.

    ``widest=False``: Dijkstra, ``cell`` the weight per metre (``inf``: blocked); a move costs its
    length times the mean weight of its two cells.  ``widest=True``: the max-min route, ``cell`` the
    value of each cell; ``-cost[v]`` is the largest smallest value over routes to ``v``.  A knight
    move counts its two halves' shared cell: it must not jump a blocked (or narrow) corner.

    :func:`_grid_search_heapq` (heapq's lazy heap of ``(cost, cell)`` tuples, stale entries skipped)
    with an indexed heap holding each reached, unsettled cell once, keyed ``(cost[v], v)``: the cell
    it pops is the smallest pair the lazy heap's next live entry holds, so the cells settle in the
    same order and the costs and parents are the same (tests/test_p23_clearance.py).  Costs never
    fall below a settled cell's (the moves cost > 0; the max-min route's costs only rise)."""
    n = nx * ny
    cost = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    pos = np.full(n, -1, np.int64)  # the cell's heap slot, -1 when not in the heap
    hv = np.empty(n, np.int64)  # the heap's cells
    hk = np.empty(n)  # and their costs (cost[hv[i]], kept beside them: no indirection)
    nm = moves.shape[0]
    mlen = np.empty(nm)
    dv, dc = np.empty(nm, np.int64), np.empty(nm, np.int64)  # index offsets of the move's end and corner
    for m in range(nm):
        mlen[m] = math.hypot(moves[m, 0], moves[m, 1])
        dv[m] = moves[m, 0] * ny + moves[m, 1]
        dc[m] = (moves[m, 0] // 2) * ny + moves[m, 1] // 2
    cost[src] = -cell[src] if widest else 0.0
    hv[0], hk[0], pos[src], size = src, cost[src], 0, 1
    while size > 0:
        u, c = hv[0], hk[0]
        pos[u] = -1
        size -= 1
        if size > 0:  # sift the last cell down from the root
            lv, lk = hv[size], hk[size]
            i = 0
            while True:
                k = 2 * i + 1
                if k >= size:
                    break
                if k + 1 < size and _before(hk[k + 1], hv[k + 1], hk[k], hv[k]):
                    k += 1
                if not _before(hk[k], hv[k], lk, lv):
                    break
                hv[i], hk[i] = hv[k], hk[k]
                pos[hv[i]] = i
                i = k
            hv[i], hk[i] = lv, lk
            pos[lv] = i
        if u == dst:
            break
        ui, uj = u // ny, u % ny
        cu = cell[u]
        interior = ui >= 2 and uj >= 2 and ui < nx - 2 and uj < ny - 2  # every move stays on the grid
        for m in range(nm):
            if not interior:
                vi, vj = ui + moves[m, 0], uj + moves[m, 1]
                if vi < 0 or vj < 0 or vi >= nx or vj >= ny:
                    continue
            v = u + dv[m]
            corner = cell[u + dc[m]]
            if widest:
                nc = max(c, -cell[v], -corner)
            elif cell[v] == np.inf or corner == np.inf:
                continue
            else:
                nc = c + mlen[m] * 0.5 * (cu + cell[v])
            if nc < cost[v]:
                cost[v] = nc
                parent[v] = u
                i = pos[v]
                if i < 0:
                    i = size
                    size += 1
                while i > 0:  # sift up: the key only fell
                    k = (i - 1) // 2
                    if not _before(nc, v, hk[k], hv[k]):
                        break
                    hv[i], hk[i] = hv[k], hk[k]
                    pos[hv[i]] = i
                    i = k
                hv[i], hk[i] = v, nc
                pos[v] = i
    return cost, parent


@numba.njit(cache=True)
def _grid_search_heapq(cell, nx, ny, src, dst, moves, widest):  # pragma: no cover - compiled
    """:func:`_grid_search` with numba's heapq (its reference, as it was before the array heap).

    ``widest=False``: Dijkstra, ``cell`` the weight per metre (``inf``: blocked); a move costs its
    length times the mean weight of its two cells.  ``widest=True``: the max-min route, ``cell`` the
    value of each cell; ``-cost[v]`` is the largest smallest value over routes to ``v``.  A knight
    move counts its two halves' shared cell: it must not jump a blocked (or narrow) corner."""
    n = nx * ny
    cost = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    cost[src] = -cell[src] if widest else 0.0
    heap = [(cost[src], src)]
    while heap:
        c, u = heapq.heappop(heap)
        if c > cost[u]:
            continue
        if u == dst:
            break
        ui, uj = u // ny, u % ny
        for m in range(moves.shape[0]):
            vi, vj = ui + moves[m, 0], uj + moves[m, 1]
            if vi < 0 or vj < 0 or vi >= nx or vj >= ny:
                continue
            v = vi * ny + vj
            corner = cell[(ui + moves[m, 0] // 2) * ny + uj + moves[m, 1] // 2]
            if widest:
                nc = max(c, -cell[v], -corner)
            elif cell[v] == np.inf or corner == np.inf:
                continue
            else:
                nc = c + math.hypot(moves[m, 0], moves[m, 1]) * 0.5 * (cell[u] + cell[v])
            if nc < cost[v]:
                cost[v] = nc
                parent[v] = u
                heapq.heappush(heap, (nc, v))
    return cost, parent


def _dijkstra(free: NDArray[np.bool_], weight: FloatArray, nx: int, ny: int,
              src: int, dst: int) -> tuple[FloatArray, NDArray[np.int64]]:
    """Shortest weighted route over the ``free`` cells: ``(dist, parent)`` (``inf``: unreached)."""
    cell = np.where(free, weight, np.inf)
    return _grid_search(cell, nx, ny, np.int64(src), np.int64(dst), _MOVES, False)


_EDGES: OrderedDict[int, tuple[tuple[FloatArray, ...], tuple[FloatArray, NDArray[np.int64]]]] = OrderedDict()


def _edges(obstacles: tuple[FloatArray, ...]) -> tuple[FloatArray, NDArray[np.int64]]:
    """The obstacles' :func:`polygon_edge_table`, kept for the last few obstacle tuples: one plan
    checks hundreds of points and segments against the same tuple (a scenario's ``obstacles``).
    Keyed by identity, the tuple kept with its table (so its id is not reused while cached); only a
    tuple of read-only arrays (a scenario's) is cached, since anything else may change in place."""
    if not (isinstance(obstacles, tuple) and all(isinstance(o, np.ndarray) and not o.flags.writeable
                                                 for o in obstacles)):
        return polygon_edge_table(obstacles)
    hit = _EDGES.get(id(obstacles))
    if hit is not None and hit[0] is obstacles:
        return hit[1]
    table = polygon_edge_table(obstacles)
    _EDGES[id(obstacles)] = (obstacles, table)
    if len(_EDGES) > 8:
        _EDGES.popitem(last=False)
    return table


def _clearance_at(p: FloatArray, obstacles: tuple[FloatArray, ...]) -> FloatArray:
    """Distance [m] of the points ``p`` ``(n, 2)`` to the nearest obstacle (compiled, as
    :func:`_clearance_at_reference`)."""
    return polygons_clearance(p[:, 0], p[:, 1], *_edges(obstacles))[0]


def _clearance_at_reference(p: FloatArray, obstacles: tuple[FloatArray, ...]) -> FloatArray:
    return np.min([polygon_distance(p[:, 0], p[:, 1], o) for o in obstacles], axis=0)


def _pull_string(pts: FloatArray, clear: FloatArray, obstacles: tuple[FloatArray, ...], r_pref: float,
                 h: float) -> FloatArray:
    """Replace runs of the grid path by straight segments that keep its clearance.

    From each kept point, jump to the farthest later point (binary search) whose
    straight segment is nowhere closer to an obstacle than the grid path between
    them is (less 1 m), capped at ``r_pref``: gaps stay centred, corners are cut
    only where free space is wide.
    """
    out, i, n = [pts[0]], 0, len(pts)
    while i < n - 1:
        lo, hi = i + 1, n - 1
        floor = np.minimum.accumulate(clear[i:])  # floor[j - i] = min clearance of the grid path i..j
        while lo < hi:
            j = (lo + hi + 1) // 2
            if _segment_ok(pts[i], pts[j], min(floor[j - i] - 1.0, r_pref), obstacles, h):
                lo = j
            else:
                hi = j - 1
        i = lo
        out.append(pts[i])
    return np.array(out)


def _segment_ok(p: FloatArray, q: FloatArray, need: float, obstacles: tuple[FloatArray, ...], h: float) -> bool:
    n = max(2, int(np.hypot(*(q - p)) / (0.5 * h)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = p + t * (q - p)
    return polygons_clearance_at_least(pts[:, 0], pts[:, 1], *_edges(obstacles), need)


def _blocked_message(scenario: Scenario, grid: _Grid, free: NDArray[np.bool_], from_start: NDArray[np.bool_],
                     owner: NDArray[np.intp], clear: FloatArray, near_ends: NDArray[np.bool_], r_min: float,
                     i0: int, i1: int, rule: str) -> str:
    """Name the narrowest opening of the widest route (the pair of obstacles whose gap decides
    it, their distance against the width needed), then every obstacle whose surroundings
    border both the region reachable from the start and the one reachable from the target."""
    from_target = np.isfinite(_dijkstra(free.ravel(), np.ones(free.size), grid.nx, grid.ny, i1, i0)[0])
    near_s, near_t = (_dilate(r.reshape(free.shape)) & ~free for r in (from_start, from_target))
    blocking = sorted(set(np.unique(owner[near_s]).tolist()) & set(np.unique(owner[near_t]).tolist()))
    names = ", ".join(f"obstacle {i}" for i in blocking) or "the obstacles"
    head = (f"scenario {scenario.name!r}: no passage from the start to the target at least {2 * r_min:g} m wide "
            f"(the narrowest gap the structure is planned through: {rule})")
    pair = _narrowest_pair(scenario, grid, clear, near_ends, i0, i1)
    if pair is not None:
        i, j, width = pair
        head += (f"; the widest route is blocked between obstacle {i} and obstacle {j}: {width:.0f} m available, "
                 f"{2 * r_min:g} m needed")
    return f"{head}; the start's and the target's regions are blocked by {names}"


def _narrowest_pair(scenario: Scenario, grid: _Grid, clear: FloatArray, near_ends: NDArray[np.bool_],
                    i0: int, i1: int) -> tuple[int, int, float] | None:
    """The two obstacles closest to the narrowest cell of the widest (max-min clearance) grid route,
    and their exact distance [m]; None when only one obstacle is near there."""
    import shapely

    value = np.where(near_ends & (clear > 0), np.inf, clear).ravel()
    value[[i0, i1]] = np.inf
    cost, parent = _grid_search(value, grid.nx, grid.ny, np.int64(i0), np.int64(i1), _MOVES, True)
    best = -cost
    if not np.isfinite(best[i1]) and best[i1] <= 0:
        return None
    cells, u = [], i1
    while u != i0 and u >= 0 and len(cells) <= value.size:
        cells.append(u)
        u = int(parent[u])
    if not cells:
        return None
    cells = np.array(cells)
    low = cells[value[cells] <= value[cells].min() + grid.h]  # the route's narrowest cells
    if len(scenario.obstacles) < 2:
        return None
    p = grid.centre(low)
    d = polygons_distances(p[:, 0], p[:, 1], *_edges(scenario.obstacles)).T  # (cells, L)
    two = np.sort(d, 1)[:, :2]
    k = int(np.argmin(two[:, 1] - two[:, 0]))  # the cell most nearly between two obstacles
    if two[k, 1] > two[k, 0] + 2 * grid.h:
        return None
    i, j = (int(m) for m in np.argsort(d[k])[:2])
    width = float(shapely.Polygon(scenario.obstacles[i]).distance(shapely.Polygon(scenario.obstacles[j])))
    return min(i, j), max(i, j), width


def _dilate(r: NDArray[np.bool_], k: int = 1) -> NDArray[np.bool_]:
    for _ in range(k):
        d = r.copy()
        d[1:] |= r[:-1]
        d[:-1] |= r[1:]
        d[:, 1:] |= r[:, :-1]
        d[:, :-1] |= r[:, 1:]
        r = d
    return r

