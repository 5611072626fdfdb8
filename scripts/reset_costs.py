#!/usr/bin/env python
"""What a reset costs on ``random`` against ``paper_passage`` (the numbers of issue 23), in one run.

    OMP_NUM_THREADS=1 python scripts/reset_costs.py [--quick]

Runs on any version of the package (only public entry points and the vector env's ``_load``), so the
same script measures the code before and after a change.  Every plan is computed (and cached) before
the clocks start, so the reset rows are the cost of a reset with the plan already cached.

Rows:
- ParallelEnv: ms per reset on ``random`` (16-seed pool) and on ``paper_passage``, and µs per step;
- where a ``random`` reset goes: ``random_layout(seed)`` alone (ms) and the cached plan lookup (ms);
- FormationVectorEnv: ms per ``_load`` (one sub-env's new episode) on both;
- FormationVectorEnv B=256 on ``random``: env-steps/s before any sub-env ended, and in steady state with
  autoresets (after every sub-env ended at least once), and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from formation_env import parallel_env
from formation_env.config import FormationConfig
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import plan_structure
from formation_env.vector import FormationVectorEnv

try:  # after issue 23
    from formation_env.layouts import random_layout
except ImportError:  # pragma: no cover
    from formation_env.scenarios import random_layout


def _ms(fn, n: int) -> float:
    """Median ms of ``fn()`` over n calls."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(out)


def _warm_random() -> None:
    """Plan every layout of the default pool once (the clocks below run with cached plans)."""
    e = parallel_env("random")
    for s in range(64):
        e.reset(seed=s)


def parallel_rows(n: int) -> None:
    rnd, pas = parallel_env("random"), parallel_env("paper_passage")
    for s in range(64):  # every layout's first use (the simulator's tables) happens before the clock
        rnd.reset(seed=s)
    pas.reset(seed=0)
    seeds = iter(range(10**6))
    r_ms = _ms(lambda: rnd.reset(seed=next(seeds)), n)
    p_ms = _ms(lambda: pas.reset(seed=next(seeds)), n)
    rng = np.random.default_rng(0)
    acts = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in pas.possible_agents} for _ in range(200)]
    rounds = []
    for _ in range(5):  # the fastest of 5 rounds of 200 steps (the machine is shared)
        pas.reset(seed=0)
        t0 = time.perf_counter()
        for a in acts:
            pas.step(a)
        rounds.append(1e6 * (time.perf_counter() - t0) / len(acts))
    step_us = min(rounds)
    print("## ParallelEnv (plan cached)")
    print(f"  reset random: {r_ms:.2f} ms   reset paper_passage: {p_ms:.2f} ms   ratio {r_ms / p_ms:.1f}x")
    print(f"  step paper_passage: {step_us:.1f} us; a 600-step episode's steps: {0.6 * step_us:.1f} ms")
    cfg = FormationConfig()
    lay = random_layout(3)
    episode = lay.with_(max_cycles=rnd.scenario.max_cycles)
    print(f"  random_layout(seed) alone: {_ms(lambda: random_layout(3), n):.2f} ms;  "
          f"cached plan_structure lookup: {_ms(lambda: plan_structure(episode, cfg), n):.2f} ms")


def load_rows(n: int) -> None:
    print("## FormationVectorEnv._load, one sub-env's new episode (plan cached)")
    for name in ("random", "paper_passage"):
        v = FormationVectorEnv(4, scenario=name)
        v.reset(seed=0)
        for k in range(64):  # first uses of each layout, untimed
            v._load(k % 4)
        ks = iter(range(10**6))
        print(f"  {name}: {_ms(lambda v=v, ks=ks: v._load(next(ks) % 4), n):.3f} ms")


def steady_rows(B: int, quick: bool) -> None:
    v = FormationVectorEnv(B, scenario="random")
    v.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (B, v.num_uavs, 2)).astype(np.float32) for _ in range(8)]
    for a in acts[:2]:
        v.step(a)  # compile / warm
    steps, t0 = 0, time.perf_counter()
    for i in range(60 if quick else 150):  # the shortest random episode is longer than this
        _, _, te, tr, _ = v.step(acts[i % 8])
        assert not (te.any() or tr.any()), "a sub-env ended during the before-any-end window"
        steps += 1
    before = B * steps / (time.perf_counter() - t0)
    ended = np.zeros(B, bool)
    i = 0
    while not ended.all():
        _, _, te, tr, _ = v.step(acts[i % 8])
        ended |= te | tr
        i += 1
    steps, ends, t0 = 0, 0, time.perf_counter()
    for i in range(200 if quick else 600):
        _, _, te, tr, _ = v.step(acts[i % 8])
        ends += int((te | tr).sum())
        steps += 1
    steady = B * steps / (time.perf_counter() - t0)
    print(f"## FormationVectorEnv B={B} on random, env-steps/s")
    print(f"  before any end: {before:.0f}   steady state with autoresets: {steady:.0f} ({ends} ends in the window)"
          f"   ratio {steady / before:.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    t0 = time.perf_counter()
    _warm_random()
    make_scenario("random")
    print(f"(planning the pool: {time.perf_counter() - t0:.1f} s)")
    n = 20 if args.quick else 60
    parallel_rows(n)
    load_rows(n)
    steady_rows(256, args.quick)


if __name__ == "__main__":
    main()
