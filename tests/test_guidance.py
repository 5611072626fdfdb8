"""Guidance: the reference path through free space, and the structure passing gaps on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_env import FormationConfig, Scenario
from formation_env.contract import check_flown
from formation_env.costs import structure_obstacle_areas
from formation_env.dynamics import SA, SB, structure_step
from formation_env.guidance import (
    SPEED_STEP,
    ReferencePath,
    check_passable,
    reference_path,
    route_note,
    shape_reference,
    speed_ceiling,
)
from formation_env.scenarios import load_scenario
from formation_env.structure_mpc import plan_structure

CFG = FormationConfig()
SCENARIOS = Path(__file__).resolve().parents[1] / "scripts" / "scenarios"


def _rot(P: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.asarray(P, float) @ np.array([[c, -s], [s, c]]).T


def shifted_passage(dy: float) -> Scenario:
    """The paper's passage with its gap moved by ``dy`` (the target by ``dy / 2``)."""
    obs = [[[900, 120 + dy], [1100, 120 + dy], [1100, 520 + dy], [900, 520 + dy]],
           [[900, -520 + dy], [1100, -520 + dy], [1100, -120 + dy], [900, -120 + dy]]]
    return Scenario(target=(2000, dy / 2), obstacles=obs, max_cycles=700)


def gates(offsets: list[float], spacing: float = 600.0, angle: float = 0.0, half_wall: float = 1500.0,
          max_cycles: int | None = None) -> Scenario:
    """Gates of two long walls (240 m gap, 150 m deep) every ``spacing`` m, the gap centres at
    ``offsets``; the whole layout rotated by ``angle`` about the origin."""
    obs = []
    for i, dy in enumerate(offsets):
        x = 700 + i * spacing
        obs += [[[x, 120 + dy], [x + 150, 120 + dy], [x + 150, half_wall], [x, half_wall]],
                [[x, -half_wall], [x + 150, -half_wall], [x + 150, -120 + dy], [x, -120 + dy]]]
    target = [[700 + len(offsets) * spacing + 300, 0.0]]
    return Scenario(start=tuple(_rot([[100.0, 0.0]], angle)[0]), target=tuple(_rot(target, angle)[0]),
                    obstacles=[_rot(o, angle) for o in obs],
                    max_cycles=max_cycles or int(500 + len(offsets) * spacing / 3))


def rotated_polygons() -> Scenario:
    """Gates of rotated quadrilaterals, a pentagon pair and triangles on a diagonal route."""
    obs = [_rot([[-80, 120], [80, 140], [60, 600], [-100, 560]], 0.3) + [700, 0],
           _rot([[-80, -120], [80, -100], [100, -560], [-60, -600]], 0.3) + [700, 0],
           [[1300, 130], [1400, 120], [1480, 180], [1450, 600], [1320, 580]],
           [[1300, -130], [1400, -120], [1480, -180], [1450, -600], [1320, -580]],
           [[1900, 140], [2050, 160], [1950, 600]], [[1900, -140], [1950, -600], [2050, -160]]]
    R = 0.4
    return Scenario(start=tuple(_rot([[100.0, 0.0]], R)[0]), target=tuple(_rot([[2500.0, 0.0]], R)[0]),
                    obstacles=[_rot(o, R) for o in obs], max_cycles=800)


def _check_closed_loop(scen: Scenario, cfg: FormationConfig = CFG) -> None:
    plan = plan_structure(scen, cfg, use_cache=False)
    S = plan.states
    area = np.pi * S[:, SA] * S[:, SB]
    overlap = structure_obstacle_areas(S[:, None], scen.packed_obstacles)[:, 0].sum(-1) / area
    assert plan.reached_step is not None, "the structure did not reach the target"
    assert overlap.max() <= 0.005
    assert np.max(np.abs(area - cfg.area0)) / cfg.area0 <= 0.15


# --- the path itself ------------------------------------------------------------

def _clearance(P: np.ndarray, scen: Scenario) -> float:
    import shapely

    line = shapely.LineString(P)
    return min(line.distance(shapely.Polygon(o)) for o in scen.obstacles)


@pytest.mark.parametrize("dy", [-150, -60, -25, 25, 60, 150])
def test_path_runs_through_the_middle_of_a_shifted_gap(dy: float) -> None:
    scen = shifted_passage(dy)
    P = reference_path(scen, CFG)
    np.testing.assert_array_equal(P[0], scen.start)
    np.testing.assert_array_equal(P[-1], scen.target)
    through = ReferencePath(P)
    ys = [through.point_at(through.project(np.array([x, dy]), 0.0))[1] for x in (900.0, 1000.0, 1100.0)]
    np.testing.assert_allclose(ys, dy, atol=10.0)
    assert _clearance(P, scen) >= 0.9 * 120
    np.testing.assert_array_equal(P, reference_path(scen, CFG))  # deterministic


def test_path_keeps_the_smallest_half_width_from_polygons_and_near_obstacles() -> None:
    scen = rotated_polygons()
    assert _clearance(reference_path(scen, CFG), scen) >= CFG.l1 - 10.0  # grid cells of 10 m
    near = Scenario(start=(0, 0), target=(1500, 0),
                    obstacles=[[[-50, 40], [300, 40], [300, 200], [-50, 200]],
                               [[1450, -300], [1600, -300], [1600, -130], [1450, -130]]])
    P = reference_path(near, CFG)
    assert len(P) >= 2 and np.allclose(P[[0, -1]], [near.start, near.target])
    closer = near.with_(obstacles=[near.obstacles[0], [[1450, -300], [1600, -300], [1600, -40], [1450, -40]]])
    with pytest.raises(ValueError, match="the target is 40 m from obstacle 1: the structure needs l1 = 70 m"):
        check_passable(closer, CFG)  # the contract: less than l1 of clearance at the target


def test_blocked_layout_is_rejected_naming_the_blocking_obstacles() -> None:
    """The target walled in by four blocks with 100 m gaps (less than 2 * l1); obstacle 4 is elsewhere."""
    ring = [[[1700, 250], [2250, 250], [2250, 400], [1700, 400]],
            [[2300, -250], [2450, -250], [2450, 250], [2300, 250]],
            [[1750, -400], [2300, -400], [2300, -250], [1750, -250]],
            [[1550, -200], [1700, -200], [1700, 300], [1550, 300]]]
    scen = Scenario(obstacles=ring + [[[600, -900], [700, -900], [700, -800], [600, -800]]])
    with pytest.raises(ValueError, match=r"140 m wide \(the narrowest gap the structure is planned through: 2 l1\)"
                                         r".*between obstacle 2 and obstacle 3: 71 m available, 140 m "
                                         r"needed.*blocked by obstacle 0, obstacle 1, obstacle 2, obstacle 3$"):
        reference_path(scen, CFG)
    with pytest.raises(ValueError, match="obstacle 3"):
        plan_structure(scen, CFG)
    plan_structure(scen.with_(max_cycles=3), FormationConfig(guidance="literal"))  # eq. 7 plans without a path
    narrow = Scenario(obstacles=ring[:3] + [[[1550, -200], [1700, -200], [1700, 100], [1550, 100]]])
    # 150 m: no route keeps pass_width (190 m), so the path goes through the opening (>= 2 l1) and the
    # flight check decides; its refusal says why the route is that narrow
    P = reference_path(narrow, CFG)
    assert np.allclose(P[[0, -1]], [narrow.start, narrow.target])
    assert route_note(narrow, CFG).endswith("down to 140 m (2 l1), because no route keeps 190 m")
    with pytest.raises(ValueError, match=r"does not reach the target.*\(its route passes openings narrower than "
                                         r"190 m .*no route keeps 190 m\)$"):
        check_flown(plan_structure(narrow, CFG), narrow, CFG)
    open_ring = Scenario(obstacles=ring[:3] + [[[1550, -200], [1700, -200], [1700, 50], [1550, 50]]])
    assert reference_path(open_ring, CFG)[-1].tolist() == [2000.0, 0.0]  # a 200 m gap is enough


def test_lookahead_moves_monotonically_and_ends_at_the_target() -> None:
    path = ReferencePath(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]))
    goal, s = path.lookahead(np.array([50.0, 10.0]), 0.0, 30.0)
    assert s == pytest.approx(50.0) and np.allclose(goal, [80.0, 0.0])
    # Near the start of the last leg, the first leg (closer) is outside the window behind.
    assert path.project(np.array([40.0, 60.0]), 250.0) >= 230.0
    np.testing.assert_array_equal(path.point_at(1e9), [0.0, 100.0])


def test_speed_ceiling_slows_before_gaps_and_in_bends_and_is_reachable() -> None:
    scen = gates([150, -150], spacing=500)
    path = ReferencePath(reference_path(scen, CFG))
    v = speed_ceiling(path, scen.obstacles, CFG)
    assert len(v) == len(np.arange(0.0, path.length + SPEED_STEP, SPEED_STEP))
    assert v.min() >= CFG.v_c_min and v.max() <= CFG.v_c_max
    assert v[0] == CFG.v_c_max  # 600 m before the first gate
    gap = int(path.project(np.array([775.0, 150.0])) / SPEED_STEP)
    assert v[gap] < 0.7 * CFG.v_c_max
    # From any sample the next one's ceiling is reachable at u_v_max.
    assert np.all(v[:-1] ** 2 <= v[1:] ** 2 + 2 * CFG.u_v_max * SPEED_STEP + 1e-9)
    straight = ReferencePath(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    assert np.all(speed_ceiling(straight, (), CFG) == CFG.v_c_max)


def test_shape_reference_narrows_before_a_gap_and_stays_narrow_between_close_gates() -> None:
    scen = gates([150, -150], spacing=500)
    path = ReferencePath(reference_path(scen, CFG))
    a = shape_reference(path, scen.obstacles, CFG)
    at = [int(path.project(np.array([x, y])) / SPEED_STEP) for x, y in [(775, 150), (1025, 0), (1275, -150)]]
    assert a[0] == CFG.a0
    assert np.all(a[at] <= 120.0 - 10.0)  # 240 m gaps; centred in them
    assert a[int((path.project(np.array([775, 150])) - 200.0) / SPEED_STEP)] < CFG.a0  # narrowing 200 m before
    assert a.min() >= CFG.l1


def test_plans_of_both_backends_agree_with_the_path_ceiling_and_shape() -> None:
    scen = gates([150], spacing=500).with_(max_cycles=220)
    a, b = (plan_structure(scen, CFG, use_cache=False, backend=k) for k in ("numba", "numpy"))
    assert a.states[-50:, 2].max() < 0.7 * CFG.v_c_max and a.states[:, 5].min() < 130.0  # ceiling and shape at work
    np.testing.assert_allclose(a.states, b.states, rtol=1e-9, atol=1e-9)
    # The recorded inputs are the applied ones: they replay the states under the plain bounds.
    replay = [structure_step(s, u, CFG) for s, u in zip(a.states[:-1], a.inputs, strict=True)]
    np.testing.assert_allclose(replay, a.states[1:], atol=1e-9)
    assert np.abs(a.inputs[:, 0]).max() <= CFG.u_v_max + 1e-12


# --- closed loops ------------------------------------------------------------------

@pytest.mark.parametrize("dy", [-150, -60, -25, 25, 60, 150])
def test_structure_passes_a_shifted_gap(dy: float) -> None:
    _check_closed_loop(shifted_passage(dy))


@pytest.mark.parametrize("scen", [gates([90, -90, 90]), gates([90, -90, 90], spacing=500),
                                  gates([150, -150, 150], spacing=500, angle=-2.0),
                                  gates([150, -150, 150, -150], spacing=500, max_cycles=1400),
                                  gates([60], angle=3 * np.pi / 4), rotated_polygons(),
                                  load_scenario(SCENARIOS / "offset_gate.json"),
                                  load_scenario(SCENARIOS / "three_gates.json")],
                         ids=["three_alternating_gates", "alternating_500m", "alternating_150m_500m_rotated",
                              "four_alternating_150m_500m", "north_west", "rotated_polygons", "offset_gate",
                              "three_gates"])
def test_structure_passes_gates(scen: Scenario) -> None:
    _check_closed_loop(scen)


def test_start_on_the_target_beside_an_obstacle_plans_without_numpy_errors() -> None:
    # Found by the validation fuzz: start and target in one grid cell gave a one-point path.
    scen = Scenario(name="on_target", target=(0.0, 0.0), start=(0.0, 0.0),
                    obstacles=(np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 2.0]]),), num_uavs=1, max_cycles=1)
    cfg = FormationConfig.from_kwargs(l1=0.0, l2=1.0, v_c_min=0.0, u_alpha_max=0.0)
    path = reference_path(scen, cfg)
    assert path.shape == (2, 2) and np.allclose(path, 0.0)


def test_compiled_carrots_equal_project_and_points_at() -> None:
    """ReferencePath.carrots (compiled) equals its numpy reference, project then points_at, bit for
    bit: random polylines (zero-length segments too), centres off the path, progress carried on."""
    rng = np.random.default_rng(0)
    for trial in range(200):
        P = np.cumsum(rng.normal(size=(int(rng.integers(2, 12)), 2)) * rng.uniform(5, 400), axis=0)
        if trial % 7 == 0 and len(P) > 4:
            P[3] = P[2]  # a zero-length segment
        ref = ReferencePath(P)
        s = rng.uniform(-50, ref.length)
        for _ in range(20):
            p = P[rng.integers(len(P))] + rng.normal(size=2) * 100
            d, spacing = rng.uniform(0, 400), rng.uniform(0, 3)
            want_s = ref.project(p, s)
            want = ref.points_at(want_s + d + spacing * np.arange(1, 31))
            got, s = ref.carrots(p, s, d, spacing, 30)
            assert s == want_s
            np.testing.assert_array_equal(got, want)
