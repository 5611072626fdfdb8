"""The ``random`` family: seeded layouts of gates along a route in any direction
(docs/model.md §Scenarios).

Each layout is a pure function of its seed (and the options): a route heading
drawn from the full circle, 1 to 4 gates 500 to 700 m apart, each two convex
blocks (3 to 8 vertices) around a gap 240 to 360 m wide whose centre is offset
up to 150 m from the straight route, the gate turned by up to 0.25 rad, and
sometimes a block near the start or the target.  Consecutive gap centres differ
by at most ``max_jump * spacing`` sideways; the default 0.6 allows every pair of
offsets, down to gaps alternating +-150 m at 500 m (the structure slows down for
them: docs/model.md §Guidance).  Every layout is
passable: it is redrawn from the same seed's stream until
:func:`formation_env.guidance.reference_path` finds a passage at least
``2 * l1`` wide for the config given (the env passes its own).  The pool is the
user's choice: any collection of seeds (``random_pool``, or ``num_levels`` /
``start_level`` / ``split`` of :mod:`formation_env.families`), as large as wanted;
every seed is a different layout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig, check_known_keys
from .guidance import reference_path
from .scenario import Scenario

FloatArray = NDArray[np.float64]

#: The fields of a drawn layout that replace the base scenario's when an env draws from a pool.
LAYOUT_FIELDS = ("name", "start", "target", "obstacles", "heading", "theta0", "max_cycles")


@dataclass(frozen=True)
class LayoutOptions:
    """Ranges of the random family (lengths in m, angles in rad)."""

    gates: tuple[int, int] = (1, 4)  #: number of gates, inclusive
    spacing: tuple[float, float] = (500.0, 700.0)  #: between consecutive gates
    first_gate: tuple[float, float] = (600.0, 900.0)  #: start to the first gate
    after_last: tuple[float, float] = (500.0, 800.0)  #: last gate to the target
    gap: tuple[float, float] = (240.0, 360.0)  #: gap width
    offset: float = 150.0  #: largest offset of a gap centre from the straight route
    max_jump: float = 0.6  #: largest sideways step between consecutive gap centres, per m of spacing
    depth: tuple[float, float] = (80.0, 200.0)  #: block extent along the route
    length: tuple[float, float] = (250.0, 450.0)  #: block extent across the route
    tilt: float = 0.25  #: largest rotation of a gate (the ellipse does not rotate: u_theta_max = 0)
    near_end_block: float = 0.3  #: probability of an extra block near the start, and again near the target
    heading: tuple[float, float] = (-math.pi, math.pi)  #: route heading range
    max_redraws: int = 50  #: attempts before giving up on a seed


def family_max_cycles(opt: LayoutOptions = LayoutOptions()) -> int:
    """Truncation step that covers the family's longest route (the per-layout rule of :func:`_draw`)."""
    longest = opt.first_gate[1] + (opt.gates[1] - 1) * opt.spacing[1] + opt.after_last[1]
    return int(longest / 3.0) + 200


def random_layout(seed: int, num_uavs: int = 8, cfg: FormationConfig | None = None,
                  accept: Callable[[Scenario], bool] | None = None, **options: Any) -> Scenario:
    """One layout passable for ``cfg`` (default: :class:`FormationConfig()`; the env passes its own)
    and, with ``accept``, one it accepts (the families' flight check); ``options`` override
    :class:`LayoutOptions` fields."""
    check_known_keys(options, tuple(f.name for f in fields(LayoutOptions)), "random_layout")
    opt = replace(LayoutOptions(), **options)
    rng = np.random.default_rng(seed)
    cfg = FormationConfig() if cfg is None else cfg
    for _ in range(opt.max_redraws):
        scen = _draw(rng, opt, seed, num_uavs)
        try:
            reference_path(scen, cfg)
        except ValueError:
            continue
        if accept is None or accept(scen):
            return scen
    raise ValueError(f"random_layout({seed}): no passable layout in {opt.max_redraws} draws with {opt}")


def apply_layout(base: Scenario, layout: Scenario) -> Scenario:
    """``base`` with the drawn layout's :data:`LAYOUT_FIELDS` (route, obstacles, name)."""
    return replace(base, random_pool=(), **{k: getattr(layout, k) for k in LAYOUT_FIELDS})


def _draw(rng: np.random.Generator, opt: LayoutOptions, seed: int, num_uavs: int) -> Scenario:
    n = int(rng.integers(opt.gates[0], opt.gates[1] + 1))
    x = float(rng.uniform(*opt.first_gate))
    obstacles, centre = [], 0.0
    for i in range(n):
        if i:
            step = float(rng.uniform(*opt.spacing))
            x += step
            jump = opt.max_jump * step
            centre = float(rng.uniform(max(-opt.offset, centre - jump), min(opt.offset, centre + jump)))
        else:
            centre = float(rng.uniform(-opt.offset, opt.offset))
        obstacles += _gate(rng, opt, x, centre)
    length = x + float(rng.uniform(*opt.after_last))
    for at in (0.0, length):
        if rng.uniform() < opt.near_end_block:
            obstacles.append(_near_end_block(rng, at))
    heading = float(rng.uniform(*opt.heading))
    c, s = math.cos(heading), math.sin(heading)
    R = np.array([[c, -s], [s, c]])
    return Scenario(name=f"random[{seed}]", start=(0.0, 0.0), target=tuple(R @ [length, 0.0]),
                    obstacles=tuple(o @ R.T for o in obstacles), num_uavs=num_uavs, uav_start="scattered",
                    scatter=200.0, max_cycles=int(length / 3.0) + 200)


def _gate(rng: np.random.Generator, opt: LayoutOptions, x: float, centre: float) -> list[FloatArray]:
    """Two blocks around a gap at ``x`` (route frame), turned together about the gap centre."""
    gap, depth, tilt = rng.uniform(*opt.gap), rng.uniform(*opt.depth), rng.uniform(-opt.tilt, opt.tilt)
    c, s = math.cos(tilt), math.sin(tilt)
    R = np.array([[c, -s], [s, c]])
    pivot = np.array([x + depth / 2, centre])
    out = []
    for side in (1.0, -1.0):
        inner = centre + side * gap / 2
        box = np.array([[x, inner], [x + depth, inner + side * rng.uniform(*opt.length)]])
        out.append((_convex_in(rng, box) - pivot) @ R.T + pivot)
    return out


def _near_end_block(rng: np.random.Generator, along: float) -> FloatArray:
    """A block beside the route near the start or the target, clear of the initial ellipse
    (semi-axes 200 across, 100 along) and of the goal."""
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    cx, cy = along + rng.uniform(-250.0, 250.0), side * rng.uniform(260.0, 380.0)
    half = rng.uniform(40.0, 80.0, 2)
    return _convex_in(rng, np.array([[cx - half[0], cy - half[1]], [cx + half[0], cy + half[1]]]))


def _convex_in(rng: np.random.Generator, box: FloatArray) -> FloatArray:
    """A random convex polygon of 3 to 8 vertices inside the box's inscribed ellipse (the convex
    hull of points spread around it, so that even a triangle spans the box)."""
    import shapely

    lo, hi = box.min(0), box.max(0)
    n = int(rng.integers(3, 9))
    t = (np.arange(n) + rng.uniform(0.2, 0.8, n)) * (2 * np.pi / n) + rng.uniform(0, 2 * np.pi)
    r = rng.uniform(0.85, 1.0, n)
    pts = 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.column_stack([r * np.cos(t), r * np.sin(t)])
    return np.asarray(shapely.MultiPoint(pts).convex_hull.exterior.coords)[:-1]
