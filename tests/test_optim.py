"""The shared sampling optimizer: guarantees that hold for any cost."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.optim import (
    SamplingOptimizer,
    SamplingSettings,
    constant_primitives,
    shift_warm_start,
)

U_MAX = np.array([1.0, 0.0, 2.0])  # the middle input is not searched


def _quadratic(goal: np.ndarray):
    def cost(U: np.ndarray):
        J = ((U - goal[:, None]) ** 2).sum((-1, -2))
        return J, {"twice": 2 * J, "first": U[:, :, 0]}
    return cost


def test_finds_the_minimum_of_each_problem_and_keeps_its_aux() -> None:
    rng = np.random.default_rng(0)
    goal = rng.uniform(-0.8, 0.8, (4, 3, 3)) * U_MAX
    opt = SamplingOptimizer(U_MAX, 3, SamplingSettings(n_iters=6, n_polish=8), constant_primitives(U_MAX, 3))
    res = opt.solve(_quadratic(goal), np.zeros((4, 3, 3)), np.random.default_rng(1))
    assert res.U.shape == (4, 3, 3) and res.J.shape == (4,)
    np.testing.assert_allclose(res.U, goal, atol=0.1)  # a coarse search, but per problem
    np.testing.assert_array_equal(res.U[..., 1], 0.0)
    np.testing.assert_array_equal(res.aux["twice"], 2 * res.J)
    np.testing.assert_array_equal(res.aux["first"], res.U[:, 0])


@pytest.mark.parametrize("n_iters,n_polish", [(0, 0), (1, 0), (3, 3)])
def test_never_worse_than_warm_start_or_zero(n_iters: int, n_polish: int) -> None:
    rng = np.random.default_rng(2)
    goal = rng.uniform(-3, 3, (5, 2, 3))
    warm = np.clip(rng.uniform(-1, 1, (5, 2, 3)) * U_MAX, -U_MAX, U_MAX)
    opt = SamplingOptimizer(U_MAX, 2, SamplingSettings(n_iters=n_iters, n_polish=n_polish))
    cost = _quadratic(goal)
    res = opt.solve(cost, warm, np.random.default_rng(3))
    J_ref = cost(np.stack([warm, np.zeros_like(warm)], 1))[0]
    assert np.all(res.J <= J_ref.min(1))
    np.testing.assert_array_equal(res.J, cost(res.U[:, None])[0][:, 0])
    assert np.all(np.abs(res.U) <= U_MAX)


def test_plain_cost_and_primitives() -> None:
    P = constant_primitives(U_MAX, 2, levels=[(-1, 1), (0,), (-1, 0, 1)])
    assert P.shape == (6, 2, 3) and set(np.unique(P[..., 2])) == {-2.0, 0.0, 2.0}
    opt = SamplingOptimizer(U_MAX, 2, SamplingSettings(n_iters=0, n_polish=0), P)
    res = opt.solve(lambda U: -U[..., 0, 0] - U[..., 0, 2], np.zeros((1, 2, 3)), np.random.default_rng(0))
    np.testing.assert_array_equal(res.U[0, 0], [1.0, 0.0, 2.0])
    assert res.aux == {}
    with pytest.raises(ValueError, match="primitives must have shape"):
        SamplingOptimizer(U_MAX, 3, primitives=P)


def test_shift_warm_start_holds_the_last_input() -> None:
    U = np.arange(12.0).reshape(2, 3, 2)
    np.testing.assert_array_equal(shift_warm_start(U)[0], [[2, 3], [4, 5], [4, 5]])
