#!/usr/bin/env python
"""Speed and optimality benchmarks, each measured side by side in one run.

    python scripts/benchmark.py [--quick] [--only area,structure,env,uav,episode]

Sections (each prints its figures and, where there is a reference, the ratio):
- area: exact ellipse/polygon area, batched, vs shapely 2 vectorized on 64-gons;
- structure: structure-MPC ms per solve on paper_passage and its optimality
  gap against a high-effort solve of the same problems;
- env: ParallelEnv steps/s (random actions, warm structure cache) vs PettingZoo
  MPE2 simple_spread_v3 with N=8;
- uav: UAV-MPC ms per step for all 8 agents and its optimality gap;
- episode: a full paper_passage episode with the MPC baseline, end to end.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from formation_env.config import FormationConfig
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import StructureMPC, StructureMPCSettings, plan_structure

HIGH_EFFORT_STRUCTURE = StructureMPCSettings(n_samples=1500, n_iters=12, n_elite=40, n_polish=8)


def bench_area(quick: bool) -> None:
    from bench_geometry import bench_area as run

    r = run(n_pairs=5000 if quick else 20000, repeats=3 if quick else 5)
    print("## exact ellipse/polygon area vs shapely (64-gon), same pairs")
    for k, v in r.items():
        print(f"  {k}: {v:.6g}" if isinstance(v, float) else f"  {k}: {v}")


def _gap_stats(fast: list[float], ref: list[float], non_target: list[float]) -> dict[str, float]:
    f, r, nt = np.array(fast), np.array(ref), np.array(non_target)
    gap = (f - r) / np.abs(r)
    gap_nt = (f - r) / np.maximum(np.abs(nt), 1e-9)
    return {"median_gap": float(np.median(gap)), "p95_gap": float(np.percentile(gap, 95)),
            "max_gap": float(gap.max()), "median_gap_excl_target": float(np.median(gap_nt))}


def bench_structure(quick: bool) -> None:
    cfg = FormationConfig()
    scen = make_scenario("paper_passage")
    plan = plan_structure(scen, cfg, use_cache=False)
    fast = StructureMPC(cfg, scen.packed_obstacles, scen.target)
    ref = StructureMPC(cfg, scen.packed_obstacles, scen.target, HIGH_EFFORT_STRUCTURE)
    stride = 20 if quick else 5
    fc, rc, nt, ms = [], [], [], []
    for t in range(0, plan.T, stride):
        warm = plan.inputs[t - 1] if t else np.zeros(5)
        for m in (fast, ref):
            m.U_prev = np.tile(warm, (cfg.HC_ell, 1))
        t0 = time.perf_counter()
        a = fast.solve(plan.states[t])
        ms.append(1e3 * (time.perf_counter() - t0))
        b = ref.solve(plan.states[t])
        fc.append(a.cost)
        rc.append(b.cost)
        nt.append(b.cost - b.terms["J_target"])
    g = _gap_stats(fc, rc, nt)
    print("## structure MPC on paper_passage (default preset)")
    print(f"  closed-loop median solve: {np.median(plan.solve_ms):.2f} ms over {plan.T} steps")
    print(f"  sampled solves: median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms")
    print(f"  optimality gap vs high-effort ({len(fc)} states): median {100 * g['median_gap']:.3f} %, "
          f"p95 {100 * g['p95_gap']:.2f} %, max {100 * g['max_gap']:.2f} %; "
          f"median gap relative to the non-target terms {100 * g['median_gap_excl_target']:.2f} %")


def _steps_per_second(env: Any, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    acts = [{a: rng.uniform(s.low, s.high).astype(np.float32) for a, s in spaces.items()} for _ in range(256)]
    n, t0 = 0, time.perf_counter()
    while n < steps:
        if not env.agents:
            env.reset()
        env.step(acts[n % 256])
        n += 1
    return n / (time.perf_counter() - t0)


def bench_env(quick: bool) -> None:
    from formation_env.formation_v0 import parallel_env

    steps = 2000 if quick else 10000
    ours = parallel_env("paper_passage")
    ours.reset(seed=0)  # warm the structure cache
    ours_sps = _steps_per_second(ours, steps)
    print("## ParallelEnv steps/s, random actions, N=8")
    print(f"  formation_env paper_passage: {ours_sps:.0f} steps/s ({8 * ours_sps:.0f} agent-steps/s)")
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        print("  mpe2 not installed (make bench installs it): no reference")
        return
    mpe = simple_spread_v3.parallel_env(N=8, max_cycles=10**9, continuous_actions=True)
    mpe_sps = _steps_per_second(mpe, steps)
    print(f"  MPE2 simple_spread_v3 N=8: {mpe_sps:.0f} steps/s")
    print(f"  ratio formation_env / MPE2: {ours_sps / mpe_sps:.1f}x")


def bench_uav(quick: bool) -> None:
    from baselines.uav_mpc import UAVMPC, UAVMPCSettings
    from formation_env.dynamics import uav_step
    from formation_env.simulator import others_positions

    cfg = FormationConfig()
    scen = make_scenario("paper_passage")
    plan = plan_structure(scen, cfg)
    x = scen.uav_states0(np.random.default_rng(0), cfg)
    fast = UAVMPC(cfg)
    ref = UAVMPC(cfg, UAVMPCSettings(n_samples=400, n_iters=6, n_elite=20, n_polish=8))
    ms, fc, rc, nt = [], [], [], []
    stride = 25 if quick else 5
    for t in range(plan.T):
        pred = np.broadcast_to(plan.predicted(t, cfg.HP_uav), (len(x), cfg.HP_uav, 7))
        others = others_positions(x[None])[0]
        warm = None if fast.U_prev is None else fast.U_prev.copy()
        t0 = time.perf_counter()
        U = fast.solve(x, pred, others)
        ms.append(1e3 * (time.perf_counter() - t0))
        if t % stride == 0:
            ref.U_prev = warm
            Ur = ref.solve(x, pred, others)
            jf = fast.cost(x, pred, others, U[:, None])[:, 0]
            jr = fast.cost(x, pred, others, Ur[:, None])[:, 0]
            fc += list(jf)
            rc += list(jr)
            nt += list(np.abs(jr))
        x = uav_step(x, U[:, 0], cfg)
    f, r = np.array(fc), np.array(rc)
    gap = (f - r) / np.maximum(np.abs(r), 1.0)
    print("## UAV MPC, 8 agents batched, paper_passage closed loop")
    print(f"  median {np.median(ms):.2f} ms per step (all agents), p95 {np.percentile(ms, 95):.2f} ms")
    print(f"  optimality gap vs high-effort ({len(f)} agent problems): median {100 * np.median(gap):.3f} %, "
          f"p95 {100 * np.percentile(gap, 95):.2f} %  (gap / max(|J_ref|, 1))")


def bench_episode(quick: bool) -> None:
    from baselines.uav_mpc import MPCPolicy
    from formation_env.formation_v0 import parallel_env
    from formation_env.structure_mpc import clear_plan_cache

    print("## full paper_passage episode with the MPC baseline (simulated time = steps * dt)")
    for label, clear in (("uncached structure plan", True), ("cached structure plan", False)):
        if clear:
            clear_plan_cache()
        t0 = time.perf_counter()
        env = parallel_env("paper_passage")
        obs, _ = env.reset(seed=0)
        pol = MPCPolicy(env.cfg, env.num_uavs)
        steps = 0
        while env.agents:
            obs, *_ = env.step(pol.act(obs))
            steps += 1
        wall = time.perf_counter() - t0
        print(f"  {label}: {wall:.2f} s wall for {steps * env.cfg.dt:.0f} s simulated "
              f"({steps * env.cfg.dt / wall:.0f}x real time)")


SECTIONS = {"area": bench_area, "structure": bench_structure, "env": bench_env, "uav": bench_uav,
            "episode": bench_episode}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    args = p.parse_args(argv)
    names = [s for s in args.only.split(",") if s]
    unknown = [s for s in names if s not in SECTIONS]
    if unknown:
        p.error(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    for name in names:
        SECTIONS[name](args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
