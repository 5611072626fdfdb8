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

import functools
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .comm import SOURCE_STAMP as _COMM_STAMP
from .comm import comm_enabled, comm_kernel
from .config import FormationConfig
from .costs import UAV_TERMS, uav_cost_terms, uav_geometry
from .dynamics import ALPHA_C, SA, SB, THETA, XC, YC
from .observation import (
    AXIS_LIMIT,
    NEIGHBOUR_BLOCK,
    OBSTACLE_BLOCK,
    POSITION_LIMIT,
    STRUCTURE_BLOCK,
    VELOCITY_LIMIT,
    layout_array,
    observation_size,
    others_index,
)
from .observation import points_in_convex_polygons as _in_each_polygon
from .plans import StructurePlan
from .primitives import (
    blend,
    clip,
    closest_point_convex,
    closest_point_edges,
    g,
    j_n1_step,
    j_n2_step,
    j_u_step,
    mahalanobis,
    nearest_first,
    nearest_insert,
    rank_first_padded,
    uav_move,
    wrap_angle,
)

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


# --------------------------------------------------------------------------
# The compiled step: B envs x N UAVs in one call
# --------------------------------------------------------------------------
#
# Per env b, ``mode[b]`` says what the kernel does: 0 nothing, 1 a step (clip, eq. 13, then the
# facts, the J_d terms, the cost, the reward and the observations against the structure at
# ``rows[b]``), 2 only the facts and the observations (after a reset; terms, cost and reward 0).
# The structure comes from per-row tables (one row per plan step, several plans stacked):
# ``struct`` (R, 7) the state, ``feats`` (R, K, 8) per observed block ``x_c, y_c, cos theta,
# sin theta, a / L, b / L, cos alpha_c, sin alpha_c``.  Obstacles: ``verts`` (P, V, 2) with
# ``nverts`` (P,) true vertex counts, ``edges`` (P, V, 4) their edges (:func:`edge_table`) and ``circ`` (P, 3)
# a bounding circle each (centre, radius, see
# :func:`bounding_circles`); env b owns polygons ``poly_idx[b, 0] .. + poly_idx[b, 1]``.  ``trig`` (B, N, 3)
# caches each UAV's heading with its cosine and sine from the last run, so that eq. (13) does not
# recompute them (used only where the heading is still the cached one: a state set from outside is
# recomputed).
# Angles relative to the agent use cos(x - a) = cos x cos a + sin x sin a (and the sine
# likewise), so no trig call per block: equal to the reference up to rounding.

#: LLVM flags that keep inf/NaN semantics: reciprocal division, no signed zeros (no fused multiply-adds:
#: the reward must be exactly -reward_scale times the sum of the stored terms).
_FASTMATH = {"arcp", "nsz"}
#: Columns of :attr:`Simulator.out`, then of :attr:`Simulator.flags`.
OUT_COLUMNS = (*UAV_TERMS, "cost", "d_M", "nearest_distance", "reward")
FLAG_COLUMNS = ("inside", "in_obstacle")
_O = {k: i for i, k in enumerate(OUT_COLUMNS)}
_O_JT, _O_JCOL, _O_JN1, _O_JN2, _O_JU = _O["J_t"], _O["J_col"], _O["J_n1"], _O["J_n2"], _O["J_u"]
_O_COST, _O_DM, _O_NEAR, _O_REWARD = _O["cost"], _O["d_M"], _O["nearest_distance"], _O["reward"]
_F_INSIDE, _F_IN_OBSTACLE = FLAG_COLUMNS.index("inside"), FLAG_COLUMNS.index("in_obstacle")

#: The block sizes, compile-time constants of the step (its inner loops unroll: 9 % of the step at B = 1024,
#: measured against run-time sizes); the step checks them against its run-time layout, since numba caches it
#: by this file alone and would keep old sizes after a change to the table in observation.py.
_Z_S, _Z_O, _Z_W = STRUCTURE_BLOCK, NEIGHBOUR_BLOCK, OBSTACLE_BLOCK

#: The float parameters of :func:`step_kernel` by name, each with its value for a config [SI units];
#: the kernel reads them at the offsets ``_P_*`` generated below.
KERNEL_PARAMS: dict[str, Callable[[FormationConfig], float]] = {
    "dt": lambda c: c.dt,  # [s]
    "u1_max": lambda c: c.u1_max,  # [m/s^2]
    "dalpha_max": lambda c: c.dalpha_max,  # [rad/s]
    "v_min": lambda c: c.v_min,  # [m/s]
    "v_max": lambda c: c.v_max,  # [m/s]
    "v0": lambda c: c.v0,  # [m/s]
    "w_t": lambda c: c.uav_weights.w_t,
    "w_col": lambda c: c.uav_weights.w_col,
    "w_n1": lambda c: c.uav_weights.w_n1,
    "w_n2/HP": lambda c: c.uav_weights.w_n2 / c.HP_uav,  # eq. (23): w_n2^0 / HP
    "d1": lambda c: c.d1,  # [m]
    "d2": lambda c: c.d2,  # [m]
    "l3": lambda c: c.l3,
    "l4": lambda c: c.l4,
    "HC": lambda c: c.HC_uav,
    "L": lambda c: c.a0,  # [m] the observation's length unit
    "reward_scale": lambda c: c.reward_scale,
    "position_limit": lambda c: POSITION_LIMIT,
    "velocity_limit": lambda c: VELOCITY_LIMIT,
}
_P = {k: i for i, k in enumerate(KERNEL_PARAMS)}
_P_DT, _P_U1, _P_U2, _P_VMIN, _P_VMAX = _P["dt"], _P["u1_max"], _P["dalpha_max"], _P["v_min"], _P["v_max"]
_P_V0, _P_WT, _P_WCOL, _P_WN1, _P_WN2 = _P["v0"], _P["w_t"], _P["w_col"], _P["w_n1"], _P["w_n2/HP"]
_P_D1, _P_D2, _P_L3, _P_L4, _P_HC = _P["d1"], _P["d2"], _P["l3"], _P["l4"], _P["HC"]
_P_L, _P_SCALE, _P_POS, _P_VEL = _P["L"], _P["reward_scale"], _P["position_limit"], _P["velocity_limit"]


def kernel_params(cfg: FormationConfig) -> FloatArray:
    """The float parameters of :func:`step_kernel`: :data:`KERNEL_PARAMS` evaluated for ``cfg``."""
    return np.array([f(cfg) for f in KERNEL_PARAMS.values()], dtype=np.float64)


@nb.njit(cache=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _advance(states, actions, b, p, ua, trig):
    """Clip the actions of env ``b`` (N, 2) into ``ua`` and advance its UAVs ``states[b]`` (N, 4) by eq. (13)
    (:func:`formation_env.primitives.uav_step`, with the heading's cosine and sine from ``trig[b]`` (N, 3)
    where its heading is the one cached there: the same values, two trig calls fewer per UAV; indexed, not
    sliced: a view per env costs two atomic reference counts)."""
    for i in range(states.shape[1]):
        u1 = clip(actions[b, i, 0], -p[_P_U1], p[_P_U1])
        u2 = clip(actions[b, i, 1], -p[_P_U2], p[_P_U2])
        ua[i, 0], ua[i, 1] = u1, u2
        alpha = states[b, i, 3]
        if trig[b, i, 0] == alpha:
            c, s = trig[b, i, 1], trig[b, i, 2]
        else:
            c, s = math.cos(alpha), math.sin(alpha)
        states[b, i, 0], states[b, i, 1], states[b, i, 2] = uav_move(
            states[b, i, 0], states[b, i, 1], states[b, i, 2], c, s, u1, p[_P_DT], p[_P_VMIN], p[_P_VMAX])
        states[b, i, 3] = wrap_angle(alpha + p[_P_DT] * u2)


@nb.njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _closest_points(px, py, verts, nverts, first, count, dist, qx, qy):
    """Closest point of each of the env's obstacles to ``(px, py)`` (squared distance in ``dist``,
    the point in ``qx, qy``; inside: the point itself); returns whether it is inside any."""
    inside_any = False
    for m in range(count):
        inside, dist[m], qx[m], qy[m] = closest_point_convex(px, py, verts, first + m, nverts[first + m])
        inside_any = inside_any or inside
    return inside_any


@nb.njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def step_kernel(states, actions, mode, rows, struct, feats, verts, nverts, edges, circ, poly_idx, p, layout,
                obs, out, flags, trig, cull, lo, hi):
    """The batched step (see the comment above) of the envs ``lo <= b < hi``; fills ``obs`` (B, N, D), ``out``
    (len(OUT_COLUMNS), B, N) and ``flags`` (len(FLAG_COLUMNS), B, N) of those whose mode is not 0.  ``layout``:
    :func:`formation_env.observation.layout_array` (start, count, size of each observation block).
    ``cull``: skip the obstacles that cannot be observed (see the obstacle loop); False computes
    every closest point (the same results: the tests compare the two)."""
    n_env, N = states.shape[0], states.shape[1]
    K = feats.shape[1]
    if layout[5] != _Z_S or layout[8] != _Z_O or layout[11] != _Z_W:
        raise ValueError("the observation blocks' sizes differ from the ones this step was compiled with "
                         "(a stale numba cache after a change to observation.py: touch formation_env/simulator.py)")
    # Indices clamped at 0 (they are never negative): numba then drops the negative-index wraparound from
    # every array access they reach (a compare and a select per observation entry written).
    o_own, o_s, o_nb, o_ob = max(layout[0], 0), max(layout[3], 0), max(layout[6], 0), max(layout[9], 0)
    n_nb, n_ob = layout[7], layout[10]
    z_s, z_nb, z_ob = _Z_S, _Z_O, _Z_W
    ua = np.zeros((N, 2))
    cs = np.empty((N, 2))
    vel = np.empty((N, 2))
    n_pad = (N + 2) // 4 * 4  # N - 1 neighbour distances, padded with +inf to whole vectors (rank_first_padded)
    dist = np.full(max(n_pad, 1), np.inf)
    pd2, pf = np.empty((N, N)), np.empty((N, N))
    order = np.empty(max(n_nb, n_ob, 1), np.int64)
    npoly = max(verts.shape[0], 1)
    odist, oqx, oqy = np.empty(npoly), np.empty(npoly), np.empty(npoly)
    lim, vlim = p[_P_POS], p[_P_VEL]
    inv_L, inv_v = 1.0 / p[_P_L], 1.0 / p[_P_VMAX]
    d1, d2 = p[_P_D1], p[_P_D2]
    far2 = (d1 + d2) * (d1 + d2) * (1.0 + 1e-12)  # beyond: f(d, d1, d2) = 0 (the margin covers rounding)
    for b in range(max(lo, 0), min(hi, n_env)):
        if mode[b] == 0:
            continue
        stepping = mode[b] == 1
        if stepping:
            _advance(states, actions, b, p, ua, trig)
        r = max(rows[b], 0)
        sx, sy, salpha, sa, sb = struct[r, 0], struct[r, 1], struct[r, 3], struct[r, 5], struct[r, 6]
        ct, st = feats[r, 0, 2], feats[r, 0, 3]
        for i in range(N):
            alpha = states[b, i, 3]
            cs[i, 0], cs[i, 1] = np.cos(alpha), np.sin(alpha)
            trig[b, i, 0], trig[b, i, 1], trig[b, i, 2] = alpha, cs[i, 0], cs[i, 1]
            vel[i, 0], vel[i, 1] = states[b, i, 2] * cs[i, 0], states[b, i, 2] * cs[i, 1]
        # Each pair once: squared distance (exactly symmetric) and its blend f(d, d1, d2).
        for i in range(N):
            for j in range(i + 1, N):
                d2j = (states[b, j, 0] - states[b, i, 0]) ** 2 + (states[b, j, 1] - states[b, i, 1]) ** 2
                pd2[i, j] = pd2[j, i] = d2j
                pf[i, j] = pf[j, i] = 0.0 if d2j >= far2 else blend(np.sqrt(d2j), d1, d2)
        for i in range(N):
            px, py, v = states[b, i, 0], states[b, i, 1], states[b, i, 2]
            c, s = cs[i, 0], cs[i, 1]
            # Facts: Mahalanobis distance (eq. 16), the others (squared distances for the order).
            d_M = mahalanobis(px, py, sx, sy, ct, st, sa, sb)
            m = 0
            near2, col = np.inf, 0.0
            for j in range(N):
                if j != i:
                    dist[m] = pd2[i, j]
                    m += 1
                    near2 = min(near2, pd2[i, j])
                    col += pf[i, j]
            nearest = np.sqrt(near2)
            # Observation: own speed, structure blocks, neighbours, obstacles.
            obs[b, i, o_own] = clip(v * inv_v, 0.0, 1.0)
            for k in range(K):
                ddx, ddy = feats[r, k, 0] - px, feats[r, k, 1] - py
                q = o_s + z_s * k
                obs[b, i, q] = clip((c * ddx + s * ddy) * inv_L, -lim, lim)
                obs[b, i, q + 1] = clip((c * ddy - s * ddx) * inv_L, -lim, lim)
                obs[b, i, q + 2] = feats[r, k, 2] * c + feats[r, k, 3] * s
                obs[b, i, q + 3] = feats[r, k, 3] * c - feats[r, k, 2] * s
                obs[b, i, q + 4] = feats[r, k, 4]
                obs[b, i, q + 5] = feats[r, k, 5]
                obs[b, i, q + 6] = feats[r, k, 6] * c + feats[r, k, 7] * s
                obs[b, i, q + 7] = feats[r, k, 7] * c - feats[r, k, 6] * s
            kept = rank_first_padded(dist, N - 1, n_pad, n_nb, order)
            for j in range(n_nb):
                q = o_nb + z_nb * j
                if j < kept:
                    oj = max(order[j], 0)
                    oj = oj if oj < i else oj + 1  # slot index -> agent index
                    ddx, ddy = states[b, oj, 0] - px, states[b, oj, 1] - py
                    dvx, dvy = vel[oj, 0] - vel[i, 0], vel[oj, 1] - vel[i, 1]
                    obs[b, i, q] = clip((c * ddx + s * ddy) * inv_L, -lim, lim)
                    obs[b, i, q + 1] = clip((c * ddy - s * ddx) * inv_L, -lim, lim)
                    obs[b, i, q + 2] = clip((c * dvx + s * dvy) * inv_v, -vlim, vlim)
                    obs[b, i, q + 3] = clip((c * dvy - s * dvx) * inv_v, -vlim, vlim)
                    obs[b, i, q + 4] = 1.0
                else:
                    for z in range(z_nb):
                        obs[b, i, q + z] = 0.0
            n_poly, first_poly = poly_idx[b, 1], max(poly_idx[b, 0], 0)
            if cull:
                # What _closest_points then nearest_first give (the same kept obstacles in the same order, the
                # same closest points, whether the point is inside any), with the exact closest point only for
                # the obstacles that can matter: once the slots are full, an obstacle whose bounding circle is
                # farther than the last kept distance can neither be kept (its distance is at least the
                # circle's, and a tie keeps the lower index, already kept) nor contain the point.  Written out
                # here: as an inlined function it counted references to two arrays per UAV.
                in_obs, kept = False, 0
                for m in range(n_poly):
                    j = first_poly + m
                    if kept == n_ob:
                        dx, dy = px - circ[j, 0], py - circ[j, 1]
                        dc2, R = dx * dx + dy * dy, circ[j, 2]
                        if dc2 > R * R:  # outside the circle, hence outside the obstacle
                            if n_ob == 0:
                                continue
                            lb = math.sqrt(dc2) - R  # a lower bound of its distance [m]
                            if lb * lb > odist[order[n_ob - 1]]:
                                continue
                    inside, odist[m], oqx[m], oqy[m] = closest_point_edges(px, py, edges, j, nverts[j])
                    in_obs = in_obs or inside
                    kept = nearest_insert(odist, m, n_ob, order, kept)
            else:
                in_obs = _closest_points(px, py, verts, nverts, first_poly, n_poly, odist, oqx, oqy)
                kept = nearest_first(odist, n_poly, n_ob, order)
            for j in range(n_ob):
                q = o_ob + z_ob * j
                if j < kept:
                    oj = max(order[j], 0)
                    ddx, ddy = oqx[oj] - px, oqy[oj] - py
                    obs[b, i, q] = clip((c * ddx + s * ddy) * inv_L, -lim, lim)
                    obs[b, i, q + 1] = clip((c * ddy - s * ddx) * inv_L, -lim, lim)
                    obs[b, i, q + 2] = 1.0
                else:
                    for z in range(z_ob):
                        obs[b, i, q + z] = 0.0
            # J_d terms (eq. 17 to 24 with H = 1 and unit time weights), cost, reward.
            if stepping:
                j_t = p[_P_WT] * g(d_M)
                j_col = p[_P_WCOL] * col
                j_n1 = p[_P_WN1] * j_n1_step(v, p[_P_V0])
                j_n2 = p[_P_WN2] * j_n2_step(d_M, states[b, i, 3] - salpha, p[_P_L3], p[_P_L4])
                j_u = j_u_step(ua[i, 0], ua[i, 1]) / p[_P_HC]
                out[_O_COST, b, i] = (1.0 if nearest < d1 else 0.0) + (1.0 if in_obs else 0.0)
                out[_O_REWARD, b, i] = -(p[_P_SCALE] * ((((j_t + j_col) + j_n1) + j_n2) + j_u))
            else:
                j_t = j_col = j_n1 = j_n2 = j_u = 0.0
                out[_O_COST, b, i] = out[_O_REWARD, b, i] = 0.0
            out[_O_JT, b, i], out[_O_JCOL, b, i], out[_O_JN1, b, i] = j_t, j_col, j_n1
            out[_O_JN2, b, i], out[_O_JU, b, i] = j_n2, j_u
            out[_O_DM, b, i], out[_O_NEAR, b, i] = d_M, nearest
            flags[_F_INSIDE, b, i], flags[_F_IN_OBSTACLE, b, i] = d_M <= 1.0, in_obs


#: [envs] :func:`step_comm_kernel` alternates the two kernels over this many envs at a time.
COMM_CHUNK = 128


@nb.njit(cache=True)
def step_comm_kernel(states, actions, mode, rows, struct, feats, verts, nverts, edges, circ, poly_idx, p, layout,
                     obs, out, flags, trig, cull, t, key, sent, heard_t, cp, clay, clim, chunk, stamp):
    """:func:`step_kernel`, then :func:`formation_env.comm.comm_kernel` (``t`` the envs' steps, then the
    :class:`~formation_env.comm.CommState` arrays), ``chunk`` envs at a time: the communication step
    rewrites the observation rows and reads the states the step just wrote, still in cache (each env's
    results are those of the two kernels over all envs in turn: neither reads another env).  ``stamp``:
    :data:`formation_env.comm.SOURCE_STAMP`; returns False, having run nothing, where the compiled copy of
    the communication step is stale (:func:`_step_with_comm` then compiles this function afresh)."""
    B = states.shape[0]
    if comm_kernel(states, mode, t, key, sent, heard_t, cp, clay, clim, obs, trig, 0, 0, stamp) != stamp:
        return False
    for lo in range(0, B, max(chunk, 1)):
        hi = min(lo + max(chunk, 1), B)
        step_kernel(states, actions, mode, rows, struct, feats, verts, nverts, edges, circ, poly_idx, p, layout,
                    obs, out, flags, trig, cull, lo, hi)
        comm_kernel(states, mode, t, key, sent, heard_t, cp, clay, clim, obs, trig, lo, hi, stamp)
    return True


_fresh_step_comm: list = []  # step_comm_kernel compiled in this process, where its cached copy is stale


def _step_with_comm(*args: Any) -> None:
    """:func:`step_comm_kernel` on ``args``; where its cached copy holds a stale communication step (formation_env/
    comm.py changed, simulator.py did not), a fresh compile of it (uncached: the next run checks again)."""
    if _fresh_step_comm:
        _fresh_step_comm[0](*args)
    elif not step_comm_kernel(*args):
        _fresh_step_comm.append(nb.njit(step_comm_kernel.py_func))
        _fresh_step_comm[0](*args)


# --------------------------------------------------------------------------
# The simulator: B envs' UAVs, their structure plans and obstacles, stepped by the kernel
# --------------------------------------------------------------------------

#: Layouts kept in the tables before the ones no env uses are dropped.
TABLE_ENTRIES = 64


def structure_blocks(plan: StructurePlan, t: int, horizon: int) -> FloatArray:
    """The structure state at step t and its ``horizon`` predicted states, ``(horizon + 1, 7)``
    (at the plan's last state, where nothing was predicted at t, the prediction made at t-1 shifted)."""
    pred = plan.predicted(t, horizon) if t < plan.T else plan.predicted(plan.T - 1, horizon + 1)[1:]
    return np.concatenate([plan.states[t][None], pred], 0)


def bounding_circles(polys: Sequence[FloatArray]) -> FloatArray:
    """``(P, 3)``: per convex polygon ``(V, 2)`` a circle ``(x, y, r)`` [m] that holds it with a margin: centred
    on the mean of its vertices, its radius the farthest vertex's distance times ``1 + 1e-9`` plus 1 um (so
    that a point the kernel finds outside it, after its own rounding, is outside the polygon, and the
    circle's distance is below the polygon's as the kernel computes it)."""
    out = np.zeros((len(polys), 3))
    for m, q in enumerate(polys):
        c = q.mean(0)
        out[m, :2] = c
        out[m, 2] = np.sqrt(((q - c) ** 2).sum(1).max()) * (1.0 + 1e-9) + 1e-6
    return out


def edge_table(verts: FloatArray, nverts: NDArray[np.int64]) -> FloatArray:
    """``(P, V, 4)``: per packed polygon (``verts`` ``(P, V, 2)``, ``nverts`` true vertex counts) and edge
    ``v -> w`` (``w`` the next vertex, the first after the last) the row ``v_x, v_y, e_x, e_y`` with
    ``e = w - v`` (the step kernel's edges, :func:`formation_env.primitives.closest_point_edges`; rows
    past a polygon's count are never read)."""
    V = verts.shape[1]
    nxt = (np.arange(V)[None] + 1) % np.maximum(nverts, 1)[:, None]
    w = np.take_along_axis(verts, nxt[..., None], 1)
    return np.concatenate([verts, w - verts], -1)


def block_features(blocks: FloatArray, cfg: FormationConfig) -> FloatArray:
    """``(..., K, 8)`` per block ``x_c, y_c, cos theta, sin theta, a / L, b / L, cos alpha_c, sin alpha_c``
    (the semi-axes already clipped to their observation bounds: they are the same for every agent)."""
    L = cfg.a0
    th, ac = blocks[..., THETA], blocks[..., ALPHA_C]
    a, b = (np.clip(blocks[..., k] / L, 0.0, AXIS_LIMIT) for k in (SA, SB))
    return np.stack([blocks[..., XC], blocks[..., YC], np.cos(th), np.sin(th), a, b, np.cos(ac), np.sin(ac)], -1)


@dataclass(frozen=True)
class _Entry:
    plan: StructurePlan  # held so that its id is not reused while the entry lives
    first: int  # table row of step 0
    first_poly: int
    num_polys: int


class PlanTable:
    """The structure rows of every plan in use and their obstacles, stacked for :func:`step_kernel`."""

    def __init__(self, cfg: FormationConfig) -> None:
        self.cfg = cfg
        self.K = cfg.HP_uav + 1
        self.struct = np.zeros((0, 7))
        self.feats = np.zeros((0, self.K, 8))
        self.verts = np.zeros((0, 3, 2))
        self.nverts = np.zeros(0, np.int64)
        self.circ = np.zeros((0, 3))  # bounding_circles of the polygons
        self.edges = np.zeros((0, 3, 4))  # edge_table of verts
        self._entries: dict[tuple, _Entry] = {}

    def __len__(self) -> int:
        return len(self._entries)

    @staticmethod
    def key(plan: StructurePlan, obstacles: Sequence[FloatArray]) -> tuple:
        return (id(plan), tuple(np.asarray(o, float).tobytes() for o in obstacles))

    def entry(self, key: tuple, plan: StructurePlan, obstacles: Sequence[FloatArray]) -> _Entry:
        """The entry of a layout, added to the tables if new."""
        e = self._entries.get(key)
        if e is not None and e.plan is plan:
            return e
        blocks = np.stack([structure_blocks(plan, t, self.cfg.HP_uav) for t in range(plan.T + 1)])
        polys = [np.asarray(o, float) for o in obstacles]
        e = _Entry(plan, len(self.struct), len(self.nverts), len(polys))
        self.struct = np.concatenate([self.struct, blocks[:, 0]])
        self.feats = np.concatenate([self.feats, block_features(blocks, self.cfg)])
        if polys:
            vmax = max(self.verts.shape[1], *(len(q) for q in polys))
            self.verts = np.concatenate([_pad(self.verts, vmax), np.stack([_pad(q[None], vmax)[0] for q in polys])])
            self.nverts = np.concatenate([self.nverts, [len(q) for q in polys]]).astype(np.int64)
            self.circ = np.concatenate([self.circ, bounding_circles(polys)])
            self.edges = edge_table(self.verts, self.nverts)
        self._entries[key] = e
        return e

    def compact(self, keep: set[tuple]) -> None:
        """Drop every entry not in ``keep``, moving the kept rows down (the caller looks its
        entries up again)."""
        kept = [(k, e) for k, e in self._entries.items() if k in keep]
        rows = [np.arange(e.first, e.first + e.plan.T + 1) for _, e in kept]
        polys = [np.arange(e.first_poly, e.first_poly + e.num_polys) for _, e in kept]
        r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        q = np.concatenate(polys) if polys else np.zeros(0, np.int64)
        self.struct, self.feats = self.struct[r], self.feats[r]
        self.verts, self.nverts, self.circ, self.edges = self.verts[q], self.nverts[q], self.circ[q], self.edges[q]
        self._entries, first, first_poly = {}, 0, 0
        for k, e in kept:
            self._entries[k] = _Entry(e.plan, first, first_poly, e.num_polys)
            first, first_poly = first + e.plan.T + 1, first_poly + e.num_polys


@functools.lru_cache(maxsize=8)
def _info_rows(keys: tuple[str, ...]) -> Callable[[Sequence[str], list, list], dict[str, dict[str, Any]]]:
    """``(agents, out_rows, flag_rows) -> {agent: {key: value}}`` for ``keys`` of :data:`OUT_COLUMNS` and
    :data:`FLAG_COLUMNS`: a comprehension generated from the column names (a step builds one dict per
    agent, and a display is about 3x faster than ``dict(zip(...))``)."""
    def item(k: str) -> str:
        return f"{k!r}: r[{OUT_COLUMNS.index(k)}]" if k in OUT_COLUMNS else f"{k!r}: f[{FLAG_COLUMNS.index(k)}]"
    body = ", ".join(map(item, keys))
    return eval(f"lambda agents, out, flag: {{a: {{{body}}} for a, r, f in zip(agents, out, flag, strict=True)}}")


def _pad(polys: FloatArray, vmax: int) -> FloatArray:
    """Polygons ``(P, V, 2)`` padded to ``vmax`` vertices by repeating the last one (the kernel reads only
    the true vertex counts)."""
    if polys.shape[1] >= vmax:
        return polys
    tail = np.repeat(polys[:, -1:], vmax - polys.shape[1], 1)
    return np.concatenate([polys, tail], 1)


class Simulator:
    """The UAVs of ``num_envs`` envs, each replaying its own structure plan among its own obstacles.

    Arrays (``B = num_envs``): :attr:`states` (B, N, 4), :attr:`obs` (B, N, D) float32,
    :attr:`out` (len(OUT_COLUMNS), B, N) with rows :data:`OUT_COLUMNS` and :attr:`flags` (len(FLAG_COLUMNS), B, N) bool
    with rows :data:`FLAG_COLUMNS`; :attr:`mode` (B,) says what the next :meth:`run` does to each env
    (0 nothing, 1 step, 2 observe after :meth:`load`); :attr:`rows` (B,) is each env's current
    plan step as a table row (:attr:`t` is the step itself).  ``dtype`` is the dtype of the
    states (float32 halves their memory; the arithmetic stays float64, and the outputs stay
    within rtol 1e-5, atol 1e-4 of the float64 reference: tests/test_simulator.py).

    With float64 states the kernel equals the numpy reference functions
    (:func:`formation_env.dynamics.uav_step`, :func:`formation_env.costs.uav_cost_terms`,
    :func:`formation_env.observation.encode_observations` and the facts above) to 1e-12;
    ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python, for debugging.
    """

    def __init__(self, cfg: FormationConfig, num_uavs: int, num_envs: int = 1,
                 dtype: type = np.float64) -> None:
        self.cfg, self.num_uavs, self.num_envs = cfg, num_uavs, num_envs
        B, N, D = num_envs, num_uavs, observation_size(cfg)
        self.states = np.zeros((B, N, 4), dtype)
        self.mode = np.zeros(B, np.int8)
        self.rows = np.zeros(B, np.int64)
        self.first = np.zeros(B, np.int64)
        self.poly_idx = np.zeros((B, 2), np.int64)
        self.obs = np.zeros((B, N, D), np.float32)
        self.out = np.zeros((len(OUT_COLUMNS), B, N))
        self.flags = np.zeros((len(FLAG_COLUMNS), B, N), bool)
        self.params = kernel_params(cfg)
        self.layout = layout_array(cfg)
        self.table = PlanTable(cfg)
        self._keys: list[tuple | None] = [None] * B
        self._no_actions = np.zeros((B, N, 2), dtype)
        self._trig = np.full((B, N, 3), np.nan)  # step_kernel's heading cache (nan: nothing cached)
        self.cull = True  #: skip unobservable obstacles in the step (False: every closest point; same results)
        self._pool: dict[tuple, list[NDArray]] = {}
        self.comm = None  #: the message buffers (formation_env.comm.CommState) when communication is limited
        if comm_enabled(cfg):
            from .comm import CommState
            self.comm = CommState(cfg, N, B)
            self.layout = self.comm.step_layout(self.layout)  # the neighbour slots come from the messages

    @property
    def t(self) -> NDArray[np.int64]:
        """Each env's step in its plan (B,)."""
        return self.rows - self.first

    def load(self, b: int, plan: StructurePlan, obstacles: Sequence[FloatArray], uav_states: FloatArray,
             rng: np.random.Generator | None = None) -> None:
        """Start an episode in env ``b``: its plan, its obstacles (convex CCW vertex arrays), its
        UAV states (N, 4).  The next :meth:`run` observes it (mode 2).  ``rng``: the episode's
        generator (communication draws its key from a child stream; unused without it)."""
        if self.comm is not None:
            self.comm.load(b, rng)
        key = PlanTable.key(plan, obstacles)
        self._keys[b] = None  # env b no longer holds its old layout
        if key not in self.table._entries and len(self.table) >= TABLE_ENTRIES:
            in_use = {k for k in self._keys if k is not None}
            if len(self.table) >= 2 * len(in_use):  # else most entries are in use: grow instead
                self.table.compact(in_use)
                self._relink()
        self._keys[b] = key
        self._link(b, self.table.entry(key, plan, obstacles), t=0)
        self.states[b] = uav_states
        self.mode[b] = 2

    def _link(self, b: int, e: _Entry, t: int) -> None:
        self.first[b], self.rows[b] = e.first, e.first + t
        self.poly_idx[b] = e.first_poly, e.num_polys

    def _relink(self) -> None:
        """After a compaction: point every env at its entry's new rows, at the same step."""
        t = self.t.copy()
        for b, k in enumerate(self._keys):
            if k is not None:
                e = self.table._entries[k]
                self._link(b, e, int(t[b]))

    def _fresh(self, current: NDArray, keep_values: bool) -> NDArray:
        """An array like ``current`` that nobody else holds: a pooled one whose every outside
        reference (returned arrays, their views) is gone, else a new one.  Reuse spares the page
        faults of a fresh large allocation on every step."""
        pool = self._pool.setdefault((current.shape, current.dtype.str), [])
        new = None
        for arr in pool:
            # References: the pool's list, this loop's name and getrefcount's argument.
            if arr is not current and sys.getrefcount(arr) <= 3:
                new = arr
                break
        if new is None:
            new = np.empty_like(current)
            if len(pool) >= 3:
                pool.pop(0)  # held outside for good: forget it
            pool.append(new)
        if keep_values:
            np.copyto(new, current)
        return new

    def agent_infos(self, b: int, agents: Sequence[str], keys: Sequence[str]) -> dict[str, dict[str, Any]]:
        """Env ``b``'s per-agent infos: for each agent, the columns ``keys`` of :data:`OUT_COLUMNS`
        and :data:`FLAG_COLUMNS` by name, as Python floats and bools."""
        return _info_rows(tuple(keys))(agents, self.out[:, b].T.tolist(), self.flags[:, b].T.tolist())

    def run(self, actions: FloatArray | None = None, fresh: bool = False) -> None:
        """Advance the rows of the stepping envs (mode 1) and run the kernel on ``actions`` (B, N, 2).

        ``fresh``: write into new :attr:`obs`, :attr:`out` and :attr:`flags` arrays (so that the
        previous ones can be handed out without a copy); envs in mode 0 keep their values."""
        np.add(self.rows, self.mode == 1, out=self.rows)
        if fresh:
            idle = not self.mode.all()
            self.obs, self.out, self.flags = (self._fresh(a, idle) for a in (self.obs, self.out, self.flags))
        tab = self.table
        args = (self.states, self._no_actions if actions is None else actions, self.mode, self.rows,
                tab.struct, tab.feats, tab.verts, tab.nverts, tab.edges, tab.circ, self.poly_idx, self.params,
                self.layout, self.obs, self.out, self.flags, self._trig, self.cull)
        if self.comm is None:
            step_kernel(*args, 0, self.num_envs)
        else:  # the neighbour slots from the messages heard (docs/model.md §Communication)
            c = self.comm
            _step_with_comm(*args, self.t, c.key, c.sent, c.heard_t, c.params, c.layout, c.limits, COMM_CHUNK,
                            _COMM_STAMP)
