"""The upper layer: MPC of the elliptical virtual structure (eq. 5, 6).

Decision variables: HC_ell input vectors ``(u_v, u_alpha, u_theta, u_a, u_b)``,
the last held to HP_ell (move blocking).  Inputs whose bound is 0 (``u_theta``
in the paper's scenario) are not searched.

Optimizer: the warm-started, batched sampling search of :mod:`formation_env.optim`.  J_z is piecewise smooth
(|.| in J_v and J_ab) and J_c has kinks where the predicted ellipse starts or
stops touching an obstacle, and is flat (zero gradient) while no overlap is
predicted, so a gradient method gets no signal to start deforming.  A sampling
method needs none: each solve evaluates, in one vectorized batch,
  1. the previous plan shifted by one step (the warm start) and zero input,
  2. "primitives": every constant input with each active input at -max, 0 or
     +max, which cover the corners of the box where bang-bang deformation lives,
  3. a few cross-entropy iterations (Gaussian around the best so far, elites
     refit), shrinking towards a local refinement,
and keeps the best candidate ever seen.  The solution is therefore never worse
than the warm start or zero input.  The optimality gap against a high-effort
solve is measured in ``scripts/benchmark.py``.

The layer knows only the target and the obstacles (paper, end of IV.D), so its
closed loop depends only on the scenario: :func:`plan_structure` runs it once
and caches the result.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import FormationConfig
from .costs import STRUCTURE_TERMS, structure_cost_terms, total
from .dynamics import XC, YC, structure_rollout_blocked, structure_step
from .optim import SamplingOptimizer, SamplingSettings, constant_primitives, shift_warm_start
from .scenarios import Scenario

FloatArray = NDArray[np.float64]


#: Optimizer settings of the structure layer (the defaults of :class:`SamplingSettings`).
StructureMPCSettings = SamplingSettings


@dataclass
class StructureSolution:
    """Output of one solve."""

    u: FloatArray  #: applied input (5,)
    U: FloatArray  #: optimal blocked inputs (HC_ell, 5)
    prediction: FloatArray  #: predicted states (HP_ell, 7) at t+1..t+HP_ell
    cost: float
    terms: dict[str, float] = field(default_factory=dict)


class StructureMPC:
    """Set up once per scenario, then :meth:`solve` each step (warm-started)."""

    def __init__(
        self,
        cfg: FormationConfig,
        obstacles: FloatArray,
        target: ArrayLike,
        settings: SamplingSettings = SamplingSettings(),
    ) -> None:
        self.cfg, self.obstacles, self.settings = cfg, np.asarray(obstacles, float), settings
        self.target = np.asarray(target, float)
        self.u_max = np.asarray(cfg.structure_u_max, float)
        self.active = np.flatnonzero(self.u_max > 0)
        self.optimizer = SamplingOptimizer(self.u_max, cfg.HC_ell, settings,
                                           constant_primitives(self.u_max, cfg.HC_ell))
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.settings.seed)
        self.U_prev = np.zeros((self.cfg.HC_ell, 5))

    # --- cost -------------------------------------------------------------
    def evaluate(self, s0: FloatArray, U: FloatArray) -> tuple[FloatArray, dict[str, FloatArray], FloatArray]:
        """J_z ``(S,)``, its terms and the predictions ``(S, HP, 7)`` for inputs ``(S, HC, 5)``."""
        traj = structure_rollout_blocked(s0, U, self.cfg.HP_ell, self.cfg)
        terms = structure_cost_terms(traj, self.obstacles, self.target, self.cfg)
        return total(terms), terms, traj

    # --- solve ----------------------------------------------------------------
    def solve(self, s0: ArrayLike) -> StructureSolution:
        s0 = np.asarray(s0, float)

        def cost(U: FloatArray) -> tuple[FloatArray, dict[str, FloatArray]]:
            J, terms, traj = self.evaluate(s0, U[0])
            return J[None], {"prediction": traj[None], **{k: v[None] for k, v in terms.items()}}

        res = self.optimizer.solve(cost, shift_warm_start(self.U_prev)[None], self.rng)
        U, aux = res.U[0], {k: v[0] for k, v in res.aux.items()}
        self.U_prev = U
        terms = {k: float(aux[k]) for k in STRUCTURE_TERMS}
        return StructureSolution(u=U[0].copy(), U=U, prediction=aux["prediction"], cost=float(res.J[0]), terms=terms)


# --------------------------------------------------------------------------
# Closed loop, planned once per scenario
# --------------------------------------------------------------------------

@dataclass
class StructurePlan:
    """The structure's closed-loop trajectory for a scenario.

    ``states[t]`` is the state at step t (``T + 1`` rows); ``inputs[t]`` the
    input applied at t; ``predictions[t]`` the MPC's prediction made at t
    (``(HP_ell, 7)``, states t+1..t+HP_ell); ``reached_step`` the first step at which
    the centre is within the goal radius (None if never).
    """

    states: FloatArray
    inputs: FloatArray
    predictions: FloatArray
    costs: FloatArray
    reached_step: int | None
    solve_ms: FloatArray

    @property
    def T(self) -> int:
        return len(self.inputs)

    def predicted(self, t: int, horizon: int) -> FloatArray:
        """Structure states t+1..t+horizon predicted at step t, ``(horizon, 7)``."""
        t = min(t, self.T - 1)
        p = self.predictions[t]
        if horizon <= len(p):
            return p[:horizon]
        return np.concatenate([p, np.repeat(p[-1:], horizon - len(p), 0)], 0)


_CACHE: OrderedDict[tuple, StructurePlan] = OrderedDict()
_CACHE_SIZE = 64


def plan_structure(
    scenario: Scenario,
    cfg: FormationConfig,
    settings: StructureMPCSettings = StructureMPCSettings(),
    use_cache: bool = True,
) -> StructurePlan:
    """Run the structure MPC in closed loop for a scenario (cached)."""
    import time

    key = (scenario.structure_key(), _structure_cfg_key(cfg), settings)
    if use_cache and key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    mpc = StructureMPC(cfg, scenario.packed_obstacles, scenario.target, settings)
    s = scenario.structure_state0(cfg)
    T = scenario.max_cycles
    states, inputs, preds, costs, ms = [s], [], [], [], []
    reached = None  # checked after each step: a start inside goal_radius still flies one step
    for t in range(T):
        t0 = time.perf_counter()
        sol = mpc.solve(s)
        ms.append(1e3 * (time.perf_counter() - t0))
        s = structure_step(s, sol.u, cfg)
        states.append(s)
        inputs.append(sol.u)
        preds.append(sol.prediction)
        costs.append(sol.cost)
        if _within(s, scenario):
            reached = t + 1
            break
    plan = StructurePlan(np.array(states), np.array(inputs), np.array(preds), np.array(costs), reached, np.array(ms))
    if use_cache:
        _CACHE[key] = plan
        if len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return plan


def _within(s: FloatArray, scenario: Scenario) -> bool:
    return bool(np.hypot(s[XC] - scenario.target[0], s[YC] - scenario.target[1]) <= scenario.goal_radius)


def _structure_cfg_key(cfg: FormationConfig) -> tuple:
    keys = ("dt", "HP_ell", "HC_ell", "a0", "b0", "l1", "l2", "v_c_min", "v_c_max", "axis_min")
    return tuple(getattr(cfg, k) for k in keys) + cfg.structure_u_max + tuple(vars(cfg.structure_weights).values())


def clear_plan_cache() -> None:
    _CACHE.clear()
