"""Core model tests: dynamics (eq. 3, 13), cost terms (eq. 7-11, 17-24),
configuration (Table I, Section IV.B) and scenarios (docs/model.md §Scenarios).

The references below are plain loops written from the paper's equations with
the interpretations of docs/model.md, independent of the vectorized code under test.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from formation_env.config import (
    CONFIG_KEYS,
    WEIGHT_PRESETS,
    FormationConfig,
    StructureWeights,
    UAVWeights,
    default_config,
    describe_config,
)
from formation_env.costs import (
    STRUCTURE_TERMS,
    UAV_TERMS,
    J_ab,
    J_abmin,
    J_c,
    J_col,
    J_n1,
    J_n2,
    J_t,
    J_target,
    J_u,
    J_v,
    g,
    horizon_weights,
    structure_cost_terms,
    structure_obstacle_areas,
    total,
    uav_cost_terms,
)
from formation_env.dynamics import (
    clip_structure_input,
    clip_uav_input,
    hold_inputs,
    structure_rollout,
    structure_step,
    uav_rollout,
    uav_step,
    wrap_angle,
)
from formation_env.geometry import ellipse_boundary, ellipse_polygon_intersection_area, mahalanobis, pack_polygons
from formation_env.scenarios import (
    PASSAGE_OBSTACLES,
    Scenario,
    load_scenario,
    make_scenario,
    paper_gathering,
    paper_passage,
    random_layout,
    scenario_to_dict,
)

CFG = FormationConfig()


# --------------------------------------------------------------------------
# Scalar references
# --------------------------------------------------------------------------

def ref_f(x, l1, l2):
    """Fig. 2: 1 below l1, 0 above l1 + l2, cosine blend between (docs/model.md §Structure layer)."""
    if x <= l1:
        return 1.0
    if x >= l1 + l2:
        return 0.0
    return 0.5 * (1 + math.cos(math.pi * (x - l1) / l2))


def ref_wrap(x):
    y = math.fmod(x + math.pi, 2 * math.pi)
    if y <= 0:
        y += 2 * math.pi
    return y - math.pi  # in (-pi, pi]


def ref_dM(p, c, a, b, theta):
    """Eq. (16) with M^-1 (docs/model.md §UAV layer), M from eq. (2)."""
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    M = R @ np.diag([a * a, b * b]) @ R.T
    d = np.asarray(p, float) - np.asarray(c, float)
    return math.sqrt(d @ np.linalg.inv(M) @ d)


def ref_structure_step(s, u, cfg):
    x, y, v, al, th, a, b = (float(t) for t in s)
    dt = cfg.dt
    return np.array([
        x + dt * v * math.cos(al),
        y + dt * v * math.sin(al),
        min(max(v + dt * u[0], cfg.v_c_min), cfg.v_c_max),
        al + dt * u[1],
        th + dt * u[2],
        max(a + dt * u[3], cfg.axis_min),
        max(b + dt * u[4], cfg.axis_min),
    ])


def ref_uav_step(xs, u, cfg):
    x, y, v, al = (float(t) for t in xs)
    dt = cfg.dt
    return np.array([
        x + dt * v * math.cos(al),
        y + dt * v * math.sin(al),
        min(max(v + dt * u[0], cfg.v_min), cfg.v_max),
        ref_wrap(al + dt * u[1]),
    ])


def random_structure_traj(rng, HP, n_batch=()):
    """Plausible predicted structure states (..., HP, 7), some a, b below l1 + l2."""
    shape = n_batch + (HP,)
    s = np.empty(shape + (7,))
    s[..., 0] = rng.uniform(700, 1300, shape)
    s[..., 1] = rng.uniform(-300, 300, shape)
    s[..., 2] = rng.uniform(2, 5, shape)
    s[..., 3] = rng.uniform(-3, 3, shape)
    s[..., 4] = rng.uniform(-3, 3, shape)
    s[..., 5] = rng.uniform(10, 260, shape)
    s[..., 6] = rng.uniform(10, 200, shape)
    return s


# --------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------

def test_structure_step_eq3_uses_previous_speed_and_heading():
    s = np.array([100.0, 0.0, 4.0, 0.3, 1.5, 200.0, 100.0])
    u = np.array([0.2, 0.02, 0.01, -3.0, 2.0])
    out = structure_step(s, u, CFG)
    # Position moves with v_c and alpha_c at time t, not t+1.
    assert out[0] == pytest.approx(100.0 + 4.0 * math.cos(0.3), abs=1e-12)
    assert out[1] == pytest.approx(4.0 * math.sin(0.3), abs=1e-12)
    np.testing.assert_allclose(out[2:], [4.2, 0.32, 1.51, 197.0, 102.0], atol=1e-12)
    cfg2 = FormationConfig(dt=0.5)
    np.testing.assert_allclose(structure_step(s, u, cfg2), ref_structure_step(s, u, cfg2), atol=1e-12)


def test_structure_step_clips_speed_and_floors_axes():
    s = np.array([0.0, 0.0, 4.9, 0.0, 0.0, 11.0, 12.0])
    out = structure_step(s, np.array([5.0, 0.0, 0.0, -5.0, -1.0]), CFG)
    assert out[2] == CFG.v_c_max == 5.0
    assert out[5] == CFG.axis_min == 10.0
    assert out[6] == pytest.approx(11.0)
    out = structure_step(np.array([0.0, 0.0, 2.1, 0.0, 0.0, 50.0, 50.0]), np.array([-5.0, 0, 0, -100, -100]), CFG)
    assert out[2] == CFG.v_c_min == 2.0
    assert out[5] == out[6] == 10.0


def test_structure_rollout_equals_repeated_steps_and_batches():
    rng = np.random.default_rng(0)
    B, H = 6, 30
    s0 = random_structure_traj(rng, 1, (B,))[:, 0]
    U = rng.uniform(-1, 1, (B, H, 5)) * np.array(CFG.structure_u_max) * 3  # some beyond the bounds
    traj = structure_rollout(s0, U, CFG)
    assert traj.shape == (B, H, 7)
    for i in range(B):
        s = s0[i]
        for k in range(H):
            s = ref_structure_step(s, U[i, k], CFG)
            np.testing.assert_allclose(traj[i, k], s, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(structure_rollout(s0[i], U[i], CFG), traj[i], rtol=1e-13)
    # Batched single step equals per-element steps; one state broadcasts over many inputs.
    step = structure_step(s0, U[:, 0], CFG)
    assert step.shape == (B, 7)
    for i in range(B):
        np.testing.assert_allclose(step[i], structure_step(s0[i], U[i, 0], CFG))
    fan = structure_rollout(s0[0], U, CFG)
    assert fan.shape == (B, H, 7)
    np.testing.assert_allclose(fan[3], structure_rollout(s0[0], U[3], CFG))


def test_uav_step_eq13_clip_and_wrap():
    x = np.array([10.0, -5.0, 4.0, 3.0])
    out = uav_step(x, np.array([0.5, 0.3]), CFG)
    assert out[0] == pytest.approx(10.0 + 4.0 * math.cos(3.0))
    assert out[1] == pytest.approx(-5.0 + 4.0 * math.sin(3.0))
    assert out[2] == pytest.approx(4.5)
    assert out[3] == pytest.approx(3.3 - 2 * math.pi)  # wrapped
    assert uav_step(np.array([0, 0, 5.8, 0.0]), np.array([1.0, 0.0]), CFG)[2] == CFG.v_max
    assert uav_step(np.array([0, 0, 2.2, 0.0]), np.array([-1.0, 0.0]), CFG)[2] == CFG.v_min
    # Wrapping convention (-pi, pi].
    assert uav_step(np.array([0, 0, 4.0, math.pi]), np.zeros(2), CFG)[3] == pytest.approx(math.pi)
    assert uav_step(np.array([0, 0, 4.0, -math.pi]), np.zeros(2), CFG)[3] == pytest.approx(math.pi)
    w = wrap_angle(np.linspace(-20, 20, 4001))
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(np.linspace(-20, 20, 4001)), atol=1e-12)


def test_uav_rollout_and_batch_equal_per_element():
    rng = np.random.default_rng(1)
    B, H = 5, 10
    x0 = np.column_stack([rng.uniform(-100, 100, (B, 2)), rng.uniform(2, 6, B), rng.uniform(-3, 3, B)])
    U = rng.uniform(-2, 2, (B, H, 2))
    traj = uav_rollout(x0, U, CFG)
    assert traj.shape == (B, H, 4)
    for i in range(B):
        x = x0[i]
        for k in range(H):
            x = ref_uav_step(x, U[i, k], CFG)
            np.testing.assert_allclose(traj[i, k], x, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(uav_step(x0, U[:, 0], CFG)[i], uav_step(x0[i], U[i, 0], CFG))


def test_hold_inputs():
    rng = np.random.default_rng(2)
    U = rng.normal(size=(3, 5, 2))
    held = hold_inputs(U, 10)
    assert held.shape == (3, 10, 2)
    np.testing.assert_array_equal(held[:, :5], U)
    np.testing.assert_array_equal(held[:, 5:], np.repeat(U[:, -1:], 5, axis=1))
    np.testing.assert_array_equal(hold_inputs(U, 3), U[:, :3])
    np.testing.assert_array_equal(hold_inputs(U[0], 5), U[0])


def test_input_clipping():
    u = np.array([[9.0, -9.0, 9.0, -9.0, 9.0]])
    np.testing.assert_allclose(clip_structure_input(u, CFG), [[0.2, -0.02, 0.0, -3.0, 3.0]])
    np.testing.assert_allclose(clip_uav_input(np.array([5.0, -5.0]), CFG), [CFG.u1_max, -0.3])


# --------------------------------------------------------------------------
# Costs: structure layer J_z
# --------------------------------------------------------------------------

def ref_structure_terms(traj, obstacles, p_target, cfg):
    """Eq. (7)-(11) as loops, docs/model.md §Structure layer."""
    w = cfg.structure_weights
    HP = len(traj)
    jt = jv = jab = jabmin = jc = 0.0
    for k in range(1, HP + 1):
        x, y, _, _, th, a, b = traj[k - 1]
        jt += math.hypot(x - p_target[0], y - p_target[1])
        jv += abs(a * b * math.pi - math.pi * cfg.a0 * cfg.b0)
        jab += abs(a - cfg.a0) / cfg.a0 + abs(b - cfg.b0) / cfg.b0
        jabmin += ref_f(a, cfg.l1, cfg.l2) + ref_f(b, cfg.l1, cfg.l2)
        for obs in obstacles:
            jc += (HP - k) / HP * ellipse_polygon_intersection_area((x, y), a, b, th, obs)
    return {"J_target": w.w_target * jt, "J_v": w.w_v * jv, "J_ab": w.w_ab * jab,
            "J_abmin": w.w_abmin * jabmin, "J_c": w.w_c * jc}


@pytest.mark.parametrize("preset", ["paper", "default"])
def test_structure_terms_match_paper_loops(preset):
    cfg = FormationConfig.from_kwargs(weights=preset)
    rng = np.random.default_rng(10)
    obstacles = [np.array(o) for o in PASSAGE_OBSTACLES] + [np.array([[1200.0, -50], [1300, 0], [1200, 50]])]
    packed = pack_polygons(obstacles)
    B = 4
    trajs = random_structure_traj(rng, cfg.HP_ell, (B,))
    terms = structure_cost_terms(trajs, packed, (2000.0, 0.0), cfg)
    assert tuple(terms) == STRUCTURE_TERMS and len(terms) == 5
    assert all(v.shape == (B,) for v in terms.values())
    any_overlap = False
    for i in range(B):
        ref = ref_structure_terms(trajs[i], obstacles, (2000.0, 0.0), cfg)
        for name in STRUCTURE_TERMS:
            assert terms[name][i] == pytest.approx(ref[name], rel=1e-10, abs=1e-12), name
        any_overlap |= ref["J_c"] > 0
        assert total(terms)[i] == pytest.approx(sum(ref.values()), rel=1e-10)
    assert any_overlap


def test_structure_term_functions_individually():
    rng = np.random.default_rng(11)
    traj = random_structure_traj(rng, 7)
    traj[2, 5] = 200.0  # one a exactly at a0
    d = np.hypot(traj[:, 0] - 2000, traj[:, 1])
    assert J_target(traj, (2000, 0), 0.5) == pytest.approx(0.5 * d.sum())
    # J_v is unsigned: shrinking below area0 costs as much as growing above it.
    small, big = traj.copy(), traj.copy()
    small[:, 5], small[:, 6] = 100.0, 100.0  # area pi*1e4 below area0 = pi*2e4
    big[:, 5], big[:, 6] = 300.0, 100.0
    area0 = math.pi * 200 * 100
    assert J_v(small, area0, 1.0) == pytest.approx(J_v(big, area0, 1.0)) == pytest.approx(7 * math.pi * 1e4)
    assert J_v(small, area0, 1.0) > 0
    # J_ab relative: a = 2 a0, b = 0.5 b0 per step gives 1.5 per step.
    rel = traj.copy()
    rel[:, 5], rel[:, 6] = 400.0, 50.0
    assert J_ab(rel, 200.0, 100.0, 2.0) == pytest.approx(2.0 * 7 * 1.5)
    assert J_abmin(rel, 70.0, 90.0, 1.0) == pytest.approx(7 * (0 + ref_f(50.0, 70, 90)))
    assert J_abmin(rel, 70.0, 90.0, 1.0) == pytest.approx(7.0)
    # J_c horizon weights (HP - k)/HP, k = 1..HP: the last step has weight 0.
    np.testing.assert_allclose(horizon_weights(4), [0.75, 0.5, 0.25, 0.0])
    areas = np.ones((4, 2))
    assert J_c(areas, 10.0) == pytest.approx(10.0 * 2 * (0.75 + 0.5 + 0.25))
    areas = np.zeros((4, 2))
    areas[-1] = 1e6
    assert J_c(areas, 10.0) == 0.0


def test_structure_obstacle_areas_vs_shapely():
    rng = np.random.default_rng(12)
    traj = random_structure_traj(rng, 5)
    traj[:, 0] = 1000.0  # centred between the passage blocks
    traj[:, 4] = np.pi / 2
    packed = pack_polygons([np.array(o) for o in PASSAGE_OBSTACLES])
    areas = structure_obstacle_areas(traj, packed)
    assert areas.shape == (5, 2)
    for k in range(5):
        ell = Polygon(ellipse_boundary(traj[k, :2], traj[k, 5], traj[k, 6], traj[k, 4], n=4096))
        for l, o in enumerate(PASSAGE_OBSTACLES):
            want = ell.intersection(Polygon(o)).area
            assert areas[k, l] == pytest.approx(want, rel=1e-5, abs=1e-5 * np.pi * traj[k, 5] * traj[k, 6])


# --------------------------------------------------------------------------
# Costs: UAV layer J_d
# --------------------------------------------------------------------------

def ref_uav_terms(traj, structure, others, U, cfg):
    """Eq. (17)-(24) as loops, docs/model.md §UAV layer (M^-1, wrap, f(d_M, l3, l4))."""
    w = cfg.uav_weights
    HP = len(traj)
    jt = jcol = jn1 = jn2 = 0.0
    for k in range(1, HP + 1):
        x, y, v, al = traj[k - 1]
        xc, yc, _, alc, th, a, b = structure[k - 1]
        dM = ref_dM((x, y), (xc, yc), a, b, th)
        gk = dM if dM > 1 else dM - 1
        jt += (HP - k) / HP * gk
        for j in range(len(others)):
            jcol += ref_f(math.hypot(x - others[j][0], y - others[j][1]), cfg.d1, cfg.d2)
        jn1 += (v - cfg.v0) ** 2
        jn2 += ref_f(dM, cfg.l3, cfg.l4) * ref_wrap(al - alc) ** 2
    ju = sum(U[k][0] ** 2 + U[k][1] ** 2 for k in range(cfg.HC_uav)) / cfg.HC_uav
    return {"J_t": w.w_t * jt, "J_col": w.w_col * jcol, "J_n1": w.w_n1 * jn1,
            "J_n2": w.w_n2 / cfg.HP_uav * jn2, "J_u": ju}


def random_uav_case(rng, cfg, B=()):
    HP = cfg.HP_uav
    structure = random_structure_traj(rng, HP, B)
    structure[..., 0:2] = rng.uniform(-50, 50, B + (HP, 2))
    structure[..., 3] = rng.uniform(-3.1, 3.1, B + (HP,))
    # UAV positions from deep inside to ~15 Mahalanobis units out (covers g's jump and w_n2's blend).
    scale = rng.uniform(0, 16, B + (HP, 1)) * rng.choice([0.05, 1.0], B + (HP, 1))
    dirs = rng.normal(size=B + (HP, 2))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    traj = np.empty(B + (HP, 4))
    traj[..., :2] = structure[..., :2] + scale * dirs * structure[..., 5:6]
    traj[..., 2] = rng.uniform(2, 6, B + (HP,))
    traj[..., 3] = rng.uniform(-3.1, 3.1, B + (HP,))
    p0 = traj[..., 0, :2]
    others = p0[..., None, :] + rng.uniform(-60, 60, B + (7, 2))
    U = rng.uniform(-1, 1, B + (cfg.HC_uav, 2)) * np.array(cfg.uav_u_max)
    return traj, structure, others, U


def test_uav_terms_match_paper_loops():
    cfg = FormationConfig.from_kwargs(weights="paper")
    rng = np.random.default_rng(20)
    B = (3, 4)
    traj, structure, others, U = random_uav_case(rng, cfg, B)
    terms = uav_cost_terms(traj, structure, others, U, cfg)
    assert tuple(terms) == UAV_TERMS and len(terms) == 5
    assert all(v.shape == B for v in terms.values())
    seen_inside = seen_blend = seen_wrap = False
    for idx in np.ndindex(*B):
        ref = ref_uav_terms(traj[idx], structure[idx], others[idx], U[idx], cfg)
        for name in UAV_TERMS:
            assert terms[name][idx] == pytest.approx(ref[name], rel=1e-9, abs=1e-12), name
        assert total(terms)[idx] == pytest.approx(sum(ref.values()), rel=1e-9)
        st = structure[idx]
        dM = [ref_dM(traj[idx][k, :2], st[k, :2], st[k, 5], st[k, 6], st[k, 4]) for k in range(cfg.HP_uav)]
        seen_inside |= min(dM) < 1
        seen_blend |= any(5 < d < 15 for d in dM)
        seen_wrap |= bool(np.any(np.abs(traj[idx][:, 3] - structure[idx][:, 3]) > math.pi))
        assert ref["J_col"] > 0
    assert seen_inside and seen_blend and seen_wrap


def test_uav_term_functions_individually():
    # g (18): d_M outside, d_M - 1 inside.
    np.testing.assert_allclose(g([0.0, 0.5, 0.999, 1.001, 3.0]), [-1.0, -0.5, -0.001, 1.001, 3.0])
    assert float(g(1.0 + 1e-9)) - float(g(1.0 - 1e-9)) == pytest.approx(1.0, abs=1e-8)  # the intended jump
    dM = np.array([[0.2, 2.0, 0.5]])
    assert J_t(dM, 100.0, [1.0, 0.5, 0.0])[0] == pytest.approx(100 * (-0.8 + 1.0 + 0.0))
    # J_col: only pairs closer than d1 + d2 count; < d1 counts fully.
    d = np.array([[[3.0, 46.0, 100.0], [26.0, 6.0, np.inf]]])
    assert J_col(d, 10.0, 6.0, 40.0)[0] == pytest.approx(10 * (1 + 0 + 0 + 0.5 + 1 + 0))
    assert J_n1(np.array([4.0, 6.0, 2.0]), 2.0, 4.0) == pytest.approx(2 * 8.0)
    # J_n2: heading error wrapped; weight f(d_M, l3, l4) vanishes beyond l3 + l4.
    err = np.array([2 * math.pi - 0.1, 0.2, 1.0])
    dM = np.array([0.5, 10.0, 20.0])
    assert J_n2(dM, err, 10.0, 10, 5.0, 10.0) == pytest.approx(1.0 * (0.01 + 0.5 * 0.04 + 0.0))
    # J_u (21): 1/HC * sum over the HC inputs.
    U = np.array([[1.0, 0.1], [0.0, -0.3], [0.5, 0.0], [0, 0], [0, 0]])
    assert J_u(U, 5) == pytest.approx((1.01 + 0.09 + 0.25) / 5)


def test_uav_time_weights_and_padding():
    cfg = FormationConfig()
    rng = np.random.default_rng(21)
    traj, structure, others, U = random_uav_case(rng, cfg)
    base = uav_cost_terms(traj, structure, others, U, cfg)
    # Absent agents padded with inf change nothing.
    padded = np.concatenate([others, np.full((3, 2), np.inf)])
    for k, v in uav_cost_terms(traj, structure, padded, U, cfg).items():
        assert v == pytest.approx(base[k], rel=1e-14), k
    # Per-step reward form (docs/model.md §Reward and cost): H = 1 with unit time weight.
    one = uav_cost_terms(traj[:1], structure[:1], others, U[:1], cfg, time_weights=np.ones(1))
    dM = ref_dM(traj[0, :2], structure[0, :2], structure[0, 5], structure[0, 6], structure[0, 4])
    assert one["J_t"] == pytest.approx(cfg.uav_weights.w_t * (dM if dM > 1 else dM - 1))
    assert one["J_u"] == pytest.approx((U[0] ** 2).sum() / cfg.HC_uav)


def test_uav_terms_candidate_batch_shares_structure_and_others():
    """The MPC scores many input candidates (C, H, 4) against one structure
    prediction (H, 7) and one set of others (M, 2): broadcasting equals a loop."""
    cfg = FormationConfig()
    rng = np.random.default_rng(23)
    traj, structure, others, _ = random_uav_case(rng, cfg)
    C = 8
    cand = traj[None] + rng.normal(0, 30, (C, cfg.HP_uav, 4)) * np.array([1, 1, 0.01, 0.05])
    Uc = rng.uniform(-1, 1, (C, cfg.HC_uav, 2))
    terms = uav_cost_terms(cand, structure, others, Uc, cfg)
    assert all(v.shape == (C,) for v in terms.values())
    for c in range(C):
        one = uav_cost_terms(cand[c], structure, others, Uc[c], cfg)
        for name in UAV_TERMS:
            assert terms[name][c] == pytest.approx(float(one[name]), rel=1e-12), name


def test_uav_terms_invariant_under_rigid_motion():
    cfg = FormationConfig()
    rng = np.random.default_rng(22)
    B = (6,)
    traj, structure, others, U = random_uav_case(rng, cfg, B)
    base = uav_cost_terms(traj, structure, others, U, cfg)
    for _ in range(5):
        phi = rng.uniform(-np.pi, np.pi)
        shift = rng.uniform(-5000, 5000, 2)
        R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
        t2, s2 = traj.copy(), structure.copy()
        t2[..., :2] = traj[..., :2] @ R.T + shift
        t2[..., 3] = wrap_angle(traj[..., 3] + phi)
        s2[..., :2] = structure[..., :2] @ R.T + shift
        s2[..., 3] = structure[..., 3] + phi  # alpha_c, unwrapped on purpose
        s2[..., 4] = structure[..., 4] + phi  # theta
        o2 = others @ R.T + shift
        moved = uav_cost_terms(t2, s2, o2, U, cfg)
        for name in UAV_TERMS:
            np.testing.assert_allclose(moved[name], base[name], rtol=1e-8, atol=1e-8, err_msg=name)


# --------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------

def test_table1_defaults():
    c = FormationConfig()
    table = dict(v0=4.0, v_min=2.0, v_max=6.0, dalpha_max=0.3, dt=1.0, d1=6.0, d2=40.0, HP_uav=10, HC_uav=5,
                 HP_ell=30, HC_ell=5, l1=70.0, l2=90.0, l3=5.0, l4=10.0, a0=200.0, b0=100.0)
    for k, v in table.items():
        assert getattr(c, k) == v, k
    assert paper_passage().num_uavs == 8
    assert c.area0 == pytest.approx(math.pi * 2e4)
    # docs/model.md §Structure layer: v_c in [v_min, v_max - 1].
    assert (c.v_c_min, c.v_c_max) == (2.0, 5.0)
    assert c.axis_min > 0


def test_weight_presets():
    sw, uw = WEIGHT_PRESETS["paper"]
    assert dataclasses.asdict(sw) == dict(w_target=1e-2, w_v=1e-4, w_ab=10.0, w_abmin=1e-3, w_c=100.0)
    assert dataclasses.asdict(uw) == dict(w_t=100.0, w_col=100.0, w_n1=1.0, w_n2=10.0)
    paper = FormationConfig.from_kwargs(weights="paper")
    assert paper.structure_weights == sw and paper.uav_weights == uw
    default = FormationConfig.from_kwargs()
    assert (default.structure_weights, default.uav_weights) == WEIGHT_PRESETS["default"]
    assert FormationConfig().structure_weights == WEIGHT_PRESETS["default"][0]
    with pytest.raises(ValueError, match="nope"):
        FormationConfig.from_kwargs(weights="nope")
    over = FormationConfig.from_kwargs(weights="paper", w_c=5.0, w_t=7.0, HP_ell=20)
    assert over.structure_weights == dataclasses.replace(sw, w_c=5.0)
    assert over.uav_weights == dataclasses.replace(uw, w_t=7.0)
    assert over.HP_ell == 20
    whole = FormationConfig.from_kwargs(structure_weights=StructureWeights(w_c=3.0), uav_weights=UAVWeights(w_n1=2.0))
    assert whole.structure_weights.w_c == 3.0 and whole.uav_weights.w_n1 == 2.0


def test_unknown_keys():
    with pytest.raises(TypeError, match="bogus"):
        FormationConfig.from_kwargs(bogus=1)
    with pytest.raises(TypeError, match="did you mean 'HP_uav'"):
        FormationConfig.from_kwargs(HP_ua=3)


def test_unknown_weight_key_suggests_close_weight_name():
    """BUG (config.py, FormationConfig.from_kwargs): the unknown-key check passes
    only ``cls.field_names()`` as the known keys, so a typo of a weight name
    (``w_tt``) gets no suggestion.  Fix: ``check_known_keys(kwargs, CONFIG_KEYS, ...)``."""
    with pytest.raises(TypeError, match="w_tt") as err:
        FormationConfig.from_kwargs(w_tt=1.0)
    assert "did you mean 'w_t'" in str(err.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"dt": 0.0}, "dt"), ({"dt": -1.0}, "dt"), ({"HC_uav": 11}, "HC_uav"), ({"HC_ell": 31}, "HC_ell"),
     ({"HP_uav": 3}, "HC_uav"), ({"v_min": 7.0}, "v_min"), ({"axis_min": 0.0}, "axis_min"),
     ({"u_a_max": -1.0}, "u_a_max"), ({"a0": 5.0}, "a0")],
)
def test_invalid_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FormationConfig.from_kwargs(**kwargs)
    with pytest.raises(ValueError, match=field):
        FormationConfig(**kwargs)


@pytest.mark.parametrize("field", ["l2", "l4"])
def test_blend_widths_must_be_positive(field):
    """BUG (config.py, FormationConfig.__post_init__): the blend widths l2 and l4
    (denominators in f, geometry.f_blend) are not validated, so l2=0 is accepted
    and f(l1, l1, 0) is NaN (0/0); a negative width makes f == 1 everywhere.
    Fix: add ``"l2": self.l2 > 0, "l4": self.l4 > 0`` to ``checks``."""
    for bad in (0.0, -5.0):
        with pytest.raises(ValueError, match=field):
            FormationConfig(**{field: bad})


def test_default_config_has_every_field():
    d = default_config()
    assert set(d) == CONFIG_KEYS - {"structure_weights", "uav_weights"}
    for f in dataclasses.fields(FormationConfig):
        if not f.name.endswith("_weights"):
            assert d[f.name] == getattr(FormationConfig(), f.name)
            assert f.metadata["unit"]
    assert d["w_c"] == WEIGHT_PRESETS["default"][0].w_c
    # The flat dict is accepted back.
    assert FormationConfig.from_kwargs(**d) == FormationConfig()
    text = describe_config()
    assert all(f"`{k}`" in text for k in d)


# --------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------

def _d_M(states, scen, cfg):
    s0 = scen.structure_state0(cfg)
    return mahalanobis(states[:, :2], s0[:2], s0[5], s0[6], s0[4])


def test_paper_passage():
    s = make_scenario("paper_passage")
    assert s.name == "paper_passage"
    assert s.start == (100.0, 0.0) and s.target == (2000.0, 0.0)
    assert s.alpha_c0 == 0.0
    s0 = s.structure_state0(CFG)
    np.testing.assert_allclose(s0, [100, 0, 4, 0, np.pi / 2, 200, 100])
    boxes = sorted((tuple(np.min(o, 0)), tuple(np.max(o, 0))) for o in s.obstacles)
    assert boxes == [((900.0, -520.0), (1100.0, -120.0)), ((900.0, 120.0), (1100.0, 520.0))]
    assert all(len(o) == 4 for o in s.obstacles)
    assert s.packed_obstacles.shape == (2, 4, 2)
    x = s.uav_states0(np.random.default_rng(0), CFG)
    assert x.shape == (8, 4)
    assert np.all(_d_M(x, s, CFG) < 1)  # "line" starts are inside the ellipse
    np.testing.assert_allclose(x[:, 2], CFG.v0)
    np.testing.assert_allclose(x[:, 3], 0.0)  # heading along the path
    np.testing.assert_allclose(x[:, 0], 100.0, atol=1e-9)  # a vertical line
    assert make_scenario().name == "paper_passage"


def test_paper_gathering_scattered_starts():
    s = make_scenario("paper_gathering")
    assert s.obstacles == () and s.packed_obstacles.shape[0] == 0
    a = s.uav_states0(np.random.default_rng(5), CFG)
    b = s.uav_states0(np.random.default_rng(5), CFG)
    c = s.uav_states0(np.random.default_rng(6), CFG)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    for seed in range(10):
        x = s.uav_states0(np.random.default_rng(seed), CFG)
        assert x.shape == (8, 4)
        assert np.any(_d_M(x, s, CFG) > 1), seed  # some start outside the ellipse
        d = np.hypot(*(x[:, None, :2] - x[None, :, :2]).transpose(2, 0, 1))
        assert np.min(d[np.triu_indices(8, 1)]) >= CFG.d1
        assert np.all(np.abs(x[:, :2] - np.array(s.start)) <= s.scatter)
        assert np.all(np.abs(x[:, 3]) <= np.pi)
    assert paper_gathering(num_uavs=3).uav_states0(np.random.default_rng(0), CFG).shape == (3, 4)


def test_random_layout():
    a, b, c = random_layout(3), random_layout(3), random_layout(4)
    assert len(a.obstacles) >= 2
    assert len(a.obstacles) == len(b.obstacles)
    for p, q in zip(a.obstacles, b.obstacles, strict=True):
        np.testing.assert_array_equal(p, q)
    assert [o.tolist() for o in a.obstacles] != [o.tolist() for o in c.obstacles]
    for seed in range(12):
        s = random_layout(seed)
        for o in s.obstacles:
            poly = Polygon(o)
            assert poly.is_valid and shapely.is_ccw(poly.exterior)
            assert poly.convex_hull.area == pytest.approx(poly.area, rel=1e-12)
        np.testing.assert_array_equal(s.uav_states0(np.random.default_rng(1), CFG),
                                      random_layout(seed).uav_states0(np.random.default_rng(1), CFG))
    fam = make_scenario("random")
    assert fam.name == "random" and len(fam.random_pool) > 1


def test_json_round_trip(tmp_path):
    custom = Scenario(
        name="custom", target=(1500.0, 300.0), start=(0.0, 0.0),
        obstacles=(Polygon([(700, 100), (800, 100), (750, 250)]), [(600, -400), (700, -400), (700, -200)]),
        num_uavs=3, uav_start=[[0, 0, 4, 0], [10, 10, 4, 0.1], [-10, -10, 4, -0.1]], heading=0.2,
    )
    for scen in (paper_passage(), custom, paper_gathering(scatter=150.0)):
        path = tmp_path / f"{scen.name}.json"
        path.write_text(json.dumps(scenario_to_dict(scen)))
        back = load_scenario(path)
        assert scenario_to_dict(back) == scenario_to_dict(scen)
        assert back.alpha_c0 == scen.alpha_c0
        np.testing.assert_array_equal(back.structure_state0(CFG), scen.structure_state0(CFG))
        np.testing.assert_array_equal(back.uav_states0(np.random.default_rng(2), CFG),
                                      scen.uav_states0(np.random.default_rng(2), CFG))
        assert make_scenario(path).name == scen.name
        assert make_scenario(str(path), num_uavs=scen.num_uavs).name == scen.name


def test_scenario_errors(tmp_path):
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"target": [1, 2], "obstacels": []}))
    with pytest.raises(TypeError, match="obstacels"):
        load_scenario(unknown)
    nonconvex = tmp_path / "nonconvex.json"
    nonconvex.write_text(json.dumps({"obstacles": [[[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]]]}))
    with pytest.raises(ValueError, match=r"obstacle 0.*convex"):
        load_scenario(nonconvex)
    bad = tmp_path / "bad.json"
    bad.write_text("{\"target\": [1, 2],")
    with pytest.raises(ValueError, match=r"bad\.json.*JSON"):
        load_scenario(bad)
    with pytest.raises(FileNotFoundError, match=r"missing\.json"):
        load_scenario(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="paper_pasage"):
        make_scenario("paper_pasage")
    with pytest.raises(TypeError, match="num_uav"):
        make_scenario("paper_passage", num_uav=3)
    with pytest.raises(ValueError, match="uav_start"):
        Scenario(uav_start="circle")
    with pytest.raises(ValueError, match="uav_start"):
        Scenario(num_uavs=3, uav_start=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="target"):
        Scenario(target=(1.0, float("nan")))


def test_shapely_obstacles_and_dict_spec():
    cw = Polygon([(0, 0), (0, 100), (100, 100), (100, 0)])  # clockwise
    s = make_scenario({"obstacles": [cw], "target": [500, 0], "num_uavs": 2})
    assert len(s.obstacles) == 1
    v = s.obstacles[0]
    assert shapely.is_ccw(Polygon(v).exterior) and Polygon(v).equals(cw)
    assert s.uav_states0(np.random.default_rng(0), CFG).shape == (2, 4)
