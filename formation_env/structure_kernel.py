"""Compiled candidate evaluation of the structure MPC (numba, ``cache=True``).

One call evaluates ``S`` candidate input sequences from one state: the blocked
rollout (:func:`formation_env.dynamics.structure_rollout_blocked`, the held tail
in the same closed form), the five J_z terms
(:func:`formation_env.costs.structure_cost_terms`) and the exact ellipse ∩
polygon areas (:func:`formation_env.geometry.ellipse_polygon_intersection_areas`).
Those numpy functions stay the reference: ``tests/test_structure_kernel.py``
checks equality to 1e-9 relative.  The arithmetic follows them operation by
operation; only the libm (cos, sin, atan2) and the summation order differ.

:func:`solve_structure` prunes by branch and bound (a candidate stops once a lower bound of
its J shows it cannot matter) and reuses the parts of candidates with equal inputs; its plans
are bit for bit those of the unpruned solve (``prune=False``, tested).

With ``NUMBA_DISABLE_JIT=1`` the kernel still runs, as slow Python;
:func:`kernel_available` tells the structure MPC to use numpy then.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numba.np.random._constants as _zig
import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig
from .primitives import (
    blend,
    clip,
    disc_segment,
    edge_cross,
    ellipse_half_extents,
    sector,
    structure_step,
    structure_step_terms,
)

FloatArray = NDArray[np.float64]


def kernel_available() -> bool:
    """False when numba's JIT is disabled (the kernel would run as Python)."""
    return not numba.config.DISABLE_JIT


#: The scalars the kernel reads, in its order: name -> its value for a config (an entry's index is
#: :data:`KERNEL_PARAM_INDEX`\ [name]; the structure MPC overwrites ``v_c_max``, ``a0``, ``b0`` per step).
KERNEL_PARAMS: dict[str, Callable[[FormationConfig], float]] = {
    "dt": lambda c: c.dt,  # [s]
    "v_c_min": lambda c: c.v_c_min,  # [m/s]
    "v_c_max": lambda c: c.v_c_max,  # [m/s]
    "axis_min": lambda c: c.axis_min,  # [m]
    "area0": lambda c: c.area0,  # [m^2]
    "a0": lambda c: c.a0,  # [m]
    "b0": lambda c: c.b0,  # [m]
    "l1": lambda c: c.l1,  # [m]
    "l2": lambda c: c.l2,  # [m]
    "w_target": lambda c: c.structure_weights.w_target,
    "w_v": lambda c: c.structure_weights.w_v,
    "w_ab": lambda c: c.structure_weights.w_ab,
    "w_abmin": lambda c: c.structure_weights.w_abmin,
    "w_c": lambda c: c.structure_weights.w_c,
}
KERNEL_PARAM_INDEX: dict[str, int] = {k: i for i, k in enumerate(KERNEL_PARAMS)}
_P = KERNEL_PARAM_INDEX
_P_DT, _P_VMIN, _P_VMAX, _P_AMIN = _P["dt"], _P["v_c_min"], _P["v_c_max"], _P["axis_min"]
_P_AREA0, _P_A0, _P_B0, _P_L1, _P_L2 = _P["area0"], _P["a0"], _P["b0"], _P["l1"], _P["l2"]
_P_WT, _P_WV, _P_WAB, _P_WMIN, _P_WC = _P["w_target"], _P["w_v"], _P["w_ab"], _P["w_abmin"], _P["w_c"]


def kernel_params(cfg: FormationConfig) -> FloatArray:
    """The scalars the kernel reads: :data:`KERNEL_PARAMS` evaluated for ``cfg``."""
    return np.array([f(cfg) for f in KERNEL_PARAMS.values()], dtype=np.float64)


@numba.njit(cache=True)
def _rollout(s0, U, HP, p, traj):  # pragma: no cover - compiled
    for i in range(U.shape[0]):
        _rollout_one(s0, U, i, HP, p, traj)


@numba.njit(cache=True)
def _rollout_one(s0, U, i, HP, p, traj):  # pragma: no cover - compiled
    """The prediction ``traj[i]`` of candidate ``U[i]``."""
    dt, vmin, vmax, amin = p[_P_DT], p[_P_VMIN], p[_P_VMAX], p[_P_AMIN]
    hc = min(U.shape[1], HP)
    x, y, v, al, th, a, b = s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6]
    for k in range(hc):
        x, y, v, al, th, a, b = structure_step(x, y, v, al, th, a, b, U[i, k, 0], U[i, k, 1], U[i, k, 2],
                                               U[i, k, 3], U[i, k, 4], dt, vmin, vmax, amin)
        traj[i, k, 0], traj[i, k, 1], traj[i, k, 2], traj[i, k, 3] = x, y, v, al
        traj[i, k, 4], traj[i, k, 5], traj[i, k, 6] = th, a, b
    # Held tail in closed form, as structure_rollout_blocked computes it.
    u = U[i, hc - 1]
    cx, cy, v_prev, al_prev = 0.0, 0.0, v, al
    for k in range(hc, HP):
        j = (k - hc + 1) * dt
        cx += v_prev * math.cos(al_prev)
        cy += v_prev * math.sin(al_prev)
        v_prev = clip(v + j * u[0], vmin, vmax)
        al_prev = al + j * u[1]
        traj[i, k, 0], traj[i, k, 1] = x + dt * cx, y + dt * cy
        traj[i, k, 2], traj[i, k, 3], traj[i, k, 4] = v_prev, al_prev, th + j * u[2]
        traj[i, k, 5], traj[i, k, 6] = max(a + j * u[3], amin), max(b + j * u[4], amin)


@numba.njit(cache=True)
def _area(cx, cy, a, b, c, s, polys, j, orient, uv, ev):  # pragma: no cover - compiled
    """Exact area of one ellipse ∩ convex polygon, as ``geometry._unit_disc_area_xy``.

    The polygon is ``polys[j]``, ``orient[j]`` the sign of its area; ``uv`` and ``ev``
    are scratch space (V, 2) and (2V, 3); the caller has checked that the bounding boxes
    meet.  Exits without arctangents: the unit disc entirely outside one edge's line (0),
    no edge meeting the disc (0 or pi).  Otherwise the circular part is summed per arc
    of the intersection's boundary (one arctangent each) instead of per edge; the
    results differ from the reference's by rounding only (about 1e-16 of a * b)."""
    V = polys.shape[1]
    ia, ib = 1.0 / a, 1.0 / b
    for m in range(V):  # in the unit-disc frame, counter-clockwise
        q = m if orient[j] > 0 else V - 1 - m
        px, py = polys[j, q, 0] - cx, polys[j, q, 1] - cy
        uv[m, 0], uv[m, 1] = (c * px + s * py) * ia, (c * py - s * px) * ib
    inside = True
    for m in range(V):
        n = (m + 1) % V
        dx, dy = uv[n, 0] - uv[m, 0], uv[n, 1] - uv[m, 1]
        # signed distance (times the edge length) of the centre to the edge's line, positive inside
        dist = edge_cross(uv[m, 0], uv[m, 1], uv[n, 0], uv[n, 1], 0.0, 0.0)
        if dist < -1.000001 * math.sqrt(dx * dx + dy * dy):
            return 0.0
        inside = inside and dist >= 0
    if not _touches(uv):
        return math.pi * a * b if inside else 0.0
    return a * b * abs(_disc_area_by_arcs(uv, ev))


@numba.njit(cache=True)
def _disc_area_by_arcs(uv, ev):  # pragma: no cover - compiled
    """Area of unit disc ∩ counter-clockwise convex polygon ``uv``: the pieces of edges
    inside the disc as triangles with the centre, plus one sector per boundary arc
    (from where the boundary leaves the disc to where it enters again)."""
    V = uv.shape[0]
    # ev (2V, 3): events along the boundary, (kind: 0 entry / 1 exit, x, y)
    ne, total = 0, 0.0
    for m in range(V):
        n = (m + 1) % V
        ax, ay, bx, by = uv[m, 0], uv[m, 1], uv[n, 0], uv[n, 1]
        dx, dy = bx - ax, by - ay
        t1, t2 = disc_segment(ax, ay, dx, dy)
        if t1 >= t2:  # also where the edge's line misses the disc (0, 0)
            continue
        p1x, p1y = ax + t1 * dx, ay + t1 * dy
        if t2 >= 1:
            p2x, p2y = bx, by
        else:
            p2x, p2y = ax + t2 * dx, ay + t2 * dy
        total += 0.5 * (p1x * p2y - p1y * p2x)
        if t1 > 0:
            ev[ne, 0], ev[ne, 1], ev[ne, 2] = 0.0, p1x, p1y
            ne += 1
        if t2 < 1:
            ev[ne, 0], ev[ne, 1], ev[ne, 2] = 1.0, p2x, p2y
            ne += 1
    for e in range(ne):
        if ev[e, 0] == 1.0:
            f = (e + 1) % ne
            xx, xy, ex, ey = ev[e, 1], ev[e, 2], ev[f, 1], ev[f, 2]
            ang = math.atan2(xx * ey - xy * ex, xx * ex + xy * ey)
            if abs(ang) < 1e-9 or ev[f, 0] != 0.0:
                return _disc_area_by_edges(uv)  # ambiguous (0 or 2 pi) or odd events: the reference sum
            total += 0.5 * (ang if ang > 0 else ang + 2 * math.pi)
    return total


@numba.njit(cache=True)
def _disc_area_by_edges(uv):  # pragma: no cover - compiled
    """``geometry._unit_disc_area_xy`` for one polygon, edge by edge."""
    V = uv.shape[0]
    total = 0.0
    for m in range(V):
        n = (m + 1) % V
        ax, ay, bx, by = uv[m, 0], uv[m, 1], uv[n, 0], uv[n, 1]
        dx, dy = bx - ax, by - ay
        dd = dx * dx + dy * dy
        t1, t2 = disc_segment(ax, ay, dx, dy)  # (0, 0) where the line misses: p1 = p2 = a
        p1x, p1y = ax + t1 * dx, ay + t1 * dy
        if t2 >= 1:
            p2x, p2y = bx, by
        else:
            p2x, p2y = ax + t2 * dx, ay + t2 * dy
        s2 = sector(p2x, p2y, bx, by) if (t2 < 1 and dd > 0) else 0.0
        s1 = sector(ax, ay, p1x, p1y) if t1 > 0 else 0.0  # t1 = 0: p1 = a, a zero sector
        total += s1 + 0.5 * (p1x * p2y - p1y * p2x) + s2
    return total


@numba.njit(cache=True)
def ellipse_polygon_area(cx, cy, a, b, theta, poly):  # pragma: no cover - compiled
    """The kernel's area of one ellipse ∩ convex polygon ``(V, 2)`` (for tests)."""
    polys = poly.reshape((1,) + poly.shape)
    box, orient = _boxes(polys)
    c, s = math.cos(theta), math.sin(theta)
    hx, hy = ellipse_half_extents(a, b, c, s)
    if not (cx + hx > box[0, 0] and cx - hx < box[0, 1] and cy + hy > box[0, 2] and cy - hy < box[0, 3]):
        return 0.0
    return _area(cx, cy, a, b, c, s, polys, 0, orient,
                 np.empty((poly.shape[0], 2)), np.empty((2 * poly.shape[0], 3)))


@numba.njit(cache=True)
def _boxes(obstacles):  # pragma: no cover - compiled
    """Bounding boxes (L, 4) and orientation signs (L,) of packed polygons."""
    L, V = obstacles.shape[0], obstacles.shape[1]
    box = np.empty((L, 4))
    orient = np.empty(L)
    for m in range(L):
        box[m, 0], box[m, 1] = obstacles[m, :, 0].min(), obstacles[m, :, 0].max()
        box[m, 2], box[m, 3] = obstacles[m, :, 1].min(), obstacles[m, :, 1].max()
        area2 = 0.0
        for q in range(V):
            r = (q + 1) % V
            area2 += obstacles[m, q, 0] * obstacles[m, r, 1] - obstacles[m, q, 1] * obstacles[m, r, 0]
        orient[m] = 1.0 if area2 > 0 else -1.0
    return box, orient


@numba.njit(cache=True)
def _touches(uv):  # pragma: no cover - compiled
    """Whether some edge of the polygon ``uv`` has a piece inside the unit disc."""
    V = uv.shape[0]
    for m in range(V):
        n = (m + 1) % V
        ax, ay = uv[m, 0], uv[m, 1]
        t1, t2 = disc_segment(ax, ay, uv[n, 0] - ax, uv[n, 1] - ay)
        if t1 < t2:
            return True
    return False


@numba.njit(cache=True)
def _terms(traj, obstacles, goal, p, terms):  # pragma: no cover - compiled
    area0, a0, b0, l1, l2 = p[_P_AREA0], p[_P_A0], p[_P_B0], p[_P_L1], p[_P_L2]
    S, HP, L, V = traj.shape[0], traj.shape[1], obstacles.shape[0], obstacles.shape[1]
    box, orient = _boxes(obstacles)
    uv, ev = np.empty((V, 2)), np.empty((2 * V, 3))
    th_prev, c, s = np.nan, 1.0, 0.0
    for i in range(S):
        jt, jv, jab, jmin, jc = 0.0, 0.0, 0.0, 0.0, 0.0
        for k in range(HP):
            x, y, th, a, b = traj[i, k, 0], traj[i, k, 1], traj[i, k, 4], traj[i, k, 5], traj[i, k, 6]
            et, ev_, eab, emin = structure_step_terms(x, y, a, b, goal[k, 0], goal[k, 1], area0, a0, b0, l1, l2)
            jt += et
            jv += ev_
            jab += eab
            jmin += emin
            hw = (HP - (k + 1)) / HP
            if hw > 0 and L > 0:
                if th != th_prev:  # theta is often constant (u_theta = 0): skip the trigonometry
                    c, s, th_prev = math.cos(th), math.sin(th), th
                hx, hy = ellipse_half_extents(a, b, c, s)
                ov = 0.0
                for m in range(L):
                    # Bounding boxes apart: area 0, as the reference skips.  Tested here, not in
                    # _area: a call with array arguments costs more than the test (reference counts).
                    if x + hx > box[m, 0] and x - hx < box[m, 1] and y + hy > box[m, 2] and y - hy < box[m, 3]:
                        ov += _area(x, y, a, b, c, s, obstacles, m, orient, uv, ev)
                jc += hw * ov
        terms[i, 0], terms[i, 1], terms[i, 2] = p[_P_WT] * jt, p[_P_WV] * jv, p[_P_WAB] * jab
        terms[i, 3], terms[i, 4] = p[_P_WMIN] * jmin, p[_P_WC] * jc


@numba.njit(cache=True)
def evaluate_candidates(s0, U, HP, p, obstacles, goal):  # pragma: no cover - compiled
    """Predictions ``(S, HP, 7)`` and terms ``(S, 5)`` (J_target, J_v, J_ab, J_abmin, J_c)
    of candidates ``U`` ``(S, HC, 5)`` from ``s0`` ``(7,)``; ``p`` from :func:`kernel_params`,
    ``goal`` ``(HP, 2)`` the J_target point of each predicted step."""
    traj = np.empty((U.shape[0], HP, 7))
    terms = np.empty((U.shape[0], 5))
    _rollout(s0, U, HP, p, traj)
    _terms(traj, obstacles, goal, p, terms)
    return traj, terms


# --------------------------------------------------------------------------
# One whole solve, compiled: formation_env.optim.SamplingOptimizer for B = 1
# --------------------------------------------------------------------------

@numba.njit(cache=True)
def _costs(s0, U, HP, p, obstacles, goal, traj, terms, J):  # pragma: no cover - compiled
    _rollout(s0, U, HP, p, traj)
    _terms(traj, obstacles, goal, p, terms)
    for i in range(U.shape[0]):
        J[i] = terms[i, 0] + terms[i, 1] + terms[i, 2] + terms[i, 3] + terms[i, 4]


@numba.njit(cache=True)
def _keep(S, J, traj, terms, bU, bJ, btraj, bterms, first):  # pragma: no cover - compiled
    """The incumbent becomes the batch's first best candidate if it is strictly better."""
    i = np.argmin(J)
    if first or J[i] < bJ[0]:
        bU[:] = S[i]
        bJ[0] = J[i]
        btraj[:] = traj[i]
        bterms[:] = terms[i]
        return True
    return False


# Branch and bound.  Every summand of J_z is >= 0 and a rounded sum of non-negative numbers
# never decreases, so J_target + J_v + J_ab + J_abmin + (w_c times J_c's sum so far), in the
# order _costs adds them, is a lower bound of a candidate's J in floating point too.  A
# candidate whose bound cannot win stops early (J = inf, its terms unfinished); the others are
# computed by the same operations as _costs, so every solve returns bit for bit what it would.
_FULL, _ARGMIN, _ELITE = 0, 1, 2  # batch modes: every J exact; only the argmin exact; the n_elite best exact


@numba.njit(cache=True)
def _same_input(U, i, bU, q):  # pragma: no cover - compiled
    """Whether input ``q`` of candidate ``i`` equals the incumbent's at every control step."""
    for k in range(U.shape[1]):
        if U[i, k, q] != bU[k, q]:
            return False
    return True


@numba.njit(cache=True)
def _reference(s0, btraj, p, ref):  # pragma: no cover - compiled
    """Per predicted step of the incumbent: the cos and sin of the heading that moves it (as
    _rollout_one takes them) and blend(a), blend(b) (as _terms takes them), into ``ref`` (HP, 4)."""
    l1, l2 = p[_P_L1], p[_P_L2]
    for k in range(btraj.shape[0]):
        al = s0[3] if k == 0 else btraj[k - 1, 3]
        ref[k, 0], ref[k, 1] = math.cos(al), math.sin(al)
        ref[k, 2], ref[k, 3] = blend(btraj[k, 5], l1, l2), blend(btraj[k, 6], l1, l2)


@numba.njit(cache=True)
def _bounded_cheap(s0, U, i, HP, p, goal, traj, terms, thr, strict, bU, btraj, bterms, ref,
                   has_ref):  # pragma: no cover - compiled
    """Prediction ``traj[i]`` and terms 0..3 of candidate ``i``, by the operations of
    _rollout_one and _terms, in the order that prunes soonest: speed, heading and shape first
    (no trigonometry), then J_v and J_ab (they differ most between candidates), then the
    positions with J_target (large: the bound needs it), then J_abmin.  Returns their sum as
    _costs adds it, or inf as soon as a bound is beaten (``traj[i]`` and ``terms[i]`` are then
    unfinished).

    With ``has_ref``, what depends only on inputs equal to the incumbent's ``bU`` is taken from
    it (``btraj``, ``bterms``, ``ref`` of _reference): equal arguments, equal values, so no bit
    changes.  A compass move changes one input; sample 0 of the cross-entropy is ``bU``."""
    dt, vmin, vmax, amin = p[_P_DT], p[_P_VMIN], p[_P_VMAX], p[_P_AMIN]
    area0, a0, b0, l1, l2 = p[_P_AREA0], p[_P_A0], p[_P_B0], p[_P_L1], p[_P_L2]
    wt, wv, wab, wmin = p[_P_WT], p[_P_WV], p[_P_WAB], p[_P_WMIN]
    same_xy = has_ref and _same_input(U, i, bU, 0) and _same_input(U, i, bU, 1)
    same_al = has_ref and (same_xy or _same_input(U, i, bU, 1))
    same_a = has_ref and _same_input(U, i, bU, 3)
    same_b = has_ref and _same_input(U, i, bU, 4)
    hc = min(U.shape[1], HP)
    v, al, th, a, b = s0[2], s0[3], s0[4], s0[5], s0[6]
    for k in range(hc):
        v, al, th = clip(v + dt * U[i, k, 0], vmin, vmax), al + dt * U[i, k, 1], th + dt * U[i, k, 2]
        a, b = max(a + dt * U[i, k, 3], amin), max(b + dt * U[i, k, 4], amin)
        traj[i, k, 2], traj[i, k, 3], traj[i, k, 4], traj[i, k, 5], traj[i, k, 6] = v, al, th, a, b
    u = U[i, hc - 1]
    for k in range(hc, HP):  # the held tail
        j = (k - hc + 1) * dt
        traj[i, k, 2], traj[i, k, 3], traj[i, k, 4] = clip(v + j * u[0], vmin, vmax), al + j * u[1], th + j * u[2]
        traj[i, k, 5], traj[i, k, 6] = max(a + j * u[3], amin), max(b + j * u[4], amin)
    if same_a and same_b:
        t1, t2 = bterms[1], bterms[2]
    else:
        jv, jab = 0.0, 0.0
        for k in range(HP):
            a, b = traj[i, k, 5], traj[i, k, 6]
            jv += abs(math.pi * a * b - area0)
            jab += abs(a - a0) / a0 + abs(b - b0) / b0
        t1, t2 = wv * jv, wab * jab
    if _beaten(t1 + t2, thr, strict):  # (0 + t1) + t2 <= (t0 + t1) + t2
        return math.inf
    if same_xy:
        for k in range(HP):
            traj[i, k, 0], traj[i, k, 1] = btraj[k, 0], btraj[k, 1]
        t0 = bterms[0]
        if _beaten((t0 + t1) + t2, thr, strict):
            return math.inf
    else:
        x, y, v, al, jt = s0[0], s0[1], s0[2], s0[3], 0.0
        al_c, c, sn = math.nan, 1.0, 0.0  # the heading whose cos, sin c, sn hold (_same_angle)
        for k in range(hc):
            if same_al:
                c, sn = ref[k, 0], ref[k, 1]
            elif not _same_angle(al, al_c):
                c, sn, al_c = math.cos(al), math.sin(al), al
            x, y = x + dt * v * c, y + dt * v * sn
            v, al = traj[i, k, 2], traj[i, k, 3]
            traj[i, k, 0], traj[i, k, 1] = x, y
            dx, dy = x - goal[k, 0], y - goal[k, 1]
            jt += math.sqrt(dx * dx + dy * dy)
            if _beaten((wt * jt + t1) + t2, thr, strict):
                return math.inf
        cx, cy = 0.0, 0.0
        for k in range(hc, HP):  # the held tail's closed form
            if same_al:
                c, sn = ref[k, 0], ref[k, 1]
            elif not _same_angle(al, al_c):  # a held u_alpha = 0 keeps the heading: one cos, sin
                c, sn, al_c = math.cos(al), math.sin(al), al
            cx += v * c
            cy += v * sn
            v, al = traj[i, k, 2], traj[i, k, 3]
            traj[i, k, 0], traj[i, k, 1] = x + dt * cx, y + dt * cy
            dx, dy = traj[i, k, 0] - goal[k, 0], traj[i, k, 1] - goal[k, 1]
            jt += math.sqrt(dx * dx + dy * dy)
            if _beaten((wt * jt + t1) + t2, thr, strict):
                return math.inf
        t0 = wt * jt
    s3 = (t0 + t1) + t2
    if same_a and same_b:
        t3 = bterms[3]
    else:
        jmin = 0.0
        a_c, b_c, fa, fb = math.nan, math.nan, 0.0, 0.0  # the semi-axes whose blend fa, fb hold
        for k in range(HP):
            a, b = traj[i, k, 5], traj[i, k, 6]
            if same_a:
                fa = ref[k, 2]
            elif a != a_c:  # equal floats, equal blend (x - l1 is the same for -0 and 0)
                fa, a_c = blend(a, l1, l2), a
            if same_b:
                fb = ref[k, 3]
            elif b != b_c:
                fb, b_c = blend(b, l1, l2), b
            jmin += fa + fb
            if _beaten(s3 + wmin * jmin, thr, strict):
                return math.inf
        t3 = wmin * jmin
    terms[i, 0], terms[i, 1], terms[i, 2], terms[i, 3] = t0, t1, t2, t3
    return s3 + t3


@numba.njit(cache=True)
def _same_angle(x, y):  # pragma: no cover - compiled
    """Whether ``x`` and ``y`` are the same float for cos and sin: equal and of the same sign
    (sin(-0.0) is -0.0), so that a cos, sin pair computed for one serves the other bit for bit."""
    return x == y and math.copysign(1.0, x) == math.copysign(1.0, y)


@numba.njit(cache=True)
def _beaten(lb, thr, strict):  # pragma: no cover - compiled
    """Whether a candidate with lower bound ``lb`` can no longer matter: for an argmin (``strict``
    False) a tie loses too (the first index of the minimum wins, the incumbent needs ``<``)."""
    return lb > thr if strict else lb >= thr and thr < math.inf


@numba.njit(cache=True)
def _jc_one(traj, i, obstacles, box, orient, uv, ev, p, s4, thr, strict):  # pragma: no cover - compiled
    """J_c's unweighted sum of candidate ``i`` (as _terms), or -1 once ``s4 + w_c J_c`` is beaten."""
    HP, L = traj.shape[1], obstacles.shape[0]
    wc = p[_P_WC]
    jc = 0.0
    th_prev, c, s = np.nan, 1.0, 0.0
    for k in range(HP):
        hw = (HP - (k + 1)) / HP
        if hw > 0 and L > 0:
            x, y, th, a, b = traj[i, k, 0], traj[i, k, 1], traj[i, k, 4], traj[i, k, 5], traj[i, k, 6]
            if th != th_prev:
                c, s, th_prev = math.cos(th), math.sin(th), th
            hx, hy = ellipse_half_extents(a, b, c, s)
            ov = 0.0
            for m in range(L):
                if x + hx > box[m, 0] and x - hx < box[m, 1] and y + hy > box[m, 2] and y - hy < box[m, 3]:
                    ov += _area(x, y, a, b, c, s, obstacles, m, orient, uv, ev)
            jc += hw * ov
            if ov > 0 and _beaten(s4 + wc * jc, thr, strict):
                return -1.0
    return jc


@numba.njit(cache=True)
def _batch(s0, S, HP, p, obstacles, box, orient, goal, traj, terms, J, uv, ev, mode, thr, n_elite,
           kept, bU, btraj, bterms, ref, has_ref):  # pragma: no cover - compiled
    """J ``(n,)`` of candidates ``S``: exact where it may matter to the caller's ``mode``, inf
    elsewhere.  ``_ARGMIN``: the batch's argmin and whether it beats ``thr`` (the incumbent's J,
    or inf) are those of the exact J.  ``_ELITE``: the ``n_elite`` smallest are exact and every
    inf is larger than them.  ``kept`` is scratch (n_elite,)."""
    n = S.shape[0]
    strict = mode == _ELITE
    nk = 0
    wc = p[_P_WC]
    for i in range(n):
        s4 = _bounded_cheap(s0, S, i, HP, p, goal, traj, terms, thr, strict, bU, btraj, bterms, ref, has_ref)
        jc = -1.0 if s4 == math.inf else _jc_one(traj, i, obstacles, box, orient, uv, ev, p, s4, thr, strict)
        if jc < 0:
            J[i] = math.inf
            continue
        terms[i, 4] = wc * jc
        J[i] = s4 + terms[i, 4]
        if mode == _ARGMIN:
            if J[i] < thr:
                thr = J[i]
        elif mode == _ELITE:  # thr: the n_elite-th smallest exact J so far
            q = min(nk, n_elite - 1)
            if nk < n_elite or J[i] < kept[q]:
                while q > 0 and J[i] < kept[q - 1]:
                    kept[q] = kept[q - 1]
                    q -= 1
                kept[q] = J[i]
                nk = min(nk + 1, n_elite)
                if nk == n_elite:
                    thr = kept[n_elite - 1]


@numba.njit(cache=True)
def _elite_order(J, n_elite):  # pragma: no cover - compiled
    """``np.argsort(J)[:n_elite]``, and whether it is the only order a sort can give (the
    ``n_elite + 1`` smallest strictly increasing), hence also the exact J's order."""
    order = np.argsort(J)
    for r in range(min(n_elite, J.shape[0] - 1)):
        if not J[order[r]] < J[order[r + 1]]:
            return order[:n_elite], False
    return order[:n_elite], n_elite < J.shape[0]


@numba.njit(cache=True)
def _evaluate(s0, S, HP, p, obstacles, box, orient, goal, traj, terms, J, uv, ev, mode, thr, n_elite, kept,
              prune, bU, btraj, bterms, ref, has_ref):  # pragma: no cover - compiled
    if prune and mode != _FULL:
        _batch(s0, S, HP, p, obstacles, box, orient, goal, traj, terms, J, uv, ev, mode, thr, n_elite, kept,
               bU, btraj, bterms, ref, has_ref)
    else:
        _costs(s0, S, HP, p, obstacles, goal, traj, terms, J)


@numba.njit(cache=True)
def solve_structure(s0, warm, prims, noise, st, active, u_max, HP, p, obstacles, goal,
                    prune=True):  # pragma: no cover
    """:meth:`formation_env.optim.SamplingOptimizer.solve` for one structure problem with
    :func:`evaluate_candidates` as the cost, in one compiled call.

    ``noise`` ``(n_iters, n_samples, HC, 5)`` are the optimizer's standard normal draws
    (the same stream), ``st`` = (n_elite, std0, std_decay, n_polish, polish_step,
    keep_best_in_samples).  Returns the best inputs, its cost, prediction and terms.
    ``prune``: skip the rest of candidates that cannot matter (branch and bound, the same
    result bit for bit); False evaluates every candidate in full (the reference)."""
    HC, m = warm.shape
    n_elite, std0, decay, n_polish, step = int(st[0]), st[1], st[2], int(st[3]), st[4]
    n_iters, n_samples = noise.shape[0], noise.shape[1]
    na = active.shape[0]
    n = na * HC
    bU, bJ = np.empty((HC, m)), np.empty(1)
    btraj, bterms = np.empty((HP, 7)), np.empty(5)
    # scratch of every batch, allocated once
    rows = max(2 + prims.shape[0], n_samples, 2 * n)
    traj, terms, J = np.empty((rows, HP, 7)), np.empty((rows, 5)), np.empty(rows)
    box, orient = _boxes(obstacles)
    V = obstacles.shape[1]
    uv, ev = np.empty((V, 2)), np.empty((2 * V, 3))
    kept = np.empty(max(n_elite, 1))
    ref = np.empty((HP, 4))  # the incumbent's per-step values (_reference)
    # 1. warm start, zero, primitives
    S = np.zeros((2 + prims.shape[0], HC, m))
    S[0] = warm
    S[2:] = prims
    nb = S.shape[0]
    _evaluate(s0, S, HP, p, obstacles, box, orient, goal, traj[:nb], terms[:nb], J[:nb], uv, ev, _ARGMIN,
              math.inf, n_elite, kept, prune,
              bU, btraj, bterms, ref, False)
    _keep(S, J[:nb], traj[:nb], terms[:nb], bU, bJ, btraj, bterms, True)
    if prune:
        _reference(s0, btraj, p, ref)
    # 2. cross-entropy
    mean, std = bU.copy(), np.zeros((HC, m))
    for q in active:
        std[:, q] = std0 * u_max[q]
    S = np.empty((n_samples, HC, m))
    Jc, trajc, termsc = J[:n_samples], traj[:n_samples], terms[:n_samples]
    ce_mode = _ELITE if 0 < n_elite < n_samples else _FULL
    for it in range(n_iters):
        for i in range(n_samples):
            for k in range(HC):
                for q in range(m):
                    S[i, k, q] = clip(mean[k, q] + noise[it, i, k, q] * std[k, q], -u_max[q], u_max[q])
        if st[5] > 0:
            S[0] = bU
        _evaluate(s0, S, HP, p, obstacles, box, orient, goal, trajc, termsc, Jc, uv, ev, ce_mode, math.inf,
                  n_elite, kept, prune, bU, btraj, bterms, ref, True)
        order, unique = _elite_order(Jc, n_elite)
        if prune and ce_mode != _FULL and not unique:  # a tie: only the exact J give the reference's order
            _costs(s0, S, HP, p, obstacles, goal, trajc, termsc, Jc)
            order = np.argsort(Jc)[:n_elite]
        if _keep(S, Jc, trajc, termsc, bU, bJ, btraj, bterms, False) and prune:
            _reference(s0, btraj, p, ref)
        for k in range(HC):
            for q in range(m):
                acc = 0.0
                for e in order:
                    acc += S[e, k, q]
                mu = acc / n_elite
                var = 0.0
                for e in order:
                    var += (S[e, k, q] - mu) * (S[e, k, q] - mu)
                mean[k, q] = 0.5 * (mu + bU[k, q])
                std[k, q] = (0.5 * math.sqrt(var / n_elite) + 0.5 * std[k, q]) * decay
    # 3. compass polish
    S = np.empty((2 * n, HC, m))
    Jp, trajp, termsp = J[:2 * n], traj[:2 * n], terms[:2 * n]
    for _ in range(n_polish):
        for i in range(n):
            k, q = i // na, active[i % na]
            S[i] = bU
            S[n + i] = bU
            d = step * u_max[q]
            S[i, k, q] = clip(bU[k, q] + d, -u_max[q], u_max[q])
            S[n + i, k, q] = clip(bU[k, q] + -d, -u_max[q], u_max[q])
        _evaluate(s0, S, HP, p, obstacles, box, orient, goal, trajp, termsp, Jp, uv, ev, _ARGMIN, bJ[0],
                  n_elite, kept, prune, bU, btraj, bterms, ref, True)
        if not _keep(S, Jp, trajp, termsp, bU, bJ, btraj, bterms, False):
            step *= 0.5
        elif prune:
            _reference(s0, btraj, p, ref)
    return bU, bJ[0], btraj, bterms


@numba.njit(cache=True)
def shift_warm_start(U_prev):  # pragma: no cover - compiled
    """:func:`formation_env.optim.shift_warm_start` for one plan ``(HC, m)``: a copy, one step on."""
    HC = U_prev.shape[0]
    out = np.empty_like(U_prev)
    for k in range(HC):
        src = min(k + 1, HC - 1)
        for q in range(U_prev.shape[1]):
            out[k, q] = U_prev[src, q]
    return out


@numba.njit(cache=True)
def step_state(s, u, p):  # pragma: no cover - compiled
    """:func:`formation_env.dynamics.structure_step` of one state ``(7,)`` for inputs ``(5,)`` with
    ``p``'s ``dt``, ``v_c_min``, ``v_c_max`` (this step's ceiling) and ``axis_min`` (the same
    operations: np.clip and np.maximum of finite values are these min and max)."""
    out = np.empty(7)
    out[0], out[1], out[2], out[3], out[4], out[5], out[6] = structure_step(
        s[0], s[1], s[2], s[3], s[4], s[5], s[6], u[0], u[1], u[2], u[3], u[4],
        p[_P_DT], p[_P_VMIN], p[_P_VMAX], p[_P_AMIN])
    return out


# numpy's PCG64 (``np.random.default_rng``) and its ziggurat standard normal, compiled inline on
# the generator's state as 4 uint64 (state high, low, increment high, low): the same numbers and the
# same state afterwards as ``Generator.standard_normal``, bit for bit (tests/test_structure_kernel.py),
# without numpy's per-call overhead or numba's per-call unboxing of a Generator (about 30 us).
# The tables are numpy's, as numba ships them for its own Generator support.
_ZIG_WI = np.asarray(_zig.wi_double, np.float64)
_ZIG_KI = np.asarray(_zig.ki_double, np.uint64)
_ZIG_FI = np.asarray(_zig.fi_double, np.float64)
_ZIG_R, _ZIG_INV_R = float(_zig.ziggurat_nor_r), float(_zig.ziggurat_nor_inv_r)
_PCG_MUL_HI, _PCG_MUL_LO = np.uint64(2549297995355413924), np.uint64(4865540595714422341)
_U32 = np.uint64(0xFFFFFFFF)


@numba.njit(cache=True)
def _mulhi64(a, b):  # pragma: no cover - compiled
    """The high 64 bits of the 128-bit product of uint64 ``a`` and ``b``."""
    s32 = np.uint64(32)
    a0, a1, b0, b1 = a & _U32, a >> s32, b & _U32, b >> s32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> s32) + (p01 & _U32) + (p10 & _U32)
    return p11 + (p01 >> s32) + (p10 >> s32) + (mid >> s32)


@numba.njit(cache=True)
def _pcg64_next(st):  # pragma: no cover - compiled
    """numpy's pcg64_next64: one LCG step of the 128-bit state, then the XSL-RR output."""
    hi, lo = st[0], st[1]
    nlo = lo * _PCG_MUL_LO
    nhi = _mulhi64(lo, _PCG_MUL_LO) + lo * _PCG_MUL_HI + hi * _PCG_MUL_LO
    lo = nlo + st[3]
    hi = nhi + st[2] + (np.uint64(1) if lo < nlo else np.uint64(0))
    st[0], st[1] = hi, lo
    x, rot = hi ^ lo, hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@numba.njit(cache=True)
def _pcg64_double(st):  # pragma: no cover - compiled
    return float(_pcg64_next(st) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True)
def _standard_normal(st):  # pragma: no cover - compiled
    """numpy's random_standard_normal (ziggurat) on the PCG64 state ``st``."""
    while True:
        r = _pcg64_next(st)
        idx = np.intp(r & np.uint64(0xFF))
        r = r >> np.uint64(8)
        rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
        x = float(rabs) * _ZIG_WI[idx]
        if r & np.uint64(1):
            x = -x
        if rabs < _ZIG_KI[idx]:
            return x
        if idx == 0:
            while True:
                xx = -_ZIG_INV_R * math.log1p(-_pcg64_double(st))
                yy = -math.log1p(-_pcg64_double(st))
                if yy + yy > xx * xx:
                    if (rabs >> np.uint64(8)) & np.uint64(1):
                        return -(_ZIG_R + xx)
                    return _ZIG_R + xx
        elif (_ZIG_FI[idx - 1] - _ZIG_FI[idx]) * _pcg64_double(st) + _ZIG_FI[idx] < math.exp(-0.5 * x * x):
            return x


@numba.njit(cache=True)
def standard_normal(st, n_iters, n_samples, HC, m):  # pragma: no cover - compiled
    """``Generator.standard_normal((n_iters, n_samples, HC, m))`` of a PCG64 generator whose state
    is ``st`` (:func:`pcg64_state`; advanced in place), filled in C order as numpy fills it."""
    out = np.empty((n_iters, n_samples, HC, m))
    flat = out.reshape(-1)
    for i in range(flat.shape[0]):
        flat[i] = _standard_normal(st)
    return out


_M64 = (1 << 64) - 1


def pcg64_state(rng: np.random.Generator) -> NDArray[np.uint64]:
    """The state of ``rng`` (a PCG64 Generator) as :func:`standard_normal` takes it."""
    d = rng.bit_generator.state
    if d["bit_generator"] != "PCG64":
        raise TypeError(f"the compiled noise follows numpy's PCG64, not {d['bit_generator']}")
    s, inc = d["state"]["state"], d["state"]["inc"]
    return np.array([s >> 64, s & _M64, inc >> 64, inc & _M64], dtype=np.uint64)


def set_pcg64_state(rng: np.random.Generator, st: NDArray[np.uint64]) -> None:
    """Write the state ``st`` of :func:`standard_normal` back into ``rng`` (its 32-bit buffer kept)."""
    d = rng.bit_generator.state
    d["state"] = {"state": (int(st[0]) << 64) | int(st[1]), "inc": (int(st[2]) << 64) | int(st[3])}
    rng.bit_generator.state = d


@numba.njit(cache=True)
def solve_and_step(s0, U_prev, prims, rng, n_iters, n_samples, st, active, u_max, HP, p, obstacles,
                   goal):  # pragma: no cover - compiled
    """One closed-loop step in one call: the optimizer's noise from the PCG64 state ``rng``
    (:func:`standard_normal`, advanced in place),
    :func:`solve_structure` from the shifted warm start of ``U_prev``, then the state after the
    plan's first input (:func:`step_state`).  Returns ``(U, J, prediction, terms, s_next)``."""
    noise = standard_normal(rng, n_iters, n_samples, U_prev.shape[0], U_prev.shape[1])
    U, J, pred, T = solve_structure(s0, shift_warm_start(U_prev), prims, noise, st, active, u_max, HP, p,
                                    obstacles, goal)
    return U, J, pred, T, step_state(s0, U[0], p)
