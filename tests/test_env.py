"""Tests of the PettingZoo env, its observation encoding, the UAV step and the policies."""

from __future__ import annotations

import functools
import pickle
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

from formation_env.config import FormationConfig
from formation_env.costs import UAV_TERMS, uav_cost_terms
from formation_env.env import FormationEnv, env, parallel_env, raw_env
from formation_env.geometry import pack_polygons
from formation_env.observation import (
    FastEncoder,
    block_caches,
    decode_observation,
    encode_observations,
    num_structure_blocks,
    observation_labels,
    observation_size,
)
from formation_env.policy import CallablePolicy, Policy, PursuitPolicy, RandomPolicy, as_policy
from formation_env.simulation import (
    StepKernel,
    nearest_distances,
    points_in_convex_polygons,
    step_uavs,
    structure_step_cache,
    uav_facts,
)

SHORT = 40  # max_cycles in the checkers: keeps plans and episodes short

CASES = [
    ("paper_passage", {}),
    ("paper_gathering", {}),
    ("random", {}),
    ("paper_passage", {"num_uavs": 3}),
    ("random", {"num_uavs": 3, "weights": "paper"}),
]
CASE_IDS = ["passage", "gathering", "random", "passage-n3", "random-n3-paper"]


def zero_actions(e: FormationEnv) -> dict[str, np.ndarray]:
    return {a: np.zeros(2, np.float32) for a in e.agents}


def random_actions(e: FormationEnv, rng: np.random.Generator, scale: float = 1.0) -> dict[str, np.ndarray]:
    hi = scale * np.asarray(e.cfg.uav_u_max)
    return {a: rng.uniform(-hi, hi) for a in e.agents}


# --------------------------------------------------------------------------
# PettingZoo's own checkers
# --------------------------------------------------------------------------

@pytest.mark.parametrize(("scenario", "kwargs"), CASES, ids=CASE_IDS)
def test_pettingzoo_checkers(scenario: str, kwargs: dict[str, Any]) -> None:
    par = functools.partial(parallel_env, scenario, max_cycles=SHORT, **kwargs)
    aec = functools.partial(env, scenario, max_cycles=SHORT, **kwargs)
    parallel_api_test(par(), num_cycles=SHORT)
    api_test(aec(), num_cycles=SHORT)
    parallel_seed_test(par, num_cycles=SHORT)
    seed_test(aec, num_cycles=SHORT)
    state_test(aec(), par())
    # max_cycles_test passes its own max_cycles: give it factories without one.
    mod = SimpleNamespace(
        parallel_env=functools.partial(parallel_env, scenario, **kwargs),
        env=functools.partial(env, scenario, **kwargs),
        raw_env=functools.partial(raw_env, scenario, **kwargs),
    )
    max_cycles_test(mod)
    render_test(functools.partial(aec, render_camera="overview"))


def test_render_rgb_array_parallel_and_close_twice() -> None:
    e = parallel_env(max_cycles=SHORT, num_uavs=3, render_mode="rgb_array")
    e.reset(seed=0)
    e.step(zero_actions(e))
    img = e.render()
    assert img.shape[2] == 3 and img.dtype == np.uint8
    e.close()
    e.close()


def test_render_without_mode_returns_none() -> None:
    e = parallel_env(max_cycles=SHORT, num_uavs=2)
    e.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert e.render() is None


# --------------------------------------------------------------------------
# Determinism, rewards, state
# --------------------------------------------------------------------------

def rollout(scenario: str, seed: int, steps: int, np_global_seed: int) -> tuple[list, list]:
    np.random.seed(np_global_seed)  # the env must not depend on global numpy randomness
    e = parallel_env(scenario, max_cycles=steps + 10, num_uavs=4)
    obs, _ = e.reset(seed=seed)
    rng = np.random.default_rng(123)
    all_obs, all_rew = [obs], []
    for _ in range(steps):
        obs, rew, *_ = e.step(random_actions(e, rng))
        all_obs.append(obs)
        all_rew.append(rew)
    return all_obs, all_rew


@pytest.mark.parametrize("scenario", ["random", "paper_gathering"])
def test_multi_step_determinism(scenario: str) -> None:
    o1, r1 = rollout(scenario, seed=5, steps=50, np_global_seed=1)
    o2, r2 = rollout(scenario, seed=5, steps=50, np_global_seed=2)
    for a, b in zip(o1, o2, strict=True):
        assert all(np.array_equal(a[k], b[k]) for k in a)
    assert r1 == r2
    o3, _ = rollout(scenario, seed=6, steps=1, np_global_seed=1)
    assert not all(np.array_equal(o1[0][k], o3[0][k]) for k in o1[0])


def test_random_family_draws_layouts_from_the_pool() -> None:
    e = parallel_env("random", max_cycles=5, num_uavs=2)
    names = set()
    for seed in range(8):
        e.reset(seed=seed)
        names.add(e.layout.name)
    assert len(names) > 1 and all(n.startswith("random[") for n in names)


def test_reward_is_minus_sum_of_cost_terms_and_infos_complete() -> None:
    e = parallel_env("paper_gathering", max_cycles=SHORT, num_uavs=4)
    e.reset(seed=0)
    rng = np.random.default_rng(0)
    while e.agents:
        _, rew, _, _, infos = e.step(random_actions(e, rng, scale=3.0))
        for a, info in infos.items():
            assert set(info["cost_terms"]) == set(UAV_TERMS)
            assert -sum(info["cost_terms"].values()) == rew[a]
            assert isinstance(info["inside"], bool) and isinstance(info["in_obstacle"], bool)
            assert info["inside"] == (info["d_M"] <= 1.0)
            assert info["nearest_distance"] > 0


def test_state_layout() -> None:
    e = parallel_env("paper_gathering", max_cycles=SHORT, num_uavs=3)
    e.reset(seed=0)
    for _ in range(4):
        e.step(zero_actions(e))
    s = e.state()
    assert s.dtype == np.float32 and s.shape == e.state_space.shape == (7 + 4 * 3 + 1,)
    np.testing.assert_allclose(s[:7], e.plan.states[4], rtol=1e-6)
    np.testing.assert_allclose(s[7:19].reshape(3, 4), e._uavs, rtol=1e-6)
    assert s[-1] == pytest.approx(4 / SHORT)


def test_termination_when_structure_reaches_target() -> None:
    # A target 60 m ahead: the structure (4 m/s) reaches it long before max_cycles.
    e = parallel_env("paper_gathering", target=(160.0, 0.0), num_uavs=2, max_cycles=200)
    e.reset(seed=0)
    reached = e.plan.reached_step
    assert reached is not None and reached < 200
    for _ in range(reached):
        _, _, term, trunc, _ = e.step(zero_actions(e))
    assert all(term.values()) and not any(trunc.values()) and e.agents == []


def test_truncation_at_max_cycles() -> None:
    e = parallel_env(max_cycles=7, num_uavs=2)
    e.reset(seed=0)
    for t in range(7):
        _, _, term, trunc, _ = e.step(zero_actions(e))
        assert all(trunc.values()) == (t == 6) and not any(term.values())
    assert e.agents == []


def test_spaces_are_cached_and_shaped() -> None:
    e = parallel_env(num_uavs=5, max_cycles=SHORT)
    cfg = e.cfg
    for a in e.possible_agents:
        assert e.observation_space(a) is e.observation_space(a)
        assert e.action_space(a) is e.action_space(a)
        assert e.observation_space(a).shape == (observation_size(cfg, 5),)
        np.testing.assert_allclose(e.action_space(a).high, cfg.uav_u_max, rtol=1e-6)
    assert e.metadata["name"] == "formation_v0" and e.metadata["is_parallelizable"]


def test_out_of_bounds_actions_are_clipped() -> None:
    e1 = parallel_env(max_cycles=SHORT, num_uavs=2)
    e2 = parallel_env(max_cycles=SHORT, num_uavs=2)
    e1.reset(seed=0)
    e2.reset(seed=0)
    u_max = np.asarray(e1.cfg.uav_u_max)
    o1, r1, *_ = e1.step({a: 50 * u_max for a in e1.agents})
    o2, r2, *_ = e2.step({a: u_max for a in e2.agents})
    assert r1 == r2 and all(np.array_equal(o1[a], o2[a]) for a in o1)


# --------------------------------------------------------------------------
# Hypothesis: any finite action keeps everything finite and in its space
# --------------------------------------------------------------------------

EXTREMES = [0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, np.finfo(np.float64).max, -np.finfo(np.float64).max]
finite = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(EXTREMES))


@pytest.fixture(scope="module")
def small_env() -> FormationEnv:
    return parallel_env("paper_gathering", max_cycles=25, num_uavs=3)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), actions=st.lists(st.tuples(finite, finite), min_size=3, max_size=75))
def test_any_finite_action_keeps_everything_finite(small_env: FormationEnv, seed: int, actions: list) -> None:
    e = small_env
    obs, _ = e.reset(seed=seed)
    steps = [actions[i : i + 3] for i in range(0, len(actions) - 2, 3)]
    for step in steps:
        if not e.agents:
            break
        obs, rew, *_ = e.step({a: np.array(u) for a, u in zip(e.agents, step, strict=True)})
        assert all(np.isfinite(r) for r in rew.values())
        assert all(e.observation_space(a).contains(o) for a, o in obs.items())
        s = e.state()
        assert np.all(np.isfinite(s)) and e.state_space.contains(s)


# --------------------------------------------------------------------------
# Bad input: clear errors, and a rejected step changes nothing
# --------------------------------------------------------------------------

def _bad(kind: str, agents: list[str]) -> Any:
    ok = {a: np.zeros(2) for a in agents}
    last = agents[-1]
    if kind == "nan":
        return {**ok, last: np.array([np.nan, 0.0])}
    if kind == "inf":
        return {**ok, last: np.array([0.0, -np.inf])}
    if kind == "shape":
        return {**ok, last: np.zeros(3)}
    if kind == "scalar":
        return {**ok, last: 0.5}
    if kind == "string":
        return {**ok, last: "ab"}
    if kind == "string_array":
        return {**ok, last: np.array(["0", "1"])}
    if kind == "ragged":
        return {**ok, last: [0.0, [1.0, 2.0]]}
    if kind == "missing":
        return {a: v for a, v in ok.items() if a != last}
    if kind == "unknown":
        return {**ok, "uav_99": np.zeros(2)}
    if kind == "not_a_dict":
        return [np.zeros(2)] * len(agents)
    raise AssertionError(kind)


BAD_STEPS = {
    "nan": (ValueError, "uav_2.*finite"),
    "inf": (ValueError, "uav_2.*finite"),
    "shape": (ValueError, "uav_2.*shape"),
    "scalar": (ValueError, "uav_2.*shape"),
    "string": (TypeError, "uav_2.*numeric"),
    "string_array": (TypeError, "uav_2.*numeric"),
    "ragged": ((TypeError, ValueError), "uav_2"),
    "missing": (ValueError, "missing.*uav_2"),
    "unknown": (ValueError, "unknown.*uav_99"),
    "not_a_dict": (TypeError, "dict"),
}


@pytest.mark.parametrize("kind", list(BAD_STEPS))
def test_rejected_step_raises_and_changes_nothing(kind: str) -> None:
    exc, match = BAD_STEPS[kind]
    e, ref = (parallel_env(max_cycles=SHORT, num_uavs=3) for _ in range(2))
    e.reset(seed=4)
    ref.reset(seed=4)
    e.step(zero_actions(e))
    ref.step(zero_actions(ref))
    before = e.state()
    with pytest.raises(exc, match=match):
        e.step(_bad(kind, e.agents))
    assert np.array_equal(e.state(), before)
    # The next valid step is exactly the one of an env that never saw the bad step.
    rng1, rng2 = np.random.default_rng(1), np.random.default_rng(1)
    o1, r1, *_ = e.step(random_actions(e, rng1))
    o2, r2, *_ = ref.step(random_actions(ref, rng2))
    assert r1 == r2 and all(np.array_equal(o1[a], o2[a]) for a in o1)


def test_step_after_end_and_before_reset_raise() -> None:
    e = parallel_env(max_cycles=3, num_uavs=2)
    with pytest.raises(RuntimeError, match="reset"):
        e.step({})
    with pytest.raises(RuntimeError, match="reset"):
        e.state()
    e.reset(seed=0)
    for _ in range(3):
        e.step(zero_actions(e))
    assert e.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        e.step({})
    with pytest.raises(RuntimeError, match="reset"):
        e.step({"uav_0": np.zeros(2), "uav_1": np.zeros(2)})
    e.reset(seed=0)
    e.step(zero_actions(e))


SQUARE = [(0, 0), (1, 0), (1, 1), (0, 1)]
NON_CONVEX = [(0, 0), (100, 0), (100, 100), (50, 20), (0, 100)]


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"foo": 1}, TypeError, "foo"),
        ({"v_maxx": 7.0}, TypeError, "v_maxx.*v_max"),
        ({"scenario": "nope"}, ValueError, "nope"),
        ({"obstacles": [NON_CONVEX]}, ValueError, "convex"),
        ({"num_uavs": 0}, ValueError, "num_uavs"),
        ({"scenario": "random", "num_uavs": 0}, ValueError, "num_uavs"),
        ({"max_cycles": 0}, ValueError, "max_cycles"),
        ({"weights": "nope"}, ValueError, "weights"),
        ({"render_mode": "ansi"}, ValueError, "render_mode"),
        ({"render_camera": "side"}, ValueError, "render_camera"),
    ],
)
def test_bad_constructor_arguments(kwargs: dict[str, Any], exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        parallel_env(**kwargs)


def test_config_keys_and_custom_scenario_are_forwarded() -> None:
    e = parallel_env(obstacles=[SQUARE], target=(500.0, 0.0), num_uavs=2, max_cycles=5, v_max=7.0, w_t=5.0)
    assert e.cfg.v_max == 7.0 and e.cfg.uav_weights.w_t == 5.0
    assert e.scenario.target == (500.0, 0.0) and len(e.scenario.obstacles) == 1


def test_pickle_round_trip() -> None:
    e = parallel_env("random", num_uavs=3, max_cycles=SHORT, HP_uav=6)
    o1, _ = e.reset(seed=3)
    e2 = pickle.loads(pickle.dumps(e))
    o2, _ = e2.reset(seed=3)
    assert e2.cfg == e.cfg and all(np.array_equal(o1[a], o2[a]) for a in o1)
    r1 = e.step(zero_actions(e))[1]
    r2 = e2.step(zero_actions(e2))[1]
    assert r1 == r2


# --------------------------------------------------------------------------
# Observation encoding
# --------------------------------------------------------------------------

def test_observation_layout_and_decode_errors() -> None:
    cfg = FormationConfig()
    assert observation_size(cfg, 8) == 1 + 8 * 11 + 4 * 7 == len(observation_labels(cfg, 8))
    with pytest.raises(ValueError, match="length"):
        decode_observation(np.zeros(10), cfg, 8)


def test_decoded_cost_terms_equal_world_frame_terms() -> None:
    """J_d is invariant under rigid motion: the decoded egocentric view gives the reward's terms."""
    e = parallel_env("paper_gathering", max_cycles=SHORT, num_uavs=5)
    e.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(6):
        actions = random_actions(e, rng)
        obs, _, _, _, infos = e.step(actions)
    for a, o in obs.items():
        d = decode_observation(o, e.cfg, e.num_uavs)
        terms = uav_cost_terms(
            d["own"][None], d["structure"][:1], d["others"], np.asarray(actions[a])[None], e.cfg,
            time_weights=np.ones(1),
        )
        for k in UAV_TERMS:
            assert float(terms[k]) == pytest.approx(infos[a]["cost_terms"][k], rel=1e-4, abs=1e-4), k


def test_decode_inverts_encode_batch_first() -> None:
    cfg = FormationConfig()
    rng = np.random.default_rng(0)
    B, N, K = 3, 4, cfg.HP_uav + 1
    uavs = np.column_stack([rng.uniform(-300, 300, (B * N, 2)), rng.uniform(2, 6, B * N),
                            rng.uniform(-np.pi, np.pi, B * N)]).reshape(B, N, 4)
    # A structure moving straight at 4 m/s along alpha_c, with theta and axes fixed.
    alpha_c = rng.uniform(-np.pi, np.pi, (B, 1))
    steps = np.arange(K)[None, :]
    blocks = np.zeros((B, K, 7))
    blocks[..., 0], blocks[..., 1] = 4 * steps * np.cos(alpha_c), 4 * steps * np.sin(alpha_c)
    blocks[..., 2], blocks[..., 3], blocks[..., 4], blocks[..., 5], blocks[..., 6] = 4.0, alpha_c, 0.3, 150, 80
    obs = encode_observations(uavs, blocks, cfg)
    assert obs.shape == (B, N, observation_size(cfg, N)) and obs.dtype == np.float32
    d = decode_observation(obs, cfg, N)
    assert d["structure"].shape == (B, N, K, 7) and d["others"].shape == (B, N, N - 1, 2)
    np.testing.assert_allclose(d["v"], uavs[..., 2], rtol=1e-6)
    np.testing.assert_allclose(d["structure"][..., 2], 4.0, atol=1e-3)  # v_c recovered from the centres
    np.testing.assert_allclose(d["structure"][..., 5:], np.broadcast_to([150.0, 80.0], (B, N, K, 2)), rtol=1e-6)
    rel = np.angle(np.exp(1j * (alpha_c[:, None, :] - uavs[..., 3:4])))
    np.testing.assert_allclose(d["structure"][..., 3], np.broadcast_to(rel, (B, N, K)), atol=1e-5)
    # Others are sorted nearest first, and distances are preserved.
    dist = np.hypot(d["others"][..., 0], d["others"][..., 1])
    assert np.all(np.diff(dist, axis=-1) >= -1e-3)
    world = np.sort(np.hypot(*(uavs[:, :, None, :2] - uavs[:, None, :, :2]).transpose(3, 0, 1, 2)), -1)[..., 1:]
    np.testing.assert_allclose(dist, world, rtol=1e-5)


# --------------------------------------------------------------------------
# Batch-first simulation core
# --------------------------------------------------------------------------

def test_points_in_convex_polygons() -> None:
    square = np.array([SQUARE], float)
    tri = np.array([[(2, 0), (3, 0), (2, 1), (2, 1)]], float)  # padded with a repeated vertex
    polys = np.concatenate([square, tri], 0)
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [1.0, 0.5], [2.2, 0.2], [2.9, 0.9]])
    np.testing.assert_array_equal(points_in_convex_polygons(pts, polys), [True, False, True, True, False])
    assert not points_in_convex_polygons(pts, np.zeros((0, 3, 2))).any()


def test_nearest_distances_single_uav_is_inf() -> None:
    assert np.isinf(nearest_distances(np.zeros((2, 1, 4)))).all()


def test_step_uavs_batch_matches_single() -> None:
    cfg = FormationConfig()
    rng = np.random.default_rng(1)
    states = np.concatenate([rng.uniform(-100, 100, (3, 4, 2)), np.full((3, 4, 1), 4.0),
                             rng.uniform(-3, 3, (3, 4, 1))], -1)
    actions = rng.uniform(-2, 2, (3, 4, 2))
    structure = np.tile([0.0, 0.0, 4.0, 0.0, 1.5, 200.0, 100.0], (3, 1))
    obstacles = np.array([SQUARE], float) * 50
    batch = step_uavs(states, actions, structure, cfg, obstacles)
    for b in range(3):
        one = step_uavs(states[b : b + 1], actions[b : b + 1], structure[b : b + 1], cfg, obstacles)
        np.testing.assert_array_equal(one.states[0], batch.states[b])
        for k in UAV_TERMS:
            np.testing.assert_array_equal(one.cost_terms[k][0], batch.cost_terms[k][b])
        np.testing.assert_array_equal(one.facts.in_obstacle[0], batch.facts.in_obstacle[b])
    assert np.all(np.abs(batch.actions) <= np.asarray(cfg.uav_u_max))


# --------------------------------------------------------------------------
# Policies
# --------------------------------------------------------------------------

def run_policy(policy: Policy | None, scenario: str, steps: int) -> tuple[float, float]:
    e = parallel_env(scenario, max_cycles=steps)
    obs, _ = e.reset(seed=0)
    total, inside = 0.0, 0.0
    while e.agents:
        act = zero_actions(e) if policy is None else policy.act(obs)
        obs, rew, _, _, infos = e.step(act)
        total += float(np.mean(list(rew.values())))
        inside = float(np.mean([i["inside"] for i in infos.values()]))
    return total, inside


def test_pursuit_policy_gathers_and_beats_zero_input() -> None:
    cfg = FormationConfig()
    pursuit = PursuitPolicy(cfg, 8)
    r_p, inside_p = run_policy(pursuit, "paper_gathering", 150)
    r_z, _ = run_policy(None, "paper_gathering", 150)
    assert inside_p >= 0.75 and r_p > r_z


def test_policy_adapters() -> None:
    cfg = FormationConfig()
    pursuit = PursuitPolicy(cfg, 2)
    assert as_policy(pursuit) is pursuit and isinstance(pursuit, Policy)
    wrapped = as_policy(lambda o: np.zeros(2))
    assert isinstance(wrapped, CallablePolicy)
    out = wrapped.act({"uav_0": np.zeros(5), "uav_1": np.zeros(5)})
    assert set(out) == {"uav_0", "uav_1"} and out["uav_0"].dtype == np.float32
    with pytest.raises(TypeError, match="Policy"):
        as_policy(3)
    r1, r2 = RandomPolicy(cfg, seed=4), RandomPolicy(cfg, seed=0)
    r2.reset(seed=4)
    a1, a2 = r1.act({"uav_0": None}), r2.act({"uav_0": None})
    assert np.array_equal(a1["uav_0"], a2["uav_0"])
    assert np.all(np.abs(a1["uav_0"]) <= np.asarray(cfg.uav_u_max, np.float32))
    assert pursuit.act({}) == {}


# --------------------------------------------------------------------------
# The env's fast step path (StepKernel, FastEncoder) is the reference, bit for bit
# --------------------------------------------------------------------------

def _facts_dict(f: Any, i: int) -> dict[str, Any]:
    return {"inside": bool(f.inside[0, i]), "d_M": float(f.d_M[0, i]),
            "nearest_distance": float(f.nearest_distance[0, i]), "in_obstacle": bool(f.in_obstacle[0, i])}


def _reference_blocks(e: FormationEnv, t: int) -> np.ndarray:
    H, plan = e.cfg.HP_uav, e.plan
    pred = plan.predicted(t, H) if t < plan.T else plan.predicted(plan.T - 1, H + 1)[1:]
    return np.concatenate([plan.states[t][None], pred], 0)


def _reference_step(e: FormationEnv, actions: dict[str, Any]) -> tuple[dict, dict, dict, np.ndarray]:
    """FormationEnv.step written with the batch-first reference functions (step_uavs,
    encode_observations): observations, rewards, infos and the new UAV states."""
    u = np.stack([np.asarray(actions[a], np.float64) for a in e.agents])
    t = e._t + 1
    structure = e.plan.states[t]
    res = step_uavs(e._uavs[None], u[None], structure[None], e.cfg, e.layout.packed_obstacles)
    obs = encode_observations(res.states, _reference_blocks(e, t)[None], e.cfg)[0]
    rewards, infos = {}, {}
    for i, a in enumerate(e.agents):
        terms = {k: float(res.cost_terms[k][0, i]) for k in UAV_TERMS}
        rewards[a] = -sum(terms.values())
        infos[a] = {"cost_terms": terms, **_facts_dict(res.facts, i)}
    return {a: obs[i] for i, a in enumerate(e.agents)}, rewards, infos, res.states[0]


def _assert_same_obs(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    for a in want:
        assert got[a].dtype == np.float32 and got[a].shape == want[a].shape
        assert np.array_equal(got[a], want[a]), a


def _assert_same_infos(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    for a in want:
        assert list(got[a]) == list(want[a]) and got[a] == want[a], a
        assert [type(v) for v in got[a].values()] == [type(v) for v in want[a].values()]


@pytest.mark.parametrize(
    ("scenario", "kwargs"),
    [
        ("paper_passage", {}),
        ("paper_gathering", {"num_uavs": 3, "dt": 0.5}),
        ("random", {"num_uavs": 2, "weights": "paper"}),
        ("paper_passage", {"num_uavs": 1}),
        ("paper_passage", {"num_uavs": 4, "HP_uav": 12, "obstacles": []}),
    ],
    ids=["passage", "gathering-n3-dt", "random-n2", "passage-n1", "no-obstacles-H12"],
)
def test_env_step_equals_reference_functions(scenario: str, kwargs: dict[str, Any]) -> None:
    e = parallel_env(scenario, max_cycles=SHORT, **kwargs)
    rng = np.random.default_rng(7)
    for episode in range(2):
        obs, infos = e.reset(seed=episode)
        ref_obs = encode_observations(e._uavs[None], _reference_blocks(e, 0)[None], e.cfg)[0]
        ref_facts = uav_facts(e._uavs[None], e.plan.states[0][None], e.layout.packed_obstacles)
        _assert_same_obs(obs, {a: ref_obs[i] for i, a in enumerate(e.agents)})
        _assert_same_infos(infos, {a: _facts_dict(ref_facts, i) for i, a in enumerate(e.agents)})
        while e.agents:  # to truncation: the last step observes the plan's final state
            kinds = [np.float32, np.float64, list]
            actions = {a: kinds[i % 3](random_actions(e, rng, scale=2.0)[a]) for i, a in enumerate(e.agents)}
            want_obs, want_rew, want_infos, want_states = _reference_step(e, actions)
            got_obs, got_rew, _, _, got_infos = e.step(actions)
            _assert_same_obs(got_obs, want_obs)
            assert got_rew == want_rew
            _assert_same_infos(got_infos, want_infos)
            assert np.array_equal(e._uavs, want_states)


def _random_uavs(rng: np.random.Generator, n: int, obstacles: np.ndarray) -> np.ndarray:
    x = np.concatenate([rng.uniform(-300, 300, (n, 2)), rng.uniform(2, 6, (n, 1)), rng.uniform(-4, 4, (n, 1))], 1)
    if n >= 3:
        x[1, :2] = x[0, :2]  # a tie in the distances (the encoding keeps agent order)
        x[2, :2] = x[0, :2] + [3.0, -4.0]
    if n >= 4:
        x[3, :2] = 1e6  # far away: observation entries are clipped
    if n >= 5 and len(obstacles):
        x[4, :2] = obstacles[0, 0]  # on an obstacle vertex (inside, on the edge)
    return x


@pytest.mark.parametrize("n", [1, 2, 3, 8])
@pytest.mark.parametrize("dt", [1.0, 0.4])
@pytest.mark.parametrize("with_obstacles", [True, False])
def test_step_kernel_and_fast_encoder_equal_the_reference(n: int, dt: float, with_obstacles: bool) -> None:
    cfg = FormationConfig(dt=dt)
    rng = np.random.default_rng(n)
    polys = [np.array(SQUARE, float) * 60 + [20, -30], [(-200, -10), (-120, -40), (-150, 60)]]
    obstacles = pack_polygons(polys if with_obstacles else [])
    kernel, encoder = StepKernel(cfg, n, obstacles), FastEncoder(cfg, n)
    K = num_structure_blocks(cfg)
    for _ in range(20):
        x = _random_uavs(rng, n, obstacles)
        blocks = np.concatenate([rng.uniform(-150, 150, (K, 2)), rng.uniform(2, 5, (K, 1)),
                                 rng.uniform(-4, 4, (K, 2)), rng.uniform(20, 200, (K, 2))], 1)
        s = blocks[0]
        consts = structure_step_cache(s, blocks[:, :2], obstacles)
        k0 = kernel.facts(x, consts)
        ref_f = uav_facts(x[None], s[None], obstacles)
        for name in ("d_M", "inside", "nearest_distance", "in_obstacle"):
            assert np.array_equal(getattr(k0.uav_facts(), name), getattr(ref_f, name)), name
        obs = encoder.encode(k0.states, k0.rot, k0.vec, k0.dist, block_caches(blocks[None], cfg)[0])
        ref_obs = encode_observations(x[None], blocks[None], cfg)[0]
        assert obs.dtype == np.float32 and np.array_equal(obs, ref_obs)
        u = rng.uniform(-3, 3, (n, 2))  # out of bounds too: clipped
        k1 = kernel.step(k0, u, consts)
        ref = step_uavs(x[None], u[None], s[None], cfg, obstacles)
        assert np.array_equal(k1.states, ref.states[0])
        for name in UAV_TERMS:
            assert np.array_equal(k1.terms[name], ref.cost_terms[name]), name
        for name in ("d_M", "inside", "nearest_distance", "in_obstacle"):
            assert np.array_equal(getattr(k1.uav_facts(), name), getattr(ref.facts, name)), name
    if with_obstacles and n >= 5:
        assert k0.in_obstacle[4]


@pytest.mark.parametrize("kind", ["float32", "float64", "list", "tuple", "int", "bool", "float16", "mixed", "order"])
def test_fast_and_per_agent_action_checks_agree(kind: str) -> None:
    """Actions the fast validation path takes and those it hands to the per-agent checks give
    the same step as the same actions as float64 arrays."""
    e, ref = (parallel_env(max_cycles=SHORT, num_uavs=4) for _ in range(2))
    e.reset(seed=2)
    ref.reset(seed=2)
    rng = np.random.default_rng(3)
    for _ in range(3):
        base = {a: rng.uniform(-2, 2, 2).round(1) for a in e.agents}
        conv = {
            "float32": lambda v: v.astype(np.float32), "float64": lambda v: v, "list": lambda v: v.tolist(),
            "tuple": lambda v: tuple(v.tolist()), "int": lambda v: v.round().astype(int),
            "bool": lambda v: v > 0, "float16": lambda v: v.astype(np.float16), "order": lambda v: v,
        }
        if kind == "mixed":
            fns = [conv["float32"], conv["list"], conv["int"], conv["float16"]]
            actions = {a: fns[i](v) for i, (a, v) in enumerate(base.items())}
        else:
            actions = {a: conv[kind](v) for a, v in base.items()}
        if kind == "order":
            actions = dict(reversed(list(actions.items())))
        as_f64 = {a: np.asarray(actions[a], np.float64) for a in ref.agents}
        o1, r1, *_, i1 = e.step(actions)
        o2, r2, *_, i2 = ref.step(as_f64)
        assert r1 == r2 and i1 == i2 and all(np.array_equal(o1[a], o2[a]) for a in o1)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_fast_path_non_finite_action_names_the_agent(dtype: type, bad: float) -> None:
    e = parallel_env(max_cycles=SHORT, num_uavs=3)
    e.reset(seed=0)
    before = e.state()
    actions = {a: np.zeros(2, dtype) for a in e.agents}
    actions["uav_1"] = np.array([0.5, bad], dtype)
    with pytest.raises(ValueError, match="'uav_1' must be finite"):
        e.step(actions)
    assert np.array_equal(e.state(), before)
    # Huge finite actions are valid (clipped).
    big = np.finfo(np.float64).max
    e.step({a: np.array([big, big]) for a in e.agents})
    assert np.all(np.isfinite(e.state()))
