"""The UAV layer of one environment step, batch-first.

Every array has a leading batch axis ``B`` (the env is ``B = 1``): UAV states
``(B, N, 4)`` ``(x, y, v, alpha)``, actions ``(B, N, 2)`` ``(u1, u2)``, the
structure state after the step ``(B, 7)`` and packed convex obstacles
``(L, V, 2)`` (see :func:`formation_env.geometry.pack_polygons`).  The cost is
not computed here: :func:`step_uavs` calls :func:`formation_env.costs.uav_cost_terms`,
the one home of J_d, with the per-step arguments of SPEC 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .costs import UAV_TERMS, uav_cost_terms, uav_geometry
from .dynamics import clip_uav_input, uav_step

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class UAVFacts:
    """Per-agent facts ``(B, N)`` about the UAVs relative to the structure and each other."""

    d_M: FloatArray  #: Mahalanobis distance to the structure (1 on the boundary)
    inside: BoolArray  #: d_M <= 1
    nearest_distance: FloatArray  #: distance to the nearest other UAV [m] (inf when N = 1)
    in_obstacle: BoolArray  #: inside (or on the edge of) any obstacle


@dataclass(frozen=True)
class UAVStepResult:
    """Output of :func:`step_uavs`."""

    states: FloatArray  #: new UAV states (B, N, 4)
    actions: FloatArray  #: the applied, clipped actions (B, N, 2)
    cost_terms: dict[str, FloatArray]  #: the five weighted J_d terms, each (B, N)
    facts: UAVFacts


def others_index(n: int) -> NDArray[np.intp]:
    """``(N, N-1)`` indices of the other agents for each agent, in agent order."""
    idx = np.arange(n)
    return np.array([np.delete(idx, i) for i in range(n)], dtype=np.intp).reshape(n, max(n - 1, 0))


def others_positions(states: FloatArray) -> FloatArray:
    """For each agent, the other agents' positions ``(B, N, N-1, 2)`` [m]."""
    return states[:, others_index(states.shape[1]), :2]


def points_in_convex_polygons(points: FloatArray, polygons: FloatArray) -> BoolArray:
    """Whether each point ``(..., 2)`` lies in any convex CCW polygon of ``(L, V, 2)``.

    A point is inside when it is on the left of (or on) every edge; padding
    vertices (repeated last vertex) give zero-length edges whose cross product
    is 0, so they never exclude a point.
    """
    if polygons.shape[0] == 0:
        return np.zeros(points.shape[:-1], dtype=bool)
    start = polygons  # (L, V, 2)
    edge = np.roll(polygons, -1, axis=-2) - polygons
    rel = points[..., None, None, :] - start  # (..., L, V, 2)
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    return np.any(np.all(cross >= 0.0, axis=-1), axis=-1)


def nearest_distances(states: FloatArray) -> FloatArray:
    """Distance ``(B, N)`` [m] from each UAV to its nearest neighbour (inf when alone)."""
    if states.shape[1] < 2:
        return np.full(states.shape[:2], np.inf)
    diff = others_positions(states) - states[:, :, None, :2]
    return np.min(np.hypot(diff[..., 0], diff[..., 1]), axis=-1)


def uav_facts(states: FloatArray, structure: FloatArray, obstacles: FloatArray) -> UAVFacts:
    """Geometry facts for UAV states ``(B, N, 4)`` and structure states ``(B, 7)``."""
    d_M = uav_geometry(states[:, :, None, :], structure[:, None, None, :])[..., 0]
    return UAVFacts(
        d_M=d_M,
        inside=d_M <= 1.0,
        nearest_distance=nearest_distances(states),
        in_obstacle=points_in_convex_polygons(states[..., :2], obstacles),
    )


def step_cost_terms(
    states: FloatArray, actions: FloatArray, structure: FloatArray, cfg: FormationConfig
) -> dict[str, FloatArray]:
    """The per-step J_d terms (SPEC 4), each ``(B, N)``.

    ``states`` are the realized states after the step, ``structure`` the
    structure after the step, ``actions`` the applied (clipped) inputs: the
    cost is evaluated with H = 1, K = 1 and unit time weights.
    """
    terms = uav_cost_terms(
        states[:, :, None, :],
        structure[:, None, None, :],
        others_positions(states),
        actions[:, :, None, :],
        cfg,
        time_weights=np.ones(1),
    )
    return {k: np.broadcast_to(terms[k], states.shape[:2]).astype(float) for k in UAV_TERMS}


def step_uavs(
    states: FloatArray,
    actions: FloatArray,
    structure_after: FloatArray,
    cfg: FormationConfig,
    obstacles: FloatArray,
) -> UAVStepResult:
    """Advance the UAVs one step (eq. 13) and score the result.

    Finite out-of-bounds actions are clipped to ``cfg.uav_u_max`` first; the
    clipped action is what J_u charges, since it is what the UAV flew.
    """
    applied = clip_uav_input(actions, cfg)
    new = uav_step(states, applied, cfg)
    terms = step_cost_terms(new, applied, structure_after, cfg)
    return UAVStepResult(new, applied, terms, uav_facts(new, structure_after, obstacles))


def rewards_from_terms(terms: dict[str, FloatArray]) -> FloatArray:
    """Per-agent reward ``-(J_t + J_col + J_n1 + J_n2 + J_u)``, summed in :data:`UAV_TERMS` order."""
    cost = np.zeros_like(terms[UAV_TERMS[0]])
    for k in UAV_TERMS:
        cost = cost + terms[k]
    return -cost
