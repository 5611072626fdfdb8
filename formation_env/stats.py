"""Aggregate scores the way Agarwal et al. recommend: interquartile mean with stratified-bootstrap intervals.

R. Agarwal, M. Schwarzer, P. S. Castro, A. Courville, M. G. Bellemare, "Deep Reinforcement Learning
at the Edge of the Statistical Precipice", NeurIPS 2021 (the ``rliable`` library).  A score matrix
is ``(runs, tasks)``: runs are independent repetitions (training seeds, or evaluation seeds standing
in for them), tasks the fixed conditions they are measured on (here: layouts, one episode each).

- :func:`iqm`: the mean of the middle 50 % of all scores, ``floor(n / 4)`` cut from each end
  (``scipy.stats.trim_mean(x, 0.25)``, as rliable's ``aggregate_iqm``); robust to the few
  outlying episodes a plain mean follows, more efficient than the median.
- :func:`stratified_bootstrap_ci`: the percentile interval of a statistic over bootstrap
  replicates that resample the runs with replacement *within each task* (rliable's
  ``StratifiedBootstrap``): the tasks stay fixed, the run-to-run variability is what the interval
  shows, so a rerun of one seed should land inside it.

Numpy only; all randomness from a :class:`numpy.random.Generator` seeded by the caller.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
#: Bootstrap replicates by default (rliable's default).
DEFAULT_REPS = 2000


def iqm(scores: ArrayLike, axis: int | None = None) -> FloatArray | float:
    """Interquartile mean: ``floor(n / 4)`` of the ``n`` scores cut from each end, the rest averaged
    (over all entries when ``axis`` is None, else along ``axis``)."""
    x = np.asarray(scores, dtype=float)
    if axis is None:
        x, axis = x.reshape(-1), 0
    x = np.moveaxis(x, axis, -1)
    n = x.shape[-1]
    if n == 0:
        raise ValueError("iqm of no scores")
    if np.isnan(x).any():
        raise ValueError("iqm: the scores contain NaN")
    k = n // 4
    mid = np.sort(x, axis=-1)[..., k : n - k]
    out = mid.mean(axis=-1)
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its ``level`` confidence interval ``[low, high]``."""

    value: float
    low: float
    high: float
    level: float = 0.95

    def fmt(self, scale: float = 1.0, digits: int = 3) -> str:
        """``value [low, high]`` times ``scale``, ``digits`` significant digits (whole numbers beyond them)."""
        v, lo, hi = (f"{x:.{digits}g}" if abs(x) < 10**digits else f"{x:.0f}"
                     for x in (scale * self.value, scale * self.low, scale * self.high))
        return f"{v} [{lo}, {hi}]"


def stratified_bootstrap_ci(scores: ArrayLike, statistic: Callable[[FloatArray], FloatArray] | None = None,
                            *, reps: int = DEFAULT_REPS, level: float = 0.95,
                            rng: np.random.Generator | int = 0) -> Estimate:
    """``statistic`` of ``scores`` ``(runs, tasks)`` and its percentile bootstrap interval.

    Each replicate draws, for every task (column) on its own, ``runs`` rows with replacement
    (Agarwal et al. 2021, §4; rliable's ``StratifiedBootstrap``).  ``statistic`` maps a stack of
    replicates ``(reps, runs, tasks)`` to ``(reps,)`` (default: :func:`iqm` over each replicate's
    entries); ``rng`` is a Generator or a seed for one.  A 1-D ``scores`` is one task.
    """
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.size == 0:
        raise ValueError(f"scores must be (runs, tasks) with at least one entry, got shape {np.shape(scores)}")
    if np.isnan(x).any():
        raise ValueError("stratified_bootstrap_ci: the scores contain NaN")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps!r}")
    stat = statistic or _iqm_per_replicate
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    runs, tasks = x.shape
    idx = gen.integers(runs, size=(reps, runs, tasks))  # row drawn per (replicate, slot, task)
    boot = np.asarray(stat(np.take_along_axis(np.broadcast_to(x, (reps, runs, tasks)), idx, axis=1)), float)
    if boot.shape != (reps,):
        raise ValueError(f"statistic must map (reps, runs, tasks) to (reps,), got shape {boot.shape}")
    value = float(np.asarray(stat(x[None]), float)[0])
    alpha = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(boot, [alpha, 100.0 - alpha])
    return Estimate(value, float(low), float(high), level)


def iqm_ci(scores: ArrayLike, **kwargs: object) -> Estimate:
    """:func:`iqm` of ``scores`` ``(runs, tasks)`` with its stratified-bootstrap interval."""
    return stratified_bootstrap_ci(scores, _iqm_per_replicate, **kwargs)  # type: ignore[arg-type]


def _iqm_per_replicate(boot: FloatArray) -> FloatArray:
    return np.asarray(iqm(boot.reshape(len(boot), -1), axis=1))
