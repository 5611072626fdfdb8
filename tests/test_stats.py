"""formation_env.stats against independent computations: scipy's trimmed mean, a hand-written
stratified resampling, and the interval's coverage on distributions whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.stats import Estimate, iqm, iqm_ci, stratified_bootstrap_ci


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 13, 30, 101])
def test_iqm_is_scipy_trim_mean(n: int) -> None:
    scipy_stats = pytest.importorskip("scipy.stats")
    x = np.random.default_rng(n).standard_cauchy(n)
    assert iqm(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25), rel=1e-12, abs=1e-12)


def test_iqm_by_hand_and_along_an_axis() -> None:
    assert iqm([100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -50.0]) == pytest.approx(3.5)  # 2 cut each end: (2+3+4+5)/4
    m = np.arange(24.0).reshape(3, 8)
    assert iqm(m) == pytest.approx(np.mean(np.sort(m.ravel())[6:18]))
    np.testing.assert_allclose(iqm(m, axis=1), [3.5, 11.5, 19.5])
    with pytest.raises(ValueError, match="no scores"):
        iqm([])
    with pytest.raises(ValueError, match="NaN"):
        iqm([1.0, np.nan])


def test_bootstrap_replicates_resample_runs_within_each_task() -> None:
    """The interval equals one computed from a hand-written stratified resampling with the same draws."""
    x = np.random.default_rng(1).normal(size=(5, 4)) + np.arange(4.0)  # tasks with different levels
    reps = 300
    est = stratified_bootstrap_ci(x, lambda b: b.mean(axis=(1, 2)), reps=reps, rng=np.random.default_rng(7))
    idx = np.random.default_rng(7).integers(5, size=(reps, 5, 4))
    hand = np.array([np.mean([x[idx[r, :, t], t] for t in range(4)]) for r in range(reps)])
    assert est.value == pytest.approx(x.mean())
    assert (est.low, est.high) == pytest.approx(tuple(np.percentile(hand, [2.5, 97.5])))


def test_bootstrap_is_deterministic_for_a_seed_and_varies_across_seeds() -> None:
    x = np.random.default_rng(2).exponential(size=(3, 10))
    a, b, c = (iqm_ci(x, rng=s) for s in (5, 5, 6))
    assert a == b and a != c
    assert a.low <= a.value <= a.high
    state = np.random.get_state()
    iqm_ci(x, rng=5)
    assert np.array_equal(np.random.get_state()[1], state[1])  # the global generator is untouched


def test_constant_runs_give_a_zero_width_interval_and_bad_input_is_named() -> None:
    x = np.tile(np.arange(6.0), (3, 1))  # every run scores the same on each task
    est = iqm_ci(x, rng=0)
    assert est.low == est.value == est.high == pytest.approx(iqm(x))
    with pytest.raises(ValueError, match="runs, tasks"):
        iqm_ci(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="level"):
        iqm_ci(x, level=1.5)
    with pytest.raises(ValueError, match="NaN"):
        iqm_ci([[np.nan, 1.0]])
    with pytest.raises(ValueError, match=r"\(reps,\)"):
        stratified_bootstrap_ci(x, lambda b: b)


def test_iqm_interval_covers_the_true_value_about_95_percent_of_the_time() -> None:
    """Normal scores (10 runs x 4 tasks, i.i.d.): the population IQM is the mean (symmetry).
    The percentile interval of a trimmed mean should cover it in ~95 % of 400 experiments."""
    gen = np.random.default_rng(123)
    trials, mu = 400, 2.0
    hits = 0
    for _ in range(trials):
        est = iqm_ci(gen.normal(mu, 1.0, size=(10, 4)), reps=1000, rng=gen)
        hits += est.low <= mu <= est.high
    # binomial sd at p = 0.95, n = 400: 1.1 %; the percentile bootstrap runs a little narrow at n = 40
    assert 0.89 <= hits / trials <= 0.99, hits / trials


def test_stratified_mean_interval_covers_with_unequal_tasks() -> None:
    """Tasks with different means and spreads: the stratified interval of the mean covers the mean of
    the task means; an unstratified (pooled) resampling would be too wide, not too narrow."""
    gen = np.random.default_rng(321)
    means, sds = np.array([0.0, 5.0, 10.0]), np.array([0.5, 1.0, 2.0])
    trials, hits = 300, 0
    widths = []
    for _ in range(trials):
        x = gen.normal(means, sds, size=(12, 3))
        est = stratified_bootstrap_ci(x, lambda b: b.mean(axis=(1, 2)), reps=800, rng=gen)
        hits += est.low <= means.mean() <= est.high
        widths.append(est.high - est.low)
    assert 0.89 <= hits / trials <= 0.99, hits / trials
    # the width is that of the stratified estimator: 2 * 1.96 * sqrt(sum sd^2 / 12) / 3
    assert np.mean(widths) == pytest.approx(2 * 1.96 * np.sqrt(np.sum(sds**2) / 12) / 3, rel=0.15)


def test_estimate_formats_with_a_scale() -> None:
    assert Estimate(0.8123, 0.75, 0.9).fmt(100, 3) == "81.2 [75, 90]"
    assert Estimate(-18.456, -19.4, 0.0123).fmt(100) == "-1846 [-1940, 1.23]"
