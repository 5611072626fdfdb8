"""The narrow-passage mode (docs/model.md §Guidance, "The narrow-passage mode"): where neither the
first plan nor the rotation fallback flies a layout whose path passes an opening narrower than
``pass_width``, the structure is planned with a thin reference shape and a heavier J_ab there; every
plan flown before stays that plan, bit for bit."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from formation_env import FormationConfig
from formation_env.contract import check_flown, flight_report, flown_plan, rotates
from formation_env.drawn import gate, s_bend
from formation_env.guidance import (
    NARROW_MARGIN,
    NARROW_W_AB,
    SPEED_STEP,
    ReferencePath,
    narrow_passage,
    pass_width,
    reference_path,
    shape_reference,
)
from formation_env.scenarios import make_scenario
from formation_env.structure_kernel import KERNEL_PARAM_INDEX
from formation_env.structure_mpc import (
    StructureMPC,
    StructureMPCSettings,
    _backend,
    _closed_loop,
    fallback_config,
    narrow_mode,
    plan_structure,
)

CFG = FormationConfig()
SETTINGS = StructureMPCSettings()


def _quiet(fn, *args, **kwargs):  # the route's UserWarning (a narrow opening) is the layout's, not the test's
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return fn(*args, **kwargs)


def test_narrow_passage_is_thin_at_a_150_m_gap_and_absent_on_wide_routes() -> None:
    scen = gate(150.0)
    path = ReferencePath(_quiet(reference_path, scen, CFG))
    shape, where = narrow_passage(path, scen.obstacles, CFG)
    np.testing.assert_array_equal(path.points[:, 1], 0.0)  # straight along +x: arc length = x
    at_gap = int(1075.0 / SPEED_STEP)
    assert where[at_gap] and not where[0] and not where[-1]
    assert shape[at_gap] == pytest.approx(75.0 - NARROW_MARGIN, abs=1.0)  # half the gap less the margin
    assert shape[at_gap] < CFG.l1 <= shape_reference(path, scen.obstacles, CFG).min()  # below shape_reference's floor
    # thin from NARROW_AHEAD before the gap on; the usual reference elsewhere
    assert where[int((1000.0 - 390.0) / SPEED_STEP)] and not where[int((1000.0 - 500.0) / SPEED_STEP)]
    np.testing.assert_array_equal(shape[~where], shape_reference(path, scen.obstacles, CFG)[~where])
    assert narrow_mode(scen, CFG)
    for name in ("paper_passage", "paper_gathering"):
        wide = make_scenario(name)
        ref = ReferencePath(reference_path(wide, CFG))
        assert narrow_passage(ref, wide.obstacles, CFG) is None and not narrow_mode(wide, CFG)
    assert pass_width(CFG) == 190.0


def test_the_150_m_gap_is_flown_by_the_narrow_passage_mode() -> None:
    """Fails on the code before the mode: neither the first plan nor the rotation fallback flies it."""
    scen = gate(150.0)
    first = _quiet(_closed_loop, scen, CFG, SETTINGS, _backend("auto"))
    rotating = _quiet(_closed_loop, scen, fallback_config(CFG), SETTINGS, _backend("auto"))
    assert not flight_report(first, scen, CFG).flown and not flight_report(rotating, scen, CFG).flown
    plan = _quiet(flown_plan, scen, CFG)
    rep = check_flown(plan, scen, CFG)
    assert rep.flown and not rotates(plan) and rep.overlap_max <= 0.01 and rep.area_deviation_max <= 0.25
    assert plan.states[:, 5].min() < CFG.l1  # the ellipse thinner than J_abmin's floor, as the mode asks
    again = _quiet(_closed_loop, scen, CFG, SETTINGS, _backend("auto"), True)
    np.testing.assert_array_equal(again.states, plan.states)  # the served plan is the mode's closed loop


def test_gates_300_m_apart_are_flown_by_the_narrow_mode_with_rotation() -> None:
    """The issue's check layout (offsets +-100 m, a 155 m channel): refused before the mode."""
    scen = s_bend(300.0, (100.0, -100.0))
    plan = _quiet(plan_structure, scen, CFG, use_cache=False)
    rep = check_flown(plan, scen, CFG)
    assert rep.flown and rotates(plan)
    again = _quiet(_closed_loop, scen, fallback_config(CFG), SETTINGS, _backend("auto"), True)
    np.testing.assert_array_equal(again.states, plan.states)


def test_the_mode_leaves_flown_plans_unchanged() -> None:
    """A 160 m gap (through the narrow route) and paper_passage are flown by the first plan: served as before."""
    for scen in (gate(160.0), make_scenario("paper_passage")):
        plan = _quiet(plan_structure, scen, CFG, use_cache=False)
        first = _quiet(_closed_loop, scen, CFG, SETTINGS, _backend("auto"))
        np.testing.assert_array_equal(plan.states, first.states)
        np.testing.assert_array_equal(plan.costs, first.costs)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_the_mode_weighs_j_ab_where_it_applies(backend: str) -> None:
    scen = gate(150.0)
    path = _quiet(reference_path, scen, CFG)
    shape, where = narrow_passage(ReferencePath(path), scen.obstacles, CFG)
    mpc = StructureMPC(CFG, scen.packed_obstacles, scen.target, SETTINGS, path, backend, None, shape, None,
                       np.ones_like(where))
    s = scen.structure_state0(CFG)
    mpc.advance(s)
    w = CFG.structure_weights.w_ab * NARROW_W_AB
    assert mpc.step_cfg.structure_weights.w_ab == w and mpc._params[KERNEL_PARAM_INDEX["w_ab"]] == w
    plain = StructureMPC(CFG, scen.packed_obstacles, scen.target, SETTINGS, path, backend, None, shape, None,
                         np.zeros_like(where))
    plain.advance(s)
    assert plain.step_cfg.structure_weights == CFG.structure_weights


def test_the_narrow_mode_is_the_same_on_both_backends() -> None:
    scen = gate(150.0)
    path = _quiet(reference_path, scen, CFG)
    shape, where = narrow_passage(ReferencePath(path), scen.obstacles, CFG)
    shape = np.full_like(shape, shape.min())  # thin from the start: the mode's reference within 25 steps
    s0 = scen.structure_state0(CFG)
    out = {}
    for backend in ("numba", "numpy"):
        mpc = StructureMPC(CFG, scen.packed_obstacles, scen.target, SETTINGS, path, backend, None, shape, None,
                           np.ones_like(where))
        s, states = s0, []
        for _ in range(25):
            s = mpc.advance(s)[0]
            states.append(s)
        out[backend] = np.array(states)
    np.testing.assert_allclose(out["numba"], out["numpy"], rtol=0, atol=1e-9)
    assert out["numba"][-1, 5] < CFG.a0  # the thin reference is at work


def test_refusal_names_the_mode_when_no_plan_flies() -> None:
    """Gates 300 m apart with offsets +-120 m (the gaps do not overlap sideways): the narrow route,
    flown by none of the four plans; the refusal says which were tried."""
    scen = s_bend(300.0, (120.0, -120.0))
    assert narrow_mode(scen, CFG)
    plan = _quiet(plan_structure, scen, CFG, use_cache=False)
    assert not rotates(plan) and not flight_report(plan, scen, CFG).flown  # the first plan is served
    with pytest.raises(ValueError, match=r"its rotation fallback \(u_theta_fallback = 0.03 rad/s\) does not fly it "
                                         r"either, nor its narrow-passage mode"):
        check_flown(plan, scen, CFG)
    off = FormationConfig(u_theta_fallback=0.0)
    with pytest.raises(ValueError, match=r"; its narrow-passage mode does not fly it either"):
        check_flown(_quiet(plan_structure, scen, off, use_cache=False), scen, off)
    assert not narrow_mode(make_scenario("paper_passage"), CFG)
