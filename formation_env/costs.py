"""The cost terms of both layers, written once.

J_z (structure, eq. 6 to 11) and J_d (UAV, eq. 15 to 24) are computed here
and nowhere else: the structure MPC, the UAV MPC baseline, the env reward and
the evaluation all call these functions.  Trajectories are batch-first with
the horizon on the second-to-last axis of the state: ``(..., H, 7)`` for the
structure, ``(..., H, 4)`` for a UAV.  Every term returns ``(...)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import FormationConfig
from .dynamics import ALPHA, ALPHA_C, SA, SB, THETA, XC, YC, V, wrap_angle
from .geometry import ellipse_polygon_intersection_areas, f_blend, mahalanobis

FloatArray = NDArray[np.float64]
# np.add.reduce is what np.sum calls, without its Python-level overhead (these run in hot loops).
_sum = np.add.reduce

STRUCTURE_TERMS = ("J_target", "J_v", "J_ab", "J_abmin", "J_c")
UAV_TERMS = ("J_t", "J_col", "J_n1", "J_n2", "J_u")


def horizon_weights(HP: int) -> FloatArray:
    """(HP - k) / HP for k = 1..HP: the paper's emphasis on early predictions."""
    k = np.arange(1, HP + 1)
    return (HP - k) / HP


# --------------------------------------------------------------------------
# Structure layer, J_z
# --------------------------------------------------------------------------

def J_target(traj: FloatArray, p_target: ArrayLike, w_target: float) -> FloatArray:
    """Eq. (7): w_target * sum_k ||p_c(t+k) - p_target|| (p in m)."""
    d = traj[..., XC : YC + 1] - np.asarray(p_target, float)
    return w_target * _sum(np.hypot(d[..., 0], d[..., 1]), -1)


def J_v(traj: FloatArray, area0: float, w_v: float) -> FloatArray:
    """Eq. (8), unsigned (docs/model.md §Structure layer): w_v * sum_k |pi a b - area0| (areas in m^2)."""
    return w_v * _sum(np.abs(np.pi * traj[..., SA] * traj[..., SB] - area0), -1)


def J_ab(traj: FloatArray, a0: float, b0: float, w_ab: float) -> FloatArray:
    """Eq. (9), relative (docs/model.md §Structure layer): w_ab * sum_k |a - a0|/a0 + |b - b0|/b0."""
    return w_ab * _sum(np.abs(traj[..., SA] - a0) / a0 + np.abs(traj[..., SB] - b0) / b0, -1)


def J_abmin(traj: FloatArray, l1: float, l2: float, w_abmin: float) -> FloatArray:
    """Eq. (10): w_abmin * sum_k f(a, l1, l2) + f(b, l1, l2)."""
    return w_abmin * _sum(f_blend(traj[..., SA], l1, l2) + f_blend(traj[..., SB], l1, l2), -1)


def structure_obstacle_areas(traj: FloatArray, obstacles: FloatArray) -> FloatArray:
    """Exact intersection areas ``(..., H, L)`` [m^2] of each predicted ellipse with
    each packed obstacle ``(L, V, 2)``."""
    return ellipse_polygon_intersection_areas(
        traj[..., XC : YC + 1], traj[..., SA], traj[..., SB], traj[..., THETA], obstacles
    )


def J_c(areas: FloatArray, w_c: float) -> FloatArray:
    """Eq. (11): w_c * sum_k sum_l (HP - k)/HP * area_{l, t+k}; ``areas`` is ``(..., HP, L)``."""
    HP = areas.shape[-2]
    return w_c * _sum(horizon_weights(HP) * _sum(areas, -1), -1)


def structure_cost_terms(
    traj: FloatArray, obstacles: FloatArray, p_target: ArrayLike, cfg: FormationConfig
) -> dict[str, FloatArray]:
    """Every weighted J_z term by name for predicted trajectories ``(..., HP, 7)``."""
    w = cfg.structure_weights
    return {
        "J_target": J_target(traj, p_target, w.w_target),
        "J_v": J_v(traj, cfg.area0, w.w_v),
        "J_ab": J_ab(traj, cfg.a0, cfg.b0, w.w_ab),
        "J_abmin": J_abmin(traj, cfg.l1, cfg.l2, w.w_abmin),
        "J_c": J_c(structure_obstacle_areas(traj, obstacles), w.w_c),
    }


# --------------------------------------------------------------------------
# UAV layer, J_d
# --------------------------------------------------------------------------

def g(d_M: ArrayLike) -> FloatArray:
    """Eq. (18): d_M outside the ellipse, d_M - 1 inside (discontinuous on purpose)."""
    d = np.asarray(d_M, float)
    return np.where(d > 1.0, d, d - 1.0)


def J_t(d_M: FloatArray, w_t: float, time_weights: ArrayLike) -> FloatArray:
    """Eq. (17): w_t * sum_k time_weight_k * g(d_M,k); ``d_M`` is ``(..., H)``."""
    return w_t * _sum(np.asarray(time_weights) * g(d_M), -1)


def J_col(d_ij: FloatArray, w_col: float, d1: float, d2: float) -> FloatArray:
    """Eq. (20): w_col * sum_j sum_k f(d_ijk, d1, d2); ``d_ij`` is ``(..., H, M)`` [m]."""
    return w_col * _sum(f_blend(d_ij, d1, d2), axis=(-1, -2))


def predicted_pair_distances(traj: FloatArray, others: FloatArray) -> FloatArray:
    """d_ijk ``(..., H, M)`` [m] from own predicted states ``(..., H, 4)`` to the others'
    predicted positions ``(..., H, M, 2)`` at the same times (eq. 19 over predicted
    pairs, docs/model.md §Distributed UAV MPC); ``inf`` entries give ``inf``."""
    return np.hypot(traj[..., :, None, 0] - others[..., 0], traj[..., :, None, 1] - others[..., 1])


def halfplane_clearance(traj: FloatArray, points: FloatArray) -> FloatArray:
    """Signed distance ``(..., H, M)`` [m] of predicted positions ``(..., H, 4)`` to the
    half-planes through each obstacle's closest point ``q`` ``(..., M, 2)`` seen from the
    origin (the agent now), normal ``-q/|q|``: positive on the agent's side, which
    excludes the whole convex obstacle.  ``inf`` for absent (``inf``) or zero ``q``."""
    r = np.hypot(points[..., 0], points[..., 1])
    ok = np.isfinite(r) & (r > 0)
    n = np.where(ok[..., None], -points / np.where(ok, r, 1.0)[..., None], 0.0)
    dot = traj[..., :, None, 0] * n[..., None, :, 0] + traj[..., :, None, 1] * n[..., None, :, 1]
    return dot + np.where(ok, r, np.inf)[..., None, :]


def J_constraint(clearance: FloatArray, limit: float, w: float, time_weights: ArrayLike = 1.0) -> FloatArray:
    """A hard constraint ``clearance >= limit`` ``(..., H, M)`` as a penalty: each violating
    entry costs ``w * time_weight_k * (1 + relative depth)``, summed over the last two
    axes (any feasible candidate beats any infeasible one; deeper and earlier
    violations cost more).  ``time_weights`` broadcasts to ``(H,)``."""
    depth = np.maximum(limit - clearance, 0.0) / max(limit, 1e-9)
    tw = np.asarray(time_weights, float)[..., None]
    return w * _sum(np.where(depth > 0, tw * (1.0 + depth), 0.0), axis=(-1, -2))


def J_n1(v: FloatArray, w_n1: float, v0: float) -> FloatArray:
    """Eq. (22): w_n1 * sum_k (v_k - v0)^2; ``v`` is ``(..., H)`` [m/s]."""
    return w_n1 * _sum((v - v0) ** 2, -1)


def J_n2(d_M: FloatArray, heading_err: FloatArray, w_n2: float, HP: int, l3: float, l4: float) -> FloatArray:
    """Eq. (23, 24): (w_n2^0 / HP) * sum_k f(d_M,k, l3, l4) * wrap(alpha_k - alpha_c,k)^2."""
    return (w_n2 / HP) * _sum(f_blend(d_M, l3, l4) * wrap_angle(heading_err) ** 2, -1)


def J_u(U: FloatArray, HC: int) -> FloatArray:
    """Eq. (21): (1 / HC) * sum_k u1_k^2 + u2_k^2; ``U`` is ``(..., K, 2)``."""
    return _sum(U**2, axis=(-1, -2)) / HC


def uav_geometry(traj: FloatArray, structure: FloatArray) -> FloatArray:
    """Mahalanobis distance ``(..., H)`` of UAV positions ``(..., H, 4)`` to the
    structure states ``(..., H, 7)`` at the same times."""
    return mahalanobis(
        traj[..., :2], structure[..., XC : YC + 1], structure[..., SA], structure[..., SB], structure[..., THETA]
    )


def uav_cost_terms(
    traj: FloatArray,
    structure: FloatArray,
    others: FloatArray,
    U: FloatArray,
    cfg: FormationConfig,
    time_weights: ArrayLike | None = None,
    d_M: FloatArray | None = None,
) -> dict[str, FloatArray]:
    """Every weighted J_d term by name.

    traj: predicted own states ``(..., H, 4)``; structure: structure states at
    the same times ``(..., H, 7)``; others: the other UAVs' positions ``(..., M, 2)``
    (the current ones, eq. 19; pad absent agents with ``inf``); U: own inputs
    ``(..., K, 2)``.  ``time_weights`` defaults to (HP - k)/HP (eq. 17); the
    per-step reward passes ones with H = 1 (docs/model.md §Reward and cost).  ``d_M`` may be passed when
    the caller already has :func:`uav_geometry` of these arguments.
    """
    w = cfg.uav_weights
    H = traj.shape[-2]
    tw = horizon_weights(H) if time_weights is None else time_weights
    if d_M is None:
        d_M = uav_geometry(traj, structure)
    d_ij = np.hypot(traj[..., :, None, 0] - others[..., None, :, 0], traj[..., :, None, 1] - others[..., None, :, 1])
    return {
        "J_t": J_t(d_M, w.w_t, tw),
        "J_col": J_col(d_ij, w.w_col, cfg.d1, cfg.d2),
        "J_n1": J_n1(traj[..., V], w.w_n1, cfg.v0),
        "J_n2": J_n2(d_M, traj[..., ALPHA] - structure[..., ALPHA_C], w.w_n2, cfg.HP_uav, cfg.l3, cfg.l4),
        "J_u": J_u(U, cfg.HC_uav),
    }


def total(terms: dict[str, FloatArray]) -> FloatArray:
    """Sum of a dict of cost terms."""
    return sum(terms.values())  # type: ignore[return-value]
