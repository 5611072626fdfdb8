"""The native vector env: spaces, next-step autoreset, and each sub-env equal to the ParallelEnv."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from _compare import stack, step_alongside

import formation_env
from formation_env.formation_v0 import INFO_KEYS
from formation_env.vector import FormationVectorEnv


def test_make_vec_returns_the_native_vector_env_with_its_spaces() -> None:
    v = gymnasium.make_vec("formation_env/FormationJoint-v0", num_envs=3, vectorization_mode="vector_entry_point",
                           scenario="paper_gathering", num_uavs=5, max_cycles=20)
    assert isinstance(v, FormationVectorEnv) and v.num_envs == 3
    assert v.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    D = formation_env.observation.observation_size(v.cfg)
    assert v.single_observation_space.shape == (5, D) and v.single_action_space.shape == (5, 2)
    assert v.observation_space.shape == (3, 5, D) and v.action_space.shape == (3, 5, 2)
    obs, infos = v.reset(seed=0)
    assert obs.shape == (3, 5, D) and obs.dtype == np.float32 and v.observation_space.contains(obs)
    assert list(infos) == list(INFO_KEYS) and all(x.shape == (3, 5) for x in infos.values())
    obs, rew, term, trunc, infos = v.step(v.action_space.sample())
    assert rew.shape == (3, 5) and term.shape == trunc.shape == (3,) and term.dtype == trunc.dtype == bool
    assert list(infos) == list(INFO_KEYS) and v.observation_space.contains(obs)
    assert infos["inside"].dtype == bool and infos["cost"].dtype == np.float64


@pytest.mark.parametrize(("scenario", "kwargs"), [("paper_gathering", {"num_uavs": 4}),
                                                  ("random", {"num_uavs": 3, "neighbours": 4})])
def test_each_sub_env_equals_the_parallel_env_across_autoresets(scenario: str, kwargs: dict[str, Any]) -> None:
    """Sub-env k after reset(seed=s) is parallel_env(same keywords).reset(seed=s + k), episode after
    episode (max_cycles 40: 130 steps cross three episode ends; the step after an end resets)."""
    B, kw = 3, {"max_cycles": 40, **kwargs}
    ends = step_alongside(scenario, B, seed=11, steps=130, action_scale=2.0, action_seed=0, **kw)
    assert len(ends) >= 3 * B


def test_seed_list_and_reset_without_seed_continue_each_generator() -> None:
    a = FormationVectorEnv(2, scenario="random", num_uavs=2, max_cycles=10)
    b = FormationVectorEnv(2, scenario="random", num_uavs=2, max_cycles=10)
    oa, _ = a.reset(seed=[5, 9])
    ob, _ = b.reset(seed=5)
    assert np.array_equal(oa[0], ob[0]) and not np.array_equal(oa[1], ob[1])
    e = formation_env.parallel_env("random", num_uavs=2, max_cycles=10)
    e.reset(seed=9)
    o, _ = e.reset()
    oa, _ = a.reset()
    assert np.array_equal(oa[1], stack(o, e.possible_agents))
    with pytest.raises(ValueError, match="seeds"):
        a.reset(seed=[1, 2, 3])


@pytest.mark.parametrize(
    ("actions", "exc", "match"),
    [
        (np.zeros((2, 3, 2), bool), TypeError, "numeric"),
        (np.zeros((2, 3)), ValueError, "shape"),
        (np.full((2, 3, 2), np.nan), ValueError, "finite: sub-env 0, agent uav_0"),
        ("ab", TypeError, "numeric"),
    ],
)
def test_bad_actions_raise_and_change_nothing(actions: Any, exc: type, match: str) -> None:
    v = FormationVectorEnv(2, scenario="paper_gathering", num_uavs=3, max_cycles=10)
    v.reset(seed=0)
    before = v.world_state()
    with pytest.raises(exc, match=match):
        v.step(actions)
    assert all(np.array_equal(x, y) for x, y in zip(v.world_state(), before, strict=True))


def test_bad_constructor_arguments_and_step_before_reset() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        FormationVectorEnv(0)
    with pytest.raises(ValueError, match="render_mode"):
        FormationVectorEnv(2, render_mode="human")
    with pytest.raises(TypeError, match="foo"):
        FormationVectorEnv(2, foo=1)
    with pytest.raises(RuntimeError, match="reset"):
        FormationVectorEnv(1, num_uavs=2).step(np.zeros((1, 2, 2)))


@pytest.mark.parametrize("camera", ["follow", "overview"])
def test_rgb_array_renders_sub_env_0(camera: str) -> None:
    kw = {"num_uavs": 3, "max_cycles": 20, "render_mode": "rgb_array", "render_camera": camera}
    v = FormationVectorEnv(2, scenario="paper_gathering", **kw)
    e = formation_env.parallel_env("paper_gathering", **kw)
    v.reset(seed=4)
    e.reset(seed=4)
    for _ in range(5):
        u = np.full((2, 3, 2), 0.2)
        v.step(u)
        e.step({a: u[0, j] for j, a in enumerate(e.possible_agents)})
    img = v.render()
    assert img.shape == e.render().shape and img.dtype == np.uint8
    assert np.array_equal(img, e.render())
    v.close()
