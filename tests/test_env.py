"""Tests of the PettingZoo env, its observation encoding and the UAV step (the policies: test_policies.py)."""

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

import formation_env
from formation_env.config import FormationConfig
from formation_env.costs import UAV_TERMS, uav_cost_terms
from formation_env.dynamics import clip_uav_input, uav_step
from formation_env.formation_v0 import INFO_KEYS, FormationEnv, env, parallel_env, raw_env
from formation_env.geometry import pack_polygons
from formation_env.observation import (
    closest_points_on_polygons,
    decode_observation,
    encode_observations,
    observation_bounds,
    observation_labels,
    observation_size,
)
from formation_env.scenarios import make_scenario
from formation_env.simulator import (
    nearest_distances,
    points_in_convex_polygons,
    safety_cost,
    step_cost_terms,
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


def test_max_cycles_test_takes_the_module() -> None:
    assert formation_env.env is formation_env.formation_v0.env
    max_cycles_test(formation_env.formation_v0)


def test_render_accepts_and_ignores_extra_arguments() -> None:
    """RLlib's ParallelPettingZooEnv.render() passes an argument."""
    e = parallel_env(max_cycles=SHORT, num_uavs=2, render_mode="rgb_array")
    e.reset(seed=0)
    assert np.array_equal(e.render("rgb_array"), e.render())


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


INFO_TYPES = {**dict.fromkeys(UAV_TERMS, float), "cost": float, "inside": bool, "d_M": float,
              "nearest_distance": float, "in_obstacle": bool}


def _check_flat_infos(infos: dict[str, dict[str, Any]], cfg: FormationConfig) -> None:
    for info in infos.values():
        assert list(info) == list(INFO_KEYS) == list(INFO_TYPES)
        assert all(type(info[k]) is t for k, t in INFO_TYPES.items()), info
        assert info["inside"] == (info["d_M"] <= 1.0)
        assert info["cost"] == (info["nearest_distance"] < cfg.d1) + info["in_obstacle"]


@pytest.mark.parametrize("reward_scale", [1.0, 0.01])
def test_reward_is_minus_scaled_sum_of_cost_terms_and_infos_flat(reward_scale: float) -> None:
    e = parallel_env("paper_gathering", max_cycles=SHORT, num_uavs=4, reward_scale=reward_scale)
    _, infos = e.reset(seed=0)
    _check_flat_infos(infos, e.cfg)
    assert all(info[k] == 0.0 for info in infos.values() for k in (*UAV_TERMS, "cost"))
    rng = np.random.default_rng(0)
    while e.agents:
        _, rew, _, _, infos = e.step(random_actions(e, rng, scale=3.0))
        _check_flat_infos(infos, e.cfg)
        for a, info in infos.items():
            assert rew[a] == -reward_scale * (info["J_t"] + info["J_col"] + info["J_n1"] + info["J_n2"] + info["J_u"])
            assert info["nearest_distance"] > 0


def test_cost_counts_close_pairs_and_obstacle_hits() -> None:
    # Two UAVs 3 m apart inside a square obstacle: cost 1 + 1 each; a third one far and free: 0.
    scen = make_scenario("paper_gathering", obstacles=[[(-50, -50), (50, -50), (50, 50), (-50, 50)]], num_uavs=3,
                         uav_start=[(0.0, 0.0, 4.0, 0.0), (0.0, 3.0, 4.0, 0.0), (100.0, 300.0, 4.0, 0.0)])
    e = parallel_env(scen, max_cycles=SHORT, guidance="literal")  # the structure's guidance plays no part here
    _, infos = e.reset(seed=0)
    _, _, _, _, infos = e.step(zero_actions(e))
    assert [infos[a]["cost"] for a in e.possible_agents] == [2.0, 2.0, 0.0]


def test_state_layout() -> None:
    e = parallel_env("paper_gathering", max_cycles=SHORT, num_uavs=3)
    e.reset(seed=0)
    for _ in range(4):
        e.step(zero_actions(e))
    s = e.state()
    assert s.dtype == np.float32 and s.shape == e.state_space.shape == (7 + 4 * 3 + 1,)
    np.testing.assert_allclose(s[:7], e.plan.states[4], rtol=1e-6)
    np.testing.assert_allclose(s[7:19].reshape(3, 4), e.world_state()[1], rtol=1e-6)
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
        assert e.observation_space(a).shape == (observation_size(cfg),) == (136,)
        low, high = observation_bounds(cfg)
        assert np.array_equal(e.observation_space(a).low, low) and np.array_equal(e.observation_space(a).high, high)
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
    with pytest.raises(RuntimeError, match="reset"):
        e.t  # noqa: B018
    e.reset(seed=0)
    assert e.t == 0
    for _ in range(3):
        e.step(zero_actions(e))
    assert e.agents == [] and e.t == 3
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
    assert observation_size(cfg, 8) == 1 + 8 * 11 + 5 * 7 + 3 * 4 == len(observation_labels(cfg)) == 136
    assert observation_size(FormationConfig(neighbours=2, obstacle_slots=0), 16) == 1 + 88 + 10
    with pytest.raises(ValueError, match="length"):
        decode_observation(np.zeros(10), cfg, 8)


@pytest.mark.parametrize("num_uavs", [1, 3, 8, 12])
def test_observation_length_is_independent_of_the_team_size(num_uavs: int) -> None:
    e = parallel_env("paper_passage", max_cycles=SHORT, num_uavs=num_uavs, neighbours=4)
    obs, _ = e.reset(seed=1)
    obs, *_ = e.step(zero_actions(e))
    d = decode_observation(np.stack(list(obs.values())), e.cfg, num_uavs)
    assert all(o.shape == (1 + 88 + 20 + 12,) for o in obs.values())
    filled = min(4, num_uavs - 1)
    assert d["others_mask"].sum(-1).tolist() == [filled] * num_uavs
    assert np.all(np.isinf(d["others"][:, filled:])) and np.all(d["others_vel"][:, filled:] == 0)
    assert all(e.observation_space(a).contains(o) for a, o in obs.items())


def test_obstacle_slots_hold_closest_points_nearest_first() -> None:
    cfg = FormationConfig(obstacle_slots=3)
    square = [(-50.0, -50.0), (50.0, -50.0), (50.0, 50.0), (-50.0, 50.0)]
    far = [(300.0, -20.0), (340.0, -20.0), (320.0, 20.0)]
    polys = pack_polygons([np.array(far), np.array(square)])
    # UAV 0 inside the square, heading north; UAV 1 at (100, 0) heading east.
    uavs = np.array([[[0.0, 10.0, 4.0, np.pi / 2], [100.0, 0.0, 4.0, 0.0]]])
    blocks = np.tile([0.0, 0.0, 4.0, 0.0, 0.0, 200.0, 100.0], (1, cfg.HP_uav + 1, 1))
    d = decode_observation(encode_observations(uavs, blocks, cfg, polys), cfg)
    pts, mask = d["obstacle_points"][0], d["obstacle_mask"][0]
    assert mask.tolist() == [[True, True, False]] * 2
    np.testing.assert_allclose(pts[0, 0], [0.0, 0.0])  # inside: the agent itself
    np.testing.assert_allclose(pts[0, 1], [-30.0, -300.0], atol=1e-3)  # corner (300, -20), agent heading north
    np.testing.assert_allclose(pts[1, 0], [-50.0, 0.0], atol=1e-4)  # the square's east edge
    np.testing.assert_allclose(pts[1, 1], [200.0, -20.0], atol=1e-4)  # the triangle's corner
    q, dist = closest_points_on_polygons(uavs[0, :, :2], polys)
    assert dist[0, 1] == 0.0 and np.array_equal(q[0, 1], uavs[0, 0, :2])


def test_observations_are_clipped_to_the_declared_bounds() -> None:
    cfg = FormationConfig()
    uavs = np.array([[[5000.0, 0.0, 6.0, 0.0], [0.0, 0.0, 2.0, np.pi]]])
    blocks = np.tile([0.0, 0.0, 4.0, 0.0, 0.0, 900.0, 100.0], (1, cfg.HP_uav + 1, 1))
    obs = encode_observations(uavs, blocks, cfg)
    low, high = observation_bounds(cfg)
    assert np.all(obs >= low) and np.all(obs <= high)
    assert obs[0, 0, 1] == -5.0 and obs[0, 0, 5] == 2.0 and obs[0, 1, 5] == 2.0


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
            assert float(terms[k]) == pytest.approx(infos[a][k], rel=1e-4, abs=1e-4), k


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
    assert d["structure"].shape == (B, N, K, 7) and d["others"].shape == (B, N, cfg.neighbours, 2)
    assert d["others_mask"].shape == (B, N, cfg.neighbours) and d["obstacle_mask"].shape == (B, N, 4)
    assert np.all(d["others_mask"][..., : N - 1]) and not np.any(d["others_mask"][..., N - 1 :])
    assert not np.any(d["obstacle_mask"])
    d["others"] = d["others"][..., : N - 1, :]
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


# --------------------------------------------------------------------------
# The env's step equals the numpy reference functions
# --------------------------------------------------------------------------

def _reference_blocks(e: FormationEnv, t: int) -> np.ndarray:
    H, plan = e.cfg.HP_uav, e.plan
    pred = plan.predicted(t, H) if t < plan.T else plan.predicted(plan.T - 1, H + 1)[1:]
    return np.concatenate([plan.states[t][None], pred], 0)


def _reference_infos(e: FormationEnv, terms: dict, facts: Any) -> dict[str, dict[str, Any]]:
    cost = safety_cost(facts, e.cfg)
    out = {}
    for i, a in enumerate(e.possible_agents):
        out[a] = {**{k: float(terms[k][0, i]) for k in UAV_TERMS}, "cost": float(cost[0, i]),
                  "inside": bool(facts.inside[0, i]), "d_M": float(facts.d_M[0, i]),
                  "nearest_distance": float(facts.nearest_distance[0, i]), "in_obstacle": bool(facts.in_obstacle[0, i])}
    return out


def _reference_step(e: FormationEnv, actions: dict[str, Any]) -> tuple[dict, dict, dict, np.ndarray]:
    """FormationEnv.step written with the batch-first reference functions: observations,
    rewards, infos and the new UAV states."""
    u = np.stack([np.asarray(actions[a], np.float64) for a in e.agents])
    t = e.t + 1
    structure = e.plan.states[t]
    obstacles = e.layout.packed_obstacles
    applied = clip_uav_input(u, e.cfg)
    new = uav_step(e.world_state()[1], applied, e.cfg)[None]
    terms = step_cost_terms(new, applied[None], structure[None], e.cfg)
    facts = uav_facts(new, structure[None], obstacles)
    obs = encode_observations(new, _reference_blocks(e, t)[None], e.cfg, obstacles)[0]
    infos = _reference_infos(e, terms, facts)
    rewards = {a: -e.cfg.reward_scale * sum(infos[a][k] for k in UAV_TERMS) for a in e.agents}
    return {a: obs[i] for i, a in enumerate(e.agents)}, rewards, infos, new[0]


def _assert_close_obs(got: dict, want: dict) -> None:
    """Equal up to one float32 rounding step (the compiled kernel may round differently in the last bit)."""
    assert list(got) == list(want)
    for a in want:
        assert got[a].dtype == np.float32 and got[a].shape == want[a].shape
        np.testing.assert_allclose(got[a], want[a], rtol=1e-6, atol=1e-6, err_msg=a)


def _assert_close_infos(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    for a in want:
        assert list(got[a]) == list(want[a]), a
        assert [type(v) for v in got[a].values()] == [type(v) for v in want[a].values()]
        for k, v in want[a].items():
            assert got[a][k] == pytest.approx(v, rel=1e-12, abs=1e-12), (a, k)


@pytest.mark.parametrize(
    ("scenario", "kwargs"),
    [
        ("paper_passage", {}),
        ("paper_gathering", {"num_uavs": 3, "dt": 0.5, "reward_scale": 0.1}),
        ("random", {"num_uavs": 2, "weights": "paper", "obstacle_slots": 1}),
        ("paper_passage", {"num_uavs": 1}),
        ("paper_passage", {"num_uavs": 4, "HP_uav": 12, "obstacles": [], "neighbours": 2}),
    ],
    ids=["passage", "gathering-n3-dt", "random-n2", "passage-n1", "no-obstacles-H12"],
)
def test_env_step_equals_reference_functions(scenario: str, kwargs: dict[str, Any]) -> None:
    e = parallel_env(scenario, max_cycles=SHORT, **kwargs)
    rng = np.random.default_rng(7)
    for episode in range(2):
        obs, infos = e.reset(seed=episode)
        obstacles = e.layout.packed_obstacles
        uavs = e.world_state()[1]
        ref_obs = encode_observations(uavs[None], _reference_blocks(e, 0)[None], e.cfg, obstacles)[0]
        ref_facts = uav_facts(uavs[None], e.plan.states[0][None], obstacles)
        zeros = dict.fromkeys(UAV_TERMS, np.zeros((1, e.num_uavs)))
        _assert_close_obs(obs, {a: ref_obs[i] for i, a in enumerate(e.agents)})
        want = _reference_infos(e, zeros, ref_facts)
        _assert_close_infos(infos, {a: {**w, "cost": 0.0} for a, w in want.items()})
        while e.agents:  # to truncation: the last step observes the plan's final state
            kinds = [np.float32, np.float64, list]
            actions = {a: kinds[i % 3](random_actions(e, rng, scale=2.0)[a]) for i, a in enumerate(e.agents)}
            want_obs, want_rew, want_infos, want_states = _reference_step(e, actions)
            got_obs, got_rew, _, _, got_infos = e.step(actions)
            _assert_close_obs(got_obs, want_obs)
            assert list(got_rew) == list(want_rew)
            assert all(got_rew[a] == pytest.approx(want_rew[a], rel=1e-12, abs=1e-12) for a in want_rew)
            _assert_close_infos(got_infos, want_infos)
            np.testing.assert_allclose(e.world_state()[1], want_states, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", ["float32", "float64", "list", "tuple", "int", "float16", "mixed", "order"])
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
            "float16": lambda v: v.astype(np.float16), "order": lambda v: v,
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


@pytest.mark.parametrize("how", ["all", "one"])
def test_bool_actions_are_rejected(how: str) -> None:
    e = parallel_env(max_cycles=SHORT, num_uavs=3)
    e.reset(seed=0)
    before = e.state()
    actions = {a: np.array([True, False]) if how == "all" or a == "uav_1" else np.zeros(2) for a in e.agents}
    with pytest.raises(TypeError, match=r"uav_\d.*numeric"):
        e.step(actions)
    assert np.array_equal(e.state(), before)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.array([True, True]), np.zeros(3)])
def test_aec_checks_each_action_at_its_own_turn(bad: np.ndarray) -> None:
    aec = env(max_cycles=SHORT, num_uavs=3)
    aec.reset(seed=0)
    assert aec.agent_selection == "uav_0"
    with pytest.raises((TypeError, ValueError), match="uav_0"):
        aec.step(bad)
    assert aec.agent_selection == "uav_0"  # nothing was stored: uav_0 acts again
    ref = env(max_cycles=SHORT, num_uavs=3)
    ref.reset(seed=0)
    for e in (aec, ref):
        for _ in e.agents:
            e.step(np.zeros(2, np.float32))
    assert all(np.array_equal(aec.observe(a), ref.observe(a)) for a in aec.agents)


def test_env_build_rejects_a_walled_in_target_naming_the_obstacles():
    """No gap wide enough: the error comes when the env is built, not as a silent stall."""
    ring = [[[1700, 250], [2250, 250], [2250, 400], [1700, 400]],
            [[2300, -250], [2450, -250], [2450, 250], [2300, 250]],
            [[1750, -400], [2300, -400], [2300, -250], [1750, -250]],
            [[1550, -200], [1700, -200], [1700, 300], [1550, 300]]]
    with pytest.raises(ValueError, match="blocked by obstacle 0, obstacle 1, obstacle 2, obstacle 3"):
        FormationEnv("paper_passage", obstacles=ring)
    FormationEnv("paper_passage", obstacles=ring, guidance="literal")  # eq. 7 as written plans without a path


def test_random_family_flies_the_drawn_route_and_covers_it():
    """Each reset takes the drawn layout's start, target and obstacles (routes point anywhere)."""
    from formation_env.layouts import family_max_cycles
    from formation_env.scenarios import random_layout

    e = FormationEnv("random", random_pool=(3, 11))
    assert e.max_cycles == family_max_cycles()
    seen = set()
    for seed in range(6):
        e.reset(seed=seed)
        drawn = random_layout(int(e.layout.name[7:-1]))
        assert (e.layout.start, e.layout.target) == (drawn.start, drawn.target)
        assert all(np.array_equal(p, q) for p, q in zip(e.layout.obstacles, drawn.obstacles, strict=True))
        assert e.plan.reached_step is not None  # the family's max_cycles covers the route
        seen.add(e.layout.name)
    assert seen == {"random[3]", "random[11]"}
