"""The rotation fallback (docs/model.md §Guidance, "The rotation fallback"): a layout the paper's
deformation-only structure does not fly is planned again with rotation, and that plan is served
where it flies the layout; every plan the first setting flies stays that plan, bit for bit."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from formation_env import FormationConfig
from formation_env.contract import check_flown, flight_report, flown_plan, rotates
from formation_env.drawn import DRAWN_FAMILIES, draw_layout
from formation_env.dynamics import ALPHA, SA, SB, THETA, XC, YC
from formation_env.geometry import mahalanobis
from formation_env.plans import plan_key
from formation_env.scenarios import Scenario, make_scenario
from formation_env.structure_mpc import StructureMPCSettings, fallback_config, plan_structure

CFG = FormationConfig()
OFF = FormationConfig(u_theta_fallback=0.0)  # the code before the fallback: one plan, u_theta_max = 0


def _drawn(family: str, seed: int) -> Scenario:
    return draw_layout(family, np.random.default_rng([seed, DRAWN_FAMILIES.index(family)]))


#: An S-bend (gates 310 m apart, gaps offset -30 / +86 m) the flight check refused before the fallback
#: (README "500 seeds": s_bend 1003) and the fallback flies.
FALLBACK_SBEND = ("s_bend", 1003)


def test_config_key_is_validated_and_fallback_config_follows_it() -> None:
    for bad in (-0.1, float("nan"), float("inf"), 11.0):
        with pytest.raises(ValueError, match="u_theta_fallback"):
            FormationConfig(u_theta_fallback=bad)
    fb = fallback_config(CFG)
    assert fb is not None and fb.u_theta_max == CFG.u_theta_fallback and fb.u_theta_fallback == 0.0
    assert fallback_config(OFF) is None
    assert fallback_config(FormationConfig(guidance="literal")) is None
    assert fallback_config(FormationConfig(u_theta_max=CFG.u_theta_fallback)) is None  # rotates already
    # The cache tells the served plans apart.
    scen, st = make_scenario("paper_passage"), StructureMPCSettings()
    assert plan_key(scen, CFG, st) != plan_key(scen, OFF, st)


@pytest.mark.parametrize("name", ["paper_passage", "paper_gathering"])
def test_fallback_leaves_flown_plans_unchanged(name: str) -> None:
    scen = make_scenario(name)
    with_fb, without = plan_structure(scen, CFG, use_cache=False), plan_structure(scen, OFF, use_cache=False)
    assert not rotates(with_fb)
    for field in ("states", "inputs", "predictions", "costs"):
        assert np.array_equal(getattr(with_fb, field), getattr(without, field)), field
    assert with_fb.reached_step == without.reached_step


def test_fallback_flies_an_sbend_refused_before() -> None:
    """Fails on the code before the fallback: flown_plan refused this layout there."""
    scen = _drawn(*FALLBACK_SBEND)
    with pytest.raises(ValueError, match="does not fly this layout"):
        flown_plan(scen, OFF)
    plan = flown_plan(scen, CFG)
    assert rotates(plan)
    rep = check_flown(plan, scen, CFG)
    assert rep.flown and plan.reached_step is not None
    # The rotation stays within its bound; every other input within the configured ones.
    u = np.abs(plan.inputs)
    assert u[:, 2].max() <= CFG.u_theta_fallback + 1e-12 and u[:, 2].max() > 0
    assert np.all(u[:, 3:] <= np.array([CFG.u_a_max, CFG.u_b_max]) + 1e-12)
    # The served plan is the fallback config's own closed loop.
    again = plan_structure(scen, fallback_config(CFG), use_cache=False)
    assert np.array_equal(again.states, plan.states)


def test_refusal_names_the_fallback_when_neither_plan_flies() -> None:
    scen = _drawn("s_bend", 1015)  # flown neither with u_theta_max = 0 nor with the fallback
    plan = plan_structure(scen, CFG, use_cache=False)
    assert not rotates(plan) and not flight_report(plan, scen, CFG).flown
    with pytest.raises(ValueError, match=r"; its rotation fallback \(u_theta_fallback = 0.03 rad/s\) does not fly"):
        check_flown(plan, scen, CFG)
    with pytest.raises(ValueError) as e:
        check_flown(plan, scen, OFF)
    assert "fallback" not in str(e.value)


def test_uav_layer_reads_the_rotated_ellipse() -> None:
    """On a fallback plan the env's d_M and the observation's structure use theta (the rotated frame)."""
    from formation_env import parallel_env
    from formation_env.observation import decode_observation

    scen = _drawn(*FALLBACK_SBEND)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        env = parallel_env(scenario=scen, plan_cache=False)
    obs, _ = env.reset(seed=0)
    theta = env.plan.states[:, THETA]
    t_turn = int(np.argmax(np.abs(theta - theta[0]) > 0.3))  # the first step turned by more than 0.3 rad
    assert t_turn > 0
    zero = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}
    for _ in range(t_turn):
        assert env.agents
        obs, _, _, _, infos = env.step(zero)
    s, x = env.world_state()
    assert s[THETA] == theta[t_turn]
    d = mahalanobis(x[:, :2], s[[XC, YC]], s[SA], s[SB], s[THETA])
    d_unrotated = mahalanobis(x[:, :2], s[[XC, YC]], s[SA], s[SB], theta[0])
    got = np.array([infos[a]["d_M"] for a in env.possible_agents])
    np.testing.assert_allclose(got, d, rtol=1e-5)
    assert np.max(np.abs(d - d_unrotated)) > 0.05  # the check can tell the frames apart
    dec = decode_observation(np.asarray(obs[env.agents[0]]), env.cfg)  # angles relative to the UAV's heading
    np.testing.assert_allclose(np.cos(dec["structure"][0, THETA] - (s[THETA] - x[0, ALPHA])), 1.0, atol=1e-5)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_fallback_is_the_same_on_both_backends() -> None:
    scen = _drawn(*FALLBACK_SBEND).with_(max_cycles=40)
    fb = fallback_config(CFG)
    a = plan_structure(scen, fb, use_cache=False, backend="numba")
    b = plan_structure(scen, fb, use_cache=False, backend="numpy")
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)
    assert rotates(a)


def test_a_level_flown_by_the_fallback_is_served_cut_from_its_own_plan() -> None:
    """drawn_s_bend level 1's first draw is flown by the fallback only (with the family's max_cycles).
    An env with a shorter max_cycles serves that plan's first steps, also where the plan is in no
    cache (planned with the episode's 300 steps, the first plan would be served: neither reaches)."""
    from formation_env import parallel_env
    from formation_env import plans as pc

    env = parallel_env("drawn_s_bend", random_pool=[1], max_cycles=300, num_uavs=2, plan_cache=False)
    env.reset(seed=0)
    served = env.plan
    assert rotates(served) and served.T == 300 and served.reached_step is None
    pc.clear_plan_cache()
    again = env.episodes._pool.plan(env.episodes._entry(0), 1)
    for field in ("states", "inputs", "costs"):
        assert np.array_equal(getattr(again, field), getattr(served, field)), field
