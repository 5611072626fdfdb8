"""Tests of the Gymnasium views and of the registration with Gymnasium and PettingZoo."""

from __future__ import annotations

import pickle
import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import formation_env
from baselines.policies import PursuitPolicy, policy_factory
from baselines.uav_mpc import MPCPolicy
from formation_env import registration
from formation_env.costs import UAV_TERMS
from formation_env.formation_v0 import FormationEnv
from formation_env.gym_views import JointControlEnv, OneLearnerEnv
from formation_env.policy import CallablePolicy

SHORT = 30
GYM_IDS = ["formation_env/FormationJoint-v0", "formation_env/FormationOneLearner-v0"]


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gymnasium_check_env(env_id: str) -> None:
    e = gymnasium.make(env_id, scenario="paper_gathering", num_uavs=3, max_cycles=SHORT)
    gym_check_env(e.unwrapped, skip_render_check=True)
    e.close()


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_sb3_check_env(env_id: str) -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    e = gymnasium.make(env_id, scenario="random", num_uavs=3, max_cycles=SHORT)
    with warnings.catch_warnings():
        # SB3 recommends a [-1, 1] action box; ours is in SI units on purpose.
        warnings.filterwarnings("ignore", message=".*symmetric and normalized Box action space.*")
        sb3_checker.check_env(e.unwrapped, warn=True)


def test_joint_env_matches_parallel_env() -> None:
    joint = JointControlEnv(scenario="paper_gathering", num_uavs=3, max_cycles=SHORT)
    par = FormationEnv("paper_gathering", num_uavs=3, max_cycles=SHORT)
    obs, info = joint.reset(seed=1)
    pobs, _ = par.reset(seed=1)
    assert obs.shape == joint.observation_space.shape == (3 * par.observation_space("uav_0").shape[0],)
    assert np.array_equal(obs, np.concatenate([pobs[a] for a in par.possible_agents]))
    assert set(info["agents"]) == set(par.possible_agents)
    assert info["cost"] == 0.0 and info["costs"].shape == (3,)
    rng = np.random.default_rng(0)
    steps, done = 0, False
    while not done:
        a = rng.uniform(-1, 1, 6)
        obs, rew, term, trunc, info = joint.step(a)
        _, prew, _, _, pinfo = par.step({ag: a[2 * i : 2 * i + 2] for i, ag in enumerate(par.possible_agents)})
        assert rew == pytest.approx(np.mean(list(prew.values())), rel=1e-12)
        costs = [pinfo[ag]["cost"] for ag in par.possible_agents]
        assert np.array_equal(info["costs"], costs) and info["cost"] == sum(costs)
        steps, done = steps + 1, term or trunc
    assert steps == SHORT and trunc
    joint.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        joint.step(np.zeros(5))


def test_one_learner_env_registered_default_and_custom_others() -> None:
    e = gymnasium.make(GYM_IDS[1], learner=1, scenario="paper_gathering", num_uavs=3, max_cycles=SHORT).unwrapped
    assert isinstance(e, OneLearnerEnv) and isinstance(e.others_policy, MPCPolicy)
    assert e.learner == "uav_1" and e.others == ["uav_0", "uav_2"]
    obs, info = e.reset(seed=0)
    assert e.observation_space.contains(obs) and "inside" in info and info["cost"] == 0.0
    obs, rew, term, trunc, info = e.step(np.zeros(2, np.float32))
    assert -e.par_env.cfg.reward_scale * sum(info[k] for k in UAV_TERMS) == pytest.approx(rew, rel=1e-12)
    assert set(info["others_rewards"]) == {"uav_0", "uav_2"}
    pursuit = gymnasium.make(GYM_IDS[1], others="pursuit", num_uavs=2, max_cycles=3).unwrapped
    assert isinstance(pursuit.others_policy, PursuitPolicy)
    with pytest.raises(ValueError, match="unknown policy"):
        gymnasium.make(GYM_IDS[1], others="nonsense", num_uavs=2)
    with pytest.raises(TypeError, match="others_policy"):
        OneLearnerEnv(num_uavs=2, max_cycles=3)
    zero = OneLearnerEnv(others_policy=CallablePolicy(lambda o: np.zeros(2)), scenario="paper_gathering",
                         num_uavs=2, max_cycles=3)
    zero.reset(seed=0)
    for _ in range(3):
        *_, term, trunc, _ = zero.step(np.zeros(2))
    assert trunc and not term
    with pytest.raises(RuntimeError, match="reset"):
        zero.step(np.zeros(2))
    with pytest.raises(ValueError, match="learner"):
        OneLearnerEnv(learner=3, others_policy=policy_factory("random"), num_uavs=3, max_cycles=SHORT)


def test_gym_views_pickle() -> None:
    one = OneLearnerEnv(others_policy=policy_factory("pursuit"), num_uavs=2, max_cycles=SHORT)
    for e in (JointControlEnv(num_uavs=2, max_cycles=SHORT), one):
        e2 = pickle.loads(pickle.dumps(e))
        assert np.array_equal(e.reset(seed=2)[0], e2.reset(seed=2)[0])


def test_gym_views_render_rgb_array() -> None:
    e = gymnasium.make(GYM_IDS[0], render_mode="rgb_array", num_uavs=2, max_cycles=SHORT)
    e.reset(seed=0)
    img = e.render()
    assert img.ndim == 3 and img.dtype == np.uint8
    e.close()


def test_registration_is_idempotent_and_pettingzoo_make_works() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        registration.register_all()
        registration.register_all()
    for env_id in GYM_IDS:
        assert env_id in gymnasium.registry
    par = pettingzoo.make("parallel", registration.PARALLEL_ID, num_uavs=2, max_cycles=SHORT)
    assert isinstance(par, FormationEnv) and par.num_uavs == 2
    aec = pettingzoo.make("aec", registration.PARALLEL_ID, num_uavs=2, max_cycles=SHORT)
    aec.reset(seed=0)
    assert aec.agent_selection == "uav_0"
    par2 = formation_env.make_parallel(num_uavs=3, max_cycles=SHORT)
    assert isinstance(par2, FormationEnv) and par2.num_uavs == 3
    with pytest.raises(ValueError, match="unknown env id"):
        formation_env.make_parallel("formation_env/Nope-v0")


def test_gymnasium_make_refuses_unknown_kwargs() -> None:
    with pytest.raises(TypeError, match="bogus"):
        gymnasium.make(GYM_IDS[0], bogus=1)
