"""The structure's flight contract (docs/model.md §Scenarios): a layout is *flown* when the
structure's closed loop (its plan) reaches the target with its ellipse overlapping obstacles by at
most :data:`OVERLAP_OK` of its area and its area within :data:`AREA_OK` of ``pi a0 b0``.

The closed loop depends only on the layout and the config, and the env plans it anyway (cached),
so acceptance is exact: :func:`check_flown` refuses, naming what failed with the numbers and the
limits, every layout whose plan breaks the contract.  ``guidance="literal"`` (the paper's eq. 7)
is not checked.

A layout the configured bounds do not fly (the paper's ``u_theta_max = 0``) is planned once more
with rotation (``u_theta_fallback``, :func:`formation_env.structure_mpc.plan_structure`), and that
plan is the layout's when it flies it (docs/model.md §Guidance, "The rotation fallback"); where
neither flies and the path passes an opening narrower than ``pass_width``, then in the
narrow-passage mode, without and with rotation ("The narrow-passage mode"): the contract is
checked on the plan the env serves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import FormationConfig
from .costs import structure_obstacle_areas
from .dynamics import SA, SB, THETA, XC, YC
from .plans import StructurePlan
from .scenario import Scenario

#: The contract's bounds (issue 18): largest overlap with obstacles, as a share of the ellipse's area,
#: and largest ``|area - area0| / area0``.  ``scripts/drawn_layouts.py`` uses these.
OVERLAP_OK, AREA_OK = 0.01, 0.25
#: Overlap areas below this are rounding [m^2]; an obstacle overlapping the start by more is the user's set-up.
OVERLAP_EPS = 1.0


@dataclass(frozen=True)
class FlightReport:
    """What a plan did, against the contract (steps count from 0, the start)."""

    reached_step: int | None  #: first step within ``goal_radius`` (None: never)
    steps: int  #: steps planned (``max_cycles`` unless reached before)
    closest: float  #: smallest distance of the centre to the target [m]
    closest_step: int
    overlap_max: float  #: largest overlap, summed over obstacles, / the ellipse's area
    overlap_step: int
    overlap_obstacle: int  #: the obstacle overlapping most at ``overlap_step`` (-1: none)
    area_deviation_max: float  #: largest ``|pi a b - area0| / area0``
    area_step: int
    ignored: tuple[int, ...] = ()  #: obstacles overlapping the start already (the user's set-up, not counted)

    @property
    def flown(self) -> bool:
        return self.reached_step is not None and self.within_bounds

    @property
    def within_bounds(self) -> bool:
        return self.overlap_max <= OVERLAP_OK and self.area_deviation_max <= AREA_OK

    def failures(self, max_cycles: int, reach: bool = True) -> list[str]:
        """What breaks the contract, one phrase each (empty: flown; ``reach=False``: the bounds only)."""
        out = []
        if self.overlap_max > OVERLAP_OK:
            out.append(f"at step {self.overlap_step} its ellipse overlaps obstacle {self.overlap_obstacle} by "
                       f"{100 * self.overlap_max:.1f} % of its area (limit {100 * OVERLAP_OK:g} %)")
        if self.area_deviation_max > AREA_OK:
            out.append(f"at step {self.area_step} its area is {100 * self.area_deviation_max:.1f} % off "
                       f"pi a0 b0 (limit {100 * AREA_OK:g} %)")
        if reach and self.reached_step is None:
            out.append(f"it does not reach the target within max_cycles = {max_cycles} "
                       f"(closest {self.closest:.0f} m at step {self.closest_step})")
        return out


def flight_report(plan: StructurePlan, scenario: Scenario, cfg: FormationConfig) -> FlightReport:
    """The plan's reach, largest overlap (step, obstacle) and largest area deviation (step).

    Obstacles that overlap the initial ellipse by more than :data:`OVERLAP_EPS` are the user's set-up
    (e.g. a test of the cost) and are not counted (``ignored``); the drawn and random families never
    place one there."""
    S = plan.states
    area = math.pi * S[:, SA] * S[:, SB]
    dist = np.hypot(S[:, XC] - scenario.target[0], S[:, YC] - scenario.target[1])
    dev = np.abs(area - cfg.area0) / cfg.area0
    k_area, k_close = int(np.argmax(dev)), int(np.argmin(dist))
    ignored: tuple[int, ...] = ()
    frac, k_over, worst = np.zeros(len(S)), 0, -1
    if scenario.obstacles:
        over = structure_obstacle_areas(S[:, None, :], scenario.packed_obstacles)[:, 0]  # (T + 1, L)
        start = over[0] > OVERLAP_EPS
        ignored = tuple(int(i) for i in np.flatnonzero(start))
        over[:, start] = 0.0
        frac = over.sum(-1) / area
        k_over = int(np.argmax(frac))
        worst = int(np.argmax(over[k_over])) if frac[k_over] > 0 else -1
    return FlightReport(plan.reached_step, plan.T, float(dist[k_close]), k_close, float(frac[k_over]), k_over,
                        worst, float(dev[k_area]), k_area, ignored)


def check_flown(plan: StructurePlan, scenario: Scenario, cfg: FormationConfig, *, reach: bool = True) -> FlightReport:
    """The plan's :class:`FlightReport`; raises ValueError naming every failure, with the numbers and
    the limits, when the plan breaks the contract (``reach=False``: a ``max_cycles`` the caller chose
    may end the episode before the target; the bounds still apply)."""
    report = flight_report(plan, scenario, cfg)
    failed = report.failures(scenario.max_cycles, reach)
    if failed:
        from .guidance import route_note

        note = route_note(scenario, cfg) if cfg.guidance == "path" else ""
        from .structure_mpc import narrow_mode

        narrow = narrow_mode(scenario, cfg)
        if fallback_tried(plan, cfg):
            failed.append(f"its rotation fallback (u_theta_fallback = {cfg.u_theta_fallback:g} rad/s) "
                          "does not fly it either" + (", nor its narrow-passage mode" if narrow else ""))
        elif narrow and not rotates(plan):
            failed.append("its narrow-passage mode does not fly it either")
        raise ValueError(f"scenario {scenario.name!r}: the structure MPC does not fly this layout: "
                         + "; ".join(failed) + (f" ({note})" if note else ""))
    return report


def rotates(plan: StructurePlan) -> bool:
    """Whether the plan's ellipse turns (theta changes): with ``u_theta_max = 0``, a plan of the rotation
    fallback (:func:`formation_env.structure_mpc.fallback_config`)."""
    theta = plan.states[:, THETA]
    return bool(np.any(theta != theta[0]))


def fallback_tried(plan: StructurePlan, cfg: FormationConfig) -> bool:
    """Whether :func:`formation_env.structure_mpc.plan_structure` planned the rotation fallback of a
    layout whose served plan is ``plan`` and is not flown: it does wherever ``cfg`` has a fallback
    and the first plan is not flown, and serves the first plan when the fallback does not fly either."""
    from .structure_mpc import fallback_config

    return fallback_config(cfg) is not None and not (cfg.u_theta_max == 0 and rotates(plan))


# --------------------------------------------------------------------------
# The plans the contract is checked on
# --------------------------------------------------------------------------

def served_plan(plan: StructurePlan, max_cycles: int) -> StructurePlan | None:
    """The plan of the same layout with another ``max_cycles``, without planning: the closed loop
    depends on ``max_cycles`` only through the number of steps it runs (it stops at the goal), so a
    plan that reached the goal by ``max_cycles`` is that plan, and a longer one cut at ``max_cycles``
    is its first steps (tested).  None when ``plan`` ran out before the goal and before ``max_cycles``."""
    if plan.reached_step is not None and plan.reached_step <= max_cycles:
        return plan
    if plan.T < max_cycles:
        return None
    if plan.T == max_cycles and plan.reached_step is None:
        return plan
    m = max_cycles
    return StructurePlan(plan.states[: m + 1], plan.inputs[:m], plan.predictions[:m], plan.costs[:m], None,
                         plan.solve_ms[:m])


def flown_plan(scenario: Scenario, cfg: FormationConfig, root: object = None, settings: object = None) -> StructurePlan:
    """The plan of ``scenario`` (memory, else the disk cache ``root``, else planned), checked with
    :func:`check_flown` (ValueError when not flown); an accepted plan is kept in memory and stored
    under ``root`` (None: memory only)."""
    from . import plans
    from .structure_mpc import StructureMPCSettings, plan_structure

    settings = StructureMPCSettings() if settings is None else settings
    key = plans.plan_key(scenario, cfg, settings)
    plan = plans._CACHE.get(key)
    stored = plan is not None and root is None
    if plan is None and root is not None:
        plan = plans._disk_load(key, root)
        stored = plan is not None
    if plan is None:
        plan = plan_structure(scenario, cfg, settings, use_cache=False)
    check_flown(plan, scenario, cfg)
    plans._CACHE.put(key, plan)
    if not stored and root is not None:
        path = plans._disk_path(key, root)
        if path is not None and not path.exists():
            plans._disk_store(key, plan, root)
    return plan
