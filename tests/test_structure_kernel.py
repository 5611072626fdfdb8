"""The compiled candidate evaluation equals the numpy reference (rollout, J_z terms, exact areas)."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import FormationConfig, Scenario
from formation_env.structure_mpc import StructureMPC, plan_structure

OBSTACLES = [[[900, 120], [1100, 120], [1100, 520], [900, 520]],
             [[300, -200], [420, -150], [380, 40], [260, 10], [240, -120]],  # pentagon, padded when packed
             [[150, 60], [260, 90], [170, 240]]]


@pytest.mark.parametrize("hc,hp,u_theta", [(5, 30, 0.0), (5, 30, 0.02), (1, 12, 0.02), (8, 8, 0.0), (9, 6, 0.0)])
def test_kernel_equals_numpy_reference(hc: int, hp: int, u_theta: float) -> None:
    cfg = FormationConfig(HC_ell=min(hc, hp), HP_ell=hp, u_theta_max=u_theta)
    scen = Scenario(start=(200, 0), target=(2000, 300), obstacles=OBSTACLES)
    mpcs = [StructureMPC(cfg, scen.packed_obstacles, scen.target, backend=b) for b in ("numba", "numpy")]
    rng = np.random.default_rng(hc + hp)
    for _ in range(5):
        s0 = np.array([rng.uniform(100, 350), rng.uniform(-150, 150), rng.uniform(2, 5), rng.uniform(-3, 3),
                       rng.uniform(-3, 3), rng.uniform(10, 260), rng.uniform(10, 200)])
        # bounds wider than the config's: saturation of v_c and of the axis floor is exercised
        U = rng.uniform(-3, 3, (64, hc, 5)) * np.array([1.0, 0.1, 0.1, 10.0, 10.0])
        goal = np.column_stack([rng.uniform(0, 2000, hp), rng.uniform(-300, 300, hp)])  # one point per step
        for m in mpcs:
            m.goal = goal
        (J1, t1, x1), (J0, t0, x0) = (m.evaluate(s0, U) for m in mpcs)
        np.testing.assert_allclose(x1, x0, rtol=1e-9, atol=1e-9)
        for k in t0:
            np.testing.assert_allclose(t1[k], t0[k], rtol=1e-9, atol=1e-9 * max(1.0, np.abs(t0[k]).max()))
        np.testing.assert_allclose(J1, J0, rtol=1e-9)
        assert t0["J_c"].max() > 0  # overlaps are exercised


def test_plans_of_both_backends_agree() -> None:
    scen, cfg = Scenario(obstacles=OBSTACLES[:1], max_cycles=60), FormationConfig()
    a, b = (plan_structure(scen, cfg, use_cache=False, backend=k) for k in ("numba", "numpy"))
    np.testing.assert_allclose(a.states, b.states, rtol=1e-9, atol=1e-9)


def test_kernel_area_equals_the_exact_reference_on_every_kind_of_overlap() -> None:
    """Random ellipses against triangles to octagons (either orientation, padded): disjoint,
    touching, corner cuts, chords, polygon inside the ellipse and ellipse inside the polygon."""
    from formation_env.geometry import ellipse_polygon_intersection_area, pack_polygons
    from formation_env.structure_kernel import ellipse_polygon_area

    rng = np.random.default_rng(7)
    kinds = set()
    for i in range(3000):
        n = int(rng.integers(3, 9))
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        poly = rng.uniform(20, 300) * np.column_stack([np.cos(t), np.sin(t)])
        poly = poly if i % 2 else poly[::-1]
        if i % 3 == 0:
            poly = pack_polygons([poly, np.zeros((n + 2, 2))])[0]  # padded with repeated vertices
        c = rng.uniform(-350, 350, 2)
        a, b, th = rng.uniform(10, 300), rng.uniform(10, 300), rng.uniform(-np.pi, np.pi)
        ref = ellipse_polygon_intersection_area(c, a, b, th, poly)
        got = ellipse_polygon_area(c[0], c[1], a, b, th, np.ascontiguousarray(poly))
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-9 * a * b)
        kinds.add(0 if ref == 0 else 2 if abs(ref - np.pi * a * b) < 1e-9 * a * b else 1)
    assert kinds == {0, 1, 2}
