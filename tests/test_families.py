"""Scenario families, levels and the layout pool (docs/model.md §Scenarios, §Layout pool)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import formation_env
from formation_env import FormationConfig, Scenario, parallel_env
from formation_env.episodes import EpisodeFactory
from formation_env.families import (
    TEST_LEVELS_START,
    FunctionFamily,
    RandomFamily,
    get_family,
    levels,
    random_level,
    register_family,
)
from formation_env.layouts import random_layout
from formation_env.vector import FormationVectorEnv

PKG = Path(formation_env.__file__).parent


def _wall(seed: int, cfg: FormationConfig) -> Scenario:
    y = float(np.random.default_rng(seed).uniform(-300.0, 300.0))
    return Scenario(name=f"wall[{seed}]", target=(1500.0, 0.0), uav_start="scattered",
                    obstacles=[[(700.0, y + 150.0), (900.0, y + 150.0), (900.0, y + 600.0), (700.0, y + 600.0)]])


def _box(door: float) -> list[list[tuple[float, float]]]:
    """Walls around the target (1500, 0), with a door ``door`` m wide towards the start (none: 0)."""
    def rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]

    walls = [rect(1150, 350, 1850, 400), rect(1150, -400, 1850, -350), rect(1800, -350, 1850, 350)]
    if door:
        return [*walls, rect(1150, door / 2, 1200, 350), rect(1150, -350, 1200, -door / 2)]
    return [*walls, rect(1150, -350, 1200, 350)]


def _closed(seed: int, cfg: FormationConfig) -> Scenario:
    """Impassable: the target is walled in."""
    return Scenario(name="closed", target=(1500.0, 0.0), obstacles=_box(0.0))


register_family(FunctionFamily("test_wall", _wall, max_cycles=30))
register_family(FunctionFamily("test_closed", _closed))


def _imports(module: str) -> set[str]:
    """The package modules ``module`` imports at module level."""
    tree = ast.parse((PKG / f"{module}.py").read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            out.add(node.module.split(".")[0] if node.module else "")
    return out


def test_the_value_type_and_guidance_import_no_registry_and_the_import_graph_has_no_cycle() -> None:
    assert _imports("scenario") <= {"config", "geometry", "primitives"}  # primitives: formulas, no registry
    assert "scenarios" not in _imports("guidance") and "layouts" not in _imports("guidance")
    assert "structure_mpc" not in _imports("simulator")  # StructurePlan comes from the data module
    graph = {p.stem: _imports(p.stem) for p in PKG.glob("*.py")}
    seen: dict[str, int] = {}

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert m not in path, f"import cycle {' -> '.join((*path, m))}"
        if seen.get(m):
            return
        for n in graph.get(m, ()):
            visit(n, (*path, m))
        seen[m] = 1

    for m in ("scenario", "scenarios", "layouts", "guidance", "families", "plans", "episodes", "structure_mpc"):
        visit(m, ())


def test_a_registered_family_serves_env_and_vector_env() -> None:
    e = parallel_env("test_wall", num_levels=3, num_uavs=2)
    assert e.max_cycles == 30 and e.scenario.random_pool == range(3)
    names = set()
    for s in range(8):
        e.reset(seed=s)
        names.add(e.layout.name)
    assert names <= {"wall[0]", "wall[1]", "wall[2]"} and len(names) > 1
    v = FormationVectorEnv(2, "test_wall", num_levels=3, num_uavs=2)
    obs, _ = v.reset(seed=4)
    o, _ = parallel_env("test_wall", num_levels=3, num_uavs=2).reset(seed=5)
    assert np.array_equal(obs[1], np.stack([o[a] for a in sorted(o, key=lambda a: int(a[4:]))]))


def test_registry_rejects_clashes_and_non_families() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_family(FunctionFamily("test_wall", _closed))
    with pytest.raises(ValueError, match="fixed scenario"):
        register_family(FunctionFamily("paper_passage", _wall))
    with pytest.raises(TypeError, match="draw"):
        register_family(object())
    with pytest.raises(ValueError, match="unknown scenario family 'nope'"):
        get_family("nope")
    with pytest.raises(ValueError, match="families"):
        parallel_env("nope")


def test_levels_follow_procgen_and_the_test_split_is_held_out() -> None:
    assert levels() == range(16) and levels(5, 10) == range(10, 15)
    assert levels(split="test") == range(TEST_LEVELS_START, TEST_LEVELS_START + 100)
    assert levels(3, 2, "test")[0] == TEST_LEVELS_START + 2
    with pytest.raises(ValueError, match="held-out"):
        levels(10, TEST_LEVELS_START - 5)
    with pytest.raises(ValueError, match="split"):
        levels(split="val")
    with pytest.raises(ValueError, match="either"):
        parallel_env("random", num_levels=4, random_pool=[1, 2])
    with pytest.raises(ValueError, match="fixed scenario"):
        parallel_env("paper_passage", num_levels=4)
    e = parallel_env("random", split="test", num_levels=2, max_cycles=5, num_uavs=2)
    e.reset(seed=0)
    assert int(e.layout.name[7:-1]) >= TEST_LEVELS_START


def _gap(seed: int, cfg: FormationConfig) -> Scenario:
    """The target behind a 200 m door: passable for 2 * l1 <= 200 m only."""
    return Scenario(name=f"gap[{seed}]", target=(1500.0, 0.0), obstacles=_box(200.0))


register_family(FunctionFamily("test_gap", _gap, max_cycles=5))


def test_passability_is_checked_with_the_envs_own_config(monkeypatch: pytest.MonkeyPatch) -> None:
    parallel_env("test_gap", num_levels=1).reset(seed=0)  # l1 = 70 m: 140 m fit through 200 m
    with pytest.raises(ValueError, match="'test_gap', level 0 is not passable"):
        parallel_env("test_gap", num_levels=1, l1=120.0).reset(seed=0)
    with pytest.raises(ValueError, match="'test_closed', level 0 is not passable"):
        parallel_env("test_closed", num_levels=1).reset(seed=0)
    seen = []
    monkeypatch.setattr("formation_env.families.random_level", lambda seed, cfg: seen.append(cfg) or
                        random_level(seed, cfg))
    parallel_env("random", random_pool=[7], l1=60.0, max_cycles=5, num_uavs=2).reset(seed=0)
    assert any(c.l1 == 60.0 for c in seen)  # the episode layouts are drawn against the env's l1


def test_a_reset_draws_nothing_again(monkeypatch: pytest.MonkeyPatch) -> None:
    e = parallel_env("random", random_pool=[3, 4], max_cycles=8, num_uavs=2)
    e.reset(seed=0)

    def fail(*args: object) -> None:
        raise AssertionError("drawn again")

    monkeypatch.setattr(RandomFamily, "draw", fail)
    monkeypatch.setattr("formation_env.episodes.plan_key", fail)
    for s in range(6):
        e.reset(seed=s)
    assert e.layout.name in ("random[3]", "random[4]")


def test_the_pool_memo_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("formation_env.episodes.POOL_ENTRIES", 3)
    monkeypatch.setattr("formation_env.episodes.PREPARE_LIMIT", 0)  # level by level, as a huge pool
    e = parallel_env("test_wall", num_levels=12, num_uavs=2, max_cycles=4)
    for s in range(30):
        e.reset(seed=s)
    assert len(e.episodes._levels) == 3


def test_one_factory_serves_both_envs_and_overrides_apply_to_every_level() -> None:
    v = FormationVectorEnv(2, "random", random_pool=[1, 2], max_cycles=6, num_uavs=2, target=(2500.0, 100.0))
    assert isinstance(v._env.episodes, EpisodeFactory)
    v.reset(seed=0)
    assert all(lay.target == (2500.0, 100.0) for lay in v._layouts)


def test_drawn_families_draw_only_layouts_the_contract_accepts() -> None:
    from formation_env.drawn import DRAWN_FAMILIES
    from formation_env.families import DRAWN_MAX_CYCLES, DrawnFamily, get_family
    from formation_env.guidance import check_passable
    from formation_env.scenario import scenario_to_dict

    cfg = FormationConfig()
    fam = get_family("drawn")
    names = set()
    for seed in range(3):
        scen = fam.draw(seed, cfg)
        check_passable(scen, cfg)  # raises if the structure could not fly it
        assert scen.max_cycles == DRAWN_MAX_CYCLES
        assert scenario_to_dict(scen) == scenario_to_dict(fam.draw(seed, cfg))  # pure in (seed, cfg)
        names.add(scen.name)
    assert len(names) == 3
    assert get_family("drawn_close_target").draw(0, cfg).name.startswith("drawn:close_target")
    for member in DRAWN_FAMILIES:
        assert get_family(f"drawn_{member}").members == (member,)
    with pytest.raises(ValueError, match="members"):
        DrawnFamily("x", ("spiral",))


def test_broad_family_mixes_random_and_drawn_levels_by_seed() -> None:
    from formation_env.families import get_family

    fam, cfg = get_family("broad"), FormationConfig()
    kinds = [fam.draw(s, cfg).name.startswith("drawn:") for s in range(8)]
    assert any(kinds) and not all(kinds)
    assert kinds == [fam.draw(s, cfg).name.startswith("drawn:") for s in range(8)]


def test_random_levels_are_random_layout_where_it_flies() -> None:
    """The flight check redraws from random_layout's own stream only where its layout is not flown:
    elsewhere (every seed of 1000-1099, measured) the level is random_layout's layout bit for bit."""
    cfg = FormationConfig()
    for seed in (1000, 1001):
        a, b = RandomFamily().draw(seed, cfg), random_layout(seed, cfg=cfg)
        assert a.structure_key() == b.structure_key() and a.name == b.name


def test_a_drawn_level_whose_first_draw_is_not_a_valid_layout_is_redrawn() -> None:
    # Seed 32's first bent corridor puts its target inside an earlier wall: Scenario refuses it.
    from formation_env.drawn import draw_layout

    with pytest.raises(ValueError, match="target must lie outside every obstacle"):
        rng = np.random.default_rng(32)
        fam = get_family("drawn_bent_corridor")
        draw_layout(fam.members[int(rng.integers(len(fam.members)))], rng)
    scen = get_family("drawn_bent_corridor").draw(32, FormationConfig())
    assert scen.obstacles and scen.name.startswith("drawn:bent_corridor")


def test_a_drawn_family_does_not_warn_about_the_draws_it_refuses(monkeypatch: pytest.MonkeyPatch) -> None:
    """Level 2 of drawn_near_block is its third draw: the first two break a rule (check_passable's
    warning and refusal come together) and are redrawn, so nothing reaches the user."""
    import warnings

    from formation_env import guidance

    monkeypatch.setattr(guidance, "_PATHS", type(guidance._PATHS)())  # the rules run afresh, as in a new process
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scen = get_family("drawn_near_block").draw(2, FormationConfig())
    assert scen.name == "drawn:near_block[start,d=52,bearing=-113deg,size=244x230]"
    assert [str(w.message) for w in caught if issubclass(w.category, UserWarning)] == []
