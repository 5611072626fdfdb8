"""The blocked rollouts (held tail in closed form) against step-by-step rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import FormationConfig
from formation_env.dynamics import (
    hold_inputs,
    structure_rollout_blocked,
    structure_step,
    uav_rollout_blocked,
    uav_step,
    wrap_angle,
)

CFG = FormationConfig()


def _step_by_step(step, x0: np.ndarray, U: np.ndarray, horizon: int) -> np.ndarray:
    """The plain definition: apply ``hold_inputs(U, horizon)`` one step at a time."""
    full = hold_inputs(U, horizon)
    out, x = [], x0
    for k in range(horizon):
        x = step(x, full[..., k, :], CFG)
        out.append(x)
    return np.stack(out, -2)


def _structure_cases(rng: np.random.Generator, batch: tuple[int, ...], hc: int) -> tuple[np.ndarray, np.ndarray]:
    s0 = np.stack([rng.uniform(-500, 500, batch), rng.uniform(-500, 500, batch), rng.uniform(2, 5, batch),
                   rng.uniform(-3, 3, batch), rng.uniform(-3, 3, batch), rng.uniform(10, 250, batch),
                   rng.uniform(10, 250, batch)], -1)
    # Inputs beyond the bounds too: the speed clip and the axis floor must saturate mid-tail.
    U = rng.uniform(-1, 1, batch + (hc, 5)) * np.array([0.5, 0.05, 0.05, 8.0, 8.0])
    return s0, U


@pytest.mark.parametrize("hc,horizon", [(5, 30), (1, 30), (5, 6), (5, 5), (8, 5)])
@pytest.mark.parametrize("batch", [(), (7,), (3, 4)])
def test_structure_rollout_blocked_equals_step_by_step(hc: int, horizon: int, batch: tuple[int, ...]) -> None:
    rng = np.random.default_rng(hc * 100 + horizon + len(batch))
    s0, U = _structure_cases(rng, batch, hc)
    fast = structure_rollout_blocked(s0, U, horizon, CFG)
    ref = _step_by_step(structure_step, s0, U, horizon)
    assert fast.shape == batch + (horizon, 7)
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-9)


def test_structure_tail_saturates_like_the_step_by_step_rollout() -> None:
    """Speed ramps into v_c_max and an axis shrinks onto axis_min inside the held tail."""
    s0 = np.array([0.0, 0.0, 4.5, 0.3, 0.0, 40.0, 100.0])
    U = np.tile([0.2, 0.01, 0.0, -3.0, 1.0], (5, 1))
    fast, ref = structure_rollout_blocked(s0, U, 30, CFG), _step_by_step(structure_step, s0, U, 30)
    assert ref[-1, 2] == CFG.v_c_max and ref[-1, 5] == CFG.axis_min and ref[5, 5] > CFG.axis_min
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("hc,horizon", [(5, 10), (1, 10), (5, 5), (6, 4)])
@pytest.mark.parametrize("batch", [(), (6,), (2, 5)])
def test_uav_rollout_blocked_equals_step_by_step(hc: int, horizon: int, batch: tuple[int, ...]) -> None:
    rng = np.random.default_rng(hc * 10 + horizon + len(batch))
    x0 = np.stack([rng.uniform(-500, 500, batch), rng.uniform(-500, 500, batch), rng.uniform(2, 6, batch),
                   rng.uniform(-np.pi, np.pi, batch)], -1)
    U = rng.uniform(-1.5, 1.5, batch + (hc, 2)) * np.array([1.0, 0.3])
    fast = uav_rollout_blocked(x0, U, horizon, CFG)
    ref = _step_by_step(uav_step, x0, U, horizon)
    assert fast.shape == batch + (horizon, 4)
    np.testing.assert_allclose(fast[..., :3], ref[..., :3], rtol=1e-12, atol=1e-9)
    # Headings are wrapped at the end instead of at every step: compare on the circle.
    np.testing.assert_allclose(wrap_angle(fast[..., 3] - ref[..., 3]), 0.0, atol=1e-9)
    assert np.all(np.abs(fast[..., 3]) <= np.pi)
