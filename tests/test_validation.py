"""Input validation (issue 9, docs/model.md §Validation).

1. Every bad input gets a clear error when the env is built (the message names
   the key and the value), the caller's arrays are copied, and the scattered
   start always terminates.
2. A hypothesis fuzz over configs, scenarios and actions: finite outputs,
   observations inside their space, ``-reward == reward_scale * sum(J terms)``,
   clear errors for invalid input, and nothing changed by a rejected step.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_env import FormationEnv
from formation_env.config import (
    COORD_LIMIT,
    FIELD_RULES,
    FormationConfig,
    StructureWeights,
    UAVWeights,
)
from formation_env.plans import UAV_ONLY_FIELDS
from formation_env.scenarios import (
    MAX_CYCLES_LIMIT,
    OBSTACLE_LIMIT,
    SCATTER_RELAXATIONS,
    VERTEX_LIMIT,
    Scenario,
    _scattered,
    make_scenario,
)

NAN, INF = float("nan"), float("inf")
SQUARE = [[400.0, -50.0], [500.0, -50.0], [500.0, 50.0], [400.0, 50.0]]
TERMS = ("J_t", "J_col", "J_n1", "J_n2", "J_u")
CONFIG_FIELDS = [f.name for f in dataclasses.fields(FormationConfig) if not f.name.endswith("_weights")]
WEIGHT_FIELDS = [f.name for cls in (StructureWeights, UAVWeights) for f in dataclasses.fields(cls)]


def _json(tmp_path, **fields):
    path = tmp_path / "scen.json"
    path.write_text(json.dumps({"target": [800, 0], **fields}))
    return path


def _mp():
    return shapely.MultiPolygon([shapely.box(0, 0, 10, 10), shapely.box(20, 0, 30, 10)])


# (label, env/scenario builder, key the message must name, value text it must show).
# Each builds the env (or the scenario), so each error must come at build time.
ISSUE_INPUTS = [
    # 1. reset() never returned
    ("d1=inf", lambda p: FormationEnv("paper_gathering", d1=INF), "d1", "inf"),
    ("d2=inf", lambda p: FormationEnv("paper_gathering", d2=INF), "d2", "inf"),
    ("scatter=0", lambda p: Scenario(uav_start="scattered", scatter=0.0, num_uavs=3), "scatter", "0.0"),
    # 2. non-finite config values
    ("w_t=nan", lambda p: FormationEnv(w_t=NAN), "w_t", "nan"),
    ("dt=inf", lambda p: FormationEnv(dt=INF), "dt", "inf"),
    ("v0=nan", lambda p: FormationEnv(v0=NAN), "v0", "nan"),
    ("a0=inf", lambda p: FormationEnv(a0=INF), "a0", "inf"),
    ("u_a_max=inf", lambda p: FormationEnv(u_a_max=INF), "u_a_max", "inf"),
    ("w_c=nan", lambda p: FormationEnv(w_c=NAN), "w_c", "nan"),
    ("l1=nan", lambda p: FormationEnv(l1=NAN), "l1", "nan"),
    ("w_target=inf", lambda p: FormationEnv(w_target=INF), "w_target", "inf"),
    # 3. scenario fields
    ("v_c0=nan", lambda p: FormationEnv({"v_c0": NAN}), "v_c0", "nan"),
    ("heading=nan", lambda p: FormationEnv({"heading": NAN}), "heading", "nan"),
    ("theta0=nan", lambda p: FormationEnv({"theta0": NAN}), "theta0", "nan"),
    ("goal_radius=nan", lambda p: FormationEnv({"goal_radius": NAN}), "goal_radius", "nan"),
    ("scatter=nan", lambda p: FormationEnv({"uav_start": "scattered", "scatter": NAN}), "scatter", "nan"),
    ("scatter=inf", lambda p: FormationEnv({"uav_start": "scattered", "scatter": INF}), "scatter", "inf"),
    ("scatter=-10", lambda p: FormationEnv({"uav_start": "scattered", "scatter": -10.0}), "scatter", "-10"),
    # 4. late errors, from deep inside
    ("max_cycles=2.5", lambda p: FormationEnv(max_cycles=2.5), "max_cycles", "2.5"),
    ("JSON max_cycles=10.0", lambda p: FormationEnv(_json(p, max_cycles=10.0)), "max_cycles", "10.0"),
    ("HP_ell=2.5", lambda p: FormationEnv(HP_ell=2.5), "HP_ell", "2.5"),
    ("HC_ell=2.5", lambda p: FormationEnv(HC_ell=2.5), "HC_ell", "2.5"),
    ("HC_uav=2.5", lambda p: FormationEnv(HC_uav=2.5), "HC_uav", "2.5"),
    ("all structure bounds 0", lambda p: FormationEnv(u_v_max=0.0, u_alpha_max=0.0, u_theta_max=0.0, u_a_max=0.0,
                                                      u_b_max=0.0), "u_v_max", "0.0"),
    # 6. errors that did not name the problem
    ("obstacles string", lambda p: FormationEnv({"obstacles": "square"}), "obstacles", "str"),
    ("obstacles ragged", lambda p: FormationEnv({"obstacles": [[[0, 0], [1], [0, 1]]]}), "obstacle", "[1]"),
    ("obstacles dict", lambda p: FormationEnv({"obstacles": {"a": SQUARE}}), "obstacles", "dict"),
    ("obstacles MultiPolygon", lambda p: FormationEnv({"obstacles": _mp()}), "obstacles", "MultiPolygon"),
    ("obstacle LineString", lambda p: FormationEnv({"obstacles": [shapely.LineString([(0, 0), (5, 5)])]}),
     "obstacle", "LineString"),
    ("JSON obstacles null", lambda p: FormationEnv(_json(p, obstacles=None)), "obstacles", "None"),
    ("JSON v_c0 null", lambda p: FormationEnv(_json(p, v_c0=None)), "v_c0", "None"),
    ("JSON heading 'north'", lambda p: FormationEnv(_json(p, heading="north")), "heading", "'north'"),
    ("JSON start {...}", lambda p: FormationEnv(_json(p, start={"x": 0, "y": 0})), "start", "'x'"),
    ("dt='1'", lambda p: FormationEnv(dt="1"), "dt", "'1'"),
    ("target='ab'", lambda p: FormationEnv(target="ab"), "target", "'ab'"),
    ("num_uavs=True", lambda p: FormationEnv(num_uavs=True), "num_uavs", "True"),
    ("random_pool=(-1,)", lambda p: FormationEnv({"random_pool": (-1,)}), "random_pool", "-1"),
    # 7. bounded work
    ("max_cycles=1e6", lambda p: FormationEnv(max_cycles=10**6), "max_cycles", "1000000"),
    ("obstacle at 1e200 m", lambda p: FormationEnv({"obstacles": [[[1e200, 0], [1e200 + 1e190, 0], [1e200, 1e190]]]}),
     "obstacle 0", "1e+200"),
]


@pytest.mark.parametrize(("label", "build", "key", "value"), ISSUE_INPUTS, ids=[c[0] for c in ISSUE_INPUTS])
def test_issue_input_is_a_clear_build_time_error(tmp_path, label, build, key, value):
    with pytest.raises((ValueError, TypeError)) as err:
        build(tmp_path)
    msg = str(err.value)
    assert key in msg and value in msg, msg
    assert "must" in msg, msg  # states what is allowed


@pytest.mark.parametrize("obstacles", ["square", {"a": SQUARE}, _mp(), [[[0, 0], [1], [0, 1]]],
                                       [shapely.LineString([(0, 0), (5, 5)])]], ids=str)
def test_env_obstacles_keyword_names_the_obstacle_input(obstacles):
    with pytest.raises((ValueError, TypeError), match="obstacle"):
        FormationEnv(obstacles=obstacles)


def test_caller_arrays_are_copied():
    """5. Changing the caller's arrays after construction changes nothing in the env."""
    square = np.array(SQUARE)  # counter-clockwise float64: the one array a no-copy check could keep
    starts = np.array([[0.0, -20.0, 4.0, 0.0], [0.0, 20.0, 4.0, 0.0]])
    e = FormationEnv(Scenario(target=(800.0, 0.0), start=(0.0, 0.0), obstacles=(square,), num_uavs=2,
                              uav_start=starts), max_cycles=3)
    square[0, 0], starts[0, 0] = NAN, NAN
    assert np.all(np.isfinite(e.scenario.obstacles[0])) and np.all(np.isfinite(e.scenario.uav_start))
    obs, _ = e.reset(seed=0)
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    assert np.isfinite(e.world_state()[1]).all()
    # The scenario's own arrays are read-only, so it cannot be changed through them either.
    with pytest.raises(ValueError):
        e.scenario.obstacles[0][0, 0] = 1.0
    with pytest.raises(ValueError):
        e.scenario.uav_start[0, 0] = 1.0


def test_numeric_fields_reject_nan_and_inf():
    """Every numeric config and weight field (39 of them, x 3 values) is checked at build."""
    names = [k for k in CONFIG_FIELDS if FIELD_RULES[k][0] in ("real", "int")] + WEIGHT_FIELDS
    assert len(names) >= 35
    for key in names:
        for bad in (NAN, INF, -INF):
            with pytest.raises((ValueError, TypeError), match=rf"{key} must .*{bad}"):
                FormationEnv(**{key: bad})


def test_limits_are_inclusive():
    assert Scenario(max_cycles=MAX_CYCLES_LIMIT).max_cycles == MAX_CYCLES_LIMIT
    with pytest.raises(ValueError, match="max_cycles"):
        Scenario(max_cycles=MAX_CYCLES_LIMIT + 1)
    Scenario(start=(-COORD_LIMIT, COORD_LIMIT), target=(COORD_LIMIT, 0.0))
    with pytest.raises(ValueError, match="target"):
        Scenario(target=(COORD_LIMIT * 1.000001, 0.0))


@pytest.mark.parametrize("key", ["start", "target"])
def test_start_and_target_outside_obstacles(key):
    """A structure starting inside an obstacle, or aiming inside one, is a scenario error."""
    with pytest.raises(ValueError, match=rf"{key} must lie outside every obstacle, got {key}=\(450.0, 0.0\) inside "
                                         "obstacle 1"):
        FormationEnv({key: (450.0, 0.0), "obstacles": [[[0, 0], [1, 0], [0, 1]], SQUARE]})
    on_edge = Scenario(**{key: (400.0, 0.0)}, obstacles=[SQUARE])
    assert getattr(on_edge, key) == (400.0, 0.0)


def test_obstacle_counts_are_bounded():
    def polygon(k, x0=0.0):
        t = 2 * np.pi * np.arange(k) / k
        return np.column_stack([x0 + 50 * np.cos(t), 500 + 50 * np.sin(t)])

    assert len(Scenario(obstacles=[polygon(VERTEX_LIMIT)]).obstacles[0]) == VERTEX_LIMIT
    with pytest.raises(ValueError, match=rf"obstacle 0 \(obstacles\[0\]\) must have 3 to {VERTEX_LIMIT} vertices"):
        Scenario(obstacles=[polygon(VERTEX_LIMIT + 1)])
    many = [polygon(3, 200.0 * i) for i in range(OBSTACLE_LIMIT + 1)]
    assert len(Scenario(obstacles=many[:-1]).obstacles) == OBSTACLE_LIMIT
    with pytest.raises(ValueError, match=rf"obstacles must hold at most {OBSTACLE_LIMIT} polygons"):
        Scenario(obstacles=many)


def test_coordinates_at_the_limit_keep_planning_and_outputs_finite():
    """7. The coordinate limit is where costs are still finite (1e200 m made them NaN)."""
    lim = COORD_LIMIT

    def tri(x, y, h):
        return [[x - h, y - h], [x + h, y - h], [x, y + h]]

    # Obstacles beside the route: one straight ahead of the start is refused by the contract.
    for scen in (Scenario(start=(-lim, -lim), target=(lim, lim), obstacles=(tri(-lim + 600, -lim + 100, 50),),
                          uav_start="scattered", num_uavs=3, max_cycles=4),
                 Scenario(start=(lim - 100, lim), target=(-lim, -lim), obstacles=(tri(lim - 10, lim - 300, 1.0),),
                          num_uavs=2, max_cycles=4)):
        e = FormationEnv(scen)
        obs, _ = e.reset(seed=1)
        assert np.all(np.isfinite(e.plan.costs)) and all(np.isfinite(o).all() for o in obs.values())
        while e.agents:
            obs, rewards, *_ = e.step({a: e.action_space(a).high for a in e.agents})
            assert all(np.isfinite(o).all() for o in obs.values()) and np.isfinite(list(rewards.values())).all()


def test_scenario_values_are_normalized():
    s = Scenario(target=np.array([900, 10]), num_uavs=np.int32(3), max_cycles=np.int64(7), heading=np.float32(0.5))
    assert s.target == (900.0, 10.0) and type(s.num_uavs) is int and type(s.max_cycles) is int
    assert type(s.heading) is float


def _scattered_reference(rng, n, centre, half, cfg):
    """Rejection sampling with unbounded relaxation: the oracle of the bounded one where that ends in time."""
    sep, pos, attempt = cfg.d1 + cfg.d2, [], 0
    while len(pos) < n:
        p = centre + rng.uniform(-half, half, 2)
        if all(np.hypot(*(p - q)) >= sep for q in pos):
            pos.append(p)
        attempt += 1
        if attempt % (50 * n) == 0:
            sep *= 0.9
    return np.column_stack([np.array(pos), np.full(n, cfg.v0), rng.uniform(-math.pi, math.pi, n)])


@pytest.mark.parametrize(("n", "half"), [(8, 250.0), (3, 200.0), (16, 150.0), (1, 300.0)])
def test_scattered_start_equals_unbounded_relaxation_where_that_ends(n, half):
    cfg = FormationConfig()
    for seed in range(3):
        new = _scattered(np.random.default_rng(seed), n, np.array([10.0, -5.0]), half, cfg)
        ref = _scattered_reference(np.random.default_rng(seed), n, np.array([10.0, -5.0]), half, cfg)
        np.testing.assert_array_equal(new, ref)


def test_scattered_start_always_terminates():
    """A spacing that 20 relaxations cannot reach ends on the grid fallback, not in a loop."""
    cfg = FormationConfig(d1=0.0, d2=1e5)
    x = _scattered(np.random.default_rng(0), 9, np.array([0.0, 0.0]), 1.0, cfg)
    assert x.shape == (9, 4) and np.isfinite(x).all()
    assert np.all(np.abs(x[:, :2]) <= 1.0)
    d = np.hypot(*(x[:, None, :2] - x[None, :, :2]).transpose(2, 0, 1))
    assert d[~np.eye(9, dtype=bool)].min() == pytest.approx(2.0 / 3.0)  # 3 x 3 grid over a 2 m box
    assert SCATTER_RELAXATIONS == 20


@pytest.mark.parametrize(("n", "half"), [(8, 300.0), (8, 30.0), (8, 12.0), (8, 1.0), (1, 5.0), (3, 2.0), (20, 40.0),
                                       (64, 80.0)])
def test_fast_scattered_draws_what_the_numpy_reference_draws(n, half):
    """The block-drawn, compiled _scattered equals the per-draw numpy reference for many seeds (roomy,
    crowded with relaxations, and the grid fallback), and leaves the generator where the reference does
    (its buffered 32-bit half included: the next draws of either kind agree)."""
    from formation_env.scenario import _grid
    from formation_env.scenario import _scattered_reference as numpy_reference

    cfg = FormationConfig()
    relaxed = grid = 0
    for seed in range(40):
        r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
        if seed % 2:  # a level draw before the start leaves half a 64-bit output buffered
            r1.integers(16), r2.integers(16)
        centre = np.array([100.0 * seed, -3.0])
        ref, new = numpy_reference(r1, n, centre, half, cfg), _scattered(r2, n, centre, half, cfg)
        np.testing.assert_array_equal(new, ref)
        assert r1.bit_generator.state == r2.bit_generator.state
        assert r1.integers(1 << 40, size=3).tolist() == r2.integers(1 << 40, size=3).tolist()
        assert r1.random() == r2.random()
        if np.array_equal(ref[:, :2], _grid(n, centre, half)):
            grid += 1
        elif n > 1:
            d = np.hypot(*(ref[:, None, :2] - ref[None, :, :2]).transpose(2, 0, 1))
            relaxed += d[~np.eye(n, dtype=bool)].min() < cfg.d1 + cfg.d2
    if half <= 2.0 and n > 1:
        assert grid > 0
    if (n, half) in ((8, 30.0), (20, 40.0)):
        assert relaxed > 0 and grid == 0
    # Another bit generator draws as the reference does.
    a = _scattered(np.random.Generator(np.random.MT19937(1)), n, np.zeros(2), half, cfg)
    np.testing.assert_array_equal(a, numpy_reference(np.random.Generator(np.random.MT19937(1)), n, np.zeros(2),
                                                     half, cfg))


# ---------------------------------------------------------------------------
# Hypothesis fuzz
# ---------------------------------------------------------------------------

# Sized for about 30 s on a slow shared machine; derandomized so that CI runs are reproducible.
FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


def _real(key):
    _, lo, hi, lo_open = FIELD_RULES[key]
    return st.floats(lo, hi, exclude_min=lo_open, allow_nan=False)


@st.composite
def config_overrides(draw):
    """Valid config overrides over the whole validated ranges (horizons kept short for time)."""
    kw = {}
    for key in CONFIG_FIELDS:
        rule = FIELD_RULES[key]
        if key.startswith(("HP_", "HC_")) or not draw(st.integers(0, 3)) == 0:
            continue
        if rule[0] == "real":
            kw[key] = draw(_real(key))
        elif rule[0] == "int":
            kw[key] = draw(st.integers(rule[1], min(rule[2], 12)))
        else:
            kw[key] = draw(st.sampled_from(rule[1]))
    for hp, hc, top in (("HP_uav", "HC_uav", 12), ("HP_ell", "HC_ell", 20)):
        kw[hp] = draw(st.integers(1, top))
        kw[hc] = draw(st.integers(1, kw[hp]))
    cfg = FormationConfig()
    for trio in (("v_min", "v0", "v_max"), ("v_c_min", "v_c_max")):
        vals = sorted(kw.get(k, getattr(cfg, k)) for k in trio)
        kw.update(zip(trio, vals, strict=True))
    axis = kw.get("axis_min", cfg.axis_min)
    for k in ("a0", "b0"):
        kw[k] = max(kw.get(k, getattr(cfg, k)), axis)
    # The ellipse must hold the scenarios' 5 UAVs at the J_col spacing (FormationConfig.check_team_size).
    spacing = math.sqrt(math.pi * kw["a0"] * kw["b0"] / (math.sqrt(3) / 2 * 5.5))
    d1, d2 = kw.get("d1", cfg.d1), kw.get("d2", cfg.d2)
    if d1 + d2 > spacing:  # grow the ellipse (within its limit), else shrink the spacing
        axis_hi = min(FIELD_RULES["a0"][2], FIELD_RULES["b0"][2])
        grow = min((d1 + d2) / spacing, axis_hi / max(kw["a0"], kw["b0"]))
        kw["a0"], kw["b0"] = min(kw["a0"] * grow, axis_hi), min(kw["b0"] * grow, axis_hi)  # no rounding above
        spacing *= grow
        if d1 + d2 > spacing:
            # d2 kept within its range (scaled below its floor, the config refuses it); d1 takes the rest
            kw["d2"] = max(d2 * spacing / (d1 + d2), FIELD_RULES["d2"][1])
            kw["d1"] = max(spacing - kw["d2"], 0.0)
    if "w_t" not in kw and draw(st.booleans()):
        kw["w_t"] = draw(st.floats(0.0, 1e9))
    if not any(kw.get(k, getattr(cfg, k)) > 0 for k in ("u_v_max", "u_alpha_max", "u_theta_max", "u_a_max",
                                                        "u_b_max")):
        kw["u_v_max"] = 0.1
    return kw


coord = st.floats(-2000.0, 2000.0)


@st.composite
def scenarios(draw):
    n = draw(st.integers(1, 5))
    cycles = draw(st.integers(1, 6))
    kind = draw(st.sampled_from(["paper_passage", "paper_gathering", "random", "custom"]))
    if kind != "custom":
        return make_scenario(kind, num_uavs=n, max_cycles=cycles)
    start, target, obstacles = (draw(coord), draw(coord)), (draw(coord), draw(coord)), []
    for _ in range(draw(st.integers(0, 3))):
        cx, cy, h = draw(coord), draw(coord), draw(st.floats(1.0, 300.0))
        tri = [[cx - h, cy - h], [cx + h, cy - h], [cx, cy + h]]
        if not any(shapely.Polygon(tri).contains(shapely.Point(p)) for p in (start, target)):
            obstacles.append(tri)  # start and target inside an obstacle are rejected (tested above)
    mode = draw(st.sampled_from(["line", "scattered", "array"]))
    uav_start = mode if mode != "array" else draw(st.lists(
        st.tuples(coord, coord, st.floats(0.0, 20.0), st.floats(-10.0, 10.0)), min_size=n, max_size=n))
    return Scenario(target=target, start=start, obstacles=tuple(obstacles),
                    num_uavs=n, uav_start=uav_start, heading=draw(st.none() | st.floats(-10, 10)),
                    theta0=draw(st.none() | st.floats(-10, 10)), v_c0=draw(st.floats(0.0, 10.0)),
                    scatter=draw(st.floats(1.0, 500.0)), goal_radius=draw(st.floats(1.0, 500.0)), max_cycles=cycles)


def actions(n):
    big = st.floats(-1e6, 1e6)
    return st.lists(st.tuples(big, big), min_size=n, max_size=n)


def _check_outputs(e, obs, rewards, infos):
    for a, o in obs.items():
        assert np.all(np.isfinite(o)) and e.observation_space(a).contains(o), a
    scale = e.cfg.reward_scale
    for a, r in rewards.items():
        terms = [infos[a][k] for k in TERMS]
        assert all(math.isfinite(t) for t in terms) and math.isfinite(r), (a, terms, r)
        assert -r == scale * sum(terms), (r, scale, terms)  # exact: the simulator sums in this order
    for info in infos.values():
        # A lone UAV has no nearest other UAV: its nearest_distance is +inf, never NaN.
        lone = e.num_uavs == 1 and info["nearest_distance"] == INF
        assert all(math.isfinite(v) for k, v in info.items() if isinstance(v, float)
                   and not (lone and k == "nearest_distance")), info


@settings(max_examples=120, **FUZZ)
@given(config_overrides(), scenarios(), st.data())
def test_fuzz_valid_inputs_give_finite_consistent_outputs(kw, scen, data):
    if len(scen.random_pool):  # a family's levels are planned whole and flight-checked per config:
        kw = kw if set(kw) <= UAV_ONLY_FIELDS else {}  # structure keys are fuzzed on the fixed layouts
    try:
        e = FormationEnv(scen, **kw)
    except ValueError as err:  # the structure's contract: a layout this config cannot fly, refused by name
        assert str(err).startswith("scenario "), err
        return
    obs, infos = e.reset(seed=data.draw(st.integers(0, 2**31 - 1)))
    assert all(np.all(np.isfinite(o)) and e.observation_space(a).contains(o) for a, o in obs.items())
    assert set(infos[e.agents[0]]) >= set(TERMS)
    dtype = data.draw(st.sampled_from([np.float64, np.float32]))
    while e.agents:
        u = data.draw(actions(len(e.agents)))  # finite, mostly far outside the bounds: clipped
        obs, rewards, _, _, infos = e.step({a: np.array(x, dtype) for a, x in zip(e.agents, u, strict=True)})
        _check_outputs(e, obs, rewards, infos)
        assert np.all(np.isfinite(e.state()))


def _bad_values(key):
    rule = FIELD_RULES[key]
    if rule[0] == "real":
        lo, hi = rule[1], rule[2]
        return [NAN, INF, -INF, "1", None, True, [1.0], lo - 1.0, hi * 2.0 + 1.0]
    if rule[0] == "int":
        return [2.5, float(rule[1] + 1), True, "3", None, rule[1] - 1, rule[2] + 1]
    if rule[0] == "real_or_inf":  # inf or at least the lower bound
        return [NAN, -INF, rule[2] / 2, "1", None, True]
    return ["bogus", 3, None]


config_errors = st.sampled_from(CONFIG_FIELDS).flatmap(lambda k: st.tuples(st.just(k), st.sampled_from(_bad_values(k))))
weight_errors = st.tuples(st.sampled_from(WEIGHT_FIELDS), st.sampled_from([NAN, INF, -1.0, "2", None, False, 1e10]))
scenario_errors = st.sampled_from([
    ("num_uavs", 0), ("num_uavs", 2.0), ("num_uavs", 10**4), ("max_cycles", 0), ("max_cycles", "5"),
    ("target", (1.0,)), ("target", (NAN, 0.0)), ("target", (True, 0.0)), ("start", (0.0, 2e6)), ("start", None),
    ("heading", INF), ("theta0", "0"), ("v_c0", -1.0), ("goal_radius", 0.0), ("scatter", 0.5),
    ("uav_start", "circle"), ("uav_start", [[0.0, 0.0]] * 7), ("uav_start", [[0, 0, NAN, 0]] * 8),
    ("obstacles", [SQUARE[:2]]), ("obstacles", [[[0, 0], [1, 1], [NAN, 0]]]), ("obstacles", 5),
    ("random_pool", "ab"), ("random_pool", (1.5,)), ("name", 3),
])


@settings(max_examples=300, **FUZZ)
@given(st.one_of(config_errors, weight_errors, scenario_errors.map(lambda kv: ("scenario",) + kv)))
def test_fuzz_invalid_inputs_name_the_key(bad):
    if bad[0] == "scenario":
        key, value = bad[1], bad[2]
        build = lambda: FormationEnv({key: value})  # noqa: E731
    else:
        key, value = bad
        build = lambda: FormationEnv(**{key: value})  # noqa: E731
    with pytest.raises((ValueError, TypeError)) as err:
        build()
    assert key in str(err.value), (key, value, str(err.value))


def _bad_action(kind, agents, n):
    good = {a: np.zeros(2) for a in agents}
    if kind == "nan":
        return {**good, agents[-1]: np.array([0.0, NAN])}
    if kind == "inf":
        return {**good, agents[0]: [INF, 0.0]}
    if kind == "shape":
        return {**good, agents[0]: np.zeros(3)}
    if kind == "string":
        return {**good, agents[0]: "go"}
    if kind == "missing":
        return dict(list(good.items())[:-1])
    if kind == "unknown":
        return {**good, f"uav_{n}": np.zeros(2)}
    return [np.zeros(2)] * n  # not a dict


@settings(max_examples=60, **FUZZ)
@given(st.integers(1, 4), st.integers(0, 3), st.lists(st.sampled_from(
    ["nan", "inf", "shape", "string", "missing", "unknown", "list"]), min_size=1, max_size=4), actions(4))
def test_fuzz_rejected_step_changes_nothing(n, steps, kinds, u):
    e = FormationEnv("paper_gathering", num_uavs=n, max_cycles=8)
    e.reset(seed=n)
    for _ in range(steps):
        e.step({a: np.array(x) for a, x in zip(e.agents, u, strict=False)})
    for kind in kinds:
        before, state = e.world_state(), e.state()
        with pytest.raises((ValueError, TypeError)):
            e.step(_bad_action(kind, list(e.agents), n))
        after = e.world_state()
        np.testing.assert_array_equal(before[0], after[0])
        np.testing.assert_array_equal(before[1], after[1])
        np.testing.assert_array_equal(state, e.state())
    obs, rewards, _, _, infos = e.step({a: np.zeros(2) for a in e.agents})
    _check_outputs(e, obs, rewards, infos)


@pytest.mark.parametrize("seed", [2.5, -1, True, "0"])
def test_reset_seed_must_be_a_non_negative_integer(seed):
    e = FormationEnv("paper_gathering", num_uavs=2, max_cycles=5)
    with pytest.raises((TypeError, ValueError), match="seed"):
        e.reset(seed=seed)
    e.reset(seed=np.int64(3))  # numpy integers are integers


def test_max_cycles_attribute_is_checked_at_reset():
    e = FormationEnv("paper_gathering", num_uavs=2, max_cycles=5)
    e.max_cycles = 2.5  # a public attribute (PettingZoo's tests set it); was silently truncated
    with pytest.raises(TypeError, match="max_cycles"):
        e.reset(seed=0)


def test_team_too_large_for_the_ellipse_is_rejected_with_the_numbers():
    cfg = FormationConfig()
    assert cfg.max_uavs == 34  # pi * 200 * 100 / ((sqrt(3)/2) * 46^2)
    FormationEnv("paper_gathering", num_uavs=cfg.max_uavs)
    with pytest.raises(ValueError, match=r"num_uavs=35 .* at most .* 34 UAVs .*a0=200"):
        FormationEnv("paper_gathering", num_uavs=35)
    FormationEnv("paper_gathering", num_uavs=35, a0=220.0)  # a larger ellipse holds them
