"""One batched sampling optimizer for both MPC layers (box-bounded, move-blocked inputs).

Both layers' costs are non-smooth where it matters (J_c is flat while no overlap
is predicted and has kinks; J_t jumps at the ellipse boundary), so gradients
give no signal.  This derivative-free search needs none.  For each of ``B``
independent problems it

1. evaluates the warm start (the caller's previous plan, usually shifted by
   one step: :func:`shift_warm_start`), zero input and the constant
   "primitive" inputs (:func:`constant_primitives`: the corners of the box,
   where bang-bang solutions live), all in one batch;
2. runs ``n_iters`` cross-entropy iterations: ``n_samples`` Gaussian samples
   around the mean, clipped to the bounds; the ``n_elite`` best refit the mean
   (halfway to the best so far) and the std (smoothed, times ``std_decay``, so
   the last iterations refine locally);
3. runs ``n_polish`` compass-search iterations: +-step on every searched input
   at every control step, all in one batch; a problem moves to its best move,
   or halves its step when no move improves;

and keeps the best candidate ever seen, so the result is never worse than the
warm start or zero input.  Inputs whose bound is 0 are never perturbed.

API (batch-first; ``m`` inputs, ``HC`` control steps)::

    opt = SamplingOptimizer(u_max, HC, SamplingSettings(...), primitives=constant_primitives(u_max, HC))
    res = opt.solve(cost, warm, rng)     # warm (B, HC, m); rng a np.random.Generator
    res.U (B, HC, m), res.J (B,), res.aux  # best ever per problem

``cost(U)`` gets candidates ``U`` ``(B, S, HC, m)`` and returns ``J`` ``(B, S)``,
or ``(J, aux)`` with ``aux`` a dict of arrays whose leading axes are ``(B, S)``:
the optimizer keeps the entries of each problem's best candidate in ``res.aux``
(the structure MPC keeps its prediction and terms this way, without
evaluating the best again).  Strict ``<`` decides improvements, so ties keep
the earlier candidate.  All randomness comes from ``rng``:
``rng.standard_normal((B, n_samples, HC, m))`` once per iteration, so with
``B = 1`` the stream equals the unbatched one.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
CostResult = FloatArray | tuple[FloatArray, dict[str, FloatArray]]
CostFn = Callable[[FloatArray], CostResult]


@dataclass(frozen=True)
class SamplingSettings:
    """Optimizer settings (not part of the paper); fractions are of each input's bound."""

    n_samples: int = 48  #: Gaussian samples per problem per cross-entropy iteration
    n_iters: int = 3  #: cross-entropy iterations
    n_elite: int = 8  #: elites refit per iteration
    std0: float = 0.4  #: initial sampling std
    std_decay: float = 0.5  #: std multiplier per iteration
    n_polish: int = 3  #: compass-search iterations
    polish_step: float = 0.25  #: initial compass step
    primitives: bool = True  #: evaluate the optimizer's primitives in the first batch
    keep_best_in_samples: bool = True  #: replace sample 0 of each iteration by the best so far
    seed: int = 0  #: seed of the caller's generator (the optimizer itself takes ``rng``)


@dataclass
class OptimResult:
    """Best candidate ever seen, per problem."""

    U: FloatArray  #: (B, HC, m)
    J: FloatArray  #: (B,)
    aux: dict[str, FloatArray] = field(default_factory=dict)  #: the cost's extras of the best, (B, ...)


def constant_primitives(u_max: ArrayLike, hc: int, levels: Sequence[Sequence[float]] | None = None) -> FloatArray:
    """Constant inputs ``(P, hc, m)``: every combination of ``levels[i]`` times ``u_max[i]``
    over the searched inputs (bound > 0); default levels (-1, 0, 1) for each."""
    u_max = np.asarray(u_max, float)
    active = np.flatnonzero(u_max > 0)
    lv = [(-1.0, 0.0, 1.0)] * len(active) if levels is None else [levels[i] for i in active]
    combos = list(itertools.product(*lv))
    P = np.zeros((len(combos), hc, len(u_max)))
    for i, c in enumerate(combos):
        P[i, :, active] = (np.asarray(c) * u_max[active])[:, None]
    return P


def shift_warm_start(U_prev: FloatArray) -> FloatArray:
    """The previous plan ``(..., HC, m)`` one step on, its last input held."""
    return np.concatenate([U_prev[..., 1:, :], U_prev[..., -1:, :]], -2)


def _split(out: CostResult) -> tuple[FloatArray, dict[str, FloatArray]]:
    if isinstance(out, tuple):
        return out[0], out[1]
    return out, {}


class SamplingOptimizer:
    """Warm start + zero + primitives, cross-entropy, compass polish; best ever kept."""

    def __init__(self, u_max: ArrayLike, hc: int, settings: SamplingSettings = SamplingSettings(),
                 primitives: FloatArray | None = None) -> None:
        self.u_max = np.asarray(u_max, float)
        self.hc, self.settings = hc, settings
        self.active = np.flatnonzero(self.u_max > 0)
        self.primitives = np.zeros((0, hc, len(self.u_max))) if primitives is None else np.asarray(primitives, float)
        if self.primitives.shape[1:] != (hc, len(self.u_max)):
            raise ValueError(f"primitives must have shape (P, {hc}, {len(self.u_max)}), got {self.primitives.shape}")

    def clip(self, U: FloatArray) -> FloatArray:
        return np.clip(U, -self.u_max, self.u_max)

    def solve(self, cost: CostFn, warm: FloatArray, rng: np.random.Generator) -> OptimResult:
        """Minimize ``cost`` for ``B`` problems from warm starts ``warm`` ``(B, HC, m)``."""
        B = len(warm)
        P = self.primitives if self.settings.primitives else self.primitives[:0]
        prims = np.broadcast_to(P, (B,) + P.shape)
        cands = np.concatenate([warm[:, None], np.zeros_like(warm)[:, None], prims], 1)
        best = self._merge(cands, cost(cands), None)
        best = self._cem(cost, best, rng)
        return self._polish(cost, best)

    def _merge(self, S: FloatArray, out: CostResult, best: OptimResult | None) -> OptimResult:
        """Per problem, the better of the batch's best candidate and the incumbent."""
        J, aux = _split(out)
        r, i = np.arange(len(J)), np.argmin(J, 1)
        U_i, J_i, aux_i = S[r, i], J[r, i], {k: v[r, i] for k, v in aux.items()}
        if best is None:
            return OptimResult(U_i.copy(), J_i, aux_i)
        better = J_i < best.J
        if not better.any():
            return best
        if better.all():
            return OptimResult(U_i.copy(), J_i, aux_i)
        def pick(new: FloatArray, old: FloatArray) -> FloatArray:
            return np.where(better.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)
        return OptimResult(pick(U_i, best.U), pick(J_i, best.J), {k: pick(v, best.aux[k]) for k, v in aux_i.items()})

    def _cem(self, cost: CostFn, best: OptimResult, rng: np.random.Generator) -> OptimResult:
        st = self.settings
        mean = best.U.copy()
        std = np.zeros_like(mean)
        std[..., self.active] = st.std0 * self.u_max[self.active]
        for _ in range(st.n_iters):
            noise = rng.standard_normal((len(mean), st.n_samples) + mean.shape[1:]) * std[:, None]
            S = self.clip(mean[:, None] + noise)
            if st.keep_best_in_samples:
                S[:, 0] = best.U
            out = cost(S)
            J = _split(out)[0]
            elite = np.take_along_axis(S, np.argsort(J, 1)[:, : st.n_elite, None, None], 1)
            best = self._merge(S, out, best)
            mean = 0.5 * (elite.mean(1) + best.U)
            std = (0.5 * elite.std(1) + 0.5 * std) * st.std_decay
        return best

    def _polish(self, cost: CostFn, best: OptimResult) -> OptimResult:
        B, na = len(best.U), len(self.active)
        n = na * self.hc
        k, j = np.divmod(np.arange(n), na)
        step = np.full(B, self.settings.polish_step)
        for _ in range(self.settings.n_polish):
            moves = np.zeros((B, 2 * n, self.hc, len(self.u_max)))
            moves[:, np.arange(n), k, self.active[j]] = step[:, None] * self.u_max[self.active[j]]
            moves[:, n:] = -moves[:, :n]
            cands = self.clip(best.U[:, None] + moves)
            new = self._merge(cands, cost(cands), best)
            step = np.where(new.J < best.J, step, 0.5 * step)
            best = new
        return best
