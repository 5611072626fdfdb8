#!/usr/bin/env python
"""The vector env's step rate on ``random`` in steady state, this checkout against another, side by side.

    OMP_NUM_THREADS=1 python scripts/step_speed.py --old /tmp/main-export [--B 4096] [--rounds 3] [--seconds 1.0] \
        [--clock wall|cpu]

Env-steps/s of :class:`formation_env.vector.FormationVectorEnv` at ``--B`` sub-envs:

- ``random`` with autoresets, timed after every sub-env has ended at least once (the method of
  scripts/benchmark.py's ``bench_resets``: eight fixed batches of uniform actions in [-1, 1]);
- ``paper_passage`` (no episode end in the window: scripts/sidebyside.py's ``vector_stepper``);
- VMAS ``simple_spread`` (N = 8, CPU, 1 torch thread), when it is installed.

Each checkout runs in its own worker process (``PYTHONPATH`` set to it: ``--old`` is, for example, an
export of main made with ``git archive``); the parent alternates the contenders over ``--rounds`` rounds,
one measurement at a time (the machine is shared), and prints the median rates and the median and range
of the per-round ratios.  ``--clock cpu`` times each measurement by its process's CPU time
(``time.process_time``: on a shared machine, what the other loads steal from it is not counted) instead of
the wall clock.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from sidebyside import CheckoutWorker, RandomVector, compare, rate  # scripts/ is on sys.path: the script's own folder

N_UAVS = 8
ROOT = Path(__file__).resolve().parents[1]
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}


def worker(B: int, clock: Callable[[], float]) -> None:
    """Build both contenders, then answer ``name seconds`` lines on stdin with one JSON rate each."""
    from sidebyside import vector_stepper

    import formation_env

    rnd = RandomVector(B)
    t0 = time.perf_counter()
    rnd.to_steady_state()
    settle = time.perf_counter() - t0
    runs: dict[str, Callable[[], int]] = {"random": rnd.run, "paper_passage": vector_stepper(B)}
    for r in runs.values():
        r()
    print(json.dumps({"ready": formation_env.__file__, "settle_s": settle}), flush=True)
    for line in sys.stdin:
        name, seconds = line.split()
        rnd.ends = 0
        print(json.dumps({"rate": rate(runs[name], float(seconds), clock), "ends": rnd.ends}), flush=True)


def vmas_stepper(B: int, seed: int = 0) -> Callable[[], int] | None:
    """VMAS ``simple_spread`` at ``B`` envs on one CPU thread (benchmark.py's reference), or None without VMAS."""
    try:
        import torch
        import vmas
    except ImportError:
        return None
    torch.set_num_threads(1)
    env = vmas.make_env("simple_spread", num_envs=B, device="cpu", continuous_actions=True, n_agents=N_UAVS,
                        seed=seed)
    env.reset()
    gen = torch.Generator().manual_seed(seed)
    acts = [[2 * torch.rand(B, 2, generator=gen) - 1 for _ in range(N_UAVS)] for _ in range(4)]

    def run() -> int:
        for a in acts:
            env.step(a)
        return B * len(acts)
    return run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, help="the checkout to compare against (for example an export of main)")
    p.add_argument("--B", type=int, default=4096)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                   help="wall: elapsed time; cpu: each process's CPU time (a shared machine's other loads not counted)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        worker(a.B, CLOCKS[a.clock])
        return
    if a.B < 1 or a.rounds < 1 or a.seconds <= 0:
        raise ValueError(f"--B and --rounds must be >= 1 and --seconds > 0, got {a.B}, {a.rounds}, {a.seconds}")
    workers = {"new": CheckoutWorker(__file__, ROOT, ["--B", str(a.B), "--clock", a.clock])}
    if a.old is not None:
        workers["old"] = CheckoutWorker(__file__, a.old, ["--B", str(a.B), "--clock", a.clock])
    for name, w in workers.items():
        print(f"# {name}: {w.info['ready']} (steady state after {w.info['settle_s']:.0f} s)")
    ref = vmas_stepper(a.B)
    if ref is not None:
        ref()
    rates: dict[str, list[float]] = {}
    for _ in range(a.rounds):
        for name, w in workers.items():
            for scen in ("random", "paper_passage"):
                rates.setdefault(f"{name} {scen}", []).append(w.rate(scen, a.seconds))
        if ref is not None:
            rates.setdefault("VMAS", []).append(rate(ref, a.seconds, CLOCKS[a.clock]))
    for w in workers.values():
        w.close()
    print(f"## FormationVectorEnv env-steps/s, B={a.B}, N={N_UAVS}, 1 thread, {a.rounds} rounds of {a.seconds} s "
          f"({a.clock} clock)")
    for name, xs in rates.items():
        print(f"  {name}: {np.median(xs):.0f}")
    for name in rates:
        if name != "VMAS" and "VMAS" in rates:
            print(f"  {name} / VMAS: {compare(rates[name], rates['VMAS']).line()}")
    if "old random" in rates:
        for scen in ("random", "paper_passage"):
            print(f"  new / old {scen}: {compare(rates[f'new {scen}'], rates[f'old {scen}']).line()}")


if __name__ == "__main__":
    main()
