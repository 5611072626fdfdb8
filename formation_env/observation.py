"""Egocentric observations: encode and decode, batch-first.

The agent frame has its origin at the agent's position and its x axis along
the agent's heading alpha.  Lengths are divided by ``L = cfg.a0`` and speeds by
``cfg.v_max`` so that values are of order 1.  Layout for agent i
(``K = HP_uav + 1`` structure blocks, ``N - 1`` others):

====================  ======================================================
index                 content
====================  ======================================================
``0``                 own speed ``v / v_max``
``1 + 8k + 0, 1``     structure centre at t+k in the agent frame, ``/ L``
``1 + 8k + 2, 3``     ``cos, sin`` of ``theta - alpha`` (first axis, relative)
``1 + 8k + 4, 5``     semi-axes ``a / L``, ``b / L``
``1 + 8k + 6, 7``     ``cos, sin`` of ``alpha_c - alpha`` (structure heading)
``1 + 8K + 4j + 0,1`` j-th nearest other UAV, position in the agent frame ``/ L``
``1 + 8K + 4j + 2,3`` its velocity minus own velocity, agent frame, ``/ v_max``
====================  ======================================================

Block ``k = 0`` is the current structure state, ``k = 1..HP_uav`` the
structure's predicted states (what the UAV MPC of the paper needs, SPEC 6).
Values are clipped to ``[-OBS_LIMIT, OBS_LIMIT]``.  :func:`decode_observation`
inverts the encoding; the J_d terms computed from decoded quantities equal the
world-frame ones, because J_d is invariant under rigid motions.

:class:`FastEncoder` is what the env runs: :func:`encode_observations` for one
env from the step kernel's shared intermediates, equal to it bit for bit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .dynamics import ALPHA, ALPHA_C, THETA, VC, XC, YC, A, B, V, X, Y
from .simulation import clip_ufunc, others_index

FloatArray = NDArray[np.float64]

#: Bound of every observation entry (finite so the space is well defined).
OBS_LIMIT = 1e3
#: Numbers per structure block and per other agent.
STRUCTURE_BLOCK = 8
OTHER_BLOCK = 4


def num_structure_blocks(cfg: FormationConfig) -> int:
    """Current state plus HP_uav predictions."""
    return cfg.HP_uav + 1


def observation_size(cfg: FormationConfig, num_uavs: int) -> int:
    """Length D of one agent's observation."""
    return 1 + STRUCTURE_BLOCK * num_structure_blocks(cfg) + OTHER_BLOCK * (num_uavs - 1)


def observation_labels(cfg: FormationConfig, num_uavs: int) -> list[str]:
    """A name for each entry of the observation (for tables and debugging)."""
    names = ["v"]
    fields = ("x_c", "y_c", "cos_theta", "sin_theta", "a", "b", "cos_alpha_c", "sin_alpha_c")
    for k in range(num_structure_blocks(cfg)):
        names += [f"s{k}.{f}" for f in fields]
    for j in range(num_uavs - 1):
        names += [f"o{j}.{f}" for f in ("dx", "dy", "dvx", "dvy")]
    return names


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
            np.broadcast_to(blocks[:, None, :, [A, B]], d.shape) / L,
            np.stack([np.cos(rel_alpha_c), np.sin(rel_alpha_c)], -1),
        ],
        -1,
    )
    return feats.reshape(uavs.shape[0], uavs.shape[1], -1)


def _others_features(uavs: FloatArray, cfg: FormationConfig) -> FloatArray:
    """``(B, N, 4(N-1))`` relative positions and velocities of the others, nearest first."""
    Bn, n = uavs.shape[:2]
    if n < 2:
        return np.zeros((Bn, n, 0))
    idx = others_index(n)  # (N, N-1)
    vel = uavs[..., V, None] * np.stack([np.cos(uavs[..., ALPHA]), np.sin(uavs[..., ALPHA])], -1)
    dp = uavs[:, idx, :2] - uavs[:, :, None, :2]  # (B, N, N-1, 2)
    dv = vel[:, idx] - vel[:, :, None]
    # Stable sort: equal distances keep agent order, so the encoding is deterministic.
    order = np.argsort(np.hypot(dp[..., 0], dp[..., 1]), axis=-1, kind="stable")
    dp = np.take_along_axis(dp, order[..., None], axis=-2)
    dv = np.take_along_axis(dv, order[..., None], axis=-2)
    alpha = uavs[..., ALPHA][:, :, None]
    c, s = np.cos(alpha), np.sin(alpha)
    feats = np.concatenate([_to_frame(dp, c, s) / cfg.a0, _to_frame(dv, c, s) / cfg.v_max], -1)
    return feats.reshape(Bn, n, -1)


def encode_observations(uavs: FloatArray, blocks: FloatArray, cfg: FormationConfig) -> NDArray[np.float32]:
    """Observations ``(B, N, D)`` float32.

    uavs: UAV states ``(B, N, 4)`` in world coordinates; blocks: the structure's
    current and predicted states ``(B, HP_uav + 1, 7)`` (shared by all agents).
    """
    uavs, blocks = np.asarray(uavs, float), np.asarray(blocks, float)
    if blocks.shape[-2] != num_structure_blocks(cfg):
        raise ValueError(f"expected {num_structure_blocks(cfg)} structure blocks, got {blocks.shape[-2]}")
    own = uavs[..., V, None] / cfg.v_max
    obs = np.concatenate([own, _structure_features(uavs, blocks, cfg), _others_features(uavs, cfg)], -1)
    return np.clip(obs, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)


def decode_observation(obs: NDArray, cfg: FormationConfig, num_uavs: int) -> dict[str, FloatArray]:
    """Invert :func:`encode_observations` for observations ``(..., D)``.

    Returns, in the agent frame and SI units (m, m/s, rad):

    - ``v`` ``(...)``: own speed; ``own`` ``(..., 4)``: own state ``(0, 0, v, 0)``.
    - ``structure`` ``(..., HP_uav + 1, 7)``: ``(x_c, y_c, v_c, alpha_c, theta, a, b)``
      with angles relative to the agent's heading.  ``v_c`` is not encoded: it
      is recovered as ``|c_{k+1} - c_k| / dt`` (exact for eq. 3, since
      ``v_c >= v_c_min > 0``), the last block repeating the one before.
    - ``others`` ``(..., N-1, 2)``: the others' positions [m], nearest first.
    - ``others_vel`` ``(..., N-1, 2)``: their velocities minus own velocity [m/s];
      add ``(v, 0)`` for their velocities in the agent frame.
    """
    obs = np.asarray(obs, float)
    D = observation_size(cfg, num_uavs)
    if obs.shape[-1] != D:
        raise ValueError(f"observation has length {obs.shape[-1]}, expected {D} for {num_uavs} UAVs")
    K, L = num_structure_blocks(cfg), cfg.a0
    v = obs[..., 0] * cfg.v_max
    blk = obs[..., 1 : 1 + STRUCTURE_BLOCK * K].reshape(obs.shape[:-1] + (K, STRUCTURE_BLOCK))
    structure = np.empty(obs.shape[:-1] + (K, 7))
    structure[..., XC] = blk[..., 0] * L
    structure[..., YC] = blk[..., 1] * L
    structure[..., THETA] = np.arctan2(blk[..., 3], blk[..., 2])
    structure[..., A] = blk[..., 4] * L
    structure[..., B] = blk[..., 5] * L
    structure[..., ALPHA_C] = np.arctan2(blk[..., 7], blk[..., 6])
    step = np.diff(structure[..., [XC, YC]], axis=-2)
    speed = np.hypot(step[..., 0], step[..., 1]) / cfg.dt
    structure[..., VC] = np.concatenate([speed, speed[..., -1:]], -1)
    oth = obs[..., 1 + STRUCTURE_BLOCK * K :].reshape(obs.shape[:-1] + (num_uavs - 1, OTHER_BLOCK))
    own = np.zeros(obs.shape[:-1] + (4,))
    own[..., V] = v
    return {
        "v": v,
        "own": own,
        "structure": structure,
        "others": oth[..., :2] * L,
        "others_vel": oth[..., 2:] * cfg.v_max,
    }


# --------------------------------------------------------------------------
# Fast path for one env (no batch axis)
# --------------------------------------------------------------------------

class BlockCache:
    """The pieces of the structure blocks ``(K, 7)`` that :meth:`FastEncoder.encode` needs at one step."""

    __slots__ = ("angles", "axes", "centres")

    def __init__(self, centres: FloatArray, angles: FloatArray, axes: FloatArray) -> None:
        self.centres = centres  #: (K, 2) ``x_c, y_c``, the step kernel's first anchors
        self.angles = angles  #: (K, 2) ``theta, alpha_c``
        self.axes = axes  #: (K, 2) the encoded ``a / L, b / L``


def block_caches(blocks: FloatArray, cfg: FormationConfig) -> list[BlockCache]:
    """:class:`BlockCache` of each step's structure blocks ``(T, K, 7)`` (the same values as one by one)."""
    blocks = np.asarray(blocks, float)
    if blocks.ndim != 3 or blocks.shape[1] != num_structure_blocks(cfg) or blocks.shape[2] != 7:
        raise ValueError(f"expected structure blocks (T, {num_structure_blocks(cfg)}, 7), got {blocks.shape}")
    centres, angles = blocks[:, :, [XC, YC]], blocks[:, :, [THETA, ALPHA_C]]
    axes = blocks[:, :, [A, B]] / cfg.a0
    return [BlockCache(*piece) for piece in zip(centres, angles, axes, strict=True)]


class FastEncoder:
    """:func:`encode_observations` for one env (B = 1) from the step kernel's intermediates.

    Same values bit for bit: the same operations on the same operands, written
    into one preallocated row per agent instead of concatenated.  Not reentrant
    (it owns its work buffer); each call returns a fresh array.
    """

    def __init__(self, cfg: FormationConfig, n: int) -> None:
        self.cfg, self.n = cfg, n
        self.K = K = num_structure_blocks(cfg)
        self.D = observation_size(cfg, n)
        M = max(n - 1, 0)
        self._scale = np.array([[cfg.a0], [cfg.v_max]])  # (2, 1): positions / L, velocities / v_max
        # Work buffer, every entry rewritten on each call.
        self._out = out = np.empty((n, self.D))
        S = self._S = out[:, 1 : 1 + STRUCTURE_BLOCK * K].reshape(n, K, STRUCTURE_BLOCK)
        self._S_xy = S[..., 0:2].transpose(2, 0, 1)  # (2, N, K)
        self._O = out[:, 1 + STRUCTURE_BLOCK * K :].reshape(n, M, 2, 2)
        # The kernel's vectors (2 k, N, W): pairs [k, i, p N + j] (p = 0 velocity, 1 position),
        # then the K structure centres minus own position; rotated (2 r, N, W).  Flat index in
        # the rotated vectors of others' [i, m, p, r] (p = 0 position, 1 velocity), before adding
        # the agent index j of the m-th nearest: r W N + i W + (1 - p) N.
        self._W = W = 2 * n + K
        i, p, r = np.arange(n)[:, None, None, None], np.arange(2)[:, None], np.arange(2)
        self._gather_base = np.broadcast_to(r * W * n + i * W + (1 - p) * n, (n, M, 2, 2)).copy()

    def encode(
        self, x: FloatArray, rot: FloatArray, vec: FloatArray, dist: FloatArray, blocks: BlockCache
    ) -> NDArray[np.float32]:
        """Observations ``(N, D)`` float32 for UAV states ``x`` (N, 4), from the step kernel's
        intermediates (:class:`formation_env.simulation.KernelStep`): ``rot`` (2, 2, N) the
        per-agent rotations ``[[c, s], [-s, c]]``, ``vec`` its world vectors (pairs, then the
        structure centres of ``blocks`` minus own position) and ``dist`` (N, N) the distances,
        NaN on the diagonal."""
        cfg, n, out, S = self.cfg, self.n, self._out, self._S
        np.divide(x[:, V], cfg.v_max, out=out[:, 0])
        # _to_frame for every vector: c * v0 + s * v1, -s * v0 + c * v1.
        prod = vec[None, :, :, : self._W] * rot[:, :, :, None]  # (2 r, 2 k, N, W)
        rotated = np.add(prod[:, 0], prod[:, 1])  # (2 r, N, W)
        np.divide(rotated[:, :, 2 * n :], cfg.a0, out=self._S_xy)
        # Others nearest first (stable: ties keep agent order; the NaN self-distance sorts last).
        order = np.argsort(dist, axis=-1, kind="stable")[:, : n - 1, None, None]
        np.divide(rotated.take(self._gather_base + order), self._scale, out=self._O)
        # theta - alpha and alpha_c - alpha: cos at 2 and 6, sin at 3 and 7.
        rel = blocks.angles - x[:, None, ALPHA, None]  # (N, K, 2)
        np.cos(rel, out=S[..., 2::4])
        np.sin(rel, out=S[..., 3::4])
        S[..., 4:6] = blocks.axes
        return clip_ufunc(out, -OBS_LIMIT, OBS_LIMIT, out=out).astype(np.float32)
