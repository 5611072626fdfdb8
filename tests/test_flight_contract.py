"""The flight half of the structure's contract (docs/model.md §Scenarios, §Layout pool): the env
accepts a layout only if the structure's plan flies it (reaches the target, overlap <= 1 %, area
within 25 %), at construction for a fixed scenario and for every level a family serves."""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

import numpy as np
import pytest

from formation_env import FormationConfig, Scenario, parallel_env
from formation_env import plans as pc
from formation_env.contract import AREA_OK, OVERLAP_OK, check_flown, flight_report, served_plan
from formation_env.drawn import DRAWN_FAMILIES, draw_layout
from formation_env.families import _DRAWN, FunctionFamily, get_family, register_family
from formation_env.guidance import check_passable
from formation_env.plans import StructurePlan
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import plan_structure

CFG = FormationConfig()


@functools.lru_cache(maxsize=1)
def _unflown() -> tuple[Scenario, StructurePlan]:
    """A drawn S-bend that the rules accept and the structure does not fly (scripts/drawn_layouts.py
    --seed0 100 --families s_bend lists 102 and 107 as "accepted, not flown"), with its plan."""
    k = DRAWN_FAMILIES.index("s_bend")
    # 102, 107, 112: flown by the rotation fallback since r18; 125 by the narrow-passage mode since f18c
    for seed in (107, 102, 112, 125, 1015, 1021):
        scen = draw_layout("s_bend", np.random.default_rng([seed, k])).with_(max_cycles=600)
        try:
            check_passable(scen, CFG)
        except ValueError:
            continue
        plan = plan_structure(scen, CFG)
        if not flight_report(plan, scen, CFG).flown:
            return scen, plan
    pytest.skip("the structure now flies every candidate: pick another accepted, not flown layout")


def test_a_layout_the_rules_accept_but_the_structure_does_not_fly_is_refused_at_construction() -> None:
    scen, plan = _unflown()
    rep = flight_report(plan, scen, CFG)
    head = f"scenario {scen.name!r}: the structure MPC does not fly this layout: "
    with pytest.raises(ValueError, match=re.escape(head)) as e:
        parallel_env(scen)
    msg = str(e.value)
    if rep.overlap_max > OVERLAP_OK:
        assert (f"at step {rep.overlap_step} its ellipse overlaps obstacle {rep.overlap_obstacle} by "
                f"{100 * rep.overlap_max:.1f} % of its area (limit 1 %)") in msg
    if rep.area_deviation_max > AREA_OK:
        assert f"at step {rep.area_step} its area is {100 * rep.area_deviation_max:.1f} % off" in msg
        assert "(limit 25 %)" in msg
    if rep.reached_step is None:
        assert f"within max_cycles = 600 (closest {rep.closest:.0f} m at step {rep.closest_step})" in msg
    # guidance="literal" is the paper's eq. (7): not checked
    parallel_env(scen, guidance="literal", max_cycles=3)


def test_a_flown_layout_is_accepted_and_the_first_reset_reuses_the_checked_plan() -> None:
    e = parallel_env("paper_gathering")
    plan = pc._CACHE.get(e.episodes._entry(-1).key)
    assert plan is not None and flight_report(plan, e.scenario, e.cfg).flown
    e.reset(seed=0)
    assert e.plan is plan  # planned once, at construction


def _moving_plan(xs: np.ndarray, a: np.ndarray, reached: int | None) -> StructurePlan:
    T = len(xs) - 1
    S = np.zeros((T + 1, 7))
    S[:, 0], S[:, 2], S[:, 4], S[:, 5], S[:, 6] = xs, 4.0, np.pi / 2, a, CFG.b0
    return StructurePlan(S, np.zeros((T, 5)), np.zeros((T, 2, 7)), np.zeros(T), reached, np.zeros(T))


def test_the_report_names_the_step_the_obstacle_and_the_numbers() -> None:
    # An ellipse moving along x into the second of two boxes, then shrinking its long axis to 100 m.
    boxes = [[(-500, 900), (-400, 900), (-400, 1000), (-500, 1000)], [(300, -50), (600, -50), (600, 50), (300, 50)]]
    scen = Scenario(name="probe", target=(2000.0, 0.0), obstacles=boxes)
    xs = np.linspace(0.0, 400.0, 41)
    a = np.where(np.arange(41) >= 30, 100.0, CFG.a0)
    plan = _moving_plan(xs, a, None)
    rep = flight_report(plan, scen, CFG)
    assert rep.reached_step is None and rep.steps == 40 and rep.closest_step == 40
    assert rep.closest == pytest.approx(1600.0)
    assert rep.overlap_obstacle == 1 and rep.overlap_step == 40 and rep.overlap_max > 0.3
    assert rep.area_step >= 30 and rep.area_deviation_max == pytest.approx(0.5)
    with pytest.raises(ValueError) as e:
        check_flown(plan, scen.with_(max_cycles=40), CFG)
    msg = str(e.value)
    assert msg.startswith("scenario 'probe': the structure MPC")
    assert "at step 40 its ellipse overlaps obstacle 1 by" in msg
    assert "its area is 50.0 % off pi a0 b0 (limit 25 %)" in msg
    assert "does not reach the target within max_cycles = 40 (closest 1600 m at step 40)" in msg
    with pytest.raises(ValueError) as e:  # a caller's short episode: the bounds only
        check_flown(plan, scen, CFG, reach=False)
    assert "reach" not in str(e.value)
    # An obstacle the initial ellipse overlaps already is the user's set-up: not counted.
    start = Scenario(name="start", target=(2000.0, 0.0), obstacles=[[(-10, -10), (10, -10), (10, 10), (-10, 10)]])
    rep = flight_report(_moving_plan(np.linspace(0.0, 10.0, 3), np.full(3, CFG.a0), 2), start, CFG)
    assert rep.ignored == (0,) and rep.overlap_max == 0.0 and rep.flown


def test_a_plan_with_another_max_cycles_is_cut_from_the_plan_not_planned_again() -> None:
    scen = make_scenario("paper_gathering")
    long, short = (plan_structure(scen.with_(max_cycles=m), CFG, use_cache=False) for m in (20, 8))
    cut = served_plan(long, 8)
    for f in ("states", "inputs", "predictions", "costs"):
        np.testing.assert_array_equal(getattr(cut, f), getattr(short, f))
    assert cut.reached_step is None and served_plan(short, 20) is None
    full = plan_structure(scen, CFG)
    assert full.reached_step is not None and served_plan(full, 2 * scen.max_cycles) is full


def _unflown_level(seed: int, cfg: FormationConfig) -> Scenario:
    return _unflown()[0].with_(name=f"unflown[{seed}]")


def test_a_user_family_whose_level_is_not_flown_is_refused_naming_the_family_and_the_level() -> None:
    _unflown()  # skips when every candidate flies
    register_family(FunctionFamily("test_unflown", _unflown_level), replace=True)
    with pytest.raises(ValueError, match=r"family 'test_unflown', level 0 is not flown for this config: scenario "
                                         r"'unflown\[0\]': the structure MPC does not fly this layout: at step \d+"):
        parallel_env("test_unflown", num_levels=1)


LEVEL = 37  #: a drawn_s_bend level whose first draw is redrawn (11 until the narrow-passage mode flew it)


def test_redrawn_levels_are_the_same_with_and_without_workers_cold_or_warm(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """drawn_s_bend level 37: its first draw passes the rules but is not flown (nor by the rotation
    fallback, which flies level 1's since r18, nor by the narrow-passage mode, which flies level 11's
    since f18c), so it is redrawn.  The pool's levels 37 and 3 are drawn, checked and planned in two
    workers; the same in this process."""
    import formation_env.families as fams

    fam = get_family("drawn_s_bend")
    rng = np.random.default_rng(LEVEL)
    rng.integers(1)
    first = draw_layout("s_bend", rng).with_(max_cycles=fam.max_cycles)
    check_passable(first, CFG)
    if flight_report(plan_structure(first, CFG), first, CFG).flown:
        pytest.skip(f"the structure now flies level {LEVEL}'s first draw: pick a level that is redrawn")
    calls: list[int] = []
    real = fams.flown_plan
    monkeypatch.setattr(fams, "flown_plan", lambda *a, **kw: calls.append(os.getpid()) or real(*a, **kw))
    pool = [2, LEVEL, 3]
    pc.clear_plan_cache()
    _DRAWN.clear()
    e = parallel_env("drawn_s_bend", random_pool=pool, num_uavs=2, plan_cache=tmp_path / "w", plan_workers=2)
    before = len(calls)  # level 2, drawn at construction
    assert e.episodes.prepare() == 2
    assert len(calls) == before  # levels LEVEL and 3 were checked in the workers
    workers = {s: e.episodes._entry(i).scenario for i, s in enumerate(pool)}
    assert workers[LEVEL].name != first.name
    for s, scen in workers.items():  # every level served is flown
        check_flown(pc._CACHE.get(e.episodes._entry(pool.index(s)).key), scen, CFG)
    _DRAWN.clear()
    serial = {s: fam.draw(s, CFG) for s in pool}  # in this process, the plans of flown draws in memory
    for s in pool:
        assert serial[s].structure_key()[:3] == workers[s].structure_key()[:3]
    # Warm: a new process would find the accepted draws on disk and draw nothing.
    pc.clear_plan_cache()
    _DRAWN.clear()
    monkeypatch.setattr(type(fam), "draw", lambda *a: pytest.fail("drawn again"))
    warm = parallel_env("drawn_s_bend", random_pool=pool, num_uavs=2, plan_cache=tmp_path / "w", plan_workers=0)
    assert warm.episodes.prepare() == 0
    for i, s in enumerate(pool):
        assert warm.episodes._entry(i).scenario.structure_key()[:3] == workers[s].structure_key()[:3]
