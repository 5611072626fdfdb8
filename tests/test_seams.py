"""Tests at the seams, where a differential test is blind to what both sides share:

- the vector env against the ParallelEnv on episodes that reach the target and on episodes that truncate;
- the cache keys (guidance path, structure plan) against what the cached computation reads, for every
  field of FormationConfig (enumerated, so a new field cannot be forgotten);
- pinned values of the horizon and constraint weights (shared by the UAV-MPC kernel and its numpy reference);
- the numpy polygon geometry the guidance and the scenario's validation share, against shapely.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import shapely
from _compare import step_alongside

import formation_env
from baselines.uav_mpc import UAVMPC, UAVMPCSettings, UAVProblem, constraint_weights, dmpc_terms
from formation_env import guidance, structure_mpc
from formation_env.config import FormationConfig
from formation_env.costs import J_c, J_constraint, horizon_weights
from formation_env.primitives import polygon_closest, polygon_contains, polygon_distance
from formation_env.scenarios import make_scenario

# --------------------------------------------------------------------------
# Vector env == ParallelEnv, on episodes that terminate and episodes that truncate
# --------------------------------------------------------------------------

#: A target 200 m ahead: the structure plan reaches it at step 16 (paper_gathering's obstacles).
NEAR_TARGET = {"target": (200.0, 0.0), "num_uavs": 3}


@pytest.mark.parametrize(("max_cycles", "ending"), [(60, "terminated"), (10, "truncated")])
def test_vector_env_equals_parallel_env_on_episodes_that_reach_the_target_or_truncate(max_cycles: int,
                                                                                       ending: str) -> None:
    """Each sub-env equals its ParallelEnv step by step over at least two episodes per sub-env, and every
    episode ends the way the plan says: reaching the target terminates (and is not a truncation), the
    step limit truncates."""
    scen = make_scenario("paper_gathering").with_(max_cycles=max_cycles, **NEAR_TARGET)
    B, seed = 2, 5
    e = formation_env.parallel_env(scen)
    e.reset(seed=seed)
    reach = e.plan.reached_step  # None: not within the plan's max_cycles steps
    assert (reach is not None) == (ending == "terminated"), reach
    length = max_cycles if reach is None else reach
    ends = step_alongside(scen, B, seed=seed, steps=2 * (length + 1) + 3)
    counts = {kind: np.bincount([x.env for x in ends if x.kind == kind], minlength=B)
              for kind in ("terminated", "truncated")}
    other = "truncated" if ending == "terminated" else "terminated"
    assert np.all(counts[ending] >= 2) and np.all(counts[other] == 0), counts
    assert {x.length for x in ends} == {length}, ends


# --------------------------------------------------------------------------
# Cache keys: every config field the cached computation reads is in its key
# --------------------------------------------------------------------------

def _field_names(cfg: FormationConfig) -> list[str]:
    return [f.name for f in dataclasses.fields(cfg)]


def _candidates(value: Any) -> list[Any]:
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, value - 1]
    if value == float("inf"):  # an unlimited default (comm_range): a finite limit
        return [150.0]
    if isinstance(value, float):
        return [value * 1.1 + 0.01, value * 0.9 - 0.01, value + 1.0]
    if isinstance(value, str):
        return [c for c in ("path", "literal") if c != value]
    raise TypeError(value)


def perturbed_configs(base: FormationConfig) -> Iterator[tuple[str, FormationConfig]]:
    """``(name, config)`` with one field (or one weight, ``structure_weights.w_c``) changed to a valid
    other value, for every field of FormationConfig and of its weight dataclasses."""
    for name in _field_names(base):
        value = getattr(base, name)
        if dataclasses.is_dataclass(value):
            for sub in dataclasses.fields(value):
                for c in _candidates(getattr(value, sub.name)):
                    try:
                        yield f"{name}.{sub.name}", dataclasses.replace(
                            base, **{name: dataclasses.replace(value, **{sub.name: c})})
                        break
                    except ValueError:
                        continue
                else:
                    raise AssertionError(f"no valid perturbation of {name}.{sub.name}: add one to _candidates")
            continue
        for c in _candidates(value):
            try:
                yield name, dataclasses.replace(base, **{name: c})
                break
            except ValueError:
                continue
        else:
            raise AssertionError(f"no valid perturbation of {name}: add one to _candidates")


def _spy(cfg: FormationConfig) -> tuple[FormationConfig, set[str]]:
    """A copy of ``cfg`` that records which fields are read after its construction."""
    reads: set[str] = set()
    names = set(_field_names(cfg))
    on = [False]

    class Spy(FormationConfig):
        def __getattribute__(self, name: str) -> Any:
            if on[0] and name in names:
                reads.add(name)
            return object.__getattribute__(self, name)

    spy = Spy(**{n: getattr(cfg, n) for n in names})
    on[0] = True
    return spy, reads


def test_perturbations_cover_every_config_field() -> None:
    base = FormationConfig()
    changed = {name.split(".")[0] for name, _ in perturbed_configs(base)}
    assert changed == set(_field_names(base))


def test_guidance_path_cache_key_holds_every_field_the_path_reads() -> None:
    """reference_path is cached by a key: a field the planner reads must change the key (else a path
    planned for one value is served for another: the key without l1 accepts a 150 m gap at l1 = 85
    after a call at l1 = 70)."""
    scen = make_scenario("paper_passage")
    base = FormationConfig()
    spy, reads = _spy(base)
    guidance._plan(scen, spy)
    assert "l1" in reads and "a0" in reads
    guidance._PATHS.clear()
    ref = guidance.reference_path(scen, base)
    for name, cfg in perturbed_configs(base):
        before = len(guidance._PATHS)
        try:
            got = guidance.reference_path(scen, cfg)
        except ValueError:
            got = None
        new_entry = len(guidance._PATHS) > before
        if name.split(".")[0] in reads:
            assert new_entry or got is None, f"the path reads {name} but its cache key does not change with it"
        else:
            assert got is not None and np.array_equal(got, ref), name
        guidance._PATHS.clear()
        guidance.reference_path(scen, base)


def test_structure_plan_key_holds_every_field_the_plan_reads() -> None:
    """plan_key hashes every config field but UAV_ONLY_FIELDS: the closed loop must read none of those,
    and each other field must change the key."""
    scen = make_scenario("paper_gathering").with_(max_cycles=6)
    base = FormationConfig()
    settings = structure_mpc.StructureMPCSettings()
    guidance._PATHS.clear()  # a cached path would hide the guidance's reads
    spy, reads = _spy(base)
    structure_mpc._closed_loop(scen, spy, settings, structure_mpc._backend("auto"))
    assert reads, "the spy saw nothing"
    assert not reads & structure_mpc.UAV_ONLY_FIELDS, sorted(reads & structure_mpc.UAV_ONLY_FIELDS)
    key = structure_mpc.plan_key(scen, base, settings)
    for name, cfg in perturbed_configs(base):
        top = name.split(".")[0]
        changed = structure_mpc.plan_key(scen, cfg, settings) != key
        assert changed == (top not in structure_mpc.UAV_ONLY_FIELDS), name


# --------------------------------------------------------------------------
# Pinned weights
# --------------------------------------------------------------------------

def test_horizon_and_constraint_weights_are_pinned() -> None:
    """(HP - k) / HP (eq. 11, 17) and ((H + 1 - k) / H)^2 (the dmpc's hard constraints), k = 1..H."""
    np.testing.assert_allclose(horizon_weights(4), [0.75, 0.5, 0.25, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(horizon_weights(1), [0.0], atol=0)
    np.testing.assert_allclose(constraint_weights(4), [1.0, 0.5625, 0.25, 0.0625], rtol=0, atol=1e-15)
    np.testing.assert_allclose(constraint_weights(1), [1.0], atol=0)
    np.testing.assert_allclose(constraint_weights(10)[[0, 4, 9]], [1.0, 0.36, 0.01], rtol=1e-14)
    # J_constraint: w * tw_k * (1 + (limit - clearance) / limit) per violating entry
    clear = np.array([[3.0], [1.0], [2.0]])  # (H=3, M=1): step 2 violates by half the limit
    assert float(J_constraint(clear, 2.0, 10.0, [1.0, 0.5, 0.25])) == pytest.approx(10.0 * 0.5 * 1.5, rel=1e-15)
    areas = np.array([[1.0, 2.0], [4.0, 0.0], [8.0, 8.0]])  # (HP=3, L=2)
    assert float(J_c(areas, 2.0)) == pytest.approx(2.0 * (3.0 * 2 / 3 + 4.0 * 1 / 3 + 0.0), rel=1e-15)


def test_dmpc_separation_penalty_is_pinned_by_hand() -> None:
    """One other UAV, on the own path at predicted step 2 only: J_sep (the fused kernel and the numpy
    reference) is w_hard * ((H + 1 - 2) / H)^2 * (1 + depth), computed here by hand."""
    cfg = FormationConfig()
    st = UAVMPCSettings()
    H, v = cfg.HP_uav, 4.0
    x0 = np.array([[0.0, 0.0, v, 0.0]])
    structure = np.zeros((1, H, 7))
    structure[..., 2], structure[..., 5], structure[..., 6] = v, 1e4, 1e4  # huge ellipse: J_t ~ const
    others = np.full((1, H, 1, 2), 1e6)
    gap = 5.0  # [m] from the own position at step 2 (x = 2 v dt), along y
    others[0, 1, 0] = (2 * v * cfg.dt, gap)
    p = UAVProblem(x0, structure, others, predicted=True)
    U = np.zeros((1, 1, cfg.HC_uav, 2))
    d_safe = cfg.d1 + st.separation_margin
    want = st.w_hard * ((H + 1 - 2) / H) ** 2 * (1.0 + (d_safe - gap) / d_safe)
    assert float(dmpc_terms(p, U, cfg, st)["J_sep"][0, 0]) == pytest.approx(want, rel=1e-12)
    mpc = UAVMPC(cfg, st)
    mpc.use_kernel = False
    assert float(mpc.terms(p, U)["J_sep"][0, 0]) == pytest.approx(want, rel=1e-12)


# --------------------------------------------------------------------------
# The planners' numpy polygon geometry against shapely
# --------------------------------------------------------------------------

def test_numpy_polygon_geometry_agrees_with_shapely() -> None:
    """primitives.polygon_distance, polygon_closest and polygon_contains (the guidance's clearance grid,
    its bottleneck axes, the start/target check) against shapely, on random convex polygons; the
    boundary counts as outside for polygon_contains and as distance 0."""
    rng = np.random.default_rng(3)
    for _ in range(25):
        hull = shapely.MultiPoint(rng.normal(size=(30, 2)) * rng.uniform(20.0, 300.0, 2)).convex_hull
        poly = np.asarray(shapely.geometry.polygon.orient(hull, 1.0).exterior.coords)[:-1]
        shape = shapely.Polygon(poly)
        pts = rng.uniform(poly.min(0) - 200.0, poly.max(0) + 200.0, (300, 2))
        d = polygon_distance(pts[:, 0], pts[:, 1], poly)
        np.testing.assert_allclose(d, shapely.distance(shape, shapely.points(pts)), rtol=0, atol=1e-9)
        assert np.all((d == 0) == shapely.covers(shape, shapely.points(pts)))
        for p, di in zip(pts, d, strict=True):
            q = polygon_closest(p, poly)
            assert shape.exterior.distance(shapely.Point(q)) < 1e-9
            assert np.hypot(*(q - p)) == pytest.approx(shape.exterior.distance(shapely.Point(p)), abs=1e-9)
            assert polygon_contains(p, poly) == (di == 0 and shape.exterior.distance(shapely.Point(p)) > 0)
        assert not any(polygon_contains(v, poly) for v in poly)  # vertices: on the boundary
        assert polygon_distance(poly[:, 0], poly[:, 1], poly).tolist() == [0.0] * len(poly)


def test_every_planted_mutant_still_finds_its_place_in_the_code() -> None:
    """scripts/mutation.py patches text that must occur exactly once; code that moves must take its
    mutants along, or the campaign silently stops covering it."""
    import importlib.util
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("mutation", root / "scripts" / "mutation.py")
    mutation = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("mutation", mutation)  # its dataclasses look their module up
    spec.loader.exec_module(mutation)
    assert len(mutation.MUTANTS) >= 20
    counts = {m.name: (root / m.path).read_text().count(m.old) for m in mutation.MUTANTS}
    assert all(n == 1 for n in counts.values()), {k: n for k, n in counts.items() if n != 1}
