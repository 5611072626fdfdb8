"""The UAV layer's MPC baselines: the paper's eq. (14 to 24), and a collision-free
distributed variant (docs/model.md §Distributed UAV MPC).

Each agent minimizes its own J_d over its HC_uav inputs ``(u1, u2)`` (held to
HP_uav), acting from its own observation (its speed, the structure's current
and predicted states, its nearest neighbours and obstacles) plus, in the
distributed mode, the others' messages.  All agents' problems are solved as one
batch with :class:`formation_env.optim.SamplingOptimizer`, each warm-started
from its previous solution.  The cost terms come from
:mod:`formation_env.costs`, the functions the env's reward uses.

Two modes (:class:`MPCPolicy`):

- ``"eq19"``: the paper as printed.  J_col charges the agent's predicted
  positions against the others' *current* positions (eq. 19).  Registered as
  ``mpc_eq19``.
- ``"dmpc"`` (default, registered as ``mpc``): distributed MPC.  Each agent
  publishes its planned positions; the others use them one step late, shifted by
  one step.  J_col is charged over predicted pairs (own position at t+k against
  the other's communicated position at t+k), only for the neighbours whose plans
  come within ``d1 + d2 + neighbour_margin`` of the agent's own previous plan
  (at most ``max_neighbours``, so the cost is about linear in N).  Three hard
  constraints, as penalties of ``w_hard`` per violating step (earlier steps
  weigh more): predicted separation ``>= d1 + separation_margin`` against those
  plans; predicted positions at least ``obstacle_margin`` inside the half-planes
  that separate the agent from each observed obstacle; and consistency, the
  agent's first ``consistency_steps`` positions within ``consistency`` of the plan
  the others received.  Agents whose best plan still violates one get a second,
  wider search (``rescue``); with the opt-in ``refine``, agents near others
  (``J_col > 0``) a local one.  An agent outside the ellipse next to an obstacle
  ("blocked") pays J_n2 only at predicted steps inside, so it may turn back along a
  block face.  J_n1 is charged against the structure's predicted speed, not v0
  (``track_structure_speed``), so no agent is drawn ahead of (or behind) a structure
  slower (faster) than v0.
  All dmpc terms and the rollout run in one numba kernel (:func:`dmpc_terms`).

Messages need no world frame: every agent sees the structure's centre and first
axis in its own frame, and the structure's prediction for t+1 made at t (block
1) is the structure realized at t+1 (the structure replays its plan).  So a
plan made at t is published in the frame of block 1 and read at t+1 in the
frame of block 0.  :class:`MPCPolicy` solves every agent in one batch and plays
the role of the communication channel between them (:class:`PlanChannel`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from formation_env.comm import PlanMessages, comm_enabled, extrapolated_others
from formation_env.config import FormationConfig
from formation_env.costs import (
    J_col,
    J_constraint,
    J_n1,
    J_n2,
    halfplane_clearance,
    horizon_weights,
    predicted_pair_distances,
    total,
    uav_cost_terms,
    uav_geometry,
)
from formation_env.dynamics import ALPHA, ALPHA_C, SA, SB, THETA, VC, XC, YC, V, uav_rollout_blocked
from formation_env.observation import decode_observation
from formation_env.optim import SamplingOptimizer, SamplingSettings, constant_primitives, shift_warm_start
from formation_env.primitives import (
    blend,
    constraint_penalty,
    g,
    j_n1_step,
    j_n2_step,
    j_u_step,
    mahalanobis,
    uav_move,
    uav_step,
)

FloatArray = NDArray[np.float64]
MODES = ("dmpc", "eq19")
#: The dmpc's hard constraints (penalties), as named in the terms dicts.
HARD_TERMS = ("J_sep", "J_obs", "J_cons")
#: Constant-input levels of the optimizer's primitives (fractions of (u1_max, dalpha_max)).
PRIMITIVE_LEVELS = ((-1.0, 0.0, 1.0), (-1.0, -0.4, 0.0, 0.4, 1.0))


@dataclass(frozen=True)
class UAVMPCSettings:
    """Optimizer and distributed-MPC settings (ours, not the paper's)."""

    #: The main search (dmpc default: 8 compass iterations from 0.4 of the bounds; median gap to a high-effort
    #: solve 0.3 / 0.7 / 1.3 % at N = 8 / 16 / 24, scripts/benchmark.py --only uav).
    optim: SamplingSettings = field(default_factory=lambda: SamplingSettings(
        n_samples=24, n_iters=2, n_elite=6, std0=0.4, std_decay=0.6, n_polish=8, polish_step=0.4,
        keep_best_in_samples=False))
    #: A second, wider search for the agents whose best plan still violates a hard constraint (dmpc).
    rescue: SamplingSettings = field(default_factory=lambda: SamplingSettings(
        n_samples=64, n_iters=3, n_elite=8, std0=0.7, std_decay=0.6, n_polish=2, polish_step=0.2))
    #: A second search around the best plan for the agents near others (J_col above ``refine_col``),
    #: whose landscape is rugged (dmpc; None: off, the default; :data:`REFINE_SETTINGS` to opt in).
    refine: SamplingSettings | None = None
    refine_col: float = 0.0  #: agents whose best plan has J_col above this (near others) are refined (dmpc)
    refine_again_col: float = 10.0  #: ... and refined once more while J_col stays above this (crowded; dmpc)
    #: [m] an agent outside the ellipse with an observed obstacle closer than this is "blocked": its
    #: J_n2 counts only at predicted steps inside the ellipse, so turning back costs no alignment (dmpc).
    blocked_distance: float = 20.0
    #: J_n1 charges (v - v_c)^2, v_c the structure's predicted speed, instead of (v - v0)^2 (dmpc): with v0
    #: the UAVs piled up at the front of a slow, long ellipse (J_t's slope there, w_t / b, is below J_n1's)
    #: and those squeezed out stayed out (docs/model.md §Distributed UAV MPC).
    track_structure_speed: bool = True
    neighbour_margin: float = 20.0  #: [m] added to d1 + d2 for the J_col cutoff (dmpc)
    max_neighbours: int = 10  #: at most this many nearest communicated plans per agent (dmpc)
    separation_margin: float = 3.0  #: [m] hard constraint d >= d1 + margin against the plans (dmpc)
    obstacle_margin: float = 2.0  #: [m] hard constraint: clearance to each obstacle half-plane (dmpc)
    consistency: float = 2.5  #: [m] hard constraint: own positions within this of the own last plan (dmpc)
    consistency_steps: int = 2  #: ... over the first this many predicted steps
    w_hard: float = 1e4  #: penalty per violating predicted step of a hard constraint (x 0.01 at the last step)
    #: [m per step] extra separation against a plan per step of its message's age (with communication
    #: limits, docs/model.md §Communication): the sender has replanned age + 1 times since it made the
    #: plan, each time within ``consistency`` of the last (2.5 m gave violations at N = 16 with delay 1).
    age_margin: float = 5.0
    #: A plan's age margin is a soft tier above the separation constraint: a step closer than
    #: ``d1 + separation_margin + margin`` costs this fraction of ``w_hard`` (a few times J_col's scale at 0.1),
    #: one closer than ``d1 + separation_margin`` the full ``w_hard`` as well (docs/model.md §Communication:
    #: with one weight for both, the crowded, infeasible searches of the gathering phase traded a predicted
    #: collision for a few margin violations).  Without the right of way below 0.1 and 1.0 gave 8 and 7
    #: violations on paper_passage, 16 UAVs, delay 2, seed 1, 0.02 none; with it 0.02 gave 3 on 6 episodes
    #: at 16 UAVs, delay 2 (age_margin_lead 0), 0.1 none.
    age_margin_weight: float = 0.1
    #: The age margin as a right of way (ours): of a pair, only the receiver with the higher index keeps the
    #: full age margin against the other's stale plan, the lower index ``age_margin_lead`` of it.  With both
    #: giving way alike, each dodged the other's plan of 3 replans before (delay 2) and pairs kept closing
    #: (16 UAVs, delay 2, 6 episodes: 16 violations; with the right of way 0; docs/model.md §Communication).
    age_margin_priority: bool = True
    #: ... the fraction of the age margin the lower index keeps (0: only the separation; 0 gave 1 violation,
    #: min 5.6 m, at delay 1, three_gates, 16 UAVs, seed 0, where 0.5 gave none).
    age_margin_lead: float = 0.5

    def __post_init__(self) -> None:
        bad = [k for k in ("neighbour_margin", "separation_margin", "obstacle_margin", "consistency",
                           "consistency_steps", "w_hard", "blocked_distance", "refine_col",
                           "refine_again_col", "age_margin", "age_margin_weight", "age_margin_lead")
               if not getattr(self, k) >= 0]
        if self.max_neighbours < 1:
            bad.append("max_neighbours")
        if bad:
            raise ValueError(f"invalid UAVMPCSettings value(s) for: {', '.join(bad)}")


#: The opt-in refinement of the agents near others (docs/model.md §Distributed UAV MPC): off by default,
#: since it cost 2.3x the policy time at N = 8 (3.2 vs 1.4 ms, same run) where the longer compass
#: search of the main search reaches the gap target for less.
REFINE_SETTINGS = SamplingSettings(n_samples=32, n_iters=2, n_elite=6, std0=0.35, std_decay=0.6, n_polish=3,
                                   polish_step=0.1, primitives=False, keep_best_in_samples=False)


#: The eq19 mode's defaults: the pre-dmpc search (one compass iteration), unchanged.
EQ19_SETTINGS = UAVMPCSettings(optim=SamplingSettings(
    n_samples=24, n_iters=2, n_elite=6, std0=0.4, std_decay=0.6, n_polish=1, polish_step=0.2,
    keep_best_in_samples=False))


@dataclass
class UAVProblem:
    """B UAV problems, each in its agent's own frame (origin at the agent, x along its heading).

    ``others`` holds the others' current positions ``(B, M, 2)`` (eq. 19) or,
    with ``predicted=True``, their predicted positions at t+1..t+HP ``(B, HP, M, 2)``;
    absent entries are ``inf``.  ``obstacle_points`` ``(B, S, 2)``: closest points
    of the observed obstacles (``inf`` when absent), or ``None`` for no obstacle term.
    """

    x0: FloatArray  #: (B, 4) own state
    structure: FloatArray  #: (B, HP, 7) structure at t+1..t+HP
    others: FloatArray
    predicted: bool = False
    obstacle_points: FloatArray | None = None
    own_plan: FloatArray | None = None  #: (B, HP, 2) own last plan at t+1..t+HP, or None
    blocked: NDArray | None = None  #: (B,) bool: outside the ellipse next to an obstacle, or None
    others_margin: FloatArray | None = None  #: (B, M) [m] extra separation per other (message age), or None

    def take(self, idx: NDArray) -> UAVProblem:
        """The sub-batch of problems ``idx``."""
        def sub(a: FloatArray | None) -> FloatArray | None:
            return None if a is None else a[idx]
        return UAVProblem(self.x0[idx], self.structure[idx], self.others[idx], self.predicted,
                          sub(self.obstacle_points), sub(self.own_plan), sub(self.blocked), sub(self.others_margin))


#: The kernels' parameter vectors, declared by name with their values (for a config, the settings and a
#: problem); the kernels read them at the offsets ``_R_*`` (``prm``) and ``_Q_*`` (``q``) generated below.
PAIR_PARAMS: dict[str, Callable[[FormationConfig, UAVMPCSettings, Any], float]] = {
    "d1": lambda c, st, p: c.d1,  # [m]
    "d2": lambda c, st, p: c.d2,  # [m]
    "w_col": lambda c, st, p: c.uav_weights.w_col,
    "d_safe": lambda c, st, p: c.d1 + st.separation_margin,  # [m]
    "obstacle_margin": lambda c, st, p: st.obstacle_margin,  # [m]
    "w_hard": lambda c, st, p: st.w_hard,
    "age_margin_weight": lambda c, st, p: st.age_margin_weight,
}
DMPC_PARAMS: dict[str, Callable[[FormationConfig, UAVMPCSettings, Any], float]] = {
    "dt": lambda c, st, p: c.dt,  # [s]
    "v_min": lambda c, st, p: c.v_min,  # [m/s]
    "v_max": lambda c, st, p: c.v_max,  # [m/s]
    "w_t": lambda c, st, p: c.uav_weights.w_t,
    "w_n1": lambda c, st, p: c.uav_weights.w_n1,
    "w_n2/HP": lambda c, st, p: c.uav_weights.w_n2 / c.HP_uav,
    "l3": lambda c, st, p: c.l3,
    "l4": lambda c, st, p: c.l4,
    "has_plan": lambda c, st, p: float(p is not None and p.own_plan is not None),
    "consistency": lambda c, st, p: st.consistency,  # [m]
    "consistency_steps": lambda c, st, p: st.consistency_steps,
}
#: The fused kernel's terms, in its output order.
DMPC_TERMS = ("J_t", "J_col", "J_n1", "J_n2", "J_u", "J_sep", "J_obs", "J_cons")
_R = {k: i for i, k in enumerate(PAIR_PARAMS)}
_R_D1, _R_D2, _R_WCOL, _R_DSAFE = _R["d1"], _R["d2"], _R["w_col"], _R["d_safe"]
_R_MARGIN, _R_WHARD, _R_WAGE = _R["obstacle_margin"], _R["w_hard"], _R["age_margin_weight"]
_Q = {k: i for i, k in enumerate(DMPC_PARAMS)}
_Q_DT, _Q_VMIN, _Q_VMAX, _Q_WT, _Q_WN1 = _Q["dt"], _Q["v_min"], _Q["v_max"], _Q["w_t"], _Q["w_n1"]
_Q_WN2, _Q_L3, _Q_L4, _Q_HAS_PLAN = _Q["w_n2/HP"], _Q["l3"], _Q["l4"], _Q["has_plan"]
_Q_CONS, _Q_CONS_STEPS = _Q["consistency"], _Q["consistency_steps"]
_T = {k: i for i, k in enumerate(DMPC_TERMS)}
_T_JT, _T_JCOL, _T_JN1, _T_JN2, _T_JU = _T["J_t"], _T["J_col"], _T["J_n1"], _T["J_n2"], _T["J_u"]
_T_JSEP, _T_JOBS, _T_JCONS = _T["J_sep"], _T["J_obs"], _T["J_cons"]


def _params(table: dict[str, Callable[..., float]], cfg: FormationConfig, st: UAVMPCSettings | None,
            p: Any) -> FloatArray:
    """A parameter vector: ``table``'s values in its order."""
    return np.array([f(cfg, st, p) for f in table.values()], dtype=np.float64)


@numba.njit(cache=True)
def _pair_obstacle_kernel(px: FloatArray, py: FloatArray, ox: FloatArray, oy: FloatArray, om: FloatArray,
                          nx: FloatArray, ny: FloatArray, r: FloatArray, tw: FloatArray, prm: FloatArray,
                          out: FloatArray) -> None:  # pragma: no cover
    """J_col, J_sep, J_obs ``out`` (3, B, S) for predicted positions ``px, py`` (B, S, H),
    the others' (B, H, M) with their extra separation margins ``om`` (B, M), the obstacle
    half-planes ``nx, ny, r`` (B, L) (normal, distance of the closest point), the constraints' time weights ``tw`` (H,);
    ``prm``: :data:`PAIR_PARAMS`.
    Equal to the numpy terms of :mod:`formation_env.costs` (only pairs within range are visited)."""
    for b in range(px.shape[0]):
        for s in range(px.shape[1]):
            col = 0.0
            sep = 0.0
            obs = 0.0
            for k in range(px.shape[2]):
                c1, c2, c3 = _pair_obstacle_step(px[b, s, k], py[b, s, k], ox[b, k], oy[b, k], om[b], nx[b], ny[b],
                                                 r[b], tw[k], prm)
                col += c1
                sep += c2
                obs += c3
            out[0, b, s] = prm[_R_WCOL] * col
            out[1, b, s] = prm[_R_WHARD] * sep
            out[2, b, s] = prm[_R_WHARD] * obs


@numba.njit(cache=True, inline="always")
def _pair_obstacle_step(x: float, y: float, ox: FloatArray, oy: FloatArray, om: FloatArray, nx: FloatArray,
                        ny: FloatArray, r: FloatArray, tw: float,
                        prm: FloatArray) -> tuple[float, float, float]:  # pragma: no cover
    """Unweighted sum f(d_ij), separation and half-plane penalties of one predicted position
    against the others' positions ``ox, oy`` (M,) (separation ``d >= d_safe``, and where ``om > 0``
    the softer tier ``d - om >= d_safe`` at ``w_age``: ``om`` grows with a message's age,
    docs/model.md §Communication) and the half-planes ``nx, ny, r`` (L,)."""
    d1, d2, d_safe, margin, w_age = prm[_R_D1], prm[_R_D2], prm[_R_DSAFE], prm[_R_MARGIN], prm[_R_WAGE]
    R = max(d1 + d2, d_safe)
    col = 0.0
    sep = 0.0
    obs = 0.0
    for m in range(ox.shape[0]):
        dx, dy = x - ox[m], y - oy[m]
        dd = dx * dx + dy * dy
        Rm = max(R, d_safe + om[m])
        if dd < Rm * Rm:
            d = math.sqrt(dd)
            col += blend(d, d1, d2)  # 0 beyond d1 + d2
            if om[m] > 0.0:  # the age margin, a softer tier above the separation itself
                sep += constraint_penalty(d, d_safe, tw) + w_age * constraint_penalty(d - om[m], d_safe, tw)
            else:
                sep += constraint_penalty(d, d_safe, tw)
    for m in range(nx.shape[0]):
        obs += constraint_penalty(x * nx[m] + y * ny[m] + r[m], margin, tw)
    return col, sep, obs


@numba.njit(cache=True)
def _dmpc_kernel(x0: FloatArray, U: FloatArray, st: FloatArray, ox: FloatArray, oy: FloatArray, om: FloatArray,
                 nx: FloatArray, ny: FloatArray, r: FloatArray, plan: FloatArray, blocked: NDArray, vref: FloatArray,
                 tw_t: FloatArray, tw_c: FloatArray, prm: FloatArray, q: FloatArray,
                 out: FloatArray) -> None:  # pragma: no cover
    """Every dmpc term ``out`` (8, B, S) = J_t, J_col, J_n1, J_n2, J_u, J_sep, J_obs, J_cons of
    candidates ``U`` (B, S, HC, 2) from ``x0`` (B, 4), in one pass: the rollout of
    :func:`_rollout_kernel` and the terms of :func:`pair_obstacle_terms`, ``uav_cost_terms``
    and :func:`consistency_term`.  ``st`` (B, H, 7) structure; ``plan`` (B, H, 2) own last
    plan (``has_plan = 0``: none); ``vref`` (B, H) J_n1's reference speed; ``prm``:
    :data:`PAIR_PARAMS`; ``q``: :data:`DMPC_PARAMS`."""
    dt, v_min, v_max, w_t, w_n1 = q[_Q_DT], q[_Q_VMIN], q[_Q_VMAX], q[_Q_WT], q[_Q_WN1]
    w_n2, l3, l4 = q[_Q_WN2], q[_Q_L3], q[_Q_L4]
    delta, kc = q[_Q_CONS], int(q[_Q_CONS_STEPS]) if q[_Q_HAS_PLAN] > 0 else 0
    hc, H = U.shape[2], st.shape[1]
    cth, sth = np.empty(H), np.empty(H)  # the structure's rotation, per step (shared by all candidates)
    cd, sd = np.empty(hc), np.empty(hc)  # each input's heading increment as a rotation
    for b in range(x0.shape[0]):
        for k in range(H):
            cth[k], sth[k] = math.cos(st[b, k, THETA]), math.sin(st[b, k, THETA])
        for s in range(U.shape[1]):
            for i in range(hc):
                cd[i], sd[i] = math.cos(dt * U[b, s, i, 1]), math.sin(dt * U[b, s, i, 1])
            x, y, v, a = x0[b, 0], x0[b, 1], x0[b, 2], x0[b, 3]
            ca, sa = math.cos(a), math.sin(a)  # heading kept as a rotation: 2 products, no trig per step
            jt = jn1 = jn2 = col = sep = obs = cons = 0.0
            for k in range(H):
                u = min(k, hc - 1)
                x, y, v = uav_move(x, y, v, ca, sa, U[b, s, u, 0], dt, v_min, v_max)
                a += dt * U[b, s, u, 1]  # unwrapped: only the wrapped error below enters a cost
                ca, sa = ca * cd[u] - sa * sd[u], sa * cd[u] + ca * sd[u]
                dm = mahalanobis(x, y, st[b, k, XC], st[b, k, YC], cth[k], sth[k], st[b, k, SA], st[b, k, SB])
                jt += tw_t[k] * g(dm)
                jn1 += j_n1_step(v, vref[b, k])
                if not (blocked[b] and dm > 1.0):
                    jn2 += j_n2_step(dm, a - st[b, k, ALPHA_C], l3, l4)
                c1, c2, c3 = _pair_obstacle_step(x, y, ox[b, k], oy[b, k], om[b], nx[b], ny[b], r[b], tw_c[k], prm)
                col += c1
                sep += c2
                obs += c3
                if k < kc:  # as consistency_term: clearance 2 delta - deviation >= delta
                    dev = math.hypot(x - plan[b, k, 0], y - plan[b, k, 1])
                    cons += constraint_penalty(2.0 * delta - dev, delta, tw_c[k])
            ju = 0.0
            for i in range(hc):
                ju += j_u_step(U[b, s, i, 0], U[b, s, i, 1])
            out[_T_JT, b, s] = w_t * jt
            out[_T_JCOL, b, s] = prm[_R_WCOL] * col
            out[_T_JN1, b, s] = w_n1 * jn1
            out[_T_JN2, b, s] = w_n2 * jn2
            out[_T_JU, b, s] = ju / hc
            out[_T_JSEP, b, s] = prm[_R_WHARD] * sep
            out[_T_JOBS, b, s] = prm[_R_WHARD] * obs
            out[_T_JCONS, b, s] = prm[_R_WHARD] * cons


@numba.njit(cache=True)
def _rollout_kernel(x0: FloatArray, U: FloatArray, H: int, prm: FloatArray,
                    out: FloatArray) -> None:  # pragma: no cover
    """Eq. (13) for blocked inputs ``U`` (B, S, HC, 2) from ``x0`` (B, 4) into ``out``
    (B, S, H, 4), the last input held; ``prm``: :data:`DMPC_PARAMS` (it reads dt, v_min, v_max).
    Equal (to rounding) to :func:`formation_env.dynamics.uav_rollout_blocked`."""
    dt, v_min, v_max = prm[_Q_DT], prm[_Q_VMIN], prm[_Q_VMAX]
    hc = U.shape[2]
    for b in range(x0.shape[0]):
        for s in range(U.shape[1]):
            x, y, v, a = x0[b, 0], x0[b, 1], x0[b, 2], x0[b, 3]
            for k in range(H):
                u = min(k, hc - 1)
                x, y, v, a = uav_step(x, y, v, a, U[b, s, u, 0], U[b, s, u, 1], dt, v_min, v_max)
                out[b, s, k, 0], out[b, s, k, 1], out[b, s, k, 2], out[b, s, k, 3] = x, y, v, a


_DEFAULT_SETTINGS = UAVMPCSettings()


def rollout(x0: FloatArray, U: FloatArray, H: int, cfg: FormationConfig) -> FloatArray:
    """Predicted states ``(B, S, H, 4)`` for own states ``x0`` (B, 4) and blocked inputs
    ``U`` (B, S, HC, 2): :func:`formation_env.dynamics.uav_rollout_blocked` compiled."""
    out = np.empty(U.shape[:2] + (H, 4))
    _rollout_kernel(np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(U, dtype=float), H,
                    _params(DMPC_PARAMS, cfg, _DEFAULT_SETTINGS, None), out)
    return out


def constraint_weights(H: int) -> FloatArray:
    """((H + 1 - k) / H)^2, k = 1..H: a violation soon outweighs several late ones,
    which later plans can still resolve."""
    return ((H + 1 - np.arange(1, H + 1)) / H) ** 2


def pair_obstacle_terms(traj: FloatArray, others: FloatArray, points: FloatArray | None, cfg: FormationConfig,
                        settings: UAVMPCSettings, use_kernel: bool = True,
                        margins: FloatArray | None = None) -> dict[str, FloatArray]:
    """The dmpc's J_col (predicted pairs), J_sep and J_obs ``(B, S)`` for predicted
    states ``traj`` (B, S, H, 4), the others' predicted positions (B, H, M, 2) and
    the obstacles' closest points (B, L, 2) or None.  ``use_kernel=False``: the
    numpy reference, the :mod:`formation_env.costs` functions themselves.  ``margins`` (B, M): extra
    separation per other (:attr:`UAVProblem.others_margin`)."""
    st = settings
    om = np.zeros((len(traj), others.shape[-2])) if margins is None else np.asarray(margins, float)
    d_safe = cfg.d1 + st.separation_margin
    if points is None:
        points = np.full((len(traj), 0, 2), np.inf)
    tw = constraint_weights(traj.shape[-2])
    if not use_kernel:
        d_ij = predicted_pair_distances(traj, others[:, None])
        clear = halfplane_clearance(traj, points[:, None])
        return {"J_col": J_col(d_ij, cfg.uav_weights.w_col, cfg.d1, cfg.d2),
                "J_sep": J_constraint(d_ij, d_safe, st.w_hard, tw)
                + J_constraint(np.where(om[:, None, None, :] > 0, d_ij - om[:, None, None, :], np.inf), d_safe,
                               st.age_margin_weight * st.w_hard, tw),
                "J_obs": J_constraint(clear, st.obstacle_margin, st.w_hard, tw)}
    out = np.empty((3,) + traj.shape[:2])
    _pair_obstacle_kernel(np.ascontiguousarray(traj[..., 0]), np.ascontiguousarray(traj[..., 1]),
                          np.ascontiguousarray(others[..., 0]), np.ascontiguousarray(others[..., 1]), om,
                          *_halfplanes(points), tw, _pair_params(cfg, st), out)
    return {"J_col": out[0], "J_sep": out[1], "J_obs": out[2]}


def _halfplanes(points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit normals ``nx, ny`` and offsets ``r`` (B, L) of the half-planes through the obstacles'
    closest points ``(B, L, 2)`` (as :func:`formation_env.costs.halfplane_clearance`)."""
    r = np.hypot(points[..., 0], points[..., 1])
    ok = np.isfinite(r) & (r > 0)
    n = np.where(ok[..., None], -points / np.where(ok, r, 1.0)[..., None], 0.0)
    return np.ascontiguousarray(n[..., 0]), np.ascontiguousarray(n[..., 1]), np.where(ok, r, np.inf)


def _pair_params(cfg: FormationConfig, st: UAVMPCSettings) -> FloatArray:
    return _params(PAIR_PARAMS, cfg, st, None)


def dmpc_kernel_args(p: UAVProblem, cfg: FormationConfig, settings: UAVMPCSettings) -> tuple:
    """The fused kernel's arguments other than the candidates: fixed per problem, so a
    solve prepares them once for all its cost evaluations."""
    B, H = len(p.x0), cfg.HP_uav
    points = np.full((B, 0, 2), np.inf) if p.obstacle_points is None else p.obstacle_points
    plan = np.zeros((B, H, 2)) if p.own_plan is None else np.ascontiguousarray(p.own_plan, dtype=float)
    blocked = np.zeros(B, bool) if p.blocked is None else np.asarray(p.blocked, bool)
    st = settings
    q = _params(DMPC_PARAMS, cfg, st, p)
    om = np.zeros((B, p.others.shape[-2])) if p.others_margin is None else np.asarray(p.others_margin, float)
    return (np.ascontiguousarray(p.x0, dtype=float), np.ascontiguousarray(p.structure, dtype=float),
            np.ascontiguousarray(p.others[..., 0]), np.ascontiguousarray(p.others[..., 1]), om, *_halfplanes(points),
            plan, blocked, np.ascontiguousarray(speed_reference(p.structure, cfg, st)), horizon_weights(H),
            constraint_weights(H), _pair_params(cfg, st), q)


def dmpc_terms(p: UAVProblem, U: FloatArray, cfg: FormationConfig, settings: UAVMPCSettings,
               args: tuple | None = None) -> dict[str, FloatArray]:
    """Every dmpc term ``(B, S)`` of candidates ``U`` (B, S, HC, 2) by the fused kernel
    (equal to :meth:`UAVMPC.terms` with ``use_kernel=False``); ``args``: this problem's
    :func:`dmpc_kernel_args`, if already prepared."""
    x0, *rest = dmpc_kernel_args(p, cfg, settings) if args is None else args
    out = np.empty((len(DMPC_TERMS), len(x0), U.shape[1]))
    _dmpc_kernel(x0, np.ascontiguousarray(U, dtype=float), *rest, out)
    n = len(DMPC_TERMS) if p.own_plan is not None else len(DMPC_TERMS) - 1
    return {k: out[i] for i, k in enumerate(DMPC_TERMS[:n])}


def speed_reference(structure: FloatArray, cfg: FormationConfig, settings: UAVMPCSettings) -> FloatArray:
    """J_n1's reference speed ``(B, H)`` at the predicted steps: the structure's predicted
    speed clipped to the UAV speed range (``track_structure_speed``), else ``v0`` (eq. 22)."""
    if not settings.track_structure_speed:
        return np.full(structure.shape[:2], cfg.v0)
    return np.clip(structure[..., VC], cfg.v_min, cfg.v_max)


def consistency_term(traj: FloatArray, own_plan: FloatArray, settings: UAVMPCSettings) -> FloatArray:
    """Hard constraint ``|p(t+k) - p_plan(t+k)| <= consistency`` for k <= consistency_steps
    ``(B, S)``: each agent stays near the plan the others received, so their margin
    ``separation_margin >= consistency`` covers its deviation (docs/model.md §Distributed UAV MPC)."""
    k, delta = settings.consistency_steps, settings.consistency
    dev = np.hypot(traj[..., :k, 0] - own_plan[:, None, :k, 0], traj[..., :k, 1] - own_plan[:, None, :k, 1])
    tw = constraint_weights(traj.shape[-2])[:k]
    return J_constraint(2.0 * delta - dev[..., None], delta, settings.w_hard, tw)  # clearance 2d - dev >= d


class UAVMPC:
    """Batched solver for B independent UAV problems (one per agent)."""

    def __init__(self, cfg: FormationConfig, settings: UAVMPCSettings | None = None) -> None:
        self.cfg, self.settings = cfg, settings or UAVMPCSettings()
        self.use_kernel = True  #: dmpc rollout and terms by the numba kernels (False: the numpy references)
        self.u_max = np.asarray(cfg.uav_u_max, float)
        prims = constant_primitives(self.u_max, cfg.HC_uav, PRIMITIVE_LEVELS)
        self.optimizer = SamplingOptimizer(self.u_max, cfg.HC_uav, self.settings.optim, prims)
        self.rescuer = SamplingOptimizer(self.u_max, cfg.HC_uav, self.settings.rescue, prims)
        refine = self.settings.refine
        self.refiner = None if refine is None else SamplingOptimizer(self.u_max, cfg.HC_uav, refine, prims)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(self.settings.optim.seed if seed is None else seed)
        self.U_prev: FloatArray | None = None

    def terms(self, p: UAVProblem, U: FloatArray, args: tuple | None = None) -> dict[str, FloatArray]:
        """Every cost term ``(B, S)`` of candidates ``U`` ``(B, S, HC, 2)`` (``args``: the problem's
        :func:`dmpc_kernel_args`, prepared once per solve)."""
        cfg, st = self.cfg, self.settings
        structure = p.structure[:, None]
        if not p.predicted:  # eq. 19, kept bit-equal to the pre-dmpc solver
            traj = uav_rollout_blocked(p.x0[:, None], U, cfg.HP_uav, cfg)
            return uav_cost_terms(traj, structure, p.others[:, None], U, cfg)
        if self.use_kernel:
            return dmpc_terms(p, U, cfg, st, args)
        traj = uav_rollout_blocked(p.x0[:, None], U, cfg.HP_uav, cfg)
        d_M = uav_geometry(traj, structure)
        terms = uav_cost_terms(traj, structure, p.others[:, None, 0, :0], U, cfg, d_M=d_M)
        terms["J_n1"] = J_n1(traj[..., V], cfg.uav_weights.w_n1, speed_reference(p.structure, cfg, st)[:, None])
        if p.blocked is not None and p.blocked.any():  # blocked: no alignment charged outside
            d_n2 = np.where(p.blocked[:, None, None] & (d_M > 1.0), np.inf, d_M)
            terms["J_n2"] = J_n2(d_n2, traj[..., ALPHA] - structure[..., ALPHA_C], cfg.uav_weights.w_n2,
                                 cfg.HP_uav, cfg.l3, cfg.l4)
        terms.update(pair_obstacle_terms(traj, p.others, p.obstacle_points, cfg, st, use_kernel=False,
                                         margins=p.others_margin))
        if p.own_plan is not None:
            terms["J_cons"] = consistency_term(traj, p.own_plan, st)
        return terms

    def cost(self, p: UAVProblem, U: FloatArray) -> FloatArray:
        """Total cost ``(B, S)`` of candidates ``U`` ``(B, S, HC, 2)``."""
        return total(self.terms(p, U))

    def solve(self, p: UAVProblem) -> FloatArray:
        """Optimal blocked inputs ``(B, HC, 2)``; apply ``[:, 0]``."""
        B = len(p.x0)
        if self.U_prev is None or len(self.U_prev) != B:
            self.U_prev = np.zeros((B, self.cfg.HC_uav, 2))
        args = self._kernel_args(p)
        res = self.optimizer.solve(lambda U: self._cost_aux(p, U, args), shift_warm_start(self.U_prev), self.rng)
        U = res.U.copy()
        if p.predicted:
            bad = np.flatnonzero(res.aux["hard"] > 0)
            if len(bad):  # infeasible so far: search again, wider, for those agents only
                U[bad], col = self._again(self.rescuer, p, U, bad)
                res.aux["col"][bad] = col
            col = res.aux["col"]
            for limit in (self.settings.refine_col, self.settings.refine_again_col):
                near = np.flatnonzero(col > limit)
                if self.refiner is None or not len(near):
                    break
                U[near], col_near = self._again(self.refiner, p, U, near)  # interacting agents: refine locally
                col = col.copy()
                col[near] = col_near
        self.U_prev = U
        return U

    def _again(self, opt: SamplingOptimizer, p: UAVProblem, U: FloatArray,
               idx: NDArray) -> tuple[FloatArray, FloatArray]:
        """Search again for problems ``idx`` from their best ``U[idx]``: (inputs, J_col)."""
        sub = p.take(idx)
        args = self._kernel_args(sub)
        res = opt.solve(lambda V: self._cost_aux(sub, V, args), U[idx], self.rng)
        return res.U, res.aux["col"]

    def _kernel_args(self, p: UAVProblem) -> tuple | None:
        return dmpc_kernel_args(p, self.cfg, self.settings) if p.predicted and self.use_kernel else None

    def _cost_aux(self, p: UAVProblem, U: FloatArray,
                  args: tuple | None = None) -> tuple[FloatArray, dict[str, FloatArray]]:
        terms = self.terms(p, U, args)
        hard = sum((terms[k] for k in HARD_TERMS if k in terms), np.zeros(U.shape[:2]))
        return total(terms), {"hard": hard, "col": terms["J_col"]}


def _rotate(v: FloatArray, angle: FloatArray) -> FloatArray:
    """Rotate vectors ``(..., 2)`` by ``angle`` (broadcast to ``(...)``)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def to_structure_frame(p: FloatArray, block: FloatArray) -> FloatArray:
    """Own-frame points ``(B, ..., 2)`` in the frame of a structure state ``(B, 7)``
    seen in the same own frame (origin at the centre, x along the first axis)."""
    extra = (1,) * (p.ndim - 2)
    c = block[:, [XC, YC]].reshape((len(block),) + extra + (2,))
    return _rotate(p - c, -block[:, THETA].reshape((len(block),) + extra))


def from_structure_frame(q: FloatArray, block: FloatArray) -> FloatArray:
    """Inverse of :func:`to_structure_frame`."""
    extra = (1,) * (q.ndim - 2)
    c = block[:, [XC, YC]].reshape((len(block),) + extra + (2,))
    return _rotate(q, block[:, THETA].reshape((len(block),) + extra)) + c


def select_neighbours(own: FloatArray, plans: FloatArray, radius: float, cap: int) -> tuple[NDArray, NDArray]:
    """For each agent, the indices ``(N, M)`` of the (at most ``cap``) others whose
    plans come nearest to its own, and whether each is within ``radius`` ``(N, M)``.

    own, plans: ``(N, H, 2)`` positions in a common frame (the agents' own plans
    and the communicated ones are the same array here).  M is the largest count
    within range (at least 1), so the batch carries no empty columns.
    """
    n = len(plans)
    d = np.hypot(own[:, None, :, 0] - plans[None, :, :, 0], own[:, None, :, 1] - plans[None, :, :, 1]).min(-1)
    d[np.arange(n), np.arange(n)] = np.inf
    m = int(min(max((d < radius).sum(1).max(initial=0), 1), cap, max(n - 1, 1)))
    idx = np.argsort(d, axis=1, kind="stable")[:, :m]
    return idx, np.take_along_axis(d, idx, 1) < radius


class PlanChannel:
    """The message channel of the distributed MPC: plans published at t, read at t+1.

    A plan is HP + 1 positions at t+1..t+HP+1 (the held last input extends it one
    step), expressed in the frame of the structure at t+1.  At t+1 it is shifted
    by one step (t+2..t+HP+1) and converted into each receiver's own frame.
    """

    def __init__(self) -> None:
        self.plans: FloatArray | None = None  #: (N, HP + 1, 2) in the structure frame of the next step

    def reset(self) -> None:
        self.plans = None

    def publish(self, traj_xy: FloatArray, next_block: FloatArray) -> None:
        """Own-frame predicted positions ``(N, HP + 1, 2)``; ``next_block`` ``(N, 7)`` block 1."""
        self.plans = to_structure_frame(traj_xy, next_block)

    def receive(self, block0: FloatArray, radius: float, cap: int) -> FloatArray | None:
        """Each agent's selected neighbours' plans ``(N, HP, M, 2)`` at t+1..t+HP in its
        own frame (``inf`` where out of range), or ``None`` before the first message."""
        if self.plans is None or len(self.plans) != len(block0):
            return None
        shifted = self.plans[:, 1:]  # (N, HP, 2): t+1..t+HP, the structure frame at t
        idx, near = select_neighbours(shifted, shifted, radius, cap)
        sel = from_structure_frame(shifted[idx], block0)  # (N, M, HP, 2)
        return np.where(near[:, :, None, None], sel, np.inf).transpose(0, 2, 1, 3)

    def own_plans(self, block0: FloatArray) -> FloatArray | None:
        """Each agent's own last plan ``(N, HP, 2)`` at t+1..t+HP in its own frame (what it remembers)."""
        if self.plans is None or len(self.plans) != len(block0):
            return None
        return from_structure_frame(self.plans[:, 1:], block0)


def constant_velocity_plans(others: FloatArray, others_vel: FloatArray, v: FloatArray, HP: int,
                            dt: float) -> FloatArray:
    """The observed neighbours ``(N, M, 2)`` flown straight on at their velocity
    ``others_vel + (v, 0)``: ``(N, HP, M, 2)`` at t+1..t+HP (used before any message)."""
    vel = others_vel + np.stack([v, np.zeros_like(v)], -1)[:, None]
    k = dt * np.arange(1, HP + 1)[None, :, None, None]
    return others[:, None] + k * np.where(np.isfinite(others), vel, 0.0)[:, None]


class MPCPolicy:
    """The UAV MPC as a :class:`formation_env.policy.Policy`, all agents in one batch.

    ``mode="dmpc"`` (default): distributed MPC over communicated plans, this
    object being the channel; ``mode="eq19"``: the paper's J_col against the
    others' current positions.  ``settings=None``: :class:`UAVMPCSettings` for
    dmpc, :data:`EQ19_SETTINGS` (the pre-dmpc search) for eq19.  Observations are decoded by
    :func:`formation_env.observation.decode_observation`.
    """

    def __init__(self, cfg: FormationConfig, num_uavs: int, settings: UAVMPCSettings | None = None,
                 mode: str = "dmpc", inbox: Callable[[], NDArray] | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown MPC mode {mode!r}; choose one of {MODES}")
        self.cfg, self.num_uavs, self.mode = cfg, num_uavs, mode
        self.mpc = UAVMPC(cfg, settings or (EQ19_SETTINGS if mode == "eq19" else UAVMPCSettings()))
        self.channel = PlanChannel()
        self._keys: list[str] = []
        # With communication limits the plans travel in the env's messages: ``inbox`` gives the ages of
        # the messages each UAV holds (formation_env.comm.inbox_reader); without it, the slots only.
        self.inbox, self.messages = inbox, None
        if comm_enabled(cfg) and mode == "dmpc" and inbox is not None:
            self.messages = PlanMessages(cfg, num_uavs)

    @property
    def settings(self) -> UAVMPCSettings:
        return self.mpc.settings

    def reset(self, seed: int | None = None) -> None:
        self.mpc.reset(seed)
        self.channel.reset()
        self._keys = []
        if self.messages is not None:
            self.messages.reset()

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        keys = list(observations)
        if keys != self._keys:  # a different set of agents: warm starts and messages no longer match
            self.mpc.U_prev, self._keys = None, keys
            self.channel.reset()
        U = self.act_batch(np.stack([observations[k] for k in keys]))
        return {k: U[i] for i, k in enumerate(keys)}

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``(N, 2)`` float32 for the observations ``(N, D)`` of one env's agents."""
        dec = decode_observation(obs, self.cfg, self.num_uavs)
        problem = self.problem(dec)
        U = self.mpc.solve(problem)
        if self.mode == "dmpc":
            traj = uav_rollout_blocked(dec["own"], U, self.cfg.HP_uav + 1, self.cfg)
            self.channel.publish(traj[..., :2], dec["structure"][:, 1])
            if self._reads_messages(len(obs)):
                self.messages.publish(dec, traj[..., :2])
        return U[:, 0].astype(np.float32)

    def problem(self, dec: dict[str, FloatArray]) -> UAVProblem:
        """This step's problems from decoded observations (and, in dmpc, the last messages)."""
        cfg, st = self.cfg, self.settings
        others = extrapolated_others(dec, cfg)  # the last messages flown on for their age (comm only)
        if "others_mask" in dec:
            others = np.where(dec["others_mask"][..., None], others, np.inf)
        structure = dec["structure"][:, 1:]
        if self.mode == "eq19":
            return UAVProblem(dec["own"], structure, others)
        margin = None
        own_plan = self.channel.own_plans(dec["structure"][:, 0])
        if self._reads_messages(len(dec["v"])) and self.messages.t > 0:  # plans as received, aged, extrapolated
            # (docs/model.md §Communication; at the first step no plan is sent yet: the slots' pre-flight states)
            plans, margin, senders = self.messages.receive_with_senders(
                dec, self.inbox(), own_plan, cfg.d1 + cfg.d2 + st.neighbour_margin, st.max_neighbours, st.age_margin)
            if st.age_margin_priority:  # the right of way: give way (keep the margin) to lower indices only
                margin = np.where(senders < np.arange(len(senders))[:, None], margin, st.age_margin_lead * margin)
        elif comm_enabled(cfg):  # no inbox: the heard states flown straight on, margins by age
            plans = constant_velocity_plans(others, dec["others_vel"], dec["v"], cfg.HP_uav, cfg.dt)
            margin = st.age_margin * dec["others_age"]
        else:
            plans = self.channel.receive(dec["structure"][:, 0], cfg.d1 + cfg.d2 + st.neighbour_margin,
                                         st.max_neighbours)
        if plans is None:
            plans = constant_velocity_plans(others, dec["others_vel"], dec["v"], cfg.HP_uav, cfg.dt)
        points = None
        if "obstacle_points" in dec:
            points = np.where(dec["obstacle_mask"][..., None], dec["obstacle_points"], np.inf)
        return UAVProblem(dec["own"], structure, plans, predicted=True, obstacle_points=points, own_plan=own_plan,
                          blocked=self.blocked(dec["own"], dec["structure"][:, 0], points), others_margin=margin)

    def _reads_messages(self, n: int) -> bool:
        """Whether the plans come from the env's messages: communication limited, an inbox, and the whole
        team acting in agent order (the inbox's rows; a subset, as in the one-learner view, uses the slots)."""
        return self.messages is not None and n == self.num_uavs

    def blocked(self, own: FloatArray, block0: FloatArray, points: FloatArray | None) -> NDArray | None:
        """Agents outside the ellipse now with an observed obstacle within ``blocked_distance`` ``(B,)``."""
        if points is None:
            return None
        near = np.hypot(points[..., 0], points[..., 1]).min(-1, initial=np.inf) < self.settings.blocked_distance
        return near & (uav_geometry(own[:, None], block0[:, None])[:, 0] > 1.0)
