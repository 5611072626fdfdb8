"""The UAV layer of one environment step, batch-first.

Every array has a leading batch axis ``B`` (the env is ``B = 1``): UAV states
``(B, N, 4)`` ``(x, y, v, alpha)``, actions ``(B, N, 2)`` ``(u1, u2)``, the
structure state after the step ``(B, 7)`` and packed convex obstacles
``(L, V, 2)`` (see :func:`formation_env.geometry.pack_polygons`).  The cost is
not computed here: :func:`step_uavs` calls :func:`formation_env.costs.uav_cost_terms`,
the one home of J_d, with the per-step arguments of SPEC 4.

:class:`StepKernel` is what :class:`formation_env.env.FormationEnv` runs: the
same step for one env (no batch axis) with far fewer numpy calls, equal to
:func:`step_uavs` and :func:`uav_facts` bit for bit.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .costs import UAV_TERMS, uav_cost_terms, uav_geometry
from .dynamics import THETA, XC, YC, A, B, clip_uav_input, uav_step

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

try:  # the ufunc that np.clip calls for float arrays with both bounds: same values, less overhead
    from numpy._core.umath import clip as clip_ufunc  # numpy >= 2
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core.umath import clip as clip_ufunc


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


@functools.lru_cache(maxsize=64)
def others_index(n: int) -> NDArray[np.intp]:
    """``(N, N-1)`` indices of the other agents for each agent, in agent order (cached, read-only)."""
    idx = np.arange(n)
    out = np.array([np.delete(idx, i) for i in range(n)], dtype=np.intp).reshape(n, max(n - 1, 0))
    out.flags.writeable = False
    return out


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


# --------------------------------------------------------------------------
# The env's per-step kernel (B = 1, no batch axis)
# --------------------------------------------------------------------------
#
# The batch-first functions above are the reference; :class:`StepKernel` does the
# same arithmetic for one environment with fewer, larger numpy calls, and shares
# the pieces that several outputs need (cos/sin of the headings, the pairwise
# differences and distances).  Every operation is the reference's, on the same
# operands and in the same order, so the results are bit-for-bit identical
# (tests/test_env.py checks it against the reference functions).  The J_d terms
# still come from :func:`formation_env.costs.uav_cost_terms`.


@dataclass(frozen=True)
class StructureStepCache:
    """What the step kernel needs from the structure at one step (see :func:`structure_step_cache`)."""

    state: FloatArray  #: (1, 1, 1, 7) the structure state, shaped for :func:`uav_cost_terms`
    anchors: FloatArray  #: (2, C + L V + 2) points measured from every UAV, component-major: the
    #: C observed structure centres, the obstacle vertices, the structure's own centre twice
    n_centres: int  #: C
    coef: FloatArray  #: (2, L V + 2) per-component factors applied to ``anchor - p`` past the centres
    axes: FloatArray  #: (2,) ``a, b``


def structure_step_caches(states: FloatArray, centres: FloatArray, obstacles: FloatArray) -> list[StructureStepCache]:
    """Per-step constants for :class:`StepKernel`, for every step at once.

    ``states`` (T, 7) are the structure states (after each step); ``centres``
    (T, C, 2) the structure centres the observation measures at each step;
    ``obstacles`` the packed polygons (L, V, 2).  With ``w = anchor - p``
    (component-major), the kernel forms ``coef[0] w_x + coef[1] w_y`` for the
    anchors past the centres: for an obstacle vertex ``-e_y w_x + e_x w_y``
    (``e`` its edge) is ``-cross(e, p - v)`` of :func:`points_in_convex_polygons`;
    for the two copies of the structure centre the factors ``(cos, sin)`` and
    ``(-sin, cos)`` of theta give ``-(p - c)`` in the ellipse frame before the
    scaling of :func:`formation_env.geometry.mahalanobis`.  Negating the
    operands of a product or a sum negates the rounded result exactly, so both
    tests are the reference's bit for bit (d_M squares the sign away;
    ``cross >= 0`` becomes ``<= 0``).
    """
    states = np.asarray(states, float).reshape(-1, 7)
    T = len(states)
    centres = np.asarray(centres, float).reshape(T, -1, 2)
    polys = np.asarray(obstacles, float)
    LV = polys.shape[0] * polys.shape[1]
    edge = (np.roll(polys, -1, axis=-2) - polys).reshape(LV, 2)
    # cos/sin one state at a time, like the reference (identical values whatever the array length).
    c = np.array([np.cos(x) for x in states[:, THETA]])
    sn = np.array([np.sin(x) for x in states[:, THETA]])
    coef = np.empty((T, 2, 1, LV + 2))
    coef[:, 0, 0, :LV], coef[:, 1, 0, :LV] = -edge[:, 1], edge[:, 0]
    coef[:, 0, 0, LV], coef[:, 1, 0, LV], coef[:, 0, 0, LV + 1], coef[:, 1, 0, LV + 1] = c, sn, -sn, c
    own = states[:, None, [XC, YC]]
    anchors = np.concatenate([centres, np.broadcast_to(polys.reshape(1, LV, 2), (T, LV, 2)), own, own], 1)
    anchors = np.ascontiguousarray(anchors.transpose(0, 2, 1))
    axes = states[:, [A, B]]
    shaped = states.reshape(T, 1, 1, 1, 7)
    n_centres = centres.shape[1]
    return [StructureStepCache(shaped[t], anchors[t], n_centres, coef[t], axes[t]) for t in range(T)]


def structure_step_cache(s: FloatArray, centres: FloatArray, obstacles: FloatArray) -> StructureStepCache:
    """:func:`structure_step_caches` for one structure state ``s`` (7,) and its centres (C, 2)."""
    return structure_step_caches(np.asarray(s, float)[None], np.asarray(centres, float)[None], obstacles)[0]


@dataclass(slots=True)
class KernelStep:
    """Output of :meth:`StepKernel.step` / :meth:`StepKernel.facts` (no batch axis).

    Besides the facts it carries the intermediates that the observation encoder
    (:class:`formation_env.observation.FastEncoder`) shares, component-major.
    """

    buf: FloatArray  #: (6, N) rows ``vx, vy, x, y, v, alpha``
    states: FloatArray  #: (N, 4) UAV states (a view of ``buf``)
    rot: FloatArray  #: (2, 2, N) world-to-agent rotations ``[[c, s], [-s, c]]``; ``rot[0]`` is ``(cos, sin)`` alpha
    vec: FloatArray  #: (2, N, 2N + A) world vectors by component: pairs ``[k, i, p N + j]`` (velocity p = 0,
    #: position p = 1, of j minus i), then ``anchors - own position`` (:class:`StructureStepCache`)
    dist: FloatArray  #: (N, N) distances between the UAVs, NaN on the diagonal
    others: FloatArray  #: (N, N-1, 2) the other agents' positions (:func:`others_positions`)
    d_M: FloatArray  #: (N,)
    inside: BoolArray  #: (N,)
    nearest_distance: FloatArray  #: (N,)
    in_obstacle: BoolArray  #: (N,)
    terms: dict[str, FloatArray] | None = None  #: the J_d terms of :func:`uav_cost_terms`, each (1, N) (step only)

    def uav_facts(self) -> UAVFacts:
        """The facts as the batch-first :class:`UAVFacts` (B = 1)."""
        return UAVFacts(self.d_M[None], self.inside[None], self.nearest_distance[None], self.in_obstacle[None])


class StepKernel:
    """:func:`step_uavs` and :func:`uav_facts` for one env (``N`` UAVs, fixed obstacles).

    Same results as the reference functions, bit for bit, in a fraction of the
    time: constants are prepared once and shared intermediates computed once.
    UAV states are held component-major (:attr:`KernelStep.buf`).
    """

    def __init__(self, cfg: FormationConfig, n: int, obstacles: FloatArray) -> None:
        self.cfg, self.n = cfg, n
        self.dt = float(cfg.dt)
        m = np.asarray(cfg.uav_u_max)
        self._u_hi, self._u_lo = m, -m
        self._ones = np.ones(1)
        # others_positions as one take from the (6, N) state rows: [i, m, k] -> row 2 + k, column idx[i, m].
        self._others_flat = (2 + np.arange(2)) * n + others_index(n)[:, :, None]
        self._no_others = np.full(n, np.inf)
        obstacles = np.asarray(obstacles, float)
        self._poly_shape = (n, *obstacles.shape[:2])
        self._flip_sign = np.array([[-1.0], [1.0]])  # (c, s) -> (-s, c), exact

    def step(self, prev: KernelStep, u: FloatArray, s: StructureStepCache) -> KernelStep:
        """Advance the UAVs of ``prev`` by finite actions ``u`` (N, 2) (clipped here) and score
        them against the structure after the step."""
        cfg, dt = self.cfg, self.dt
        applied = clip_ufunc(u, self._u_lo, self._u_hi)  # clip_uav_input
        x, cs = prev.buf[2:], prev.rot[0]
        buf = np.empty((6, self.n))  # uav_step, eq. (13); dt * y is y itself when dt = 1 (exact)
        np.add(x[:2], (x[2] if dt == 1.0 else dt * x[2]) * cs, out=buf[2:4])
        vu = x[2:] + (applied.T if dt == 1.0 else dt * applied.T)
        clip_ufunc(vu[0], cfg.v_min, cfg.v_max, out=buf[4])
        np.subtract(np.pi, np.mod(np.pi - vu[1], 2 * np.pi), out=buf[5])  # wrap_angle
        out = self._facts(buf, s)
        terms = uav_cost_terms(out.states[None, :, None, :], s.state, out.others[None], applied[None, :, None, :],
                               cfg, time_weights=self._ones, d_M=out.d_M[None, :, None])
        out.terms = terms
        return out

    def facts(self, x: FloatArray, s: StructureStepCache) -> KernelStep:
        """Facts (and the shared intermediates) for UAV states ``x`` (N, 4) and the structure."""
        buf = np.empty((6, self.n))
        buf[2:] = np.asarray(x, float).T
        return self._facts(buf, s)

    def _facts(self, buf: FloatArray, s: StructureStepCache) -> KernelStep:
        n = self.n
        rot = np.empty((2, 2, n))
        np.cos(buf[5], out=rot[0, 0])
        np.sin(buf[5], out=rot[0, 1])
        np.multiply(rot[0, ::-1], self._flip_sign, out=rot[1])
        np.multiply(buf[4], rot[0], out=buf[:2])  # velocities v (cos, sin)
        # Every world vector at once (component-major): pairwise differences of velocities and
        # positions (j minus i), then the anchors (structure centres, obstacle vertices) minus own position.
        q = buf[:4].reshape(2, 2, n).transpose(1, 0, 2)  # [k, p, j]
        vec = np.empty((2, n, 2 * n + s.anchors.shape[1]))
        np.subtract(q[:, None, :, :], q.transpose(0, 2, 1)[:, :, :, None], out=vec[:, :, : 2 * n].reshape(2, n, 2, n))
        np.subtract(s.anchors[:, None, :], buf[2:4, :, None], out=vec[:, :, 2 * n :])
        dist = np.hypot(vec[0, :, n : 2 * n], vec[1, :, n : 2 * n])
        dist.flat[:: n + 1] = np.nan  # sorts after every distance; fmin skips it
        nearest = np.fmin.reduce(dist, axis=-1) if n > 1 else self._no_others.copy()
        # Obstacle edge tests and the Mahalanobis distance (see structure_step_cache).
        prod = vec[:, :, 2 * n + s.n_centres :] * s.coef
        w = np.add(prod[0], prod[1])  # (N, L V + 2)
        m = w[:, -2:] / s.axes
        m = m**2
        d_M = np.sqrt(np.add(m[:, 0], m[:, 1]))
        inside_edges = (w[:, :-2] <= 0.0).reshape(self._poly_shape)
        in_obstacle = np.logical_or.reduce(np.logical_and.reduce(inside_edges, -1), -1)
        others = buf.take(self._others_flat)  # (N, N-1, 2)
        return KernelStep(buf, buf[2:].T, rot, vec, dist, others, d_M, d_M <= 1.0, nearest, in_obstacle)
