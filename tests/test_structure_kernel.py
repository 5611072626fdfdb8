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


def _solve_args(mpc: StructureMPC, s0: np.ndarray, warm: np.ndarray, seed: int) -> tuple:
    """The arguments StructureMPC._solve_compiled passes to the compiled solve."""
    st, cfg = mpc.settings, mpc.cfg
    noise = np.random.default_rng(seed).standard_normal((st.n_iters, st.n_samples, cfg.HC_ell, 5))
    flags = np.array([st.n_elite, st.std0, st.std_decay, st.n_polish, st.polish_step, st.keep_best_in_samples], float)
    return (s0, warm, mpc.optimizer.primitives, noise, flags, mpc.active, mpc.u_max, cfg.HP_ell, mpc._params,
            mpc.obstacles, mpc.goal)


@pytest.mark.parametrize("n_elite", [8, 1, 48])
def test_pruned_solve_returns_exactly_the_unpruned_solve(n_elite: int) -> None:
    """Branch and bound changes no bit: the same inputs, cost, prediction and terms as the
    solve that evaluates every candidate in full, from states far from, near and touching
    the obstacles (J_c > 0 at the optimum), with warm starts good and bad."""
    from formation_env.optim import SamplingSettings
    from formation_env.structure_kernel import solve_structure

    cfg = FormationConfig()
    scen = Scenario(start=(200, 0), target=(2000, 300), obstacles=OBSTACLES)
    mpc = StructureMPC(cfg, scen.packed_obstacles, scen.target, SamplingSettings(n_elite=n_elite))
    rng = np.random.default_rng(3)
    touching = 0
    for i in range(24):
        centre = [(200, 0), (-600, -900), (330, -60), (900, 100), (160, 110)][i % 5]  # far, near, in
        s0 = np.array([centre[0] + rng.uniform(-80, 80), centre[1] + rng.uniform(-80, 80), rng.uniform(2, 8),
                       rng.uniform(-3, 3), 0.0, rng.uniform(40, 200), rng.uniform(40, 200)])
        mpc.goal = np.tile(s0[:2] + rng.uniform(-300, 300, 2), (cfg.HP_ell, 1))
        warm = np.zeros((cfg.HC_ell, 5)) if i % 3 == 0 else rng.uniform(-1, 1, (cfg.HC_ell, 5)) * mpc.u_max
        args = _solve_args(mpc, s0, warm, i)
        pruned, full = solve_structure(*args), solve_structure(*args, prune=False)
        for a, b in zip(pruned, full, strict=True):
            np.testing.assert_array_equal(a, b)
        touching += full[3][4] > 0
    assert touching > 0  # J_c of the optimum is exercised, not only the cheap terms


@pytest.mark.parametrize("name", ["paper_passage", "three_gates"])
def test_default_plan_is_the_unpruned_plan(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    """A closed-loop plan (shortened) with the compiled step (noise, pruned solve and state step in
    one call) equals the reference's: numpy's noise, the unpruned solve, numpy's structure step."""
    from pathlib import Path

    import formation_env.structure_mpc as sm
    from formation_env.scenarios import make_scenario
    from formation_env.structure_kernel import solve_structure

    if name == "three_gates":
        name = str(Path(__file__).resolve().parents[1] / "scripts" / "scenarios" / "three_gates.json")
    scen, cfg = make_scenario(name).with_(max_cycles=120), FormationConfig()
    a = plan_structure(scen, cfg, use_cache=False)
    monkeypatch.setattr(sm, "solve_structure", lambda *args: solve_structure(*args, prune=False))
    monkeypatch.setattr(sm, "solve_and_step", None)  # not called: the reference path steps
    monkeypatch.setattr(sm, "_compiled_noise", lambda rng: False)
    b = plan_structure(scen, cfg, use_cache=False)
    for k in ("states", "inputs", "costs", "predictions"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


@pytest.mark.parametrize("seed", [0, 1, 2026])
def test_compiled_standard_normal_is_numpys(seed: int) -> None:
    """The compiled PCG64 + ziggurat draws numpy's numbers and leaves numpy's state, over enough
    draws to take the wedge and the tail rejections (|x| > ziggurat's r only from the tail)."""
    from formation_env.structure_kernel import pcg64_state, set_pcg64_state, standard_normal

    a, b = np.random.default_rng(seed), np.random.default_rng(seed)
    st = pcg64_state(a)
    for shape in [(3, 48, 5, 5), (1, 1, 1, 1), (40, 50, 50, 5)]:
        x = standard_normal(st, *shape)
        y = b.standard_normal(shape)
        np.testing.assert_array_equal(x, y)
    assert np.abs(y).max() > 3.6541528853610088  # the tail is exercised
    set_pcg64_state(a, st)
    assert a.bit_generator.state == b.bit_generator.state
    np.testing.assert_array_equal(a.standard_normal(7), b.standard_normal(7))


def test_mpc_generator_stays_the_one_source_of_noise() -> None:
    """Reading ``StructureMPC.rng`` between compiled solves gives the state numpy's draws would
    have left; draws made from it in between are seen by the next solve."""
    cfg = FormationConfig()
    scen = Scenario(start=(200, 0), target=(2000, 300), obstacles=OBSTACLES)
    st = StructureMPC(cfg, scen.packed_obstacles, scen.target).settings
    shape = (st.n_iters, st.n_samples, cfg.HC_ell, 5)
    mpc = StructureMPC(cfg, scen.packed_obstacles, scen.target)
    ref = np.random.default_rng(st.seed)
    s = scen.structure_state0(cfg)
    for t in range(4):
        mpc.advance(s) if t % 2 else mpc.solve(s)
        ref.standard_normal(shape)
        assert mpc.rng.bit_generator.state == ref.bit_generator.state
        np.testing.assert_array_equal(mpc.rng.standard_normal(3), ref.standard_normal(3))


def test_compiled_step_helpers_equal_numpy() -> None:
    """structure_kernel.step_state and shift_warm_start equal dynamics.structure_step (with a
    speed ceiling in the parameters) and optim.shift_warm_start, bit for bit."""
    from formation_env.dynamics import structure_step
    from formation_env.optim import shift_warm_start as shift_numpy
    from formation_env.structure_kernel import KERNEL_PARAM_INDEX, kernel_params, shift_warm_start, step_state
    from formation_env.structure_mpc import _step_view

    cfg = FormationConfig()
    rng = np.random.default_rng(11)
    for i in range(500):
        vmax = cfg.v_c_max if i % 2 else rng.uniform(cfg.v_c_min, cfg.v_c_max)
        view = _step_view(cfg, v_c_max=vmax)
        p = kernel_params(cfg)
        p[KERNEL_PARAM_INDEX["v_c_max"]] = vmax
        s = np.array([rng.uniform(-1e3, 1e3), rng.uniform(-1e3, 1e3), rng.uniform(0, 6), rng.uniform(-7, 7),
                      rng.uniform(-3, 3), rng.uniform(5, 300), rng.uniform(5, 300)])
        u = rng.uniform(-1, 1, 5) * np.array([2.0, 0.2, 0.1, 40.0, 40.0])
        np.testing.assert_array_equal(step_state(s, u, p), structure_step(s, u, view))
        U = rng.normal(size=(int(rng.integers(1, 7)), 5))
        np.testing.assert_array_equal(shift_warm_start(U), shift_numpy(U))
