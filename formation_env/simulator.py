"""The UAV layer of the simulation: B envs x N UAVs, batch-first.

Arrays have a leading batch axis ``B``: UAV states ``(B, N, 4)`` ``(x, y, v, alpha)``,
actions ``(B, N, 2)`` ``(u1, u2)``, the structure state after the step ``(B, 7)``
and packed convex CCW obstacles ``(L, V, 2)`` (:func:`formation_env.geometry.pack_polygons`).

This module holds the numpy reference functions of the per-step facts and J_d
terms (the oracle; the J_d terms themselves come from
:func:`formation_env.costs.uav_cost_terms`, the dynamics from
:func:`formation_env.dynamics.uav_step` and the observations from
:func:`formation_env.observation.encode_observations`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .costs import UAV_TERMS, uav_cost_terms, uav_geometry
from .observation import others_index
from .observation import points_in_convex_polygons as _in_each_polygon

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class UAVFacts:
    """Per-agent facts ``(B, N)`` about the UAVs relative to the structure, the obstacles and each other."""

    d_M: FloatArray  #: Mahalanobis distance to the structure (1 on the boundary)
    inside: BoolArray  #: d_M <= 1
    nearest_distance: FloatArray  #: distance to the nearest other UAV [m] (inf when N = 1)
    in_obstacle: BoolArray  #: inside (or on the edge of) any obstacle


def others_positions(states: FloatArray) -> FloatArray:
    """For each agent, the other agents' positions ``(B, N, N-1, 2)`` [m], in agent order."""
    return states[:, others_index(states.shape[1]), :2]


def points_in_convex_polygons(points: FloatArray, polygons: FloatArray) -> BoolArray:
    """Whether each point ``(..., 2)`` lies in (or on) any convex CCW polygon of ``(L, V, 2)``."""
    if polygons.shape[0] == 0:
        return np.zeros(points.shape[:-1], dtype=bool)
    return np.any(_in_each_polygon(points, polygons), axis=-1)


def nearest_distances(states: FloatArray) -> FloatArray:
    """Distance ``(B, N)`` [m] from each UAV to its nearest neighbour (inf when alone)."""
    if states.shape[1] < 2:
        return np.full(states.shape[:2], np.inf)
    diff = others_positions(states) - states[:, :, None, :2]
    return np.min(np.hypot(diff[..., 0], diff[..., 1]), axis=-1)


def uav_facts(states: FloatArray, structure: FloatArray, obstacles: FloatArray) -> UAVFacts:
    """Facts for UAV states ``(B, N, 4)`` and structure states ``(B, 7)``."""
    d_M = uav_geometry(states[:, :, None, :], structure[:, None, None, :])[..., 0]
    return UAVFacts(
        d_M=d_M,
        inside=d_M <= 1.0,
        nearest_distance=nearest_distances(states),
        in_obstacle=points_in_convex_polygons(states[..., :2], obstacles),
    )


def safety_cost(facts: UAVFacts, cfg: FormationConfig) -> FloatArray:
    """Safety-Gymnasium cost ``(B, N)``: 1 if the nearest other UAV is closer than ``d1``, plus 1 inside an obstacle."""
    return (facts.nearest_distance < cfg.d1).astype(float) + facts.in_obstacle.astype(float)


def step_cost_terms(
    states: FloatArray, actions: FloatArray, structure: FloatArray, cfg: FormationConfig
) -> dict[str, FloatArray]:
    """The per-step J_d terms, each ``(B, N)``: :func:`uav_cost_terms` with H = 1, K = 1 and unit
    time weights, on the realized states after the step, the structure after the step and the
    applied (clipped) inputs."""
    terms = uav_cost_terms(
        states[:, :, None, :],
        structure[:, None, None, :],
        others_positions(states),
        actions[:, :, None, :],
        cfg,
        time_weights=np.ones(1),
    )
    return {k: np.broadcast_to(terms[k], states.shape[:2]).astype(float) for k in UAV_TERMS}
