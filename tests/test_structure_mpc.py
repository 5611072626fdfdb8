"""The structure MPC: optimality guarantees, caching, rotation, calibration facts."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import FormationConfig, Scenario, make_scenario
from formation_env.costs import structure_obstacle_areas
from formation_env.dynamics import SA, SB, THETA
from formation_env.structure_mpc import StructureMPC, StructureMPCSettings, clear_plan_cache, plan_structure


@pytest.fixture(scope="module")
def passage_plan():
    cfg = FormationConfig()
    return make_scenario("paper_passage"), cfg, plan_structure(make_scenario("paper_passage"), cfg)


@pytest.mark.parametrize("t", [0, 120, 150, 200])
def test_solution_never_worse_than_warm_start_or_zero(passage_plan, t: int) -> None:
    scen, cfg, plan = passage_plan
    mpc = StructureMPC(cfg, scen.packed_obstacles, scen.target)
    rng = np.random.default_rng(t)
    warm = rng.uniform(-1, 1, (cfg.HC_ell, 5)) * np.asarray(cfg.structure_u_max)
    mpc.U_prev = warm.copy()
    sol = mpc.solve(plan.states[t])
    shifted = np.concatenate([warm[1:], warm[-1:]])
    J, _, _ = mpc.evaluate(plan.states[t], np.stack([sol.U, shifted, np.zeros_like(warm)]))
    assert J[0] <= J[1] + 1e-9 and J[0] <= J[2] + 1e-9
    assert sol.cost == pytest.approx(J[0])
    assert sol.prediction.shape == (cfg.HP_ell, 7)
    assert np.all(np.abs(sol.U) <= np.asarray(cfg.structure_u_max) + 1e-12)


def test_default_preset_passes_the_gap_as_calibrated(passage_plan) -> None:
    scen, cfg, plan = passage_plan
    S = plan.states
    area = np.pi * S[:, SA] * S[:, SB]
    overlap = structure_obstacle_areas(S[:, None], scen.packed_obstacles)[:, 0].sum(-1) / area
    assert plan.reached_step is not None and plan.reached_step <= 600
    assert overlap.max() <= 0.005
    assert np.max(np.abs(area - cfg.area0)) / cfg.area0 <= 0.15
    assert S[:, SA].min() < 120.0 < S[:, SB].max()  # both axes change (Fig. 8)


def test_plan_is_cached_and_deterministic() -> None:
    scen, cfg = make_scenario("paper_gathering", max_cycles=40), FormationConfig()
    clear_plan_cache()
    p1 = plan_structure(scen, cfg)
    assert plan_structure(scen, cfg) is p1
    p2 = plan_structure(scen, cfg, use_cache=False)
    np.testing.assert_array_equal(p1.states, p2.states)
    other = plan_structure(scen, FormationConfig.from_kwargs(w_target=0.05))
    assert other is not p1


def test_rotation_is_searched_when_enabled() -> None:
    """A gate tilted across a diagonal route: with u_theta enabled the ellipse rotates."""
    gate = [[[600, 120], [760, 220], [560, 540], [400, 440]], [[760, -340], [920, -240], [720, 80], [560, -20]]]
    scen = Scenario(start=(0, 0), target=(1400, 200), obstacles=gate, max_cycles=150)
    cfg = FormationConfig(u_theta_max=0.02)
    mpc = StructureMPC(cfg, scen.packed_obstacles, scen.target)
    assert 2 in mpc.active
    plan = plan_structure(scen, cfg, StructureMPCSettings(), use_cache=False)
    assert np.ptp(plan.states[:, THETA]) > 0.05
    fixed = plan_structure(scen, FormationConfig(), use_cache=False)
    assert np.ptp(fixed.states[:, THETA]) == 0.0


def test_plan_prediction_helper(passage_plan) -> None:
    _, cfg, plan = passage_plan
    p = plan.predicted(10, cfg.HP_uav)
    np.testing.assert_array_equal(p, plan.predictions[10][: cfg.HP_uav])
    longer = plan.predicted(10, cfg.HP_ell + 5)
    np.testing.assert_array_equal(longer[-5:], np.repeat(plan.predictions[10][-1:], 5, 0))


def test_random_pool_keeps_the_scenarios_other_fields() -> None:
    from formation_env.formation_v0 import parallel_env

    env = parallel_env({"random_pool": [1, 2], "goal_radius": 100.0, "max_cycles": 20, "uav_start": "line"})
    env.reset(seed=0)
    assert env.layout.goal_radius == 100.0 and env.layout.uav_start == "line"
    assert env.layout.name.startswith("random[") and env.layout.obstacles


def test_individual_weights_apply_over_given_weight_dataclasses() -> None:
    from formation_env import StructureWeights

    cfg = FormationConfig.from_kwargs(structure_weights=StructureWeights(w_ab=2.0), w_c=5.0)
    assert cfg.structure_weights.w_c == 5.0 and cfg.structure_weights.w_ab == 2.0


def test_cache_key_covers_every_structure_field_and_no_uav_field() -> None:
    import dataclasses

    from formation_env.structure_mpc import UAV_ONLY_FIELDS, plan_key

    scen, cfg, st = make_scenario("paper_passage"), FormationConfig(), StructureMPCSettings()
    base = plan_key(scen, cfg, st)
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        changed = plan_key(scen, dataclasses.replace(cfg, **{f.name: value + 1}), st)
        assert (changed == base) == (f.name in UAV_ONLY_FIELDS), f.name
    assert plan_key(scen, FormationConfig(guidance="literal"), st) != base
    assert plan_key(scen, FormationConfig.from_kwargs(w_c=1.0), st) != base
    assert plan_key(scen, FormationConfig.from_kwargs(w_t=1.0), st) == base
    assert plan_key(scen.with_(goal_radius=31.0), cfg, st) != base
    assert plan_key(scen, cfg, StructureMPCSettings(n_iters=2)) != base


def test_disk_cache_serves_other_processes_and_memory_cache_is_capped_in_bytes(tmp_path, monkeypatch) -> None:
    import formation_env.structure_mpc as sm

    scen, cfg = make_scenario("paper_gathering", max_cycles=30), FormationConfig()
    monkeypatch.setenv(sm.CACHE_ENV, str(tmp_path))
    clear_plan_cache()
    p1 = plan_structure(scen, cfg)
    files = list(tmp_path.glob("plan-*.npz"))
    assert len(files) == 1
    clear_plan_cache()  # as a fresh process: only the disk holds the plan
    p2 = plan_structure(scen, cfg)
    assert p2 is not p1 and p2.reached_step == p1.reached_step
    np.testing.assert_array_equal(p2.states, p1.states)
    np.testing.assert_array_equal(p2.predictions, p1.predictions)
    files[0].write_bytes(b"torn")  # a broken file is planned again and replaced
    clear_plan_cache()
    np.testing.assert_array_equal(plan_structure(scen, cfg).states, p1.states)
    one = sm._plan_bytes(p1)
    monkeypatch.setattr(sm, "CACHE_BYTES", int(2.5 * one))
    monkeypatch.delenv(sm.CACHE_ENV)
    clear_plan_cache()
    for goal in (30.0, 31.0, 32.0, 33.0):
        plan_structure(scen.with_(goal_radius=goal), cfg)
    assert len(sm._CACHE.plans) == 2 and sm._CACHE.nbytes <= 2.5 * one
    clear_plan_cache()
