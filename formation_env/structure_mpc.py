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

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import FormationConfig
from .costs import STRUCTURE_TERMS, structure_cost_terms, total
from .dynamics import ALPHA_C, THETA, VC, XC, YC, structure_rollout_blocked, structure_step
from .guidance import (
    END_WINDOW,
    NARROW_W_AB,
    SPEED_STEP,
    ReferencePath,
    end_shape,
    narrow_passage,
    reference_path,
    shape_reference,
    speed_ceiling,
)
from .optim import SamplingOptimizer, SamplingSettings, constant_primitives, shift_warm_start
from .plans import (  # noqa: F401  (the plan and its cache live in plans.py; re-exported for old imports)
    _CACHE,
    CACHE_BYTES,
    CACHE_ENV,
    CODE_VERSION,
    UAV_ONLY_FIELDS,
    StructurePlan,
    _disk_load,
    _disk_path,
    _disk_store,
    _plan_bytes,
    _structure_cfg_key,
    clear_plan_cache,
    plan_key,
)
from .scenario import Scenario
from .structure_kernel import (
    KERNEL_PARAM_INDEX,
    evaluate_candidates,
    kernel_available,
    kernel_params,
    pcg64_state,
    set_pcg64_state,
    solve_and_step,
    solve_structure,
    standard_normal,
)
from .structure_kernel import shift_warm_start as _shift_compiled

BACKENDS = ("auto", "numba", "numpy")


def _backend(name: str) -> str:
    """``"auto"``: the compiled kernel unless numba's JIT is disabled; ``"numpy"``: the reference."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    if name == "auto":
        return "numba" if kernel_available() else "numpy"
    return name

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
        path: FloatArray | None = None,
        backend: str = "auto",
        speed: FloatArray | None = None,
        shape: FloatArray | None = None,
        end: tuple[float, float, float] | None = None,
        narrow: NDArray[np.bool_] | None = None,
    ) -> None:
        self.cfg, self.obstacles, self.settings = cfg, np.asarray(obstacles, float), settings
        self.target = np.asarray(target, float)
        #: With a reference path, J_target aims at its look-ahead point (docs/model.md §Guidance).
        self.path = None if path is None else ReferencePath(path)
        #: Speed ceiling along the path, every SPEED_STEP m (guidance.speed_ceiling); None: v_c_max.
        self.speed = None if speed is None else np.asarray(speed, float)
        #: Reference first semi-axis along the path (guidance.shape_reference); None: a0.
        self.shape = None if shape is None else np.asarray(shape, float)
        #: (arc length from which, a, b): the reference shape near a target close to obstacles (guidance.end_shape).
        self.end = end
        #: Where along the path (every SPEED_STEP m) J_ab weighs NARROW_W_AB times more (guidance.narrow_passage).
        self.narrow = None if narrow is None else np.asarray(narrow, bool)
        self.backend = _backend(backend)
        self._params = kernel_params(cfg)
        self.u_max = np.asarray(cfg.structure_u_max, float)
        self.active = np.flatnonzero(self.u_max > 0)
        self.optimizer = SamplingOptimizer(self.u_max, cfg.HC_ell, settings,
                                           constant_primitives(self.u_max, cfg.HC_ell))
        st = settings  # the compiled solve's fixed arguments, built once
        self._prims = np.ascontiguousarray(self.optimizer.primitives if st.primitives
                                           else self.optimizer.primitives[:0])
        self._flags = np.array([st.n_elite, st.std0, st.std_decay, st.n_polish, st.polish_step,
                                st.keep_best_in_samples], float)
        self.reset()

    # The compiled backend draws the optimizer's noise from the generator's PCG64 state held as an
    # array (structure_kernel.standard_normal: numpy's numbers, bit for bit), which avoids about 10 us
    # per solve of crossing into numba with a Generator.  ``rng`` stays the one source: reading it
    # writes that state back first, and the next solve reads the state again from it.  Another
    # bit generator than PCG64 is drawn from by numpy, as before.
    @property
    def rng(self) -> np.random.Generator:
        if self._rng_state is not None:
            set_pcg64_state(self._rng, self._rng_state)
            self._rng_state = None
        return self._rng

    @rng.setter
    def rng(self, value: np.random.Generator) -> None:
        self._rng, self._rng_state = value, None
        self._pcg64 = _compiled_noise(value)

    def _state(self) -> NDArray[np.uint64]:
        if self._rng_state is None:
            self._rng_state = pcg64_state(self._rng)
        return self._rng_state

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.settings.seed)
        self.U_prev = np.zeros((self.cfg.HC_ell, 5))
        self.progress = 0.0  # arc length of the centre's projection on the path [m]
        self.goal = np.tile(self.target, (self.cfg.HP_ell, 1))
        self.step_cfg = self.cfg  # cfg with this step's speed ceiling
        self._set_step_params(self.cfg.v_c_max, self.cfg.a0, self.cfg.b0, self.cfg.structure_weights.w_ab)

    def _set_step_params(self, v_c_max: float, a0: float, b0: float, w_ab: float) -> None:
        """This step's speed ceiling [m/s], reference semi-axes [m] and J_ab weight in the kernel's parameters."""
        for name, value in (("v_c_max", v_c_max), ("a0", a0), ("b0", b0), ("w_ab", w_ab)):
            self._params[KERNEL_PARAM_INDEX[name]] = value

    def aim(self, s0: FloatArray) -> FloatArray:
        """The J_target points ``(HP, 2)`` for a centre at ``s0``: the target (eq. 7), or on the
        reference path ``lookahead`` m (scaled by the speed ceiling over ``v_c_max``) ahead of the
        centre's projection, then ``v_c * dt`` further per predicted step (docs/model.md §Guidance)."""
        if self.path is not None:
            ahead = self.cfg.lookahead
            if self.speed is not None:  # shorter where the ceiling is low: tighter tracking of S-bends
                ahead *= self.speed[min(int(self.progress / SPEED_STEP), len(self.speed) - 1)] / self.cfg.v_c_max
            self.goal, self.progress = self.path.carrots(s0[XC : YC + 1], self.progress, ahead,
                                                         s0[VC] * self.cfg.dt, self.cfg.HP_ell)
        return self.goal

    def reference_a(self) -> float:
        """J_ab's reference first semi-axis at the centre's progress (``a0`` without a shape)."""
        if self.shape is None:
            return self.cfg.a0
        return float(max(self.shape[min(int(self.progress / SPEED_STEP), len(self.shape) - 1)], self.cfg.axis_min))

    def ceiling(self, s0: FloatArray) -> float:
        """This step's speed ceiling: the path's at the centre's progress, but never below what
        ``u_v_max`` can reach in one step (so the ceiling never clips the speed down by more)."""
        cfg = self.cfg
        if self.speed is None:
            return cfg.v_c_max
        cap = self.speed[min(int(self.progress / SPEED_STEP), len(self.speed) - 1)]
        return float(min(cfg.v_c_max, max(cap, s0[VC] - cfg.u_v_max * cfg.dt, cfg.v_c_min)))

    # --- cost -------------------------------------------------------------
    def evaluate(self, s0: FloatArray, U: FloatArray) -> tuple[FloatArray, dict[str, FloatArray], FloatArray]:
        """J_z ``(S,)``, its terms and the predictions ``(S, HP, 7)`` for inputs ``(S, HC, 5)``."""
        if self.backend == "numba":
            traj, T = evaluate_candidates(s0, np.ascontiguousarray(U), self.cfg.HP_ell, self._params,
                                          self.obstacles, self.goal)
            terms = {k: T[:, i] for i, k in enumerate(STRUCTURE_TERMS)}
            return T.sum(1), terms, traj
        traj = structure_rollout_blocked(s0, U, self.cfg.HP_ell, self.step_cfg)
        terms = structure_cost_terms(traj, self.obstacles, self.goal, self.step_cfg)
        return total(terms), terms, traj

    # --- solve ----------------------------------------------------------------
    def _solve_compiled(self, s0: FloatArray) -> StructureSolution:
        """The same search as :meth:`SamplingOptimizer.solve`, as one compiled call."""
        st = self.settings
        shape = (st.n_iters, st.n_samples, self.cfg.HC_ell, 5)
        noise = standard_normal(self._state(), *shape) if self._pcg64 else self.rng.standard_normal(shape)
        U, J, pred, T = solve_structure(s0, _shift_compiled(self.U_prev), self._prims, noise, self._flags,
                                        self.active, self.u_max, self.cfg.HP_ell, self._params, self.obstacles,
                                        self.goal)
        self.U_prev = U
        terms = {k: float(T[i]) for i, k in enumerate(STRUCTURE_TERMS)}
        return StructureSolution(u=U[0].copy(), U=U, prediction=pred, cost=float(J), terms=terms)

    def advance(self, s0: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """One closed-loop step: :meth:`solve`, then the state after its first input (eq. 3 with
        this step's speed ceiling).  Returns ``(s_next, u, prediction, cost)``, ``u`` as applied
        (``u_v`` after the ceiling's clip).  The compiled backend solves and steps in one call."""
        if self.backend != "numba" or not self._pcg64:
            sol = self.solve(s0)
            s_next, u = structure_step(s0, sol.u, self.step_cfg), sol.u.copy()
            pred, cost = sol.prediction, sol.cost
        else:
            self._prepare(s0)
            st = self.settings  # the noise is drawn inside, as solve() draws it
            U, J, pred, _, s_next = solve_and_step(s0, self.U_prev, self._prims, self._state(), st.n_iters,
                                                   st.n_samples, self._flags, self.active, self.u_max,
                                                   self.cfg.HP_ell, self._params, self.obstacles, self.goal)
            self.U_prev, u, cost = U, U[0].copy(), float(J)
        u[0] = (s_next[VC] - s0[VC]) / self.cfg.dt
        return s_next, u, pred, cost

    def _prepare(self, s0: FloatArray) -> None:
        """This step's J_target points, speed ceiling and reference shape."""
        self.aim(s0)
        v_cap, a_ref = self.ceiling(s0), self.reference_a()
        b_ref = self.cfg.b0 if a_ref == self.cfg.a0 else self.cfg.a0 * self.cfg.b0 / a_ref  # same area
        if self.end is not None and self.progress >= self.end[0]:
            a_ref, b_ref = self.end[1], self.end[2]
        w_ab = self.cfg.structure_weights.w_ab
        if self.narrow is not None and self.narrow[min(int(self.progress / SPEED_STEP), len(self.narrow) - 1)]:
            w_ab *= NARROW_W_AB
        step = self.step_cfg
        if (v_cap, a_ref, b_ref, w_ab) != (step.v_c_max, step.a0, step.b0, step.structure_weights.w_ab):
            weights = self.cfg.structure_weights
            if w_ab != weights.w_ab:
                weights = dataclasses.replace(weights, w_ab=w_ab)
            self.step_cfg = _step_view(self.cfg, v_c_max=v_cap, a0=a_ref, b0=b_ref, structure_weights=weights)
            self._set_step_params(v_cap, a_ref, b_ref, w_ab)

    def solve(self, s0: ArrayLike) -> StructureSolution:
        s0 = np.asarray(s0, float)
        self._prepare(s0)
        if self.backend == "numba":
            return self._solve_compiled(s0)

        def cost(U: FloatArray) -> tuple[FloatArray, dict[str, FloatArray]]:
            J, terms, traj = self.evaluate(s0, U[0])
            return J[None], {"prediction": traj[None], **{k: v[None] for k, v in terms.items()}}

        res = self.optimizer.solve(cost, shift_warm_start(self.U_prev)[None], self.rng)
        U, aux = res.U[0], {k: v[0] for k, v in res.aux.items()}
        self.U_prev = U
        terms = {k: float(aux[k]) for k in STRUCTURE_TERMS}
        return StructureSolution(u=U[0].copy(), U=U, prediction=aux["prediction"], cost=float(res.J[0]), terms=terms)


def _compiled_noise(rng: np.random.Generator) -> bool:
    """Whether the compiled backend draws ``rng``'s normals itself (PCG64); else numpy does, and a
    step is :meth:`StructureMPC.solve` then :func:`formation_env.dynamics.structure_step` (the reference)."""
    return isinstance(rng.bit_generator, np.random.PCG64)


def _step_view(cfg: FormationConfig, **values: object) -> FormationConfig:
    """``cfg`` with this step's speed ceiling, reference shape and J_ab weight, not validated again:
    the values derive from validated ones, but a reference ``b`` may exceed ``b0``'s input range."""
    out = copy.copy(cfg)
    for k, v in values.items():
        object.__setattr__(out, k, v)
    return out


# --------------------------------------------------------------------------
# Closed loop, planned once per scenario
# --------------------------------------------------------------------------

def plan_structure(
    scenario: Scenario,
    cfg: FormationConfig,
    settings: StructureMPCSettings = StructureMPCSettings(),
    use_cache: bool = True,
    backend: str = "auto",
) -> StructurePlan:
    """Run the structure MPC in closed loop for a scenario: with ``cfg``'s input bounds, and where that
    plan does not fly the layout (:func:`formation_env.contract.flight_report`, with the scenario's
    ``max_cycles``), the fallbacks in turn (:func:`_fallbacks`): with rotation where
    ``cfg.u_theta_fallback`` > ``cfg.u_theta_max`` (:func:`fallback_config`), then, where the path
    passes an opening narrower than ``pass_width`` (:func:`narrow_mode`), in the narrow-passage mode
    without and with rotation; the first that flies the layout is returned, else the first plan.

    Cached in memory and on disk, shared by every process (:mod:`formation_env.plans`: the
    key, the default directory, ``FORMATION_ENV_PLAN_CACHE`` to move it or turn it off).  With
    ``guidance="path"`` it raises ValueError when no gap is wide enough (:func:`formation_env.guidance.reference_path`).
    """
    backend = _backend(backend)
    key = plan_key(scenario, cfg, settings, backend)
    plan = _CACHE.get(key) if use_cache else None
    if plan is None and use_cache:
        plan = _disk_load(key)
        if plan is not None:
            _CACHE.put(key, plan)
    if plan is None:
        plan = _fallbacks(scenario, cfg, settings, backend)
        if use_cache:
            _CACHE.put(key, plan)
            _disk_store(key, plan)
    return plan


def _fallbacks(scenario: Scenario, cfg: FormationConfig, settings: SamplingSettings, backend: str) -> StructurePlan:
    """The first plan, else the first of the fallbacks that flies the layout (docs/model.md §Guidance):
    the rotation fallback, then the narrow-passage mode, then both; the first plan where none does.
    Each is planned only where the plans before it are not flown, so every plan the paper's setting
    flies stays that plan, bit for bit, and every plan the rotation fallback flies stays its plan."""
    from .contract import flight_report  # contract imports this module's plan type

    first = _closed_loop(scenario, cfg, settings, backend)
    if flight_report(first, scenario, cfg).flown:
        return first
    rotating = fallback_config(cfg)
    tries = [] if rotating is None else [(rotating, False)]
    if narrow_mode(scenario, cfg):
        tries += [(cfg, True)] + ([] if rotating is None else [(rotating, True)])
    for c, narrow in tries:
        plan = _closed_loop(scenario, c, settings, backend, narrow)
        if flight_report(plan, scenario, cfg).flown:
            return plan
    return first


def narrow_mode(scenario: Scenario, cfg: FormationConfig) -> bool:
    """Whether the narrow-passage fallback applies: ``guidance="path"``, the first axis across the
    route at the start (as the reference shape) and a path through an opening narrower than
    :func:`formation_env.guidance.pass_width` (:func:`formation_env.guidance.narrow_passage`)."""
    if cfg.guidance != "path" or not scenario.obstacles:
        return False
    s0 = scenario.structure_state0(cfg)
    if abs(math.sin(s0[THETA] - s0[ALPHA_C])) <= 0.7:
        return False
    return narrow_passage(ReferencePath(reference_path(scenario, cfg)), scenario.obstacles, cfg) is not None


def fallback_config(cfg: FormationConfig) -> FormationConfig | None:
    """The config of the rotation fallback: ``cfg`` with ``u_theta_max = u_theta_fallback`` (and no
    further fallback); None where there is none (``u_theta_fallback <= u_theta_max``, or
    ``guidance="literal"``, which the flight contract does not check)."""
    if cfg.guidance != "path" or cfg.u_theta_fallback <= cfg.u_theta_max:
        return None
    return dataclasses.replace(cfg, u_theta_max=cfg.u_theta_fallback, u_theta_fallback=0.0)


def _closed_loop(scenario: Scenario, cfg: FormationConfig, settings: SamplingSettings, backend: str,
                 narrow: bool = False) -> StructurePlan:
    """The closed loop; ``narrow``: in the narrow-passage mode (:func:`narrow_mode`)."""
    path = reference_path(scenario, cfg) if cfg.guidance == "path" else None
    speed = shape = end = where = None
    if path is not None:
        ref = ReferencePath(path)
        fit = end_shape(scenario, cfg)
        if fit is not None:
            end = (max(ref.length - END_WINDOW, 0.0), *fit)
        s0 = scenario.structure_state0(cfg)
        speed = speed_ceiling(ref, scenario.obstacles, cfg, heading=float(s0[ALPHA_C]))
        if abs(math.sin(s0[THETA] - s0[ALPHA_C])) > 0.7:  # the first axis is across the route
            shape = shape_reference(ref, scenario.obstacles, cfg)
            found = narrow_passage(ref, scenario.obstacles, cfg) if narrow else None
            if found is not None:
                shape, where = found
    mpc = StructureMPC(cfg, scenario.packed_obstacles, scenario.target, settings, path, backend, speed, shape, end,
                       where)
    s = scenario.structure_state0(cfg)
    states, inputs, preds, costs, ms = [s], [], [], [], []
    reached = None  # checked after each step: a start inside goal_radius still flies one step
    for t in range(scenario.max_cycles):
        t0 = time.perf_counter()
        s, u, pred, cost = mpc.advance(s)  # u recorded as applied: u_v after the speed ceiling's clip
        ms.append(1e3 * (time.perf_counter() - t0))
        states.append(s)
        inputs.append(u)
        preds.append(pred)
        costs.append(cost)
        if _within(s, scenario):
            reached = t + 1
            break
    return StructurePlan(np.array(states), np.array(inputs), np.array(preds), np.array(costs), reached, np.array(ms))


def _within(s: FloatArray, scenario: Scenario) -> bool:
    return bool(np.hypot(s[XC] - scenario.target[0], s[YC] - scenario.target[1]) <= scenario.goal_radius)
