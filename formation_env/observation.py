"""Egocentric observations: the numpy reference encoder and the decoder, batch-first.

The agent frame has its origin at the agent's position and its x axis along
the agent's heading alpha.  Lengths are divided by ``L = cfg.a0`` and speeds by
``cfg.v_max``.  Layout for one agent (``K = HP_uav + 1`` structure blocks,
``J = cfg.neighbours`` neighbour slots, ``S = cfg.obstacle_slots`` obstacle slots),
``D = 1 + 8K + 5J + 3S`` whatever the number of UAVs:

=========================  =====================================================  ==========
index                      content                                                bounds
=========================  =====================================================  ==========
``0``                      own speed ``v / v_max``                                 [0, 1]
``1 + 8k + 0, 1``          structure centre at t+k in the agent frame, ``/ L``    ±POSITION_LIMIT
``1 + 8k + 2, 3``          ``cos, sin`` of ``theta - alpha`` (first axis)         [-1, 1]
``1 + 8k + 4, 5``          semi-axes ``a / L``, ``b / L``                         [0, AXIS_LIMIT]
``1 + 8k + 6, 7``          ``cos, sin`` of ``alpha_c - alpha`` (heading)          [-1, 1]
``o + 5j + 0, 1``          j-th nearest other UAV, position ``/ L``               ±POSITION_LIMIT
``o + 5j + 2, 3``          its velocity minus own velocity ``/ v_max``            ±VELOCITY_LIMIT
``o + 5j + 4``             present (1) or empty slot (0)                          [0, 1]
``w + 3m + 0, 1``          closest point of the m-th nearest obstacle ``/ L``     ±POSITION_LIMIT
``w + 3m + 2``             present (1) or empty slot (0)                          [0, 1]
=========================  =====================================================  ==========

with ``o = 1 + 8K`` and ``w = o + 5J``.  Block ``k = 0`` is the current
structure state, ``k = 1..HP_uav`` the structure's prediction made at t.
Neighbours and obstacles come nearest first; ties keep the lower agent
(obstacle) index.  Empty slots (fewer others or obstacles than slots) are all
zero.  The closest point of a convex obstacle is the agent itself when the
agent is inside (0, 0, present).  Every value is clipped to its bounds
(:func:`observation_bounds`).

:func:`encode_observations` is the reference (the oracle of the compiled
simulator, :mod:`formation_env.simulator`); :func:`decode_observation` inverts
it.  J_d is invariant under rigid motions, so the J_d terms computed from
decoded quantities equal the world-frame ones (up to the float32 rounding and
when no value was clipped).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .dynamics import ALPHA, ALPHA_C, SA, SB, THETA, VC, XC, YC, V, X, Y

FloatArray = NDArray[np.float64]

#: Numbers per structure block, neighbour slot and obstacle slot.
STRUCTURE_BLOCK = 8
NEIGHBOUR_BLOCK = 5
OBSTACLE_BLOCK = 3
#: Declared bounds (in the encoded units): positions / L, semi-axes / L, velocity differences / v_max.
POSITION_LIMIT = 5.0
AXIS_LIMIT = 2.0
VELOCITY_LIMIT = 2.0


def num_structure_blocks(cfg: FormationConfig) -> int:
    """Current state plus HP_uav predictions."""
    return cfg.HP_uav + 1


def observation_size(cfg: FormationConfig, num_uavs: int | None = None) -> int:
    """Length D of one agent's observation (independent of ``num_uavs``)."""
    return 1 + STRUCTURE_BLOCK * num_structure_blocks(cfg) + NEIGHBOUR_BLOCK * cfg.neighbours \
        + OBSTACLE_BLOCK * cfg.obstacle_slots


def block_offsets(cfg: FormationConfig) -> tuple[int, int]:
    """Start indices of the neighbour slots and of the obstacle slots."""
    o = 1 + STRUCTURE_BLOCK * num_structure_blocks(cfg)
    return o, o + NEIGHBOUR_BLOCK * cfg.neighbours


def observation_labels(cfg: FormationConfig, num_uavs: int | None = None) -> list[str]:
    """A name for each entry of the observation (for tables and debugging)."""
    names = ["v"]
    fields = ("x_c", "y_c", "cos_theta", "sin_theta", "a", "b", "cos_alpha_c", "sin_alpha_c")
    for k in range(num_structure_blocks(cfg)):
        names += [f"s{k}.{f}" for f in fields]
    for j in range(cfg.neighbours):
        names += [f"o{j}.{f}" for f in ("dx", "dy", "dvx", "dvy", "present")]
    for m in range(cfg.obstacle_slots):
        names += [f"w{m}.{f}" for f in ("dx", "dy", "present")]
    return names


def observation_bounds(cfg: FormationConfig) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Declared ``(low, high)`` of every entry (the table of the module docstring)."""
    block = np.array([[-POSITION_LIMIT, POSITION_LIMIT]] * 2 + [[-1.0, 1.0]] * 2 + [[0.0, AXIS_LIMIT]] * 2
                     + [[-1.0, 1.0]] * 2)
    neighbour = np.array([[-POSITION_LIMIT, POSITION_LIMIT]] * 2 + [[-VELOCITY_LIMIT, VELOCITY_LIMIT]] * 2
                         + [[0.0, 1.0]])
    obstacle = np.array([[-POSITION_LIMIT, POSITION_LIMIT]] * 2 + [[0.0, 1.0]])
    rows = [np.array([[0.0, 1.0]]), np.tile(block, (num_structure_blocks(cfg), 1)),
            np.tile(neighbour, (cfg.neighbours, 1)), np.tile(obstacle, (cfg.obstacle_slots, 1))]
    lo_hi = np.concatenate(rows, 0).astype(np.float32)
    return np.ascontiguousarray(lo_hi[:, 0]), np.ascontiguousarray(lo_hi[:, 1])


@functools.lru_cache(maxsize=64)
def others_index(n: int) -> NDArray[np.intp]:
    """``(N, N-1)`` indices of the other agents for each agent, in agent order (cached, read-only)."""
    idx = np.arange(n)
    out = np.array([np.delete(idx, i) for i in range(n)], dtype=np.intp).reshape(n, max(n - 1, 0))
    out.flags.writeable = False
    return out


def points_in_convex_polygons(points: FloatArray, polygons: FloatArray) -> NDArray[np.bool_]:
    """``(..., L)``: whether each point ``(..., 2)`` lies in (or on) each convex CCW polygon ``(L, V, 2)``.

    Inside means on the left of (or on) every edge; padding vertices (the last
    vertex repeated) give zero-length edges whose cross product is 0.
    """
    edge = np.roll(polygons, -1, axis=-2) - polygons
    rel = points[..., None, None, :] - polygons  # (..., L, V, 2)
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    return np.all(cross >= 0.0, axis=-1)


def closest_points_on_polygons(points: FloatArray, polygons: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Closest point ``(..., L, 2)`` of each convex polygon ``(L, V, 2)`` to each point ``(..., 2)``,
    and its distance ``(..., L)`` [m].  A point inside (or on) a polygon is its own closest point.
    On each edge the projection is clamped to the segment; the first of equally close edges wins."""
    p = points[..., None, None, :]
    edge = np.roll(polygons, -1, axis=-2) - polygons
    rel = p - polygons  # (..., L, V, 2)
    ee = edge[..., 0] ** 2 + edge[..., 1] ** 2
    proj = rel[..., 0] * edge[..., 0] + rel[..., 1] * edge[..., 1]
    t = np.clip(np.divide(proj, ee, out=np.zeros_like(proj), where=ee > 0), 0.0, 1.0)
    q = polygons + t[..., None] * edge
    d = np.hypot(p[..., 0] - q[..., 0], p[..., 1] - q[..., 1])
    k = np.argmin(d, axis=-1)
    best = np.take_along_axis(q, k[..., None, None], axis=-2)[..., 0, :]
    inside = points_in_convex_polygons(points, polygons)
    best = np.where(inside[..., None], points[..., None, :], best)
    dist = np.where(inside, 0.0, np.take_along_axis(d, k[..., None], axis=-1)[..., 0])
    return best, dist


def _to_frame(vec: FloatArray, c: FloatArray, s: FloatArray) -> FloatArray:
    """Rotate world vectors ``(..., 2)`` by ``-alpha`` (``c, s`` broadcast to ``(...)``)."""
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]], -1)


def _structure_features(uavs: FloatArray, blocks: FloatArray, cfg: FormationConfig) -> FloatArray:
    """``(B, N, 8K)`` structure features for UAVs ``(B, N, 4)`` and blocks ``(B, K, 7)``."""
    L = cfg.a0
    alpha = uavs[..., ALPHA][:, :, None]  # (B, N, 1)
    c, s = np.cos(alpha), np.sin(alpha)
    d = blocks[:, None, :, [XC, YC]] - uavs[:, :, None, [X, Y]]  # (B, N, K, 2)
    rel_theta = blocks[:, None, :, THETA] - alpha
    rel_alpha_c = blocks[:, None, :, ALPHA_C] - alpha
    feats = np.concatenate(
        [
            _to_frame(d, c, s) / L,
            np.stack([np.cos(rel_theta), np.sin(rel_theta)], -1),
            np.broadcast_to(blocks[:, None, :, [SA, SB]], d.shape) / L,
            np.stack([np.cos(rel_alpha_c), np.sin(rel_alpha_c)], -1),
        ],
        -1,
    )
    return feats.reshape(uavs.shape[0], uavs.shape[1], -1)


def _slots(feats: FloatArray, dist: FloatArray, slots: int) -> FloatArray:
    """The ``slots`` nearest rows of ``feats`` ``(B, N, M, F)`` by ``dist`` ``(B, N, M)`` (stable),
    each with a presence flag, padded with zero rows: ``(B, N, slots * (F + 1))``."""
    Bn, n, _, F = feats.shape
    order = np.argsort(dist, axis=-1, kind="stable")[..., :slots]
    kept = np.take_along_axis(feats, order[..., None], axis=-2)
    out = np.zeros((Bn, n, slots, F + 1))
    out[:, :, : kept.shape[2], :F] = kept
    out[:, :, : kept.shape[2], F] = 1.0
    return out.reshape(Bn, n, -1)


def _neighbour_features(uavs: FloatArray, cfg: FormationConfig) -> FloatArray:
    """``(B, N, 5J)``: the J nearest others' relative positions and velocities, with presence."""
    n = uavs.shape[1]
    idx = others_index(n)  # (N, N-1)
    vel = uavs[..., V, None] * np.stack([np.cos(uavs[..., ALPHA]), np.sin(uavs[..., ALPHA])], -1)
    dp = uavs[:, idx, :2] - uavs[:, :, None, :2]  # (B, N, N-1, 2)
    dv = vel[:, idx] - vel[:, :, None]
    alpha = uavs[..., ALPHA][:, :, None]
    c, s = np.cos(alpha), np.sin(alpha)
    feats = np.concatenate([_to_frame(dp, c, s) / cfg.a0, _to_frame(dv, c, s) / cfg.v_max], -1)
    return _slots(feats, np.hypot(dp[..., 0], dp[..., 1]), cfg.neighbours)


def _obstacle_features(uavs: FloatArray, obstacles: FloatArray, cfg: FormationConfig) -> FloatArray:
    """``(B, N, 3S)``: closest points of the S nearest obstacles, with presence."""
    q, dist = closest_points_on_polygons(uavs[..., :2], obstacles)  # (B, N, L, 2), (B, N, L)
    alpha = uavs[..., ALPHA][:, :, None]
    feats = _to_frame(q - uavs[:, :, None, :2], np.cos(alpha), np.sin(alpha)) / cfg.a0
    return _slots(feats, dist, cfg.obstacle_slots)


def encode_observations(
    uavs: FloatArray, blocks: FloatArray, cfg: FormationConfig, obstacles: FloatArray | None = None
) -> NDArray[np.float32]:
    """Observations ``(B, N, D)`` float32 (the reference encoder).

    uavs: UAV states ``(B, N, 4)`` in world coordinates; blocks: the structure's
    current and predicted states ``(B, HP_uav + 1, 7)`` (shared by all agents);
    obstacles: packed convex CCW polygons ``(L, V, 2)`` (none by default).
    """
    uavs, blocks = np.asarray(uavs, float), np.asarray(blocks, float)
    polys = np.zeros((0, 3, 2)) if obstacles is None else np.asarray(obstacles, float)
    if blocks.shape[-2] != num_structure_blocks(cfg):
        raise ValueError(f"expected {num_structure_blocks(cfg)} structure blocks, got {blocks.shape[-2]}")
    own = uavs[..., V, None] / cfg.v_max
    obs = np.concatenate([own, _structure_features(uavs, blocks, cfg), _neighbour_features(uavs, cfg),
                          _obstacle_features(uavs, polys, cfg)], -1)
    low, high = observation_bounds(cfg)
    return np.clip(obs, low.astype(float), high.astype(float)).astype(np.float32)


def decode_observation(obs: NDArray, cfg: FormationConfig, num_uavs: int | None = None) -> dict[str, FloatArray]:
    """Invert :func:`encode_observations` for observations ``(..., D)``.

    Returns, in the agent frame and SI units (m, m/s, rad):

    - ``v`` ``(...)``: own speed; ``own`` ``(..., 4)``: own state ``(0, 0, v, 0)``.
    - ``structure`` ``(..., HP_uav + 1, 7)``: ``(x_c, y_c, v_c, alpha_c, theta, a, b)``
      with angles relative to the agent's heading.  ``v_c`` is not encoded: it
      is recovered as ``|c_{k+1} - c_k| / dt`` (exact for eq. 3, since
      ``v_c >= v_c_min > 0``), the last block repeating the one before.
    - ``others`` ``(..., J, 2)``: the nearest others' positions [m], nearest
      first; empty slots are ``inf`` (so :func:`formation_env.costs.uav_cost_terms`
      charges them nothing).  ``others_mask`` ``(..., J)`` bool: slot filled.
    - ``others_vel`` ``(..., J, 2)``: their velocities minus own velocity [m/s]
      (0 in empty slots); add ``(v, 0)`` for their velocities in the agent frame.
    - ``obstacle_points`` ``(..., S, 2)``: each nearest obstacle's closest point [m]
      (``inf`` in empty slots); ``obstacle_mask`` ``(..., S)`` bool.  For a
      convex obstacle the half-plane through the point with its normal towards
      the agent separates the agent from the whole obstacle.

    ``num_uavs`` is accepted for compatibility; the length does not depend on it.
    """
    obs = np.asarray(obs, float)
    D = observation_size(cfg)
    if obs.shape[-1] != D:
        raise ValueError(f"observation has length {obs.shape[-1]}, expected {D} "
                         f"(HP_uav={cfg.HP_uav}, neighbours={cfg.neighbours}, obstacle_slots={cfg.obstacle_slots})")
    K, L = num_structure_blocks(cfg), cfg.a0
    o, w = block_offsets(cfg)
    lead = obs.shape[:-1]
    v = obs[..., 0] * cfg.v_max
    blk = obs[..., 1:o].reshape(lead + (K, STRUCTURE_BLOCK))
    structure = np.empty(lead + (K, 7))
    structure[..., XC] = blk[..., 0] * L
    structure[..., YC] = blk[..., 1] * L
    structure[..., THETA] = np.arctan2(blk[..., 3], blk[..., 2])
    structure[..., SA] = blk[..., 4] * L
    structure[..., SB] = blk[..., 5] * L
    structure[..., ALPHA_C] = np.arctan2(blk[..., 7], blk[..., 6])
    step = np.diff(structure[..., [XC, YC]], axis=-2)
    speed = np.hypot(step[..., 0], step[..., 1]) / cfg.dt
    structure[..., VC] = np.concatenate([speed, speed[..., -1:]], -1) if K > 1 else 0.0
    nb = obs[..., o:w].reshape(lead + (cfg.neighbours, NEIGHBOUR_BLOCK))
    ob = obs[..., w:].reshape(lead + (cfg.obstacle_slots, OBSTACLE_BLOCK))
    others_mask, obstacle_mask = nb[..., 4] > 0.5, ob[..., 2] > 0.5
    own = np.zeros(lead + (4,))
    own[..., V] = v
    return {
        "v": v,
        "own": own,
        "structure": structure,
        "others": np.where(others_mask[..., None], nb[..., :2] * L, np.inf),
        "others_vel": np.where(others_mask[..., None], nb[..., 2:4] * cfg.v_max, 0.0),
        "others_mask": others_mask,
        "obstacle_points": np.where(obstacle_mask[..., None], ob[..., :2] * L, np.inf),
        "obstacle_mask": obstacle_mask,
    }
