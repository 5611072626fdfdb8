"""The :class:`Scenario` value type (docs/model.md §Scenarios): where the structure starts, where it
goes, the obstacles and how the UAVs start, each field validated once, at construction.

A plain value: this module imports only the config, the geometry and the primitives, so every layer (guidance,
the planner, the layout generators, the registry of families in :mod:`formation_env.families`)
can import it without importing the others.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .config import (
    ANGLE_LIMIT,
    COORD_LIMIT,
    LENGTH_LIMIT,
    SPEED_LIMIT,
    FormationConfig,
    check_int,
    check_known_keys,
    check_real,
)
from .geometry import as_convex_polygon, pack_polygons
from .primitives import polygon_contains

FloatArray = NDArray[np.float64]
UAV_START_MODES = ("line", "scattered")
#: Limits of the scenario's inputs (docs/model.md §Validation).
NUM_UAVS_LIMIT = 256  #: agents; the observation and the scattered start are O(N^2)
#: Steps per episode: reset() plans the structure for all of them (4 to 9 ms and 1.8 kB a step).
MAX_CYCLES_LIMIT = 10_000
OBSTACLE_LIMIT = 100  #: obstacles per scenario (J_c costs O(obstacles x vertices) per candidate)
VERTEX_LIMIT = 128  #: vertices per obstacle (a shapely circle has 64)
#: Relaxations of the scattered start's spacing (x0.9 each) before the deterministic grid fallback.
SCATTER_RELAXATIONS = 20


DEFAULT_MAX_CYCLES = 600  #: truncation step of a scenario that does not choose one [steps]


@dataclass(frozen=True, eq=False)
class Scenario:
    """One mission.  Positions in m, angles in rad, speeds in m/s.

    ``start`` is the structure's initial centre; ``heading`` its initial
    ``alpha_c`` (default: towards the target); ``theta0`` the first axis
    (default: heading + pi/2, long axis across the path, docs/model.md §Scenarios).
    ``uav_start`` is ``"line"`` (a line across the path inside the ellipse,
    heading along the path at v0), ``"scattered"`` (seeded random positions and
    headings in a box of half-size ``scatter`` around the start, partly outside
    the ellipse), or an explicit ``(N, 2)`` / ``(N, 4)`` array of
    ``(x, y[, v, alpha])``.

    ``random_pool`` (the *levels*) makes the scenario a family's: each reset draws one of these
    seeds and the layout that ``family`` (a name in :mod:`formation_env.families`, default
    ``"random"``) draws from it replaces this scenario's route and obstacles
    (:data:`formation_env.layouts.LAYOUT_FIELDS`).  A ``range`` is kept as a range (no copy).
    """

    name: str = "custom"
    target: tuple[float, float] = (2000.0, 0.0)
    start: tuple[float, float] = (100.0, 0.0)
    obstacles: tuple[Any, ...] = ()
    num_uavs: int = 8
    uav_start: Any = "line"
    heading: float | None = None
    theta0: float | None = None
    v_c0: float = 4.0
    scatter: float = 300.0
    goal_radius: float = 30.0
    max_cycles: int = DEFAULT_MAX_CYCLES
    random_pool: tuple[int, ...] | range = field(default=(), repr=False)
    family: str = "random"

    def __post_init__(self) -> None:
        # Every field is checked and normalized here (docs/model.md §Validation); arrays are
        # copied and made read-only, so nothing the caller keeps can change the scenario later.
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a string, got {self.name!r}")
        set_ = object.__setattr__
        set_(self, "num_uavs", check_int("num_uavs", self.num_uavs, 1, NUM_UAVS_LIMIT, "UAVs"))
        for key in ("target", "start"):
            set_(self, key, check_point(key, getattr(self, key)))
        set_(self, "obstacles", check_obstacles(self.obstacles))
        for key in ("start", "target"):
            _check_outside(key, getattr(self, key), self.obstacles)
        set_(self, "uav_start", _check_uav_start(self.uav_start, self.num_uavs))
        for key in ("heading", "theta0"):
            if getattr(self, key) is not None:
                set_(self, key, check_real(key, getattr(self, key), -ANGLE_LIMIT, ANGLE_LIMIT, unit="rad"))
        set_(self, "v_c0", check_real("v_c0", self.v_c0, 0.0, SPEED_LIMIT, unit="m/s"))
        set_(self, "scatter", check_real("scatter", self.scatter, 1.0, LENGTH_LIMIT, unit="m"))
        goal = check_real("goal_radius", self.goal_radius, 0.0, LENGTH_LIMIT, lo_open=True, unit="m")
        set_(self, "goal_radius", goal)
        set_(self, "max_cycles", check_int("max_cycles", self.max_cycles, 1, MAX_CYCLES_LIMIT, "steps"))
        set_(self, "random_pool", _check_pool(self.random_pool))
        if not isinstance(self.family, str) or not self.family:
            raise TypeError(f"family must be a non-empty string (a registered family's name), got {self.family!r}")

    # --- derived ---------------------------------------------------------
    @property
    def alpha_c0(self) -> float:
        if self.heading is not None:
            return float(self.heading)
        d = np.subtract(self.target, self.start)
        return float(math.atan2(d[1], d[0]))

    @property
    def packed_obstacles(self) -> FloatArray:
        return pack_polygons(self.obstacles)

    def structure_state0(self, cfg: FormationConfig) -> FloatArray:
        """Initial structure state (x_c, y_c, v_c, alpha_c, theta, a, b)."""
        theta = self.alpha_c0 + math.pi / 2 if self.theta0 is None else float(self.theta0)
        return np.array([*self.start, self.v_c0, self.alpha_c0, theta, cfg.a0, cfg.b0])

    def structure_key(self) -> tuple:
        """What the structure layer depends on (the cache key, with the config)."""
        obs = tuple(tuple(map(tuple, np.round(o, 9))) for o in self.obstacles)
        return (self.target, self.start, obs, self.alpha_c0, self.theta0, self.v_c0, self.goal_radius, self.max_cycles)

    def with_(self, **changes: Any) -> Scenario:
        check_known_keys(changes, SCENARIO_FIELDS, "Scenario")
        # Frozen and validated: no changes need no copy (and no second validation, e.g. per reset).
        return dataclasses.replace(self, **changes) if changes else self

    def uav_states0(self, rng: np.random.Generator, cfg: FormationConfig) -> FloatArray:
        """Initial UAV states ``(N, 4)``; random modes draw from ``rng`` only."""
        n, s0 = self.num_uavs, self.structure_state0(cfg)
        if isinstance(self.uav_start, np.ndarray):
            x = self.uav_start
            if x.shape[1] == 4:
                return x.copy()
            return np.column_stack([x, np.full(n, cfg.v0), np.full(n, s0[3])])
        if self.uav_start == "line":
            across = np.array([math.cos(s0[4]), math.sin(s0[4])])
            offs = np.linspace(-0.75, 0.75, n) * cfg.a0 if n > 1 else np.zeros(1)
            pos = np.asarray(self.start) + offs[:, None] * across
            return np.column_stack([pos, np.full(n, cfg.v0), np.full(n, s0[3])])
        return _scattered(rng, n, np.asarray(self.start), self.scatter, cfg)


SCENARIO_FIELDS = tuple(f.name for f in dataclasses.fields(Scenario))


def _numeric_array(key: str, value: Any) -> FloatArray:
    """A float64 copy of a numeric (not bool, not string) array, or an error naming ``key``."""
    if value is None or isinstance(value, (str, bytes, Mapping)) or hasattr(value, "geom_type"):
        raise TypeError(f"{key} must be numbers, got {type(value).__name__} {value!r:.80}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as e:  # ragged nesting
        raise ValueError(f"{key} must be a rectangular array of numbers, got {value!r:.80} ({e})") from None
    if arr.dtype.kind not in "iuf" or _has_bool(value):
        raise TypeError(f"{key} must hold numbers only (no bool, str or None), got {value!r:.80}")
    return np.array(arr, dtype=np.float64)  # always a copy


def _has_bool(value: Any) -> bool:
    """True if a nested list/tuple holds a bool (numpy would silently turn it into 0.0/1.0)."""
    if isinstance(value, (bool, np.bool_)):
        return True
    return isinstance(value, (list, tuple)) and any(_has_bool(x) for x in value)


def _check_coords(key: str, xy: FloatArray) -> None:
    if not np.all(np.isfinite(xy)) or np.max(np.abs(xy), initial=0.0) > COORD_LIMIT:
        raise ValueError(f"{key} coordinates must be finite with |x|, |y| <= {COORD_LIMIT:g} m, "
                         f"got {xy.tolist()!r:.120}")


def check_point(key: str, value: Any) -> tuple[float, float]:
    """``(x, y)`` [m]: two finite numbers within the coordinate limit."""
    v = _numeric_array(key, value)
    if v.shape != (2,):
        raise ValueError(f"{key} must be two numbers (x, y) in m, got {value!r:.80}")
    _check_coords(key, v)
    return (float(v[0]), float(v[1]))


def check_obstacles(value: Any) -> tuple[FloatArray, ...]:
    """The obstacles as a tuple of read-only ``(V, 2)`` counter-clockwise vertex arrays.

    ``value`` is a list/tuple (or ``(L, V, 2)`` array) of convex polygons, each a vertex
    list or a shapely Polygon.  Anything else raises an error naming the obstacle input.
    """
    if isinstance(value, np.ndarray) and value.ndim == 3:
        value = list(value)
    if not isinstance(value, (list, tuple)):
        raise TypeError("obstacles must be a list of convex polygons (vertex lists or shapely Polygons), "
                        f"got {type(value).__name__} {value!r:.80}")
    if len(value) > OBSTACLE_LIMIT:
        raise ValueError(f"obstacles must hold at most {OBSTACLE_LIMIT} polygons, got {len(value)}")
    return tuple(_check_obstacle(o, f"obstacle {i} (obstacles[{i}])") for i, o in enumerate(value))


def _check_obstacle(o: Any, name: str) -> FloatArray:
    if hasattr(o, "geom_type"):  # shapely
        if o.geom_type != "Polygon":
            raise TypeError(f"{name} must be a convex Polygon, got a shapely "
                            f"{o.geom_type} (split a MultiPolygon into its polygons)")
        if len(o.interiors):
            raise ValueError(f"{name}: polygons with holes are not supported")
        o = np.asarray(o.exterior.coords)[:-1]
    v = _numeric_array(name, o)
    if v.ndim != 2 or v.shape[1] != 2 or not 3 <= len(v) <= VERTEX_LIMIT:
        raise ValueError(f"{name} must have 3 to {VERTEX_LIMIT} vertices, shape (V, 2), got shape {v.shape} "
                         "(obstacles is a list of polygons, each a list of (x, y) vertices)")
    _check_coords(name, v)
    poly = np.array(as_convex_polygon(v, name))
    poly.flags.writeable = False
    return poly


def _check_outside(key: str, point: tuple[float, float], obstacles: tuple[FloatArray, ...]) -> None:
    """The structure's start and its target must not lie strictly inside an obstacle (it would
    start in collision, or aim where it cannot be clear); the boundary is allowed."""
    p = np.asarray(point)
    for i, v in enumerate(obstacles):
        if polygon_contains(p, v):
            raise ValueError(f"{key} must lie outside every obstacle, got {key}={point} inside obstacle {i}")


def _check_uav_start(value: Any, n: int) -> Any:
    if isinstance(value, str):
        if value not in UAV_START_MODES:
            raise ValueError(f"uav_start must be one of {UAV_START_MODES} or an array, got {value!r}")
        return value
    arr = _numeric_array("uav_start", value)
    if arr.ndim != 2 or arr.shape[1] not in (2, 4) or len(arr) != n:
        raise ValueError(f"uav_start array must have shape ({n}, 2) or ({n}, 4) = (x, y[, v, alpha]), "
                         f"got shape {arr.shape}")
    _check_coords("uav_start", arr[:, :2])
    if arr.shape[1] == 4:
        columns = ((2, "v", 0.0, SPEED_LIMIT, "m/s"), (3, "alpha", -ANGLE_LIMIT, ANGLE_LIMIT, "rad"))
        for col, key, lo, hi, unit in columns:
            bad = ~(np.isfinite(arr[:, col]) & (arr[:, col] >= lo) & (arr[:, col] <= hi))
            if bad.any():
                raise ValueError(f"uav_start[:, {col}] ({key}) must be finite in [{lo:g}, {hi:g}] {unit}, "
                                 f"got {arr[bad, col].tolist()}")
    arr.flags.writeable = False
    return arr


def _check_pool(value: Any) -> tuple[int, ...] | range:
    if isinstance(value, range):  # O(1): its ends bound every seed
        if len(value) and (min(value[0], value[-1]) < 0 or max(value[0], value[-1]) > 2**63 - 1):
            raise ValueError(f"random_pool seeds must be in [0, 2**63 - 1], got {value!r}")
        return value
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        raise TypeError(f"random_pool must be a sequence of integer seeds >= 0, got {value!r:.80}")
    return tuple(check_int(f"random_pool[{i}]", s, 0, 2**63 - 1, "") for i, s in enumerate(value))


def _scattered(rng: np.random.Generator, n: int, centre: FloatArray, half: float, cfg: FormationConfig) -> FloatArray:
    """Random starts at least d1 + d2 apart (rejection sampling, relaxed if crowded): what
    :func:`_scattered_reference` draws, from the same numbers of ``rng``, leaving it in the same state.

    On a PCG64 generator (``np.random.default_rng``'s) the uniforms come as one block (each of the
    reference's ``uniform(lo, hi)`` draws is ``lo + (hi - lo) * random()``), the rejection runs compiled
    (:func:`_scatter_kernel`), and the generator is put back and advanced by exactly the numbers used;
    any other generator draws as the reference does."""
    bg = rng.bit_generator
    if type(bg) is not np.random.PCG64:
        return _scattered_reference(rng, n, centre, half, cfg)
    state = bg.state
    size = 10 * n + 8  # about five draws per UAV and the headings: the usual case needs fewer
    out = np.empty((n, 4))
    while True:
        u = rng.random(size)
        used = _scatter_kernel(u, n, float(centre[0]), float(centre[1]), float(half), cfg.d1 + cfg.d2,
                               50 * n, SCATTER_RELAXATIONS, out)
        if used >= 0:
            break
        bg.state = state  # the block ran out: again, with room for every draw up to the grid fallback
        size = 2 * 50 * n * (SCATTER_RELAXATIONS + 1) + n
    if used >= _GRID_FLAG:  # the grid fallback
        used -= _GRID_FLAG
        out[:, :2] = _grid(n, centre, half)
    out[:, 2] = cfg.v0
    out[:, 3] = -math.pi + (math.pi - -math.pi) * u[used:used + n]
    bg.state = state
    bg.advance(used + n)
    if state["has_uint32"] or state["uinteger"]:  # advance() cleared the buffered 32-bit half: put it back
        after = bg.state
        after["has_uint32"], after["uinteger"] = state["has_uint32"], state["uinteger"]
        bg.state = after
    return out


#: Added to :func:`_scatter_kernel`'s count of used uniforms when it ends in the grid fallback.
_GRID_FLAG = 1 << 40


@nb.njit(cache=True, error_model="numpy")
def _scatter_kernel(u, n, cx, cy, half, sep, per_relax, relaxations, pos):
    """:func:`_scattered_reference`'s rejection loop on the uniforms ``u`` (its draws, in order): fills ``pos``
    (n, 2) and returns how many uniforms the positions used (plus :data:`_GRID_FLAG` where the positions are
    the grid's), or -1 if ``u`` is too short for them and the n headings after them.  ``pos``: the
    start array (n, 4) whose first two columns it fills."""
    lo, width = -half, half - -half
    placed, attempt, used = 0, 0, 0
    while placed < n:
        if used + 2 + n > u.shape[0]:
            return -1
        px = cx + (lo + width * u[used])
        py = cy + (lo + width * u[used + 1])
        used += 2
        ok = True
        for k in range(placed):
            if not math.hypot(pos[k, 0] - px, pos[k, 1] - py) >= sep:
                ok = False
                break
        if ok:
            pos[placed, 0], pos[placed, 1] = px, py
            placed += 1
        attempt += 1
        if attempt % per_relax == 0:
            if attempt // per_relax > relaxations:
                return used + _GRID_FLAG if used + n <= u.shape[0] else -1
            sep *= 0.9
    return used


def _scattered_reference(rng: np.random.Generator, n: int, centre: FloatArray, half: float,
                         cfg: FormationConfig) -> FloatArray:
    """Random starts at least d1 + d2 apart (rejection sampling, relaxed if crowded); the numpy reference
    of :func:`_scattered`.

    The spacing shrinks by 0.9 after every 50 n failed draws, at most SCATTER_RELAXATIONS
    times; then the UAVs go on a regular grid over the box (deterministic), so this always ends.
    """
    sep = cfg.d1 + cfg.d2
    pos = np.empty((n, 2))
    placed, attempt = 0, 0
    while placed < n:
        p = centre + rng.uniform(-half, half, 2)
        d = pos[:placed] - p
        if np.all(np.hypot(d[:, 0], d[:, 1]) >= sep):
            pos[placed] = p
            placed += 1
        attempt += 1
        if attempt % (50 * n) == 0:
            if attempt // (50 * n) > SCATTER_RELAXATIONS:
                pos = _grid(n, centre, half)
                break
            sep *= 0.9
    heading = rng.uniform(-math.pi, math.pi, n)
    return np.column_stack([pos, np.full(n, cfg.v0), heading])


def _grid(n: int, centre: FloatArray, half: float) -> FloatArray:
    """n points on a k x k grid (k = ceil(sqrt(n))) filling the box of half-size ``half``."""
    k = math.ceil(math.sqrt(n))
    ticks = (np.arange(k) + 0.5) / k * 2 * half - half
    gx, gy = np.meshgrid(ticks, ticks)
    return centre + np.column_stack([gx.ravel(), gy.ravel()])[:n]


def scenario_from_dict(d: dict[str, Any]) -> Scenario:
    """A scenario from a dict of fields (e.g. parsed JSON); Scenario validates every value."""
    if not isinstance(d, Mapping):
        raise TypeError(f"a scenario dict must be a mapping of Scenario fields, got {type(d).__name__}")
    check_known_keys(d, SCENARIO_FIELDS, "scenario")
    return Scenario(**d)


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """JSON-ready dict of a scenario (round-trips through :func:`scenario_from_dict`)."""
    d = {k: getattr(s, k) for k in SCENARIO_FIELDS}
    d["obstacles"] = [o.tolist() for o in s.obstacles]
    d["random_pool"] = list(s.random_pool)  # a range too
    if isinstance(s.uav_start, np.ndarray):
        d["uav_start"] = s.uav_start.tolist()
    return d
