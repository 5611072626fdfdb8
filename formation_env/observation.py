"""Egocentric observations: the layout table, the numpy reference encoder and the decoder, batch-first.

The agent frame has its origin at the agent's position and its x axis along
the agent's heading alpha.  Lengths are divided by ``L = cfg.a0`` and speeds by
``cfg.v_max``.  One agent's observation is the blocks of :data:`OBSERVATION_BLOCKS`
in order: the own block once, ``K = HP_uav + 1`` structure blocks, ``J = cfg.neighbours``
neighbour slots and ``S = cfg.obstacle_slots`` obstacle slots, D entries whatever the
number of UAVs.  The table below, the offsets, the bounds, the labels and
the decoder are generated from :data:`OBSERVATION_BLOCKS` (docs/model.md §Observation)::

{table}

Block ``k = 0`` is the current structure state, ``k = 1..HP_uav`` the structure's
prediction made at t.  Neighbours and obstacles come nearest first; ties keep the lower
agent (obstacle) index.  Empty slots (fewer others or obstacles than slots) are all
zero.  The closest point of a convex obstacle is the agent itself when the agent is
inside (0, 0, present).  Every value is clipped to its bounds (:func:`observation_bounds`).

:func:`encode_observations` is the reference (the oracle of the compiled
simulator, :mod:`formation_env.simulator`); :func:`decode_observation` inverts
it.  J_d is invariant under rigid motions, so the J_d terms computed from
decoded quantities equal the world-frame ones (up to the float32 rounding and
when no value was clipped).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .comm import comm_enabled, max_age
from .config import FormationConfig
from .dynamics import ALPHA, ALPHA_C, SA, SB, THETA, VC, XC, YC, V, X, Y

FloatArray = NDArray[np.float64]

#: Declared bounds (in the encoded units): positions / L, semi-axes / L, velocity differences / v_max.
POSITION_LIMIT = 5.0
AXIS_LIMIT = 2.0
VELOCITY_LIMIT = 2.0
#: The SI unit each encoded value is divided by: its name and its value for a config.
UNITS: dict[str, Callable[[FormationConfig], float]] = {
    "1": lambda cfg: 1.0,
    "L": lambda cfg: cfg.a0,  # [m]
    "v_max": lambda cfg: cfg.v_max,  # [m/s]
    "max_age": max_age,  # [steps] the oldest message kept (docs/model.md §Communication)
}


@dataclass(frozen=True)
class Field:
    """One entry of a block: its label, its bounds in encoded units, the unit it is divided by."""

    name: str
    low: float
    high: float
    unit: str  #: a key of :data:`UNITS`
    doc: str


@dataclass(frozen=True)
class Block:
    """A block of the observation, repeated ``count(cfg)`` times (label prefix ``name`` + index;
    a block that occurs once has bare labels)."""

    name: str
    count: Callable[[FormationConfig], int]
    fields: tuple[Field, ...]
    repeat: str = "1"  #: the symbol of the count in the docs
    symbol: str = ""  #: the symbol of the block's index in the docs

    @property
    def size(self) -> int:
        return len(self.fields)

    def index(self, field: str) -> int:
        """Position of ``field`` inside the block."""
        return [f.name for f in self.fields].index(field)


def _xy(what: str, lim: float = POSITION_LIMIT, unit: str = "L", names: tuple[str, str] = ("dx", "dy")
        ) -> tuple[Field, Field]:
    return tuple(Field(n, -lim, lim, unit, f"{what}, {c} in the agent frame") for n, c in zip(names, "xy", strict=True))


#: The observation layout, declared once (docs/model.md §Observation).
OBSERVATION_BLOCKS: tuple[Block, ...] = (
    Block("own", lambda cfg: 1, (Field("v", 0.0, 1.0, "v_max", "own speed"),)),
    Block("s", lambda cfg: cfg.HP_uav + 1, (
        *_xy("structure centre at t+k", names=("x_c", "y_c")),
        Field("cos_theta", -1.0, 1.0, "1", "cos(theta - alpha), the first axis relative to the heading"),
        Field("sin_theta", -1.0, 1.0, "1", "sin(theta - alpha)"),
        Field("a", 0.0, AXIS_LIMIT, "L", "semi-axis a"),
        Field("b", 0.0, AXIS_LIMIT, "L", "semi-axis b"),
        Field("cos_alpha_c", -1.0, 1.0, "1", "cos(alpha_c - alpha), the structure's heading, relative"),
        Field("sin_alpha_c", -1.0, 1.0, "1", "sin(alpha_c - alpha)"),
    ), "K", "k"),
    Block("o", lambda cfg: cfg.neighbours, (
        *_xy("j-th nearest other UAV's position"),
        *_xy("its velocity minus own velocity", VELOCITY_LIMIT, "v_max", ("dvx", "dvy")),
        Field("present", 0.0, 1.0, "1", "slot filled (1) or empty (0)"),
    ), "J", "j"),
    Block("w", lambda cfg: cfg.obstacle_slots, (
        *_xy("closest point of the m-th nearest obstacle"),
        Field("present", 0.0, 1.0, "1", "slot filled (1) or empty (0)"),
    ), "S", "m"),
    # Only with communication (A = J, else 0): appended, so the blocks above keep their offsets.
    Block("a", lambda cfg: cfg.neighbours if comm_enabled(cfg) else 0, (
        Field("age", 0.0, 1.0, "max_age", "age of neighbour slot j's message [steps]"),
    ), "A", "j"),
)
BLOCKS = {blk.name: blk for blk in OBSERVATION_BLOCKS}
#: Numbers per structure block, neighbour slot and obstacle slot.
STRUCTURE_BLOCK, NEIGHBOUR_BLOCK, OBSTACLE_BLOCK = (BLOCKS[k].size for k in "sow")


def observation_offsets(cfg: FormationConfig) -> dict[str, tuple[int, int, int]]:
    """``(start, count, size)`` of each block by name."""
    out, start = {}, 0
    for blk in OBSERVATION_BLOCKS:
        n = blk.count(cfg)
        out[blk.name] = (start, n, blk.size)
        start += n * blk.size
    return out


def layout_array(cfg: FormationConfig) -> NDArray[np.int64]:
    """The compiled step's view of the layout: ``(start, count, size)`` of each block, in
    :data:`OBSERVATION_BLOCKS` order, flat."""
    return np.array([v for blk in observation_offsets(cfg).values() for v in blk], np.int64)


def num_structure_blocks(cfg: FormationConfig) -> int:
    """Current state plus HP_uav predictions."""
    return BLOCKS["s"].count(cfg)


def observation_size(cfg: FormationConfig, num_uavs: int | None = None) -> int:
    """Length D of one agent's observation (independent of ``num_uavs``)."""
    return sum(n * size for _, n, size in observation_offsets(cfg).values())


def block_offsets(cfg: FormationConfig) -> tuple[int, int]:
    """Start indices of the neighbour slots and of the obstacle slots."""
    off = observation_offsets(cfg)
    return off["o"][0], off["w"][0]


def _entries(cfg: FormationConfig) -> list[tuple[str, Field]]:
    """``(label, field)`` of every entry, in order."""
    out = []
    for blk in OBSERVATION_BLOCKS:
        n = blk.count(cfg)
        for k in range(n):
            prefix = "" if blk.repeat == "1" else f"{blk.name}{k}."
            out += [(prefix + f.name, f) for f in blk.fields]
    return out


def observation_labels(cfg: FormationConfig, num_uavs: int | None = None) -> list[str]:
    """A name for each entry of the observation (for tables, debugging and the layout a saved model records)."""
    return [label for label, _ in _entries(cfg)]


def observation_bounds(cfg: FormationConfig) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Declared ``(low, high)`` of every entry (the table of the module docstring)."""
    lo_hi = np.array([(f.low, f.high) for _, f in _entries(cfg)], np.float32).reshape(-1, 2)
    return np.ascontiguousarray(lo_hi[:, 0]), np.ascontiguousarray(lo_hi[:, 1])


def decode_fields(obs: NDArray, cfg: FormationConfig) -> dict[str, FloatArray]:
    """Every field of observations ``(..., D)`` in SI units (times its unit) by ``block.field``:
    ``(...)`` for a block that occurs once, ``(..., count)`` otherwise."""
    obs = np.asarray(obs, float)
    out, offsets = {}, observation_offsets(cfg)
    for blk in OBSERVATION_BLOCKS:
        start, n, size = offsets[blk.name]
        part = obs[..., start:start + n * size].reshape(obs.shape[:-1] + (n, size))
        for i, f in enumerate(blk.fields):
            col = part[..., i] * UNITS[f.unit](cfg)
            out[f"{blk.name}.{f.name}"] = col[..., 0] if blk.repeat == "1" else col
    return out


def observation_table(indent: str = "    ") -> str:
    """The layout as a reST table (the module docstring's, which docs/model.md §Observation describes)."""
    rows, starts = [], []
    for blk in OBSERVATION_BLOCKS:
        start = "0" if not starts else f"o_{blk.name}"
        for i, f in enumerate(blk.fields):
            where = start if blk.repeat == "1" else f"{start} + {blk.size}{blk.symbol} + {i}"
            scale = "" if f.unit == "1" else f" / {f.unit}"
            rows.append((where, f"{blk.name}.{f.name}: {f.doc}{scale}", f"[{f.low:g}, {f.high:g}]"))
        starts.append((start, blk))
    head = ("index", "content", "bounds")
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(3)]
    rule = "  ".join("=" * n for n in w)

    def fmt(r: tuple[str, str, str]) -> str:
        return "  ".join(c.ljust(n) for c, n in zip(r, w, strict=True)).rstrip()

    def size(blk: Block) -> str:
        return f"{blk.size}{blk.repeat}" if blk.repeat != "1" else f"{blk.size}"

    sizes = [f"o_{b.name} = {size(a) if s == '0' else f'{s} + {size(a)}'}"
             for (s, a), (_, b) in itertools.pairwise(starts)]
    total = " + ".join(size(blk) for blk in OBSERVATION_BLOCKS)
    lines = [rule, fmt(head), rule, *map(fmt, rows), rule, "", f"with {', '.join(sizes)}, and D = {total}."]
    return "\n".join(indent + x if x else x for x in lines)


__doc__ = __doc__.format(table=observation_table())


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
    - ``others_age`` ``(..., J)``: each slot's message age [steps] (0 without communication
      and in empty slots; docs/model.md §Communication).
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
    f = decode_fields(obs, cfg)
    K, lead = num_structure_blocks(cfg), obs.shape[:-1]
    v = f["own.v"]
    structure = np.empty(lead + (K, 7))
    structure[..., XC] = f["s.x_c"]
    structure[..., YC] = f["s.y_c"]
    structure[..., THETA] = np.arctan2(f["s.sin_theta"], f["s.cos_theta"])
    structure[..., SA] = f["s.a"]
    structure[..., SB] = f["s.b"]
    structure[..., ALPHA_C] = np.arctan2(f["s.sin_alpha_c"], f["s.cos_alpha_c"])
    step = np.diff(structure[..., [XC, YC]], axis=-2)
    speed = np.hypot(step[..., 0], step[..., 1]) / cfg.dt
    structure[..., VC] = np.concatenate([speed, speed[..., -1:]], -1) if K > 1 else 0.0
    others_mask, obstacle_mask = f["o.present"] > 0.5, f["w.present"] > 0.5
    others = np.stack([f["o.dx"], f["o.dy"]], -1)
    others_vel = np.stack([f["o.dvx"], f["o.dvy"]], -1)
    points = np.stack([f["w.dx"], f["w.dy"]], -1)
    ages = np.rint(f["a.age"]) if comm_enabled(cfg) else np.zeros_like(f["o.present"])  # whole steps
    own = np.zeros(lead + (4,))
    own[..., V] = v
    return {
        "v": v,
        "own": own,
        "structure": structure,
        "others": np.where(others_mask[..., None], others, np.inf),
        "others_vel": np.where(others_mask[..., None], others_vel, 0.0),
        "others_mask": others_mask,
        "others_age": np.where(others_mask, ages, 0.0),
        "obstacle_points": np.where(obstacle_mask[..., None], points, np.inf),
        "obstacle_mask": obstacle_mask,
    }
