"""The policy registry, the simple policies and the policy adapters."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from baselines.policies import (
    POLICY_NAMES,
    PursuitPolicy,
    RandomPolicy,
    check_policy_spec,
    make_policy,
    policy_factory,
)
from formation_env.config import FormationConfig
from formation_env.formation_v0 import FormationEnv, parallel_env
from formation_env.policy import CallablePolicy, Policy, as_policy, resolve_policy


def run_policy(policy: Policy | None, scenario: str, steps: int) -> tuple[float, float]:
    """Mean-over-agents return and the final inside fraction; ``None`` flies zero input."""
    e = parallel_env(scenario, max_cycles=steps)
    obs, _ = e.reset(seed=0)
    total, inside = 0.0, 0.0
    while e.agents:
        act = {a: np.zeros(2, np.float32) for a in e.agents} if policy is None else policy.act(obs)
        obs, rew, _, _, infos = e.step(act)
        total += float(np.mean(list(rew.values())))
        inside = float(np.mean([i["inside"] for i in infos.values()]))
    return total, inside


def test_pursuit_policy_gathers_and_beats_zero_input() -> None:
    r_p, inside_p = run_policy(PursuitPolicy(FormationConfig(), 8), "paper_gathering", 150)
    r_z, _ = run_policy(None, "paper_gathering", 150)
    assert inside_p >= 0.75 and r_p > r_z


def test_random_policy_is_seeded_by_reset_and_bounded() -> None:
    cfg = FormationConfig()
    r1, r2 = RandomPolicy(cfg, seed=4), RandomPolicy(cfg, seed=0)
    r2.reset(seed=4)
    a1, a2 = r1.act({"uav_0": None}), r2.act({"uav_0": None})
    assert np.array_equal(a1["uav_0"], a2["uav_0"])
    assert np.all(np.abs(a1["uav_0"]) <= np.asarray(cfg.uav_u_max, np.float32))


def test_adapters() -> None:
    pursuit = PursuitPolicy(FormationConfig(), 2)
    assert as_policy(pursuit) is pursuit and isinstance(pursuit, Policy) and pursuit.act({}) == {}
    wrapped = as_policy(lambda o: np.zeros(2))
    assert isinstance(wrapped, CallablePolicy)
    out = wrapped.act({"uav_0": np.zeros(5), "uav_1": np.zeros(5)})
    assert set(out) == {"uav_0", "uav_1"} and out["uav_0"].dtype == np.float32
    with pytest.raises(TypeError, match="Policy"):
        as_policy(3)  # type: ignore[arg-type]
    env = FormationEnv("paper_gathering", num_uavs=2, max_cycles=3)
    assert resolve_policy(pursuit, env) is pursuit
    assert isinstance(resolve_policy(policy_factory("pursuit"), env), PursuitPolicy)
    with pytest.raises(TypeError, match="CallablePolicy"):
        resolve_policy(lambda obs: np.zeros(2), env)


@pytest.mark.parametrize("name", ["mpc", "mpc_eq19", "random", "pursuit"])
def test_registry_builds_policies_that_act(name: str) -> None:
    env = FormationEnv("paper_gathering", num_uavs=3, max_cycles=3)
    policy = make_policy(name, env)
    assert isinstance(policy, Policy)
    if name.startswith("mpc"):
        assert policy.mode == {"mpc": "dmpc", "mpc_eq19": "eq19"}[name]
    obs, _ = env.reset(seed=0)
    policy.reset(0)
    act = policy.act(obs)
    assert set(act) == set(env.agents)
    assert all(env.action_space(a).shape == np.shape(u) for a, u in act.items())


def test_registry_errors_name_the_problem(tmp_path: Path) -> None:
    assert "rllib:CHECKPOINT_DIR" in POLICY_NAMES and "mpc_eq19" in POLICY_NAMES
    env = FormationEnv("paper_gathering", num_uavs=2, max_cycles=3)
    with pytest.raises(ValueError, match="unknown policy 'nonsense'"):
        make_policy("nonsense", env)
    with pytest.raises(TypeError, match="string"):
        make_policy(3, env)  # type: ignore[arg-type]
    with pytest.raises(FileNotFoundError, match="SB3 model not found"):
        check_policy_spec(f"sb3:{tmp_path / 'none.zip'}")
    with pytest.raises(FileNotFoundError, match="RLlib checkpoint directory not found"):
        policy_factory(f"rllib:{tmp_path / 'none'}")


def test_policy_factory_pickles() -> None:
    f = pickle.loads(pickle.dumps(policy_factory("random")))
    assert isinstance(f(FormationEnv(num_uavs=2, max_cycles=3)), RandomPolicy)
