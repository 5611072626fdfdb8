"""The compiled simulator step against the numpy reference functions (the oracle).

Tolerances: with float64 states every output is within 1e-12 (relative and absolute) of the
reference, the float32 observations within one float32 rounding step (rtol 1e-6); with
float32 states (arithmetic still float64, results stored as float32) the outputs are within
``F32_RTOL`` / ``F32_ATOL`` of the float64 reference flown from the same initial states.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from formation_env import simulator as simmod
from formation_env.config import FormationConfig
from formation_env.costs import UAV_TERMS
from formation_env.dynamics import clip_uav_input, uav_step
from formation_env.geometry import as_convex_polygon, pack_polygons
from formation_env.observation import encode_observations
from formation_env.simulator import (
    OUT_COLUMNS,
    Simulator,
    safety_cost,
    step_cost_terms,
    structure_blocks,
    uav_facts,
)

F32_RTOL, F32_ATOL = 1e-5, 1e-4


class FakePlan:
    """What the simulator reads of a StructurePlan: ``T``, ``states`` (T + 1, 7), ``predicted``."""

    def __init__(self, rng: np.random.Generator, T: int, horizon: int) -> None:
        self.T = T
        self.states = _random_structures(rng, T + 1)
        self.predictions = [_random_structures(rng, horizon) for _ in range(T)]

    def predicted(self, t: int, horizon: int) -> np.ndarray:
        p = self.predictions[min(t, self.T - 1)]
        return p[:horizon] if horizon <= len(p) else np.concatenate([p, np.repeat(p[-1:], horizon - len(p), 0)])


def _random_structures(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-150, 150, (n, 2)), rng.uniform(2, 5, n), rng.uniform(-4, 4, (n, 2)),
                            rng.uniform(20, 200, (n, 2))])


def _random_polygons(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    out = []
    for _ in range(count):
        k = int(rng.integers(3, 7))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        r = rng.uniform(20, 80)
        pts = rng.uniform(-250, 250, 2) + r * np.column_stack([np.cos(ang), np.sin(ang)])
        try:
            out.append(as_convex_polygon(pts))
        except ValueError:  # a degenerate draw
            continue
    return out


def _random_uavs(rng: np.random.Generator, n: int, polys: list[np.ndarray]) -> np.ndarray:
    x = np.column_stack([rng.uniform(-300, 300, (n, 2)), rng.uniform(2, 6, n), rng.uniform(-4, 4, n)])
    if n >= 4:  # ties: two at the same point, two others at the same distance (5 m) from UAV 0
        x[1, :2] = x[0, :2]
        x[2, :2] = x[0, :2] + [3.0, -4.0]
        x[3, :2] = x[0, :2] + [-4.0, 3.0]
    if n >= 5:
        x[4, :2] = 1e5  # far away: observation entries are clipped
    if n >= 6 and polys:
        x[5, :2] = polys[0][0]  # on an obstacle vertex (inside, on the edge)
    if n >= 7 and polys:
        x[6, :2] = polys[0].mean(0)  # inside an obstacle
    return x


def _reference(x: np.ndarray, u: np.ndarray | None, plan: FakePlan, t: int, polys: list[np.ndarray],
               cfg: FormationConfig) -> dict[str, Any]:
    """One env's step (or, with ``u`` None, its observation after a reset) by the reference functions."""
    structure = plan.states[t][None]
    packed = pack_polygons(polys)
    if u is None:
        new = x[None]
        terms = dict.fromkeys(UAV_TERMS, np.zeros((1, len(x))))
    else:
        applied = clip_uav_input(u, cfg)[None]
        new = uav_step(x[None], applied, cfg)
        terms = step_cost_terms(new, applied, structure, cfg)
    facts = uav_facts(new, structure, packed)
    cost = safety_cost(facts, cfg) if u is not None else np.zeros((1, len(x)))
    total = sum(terms[k] for k in UAV_TERMS)
    out = np.stack([*(terms[k] for k in UAV_TERMS), cost, facts.d_M, facts.nearest_distance,
                    -cfg.reward_scale * total], -1)[0]
    obs = encode_observations(new, structure_blocks(plan, t, cfg.HP_uav)[None], cfg, packed)[0]
    flags = np.stack([facts.inside, facts.in_obstacle], -1)[0]
    return {"states": new[0], "out": out, "obs": obs, "flags": flags}


def _check(sim: Simulator, b: int, want: dict[str, Any], rtol: float = 1e-12, atol: float = 1e-12,
           obs_atol: float = 1e-6) -> None:
    np.testing.assert_allclose(sim.states[b], want["states"], rtol=rtol, atol=atol)
    for c, name in enumerate(OUT_COLUMNS):
        np.testing.assert_allclose(sim.out[c, b], want["out"][:, c], rtol=rtol, atol=atol, err_msg=name)
    assert np.array_equal(sim.flags[:, b].T, want["flags"])
    o = sim.out[:, b]  # the reward is exactly -reward_scale times the sum of the stored terms
    assert np.array_equal(o[8], -sim.cfg.reward_scale * (o[0] + o[1] + o[2] + o[3] + o[4]))
    np.testing.assert_allclose(sim.obs[b], want["obs"], rtol=1e-6, atol=obs_atol)


CASES = [
    (1, {}), (2, {"neighbours": 3}), (4, {"neighbours": 2, "obstacle_slots": 1}), (8, {}),
    (8, {"dt": 0.4, "reward_scale": 0.01}), (12, {"neighbours": 10, "obstacle_slots": 6}),
    (5, {"neighbours": 0, "obstacle_slots": 0, "HP_uav": 6, "HC_uav": 3}),
]


@pytest.mark.parametrize(("n", "kw"), CASES, ids=[f"n{n}-{'-'.join(kw) or 'default'}" for n, kw in CASES])
def test_kernel_equals_reference_float64(n: int, kw: dict[str, Any]) -> None:
    cfg = FormationConfig(**kw)
    rng = np.random.default_rng(n)
    B, T = 5, 6
    plans = [FakePlan(rng, T, cfg.HP_uav) for _ in range(2)]
    layouts = [_random_polygons(rng, int(rng.integers(0, 5))) for _ in range(B)]
    sim = Simulator(cfg, n, B)
    xs = [_random_uavs(rng, n, layouts[b]) for b in range(B)]
    for b in range(B):
        sim.load(b, plans[b % 2], layouts[b], xs[b])
    sim.mode[-1] = 0  # left alone
    before = sim.states[-1].copy()
    sim.run()
    for b in range(B - 1):
        _check(sim, b, _reference(xs[b], None, plans[b % 2], 0, layouts[b], cfg))
    assert np.array_equal(sim.states[-1], before)
    sim.mode[:] = 1
    for t in range(1, T + 1):
        x0 = sim.states.copy()
        u = rng.uniform(-3, 3, (B, n, 2))  # out of bounds too: clipped
        sim.run(u)
        assert np.array_equal(sim.t, [t] * (B - 1) + [t])
        for b in range(B):
            _check(sim, b, _reference(x0[b], u[b], plans[b % 2], t, layouts[b], cfg))


def test_kernel_float32_states_within_documented_tolerance() -> None:
    cfg = FormationConfig()
    rng = np.random.default_rng(3)
    plan, polys = FakePlan(rng, 8, cfg.HP_uav), _random_polygons(rng, 4)
    x = _random_uavs(rng, 8, polys)
    x[4, :2] = 200.0  # float32 positions: keep them at the scale of the scene
    sim = Simulator(cfg, 8, 1, dtype=np.float32)
    sim.load(0, plan, polys, x)
    assert sim.states.dtype == np.float32
    sim.run()
    sim.mode[0] = 1
    ref = x.copy()
    for t in range(1, 9):
        u = rng.uniform(-1, 1, (1, 8, 2)).astype(np.float32)
        sim.run(u)
        want = _reference(ref, u[0].astype(float), plan, t, polys, cfg)
        ref = want["states"]
        _check(sim, 0, want, rtol=F32_RTOL, atol=F32_ATOL, obs_atol=F32_ATOL)


def test_tables_compact_and_keep_every_env_in_place(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(simmod, "TABLE_ENTRIES", 3)
    cfg = FormationConfig()
    rng = np.random.default_rng(5)
    B = 3
    plans = [FakePlan(rng, 8, cfg.HP_uav) for _ in range(6)]
    layouts = [_random_polygons(rng, 3) for _ in range(6)]
    sim = Simulator(cfg, 4, B)
    x = _random_uavs(rng, 4, [])
    for k in range(6):  # each load adds a layout; beyond 3 the unused ones are dropped
        sim.load(k % B, plans[k], layouts[k], x)
        sim.run()
        sim.mode[:] = 1
        u = rng.uniform(-1, 1, (B, 4, 2))
        x0 = sim.states.copy()
        sim.run(u)
        assert len(sim.table) <= 3 + 1
        for b in range(B):
            k_b = k - ((k - b) % B)
            if k_b < 0:
                continue
            _check(sim, b, _reference(x0[b], u[b], plans[k_b], int(sim.t[b]), layouts[k_b], cfg))


def test_kernel_runs_with_numba_disabled() -> None:
    """NUMBA_DISABLE_JIT=1 runs the same Python code (for debugging): same results."""
    code = """
import numpy as np
from formation_env import parallel_env
e = parallel_env("paper_passage", max_cycles=5, num_uavs=3)
obs, _ = e.reset(seed=1)
out = e.step({a: np.array([0.3, -0.1]) for a in e.agents})
np.save("RESULT", np.concatenate([out[0]["uav_1"], [out[1]["uav_2"]]]))
"""
    res = []
    for flag in ("0", "1"):
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"b1_nojit_{flag}_{os.getpid()}.npy")
        env = {**os.environ, "NUMBA_DISABLE_JIT": flag}
        subprocess.run([sys.executable, "-c", code.replace("RESULT", path)], check=True, env=env, timeout=300)
        res.append(np.load(path))
        os.remove(path)
    np.testing.assert_allclose(res[0], res[1], rtol=1e-6, atol=1e-6)


def test_fresh_outputs_never_overwrite_arrays_still_held() -> None:
    """run(fresh=True) reuses an output array only once nothing outside holds it (or a view of it)."""
    cfg = FormationConfig()
    rng = np.random.default_rng(2)
    sim = Simulator(cfg, 3, 2)
    for b in range(2):
        sim.load(b, FakePlan(rng, 12, cfg.HP_uav), [], _random_uavs(rng, 3, []))
    sim.run(fresh=True)
    sim.mode[:] = 1
    held, views = [], []
    for t in range(10):
        sim.run(rng.uniform(-1, 1, (2, 3, 2)), fresh=True)
        if t < 5:
            held.append((sim.obs, sim.obs.copy()))
            views.append((sim.out[8], sim.out[8].copy()))
    ids = {id(sim.obs)}
    for _ in range(4):
        sim.run(rng.uniform(-1, 1, (2, 3, 2)), fresh=True)
        ids.add(id(sim.obs))
    assert all(np.array_equal(a, copy) for a, copy in held + views)
    assert len(ids) <= 3  # after the first steps, unreferenced arrays are reused


def _crowded_layout(rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray]:
    """14 obstacles around the origin (a mirrored pair and a duplicate: exactly equal distances) and 10 UAVs
    among them: at the origin (the ties), on a vertex, inside, between neighbouring obstacles, far away."""
    polys = _random_polygons(rng, 11)
    polys = [p * 0.6 for p in polys]  # crowd them within about 150 m of the origin
    polys += [polys[0].copy(), -polys[1], as_convex_polygon(np.array([[-30.0, -30], [30, -30], [30, 30], [-30, 30]]))]
    centres = np.array([p.mean(0) for p in polys])
    x = np.column_stack([rng.uniform(-150, 150, (10, 2)), rng.uniform(2, 6, 10), rng.uniform(-4, 4, 10)])
    x[0, :2] = 0.0  # inside the square, equidistant from obstacle 1 and its mirror image
    x[1, :2] = [0.0, 35.0]  # just outside the square
    x[2, :2] = polys[2][0]  # on a vertex
    x[3, :2] = centres[3]  # inside
    x[4, :2] = 0.5 * (centres[4] + centres[5])  # between two
    x[5, :2] = 0.5 * (centres[0] + centres[6])
    x[6, :2] = 1e4  # far from all: the circles' bound is loose
    return polys, x


@pytest.mark.parametrize("slots", [0, 1, 4, 6, 16])
def test_obstacle_culling_changes_nothing(slots: int) -> None:
    """The step with culled obstacles (Simulator.cull, the default) equals the one that computes every
    closest point, bit for bit, and the numpy reference, on crowded layouts with ties."""
    cfg = FormationConfig(obstacle_slots=slots, neighbours=4)
    rng = np.random.default_rng(40 + slots)
    B, T, n = 4, 8, 10
    plan = FakePlan(rng, T, cfg.HP_uav)
    layouts = [_crowded_layout(rng) for _ in range(B)]
    sims = {cull: Simulator(cfg, n, B) for cull in (True, False)}
    for cull, sim in sims.items():
        sim.cull = cull
        for b, (polys, x) in enumerate(layouts):
            sim.load(b, plan, polys, x)
        sim.run()
        sim.mode[:] = 1
    assert sims[True].table.verts.shape[0] == 14 * B
    for t in range(1, T + 1):
        u = rng.uniform(-3, 3, (B, n, 2))
        x0 = sims[True].states.copy()
        for sim in sims.values():
            sim.run(u)
        culled, full = sims[True], sims[False]
        assert np.array_equal(culled.states, full.states)
        assert np.array_equal(culled.obs, full.obs) and np.array_equal(culled.flags, full.flags)
        assert np.array_equal(culled.out, full.out)
        for b in range(B):
            _check(culled, b, _reference(x0[b], u[b], plan, t, layouts[b][0], cfg))
    assert culled.flags[1].any()  # some UAV sits in an obstacle


def test_heading_cache_follows_states_set_from_outside() -> None:
    """The step caches each heading's cosine and sine; a state changed between steps is recomputed."""
    cfg = FormationConfig()
    rng = np.random.default_rng(8)
    plan, polys = FakePlan(rng, 6, cfg.HP_uav), _random_polygons(rng, 3)
    x = _random_uavs(rng, 5, polys)
    sim = Simulator(cfg, 5, 1)
    sim.load(0, plan, polys, x)
    sim.run()
    sim.mode[0] = 1
    for t in range(1, 7):
        sim.states[0, :, 3] += rng.uniform(-1, 1, 5) * (t % 2)  # every other step: headings moved
        x0 = sim.states[0].copy()
        u = rng.uniform(-1, 1, (1, 5, 2))
        sim.run(u)
        _check(sim, 0, _reference(x0, u[0], plan, t, polys, cfg))
