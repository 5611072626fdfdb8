#!/usr/bin/env python
"""What the communication model costs the vector env, side by side in one run.

    python scripts/comm_benchmark.py [--B 4096] [--uavs 8] [--rounds 5] [--seconds 1.5]

Env-steps/s of :class:`formation_env.vector.FormationVectorEnv` on paper_passage (random actions,
warm structure cache) with the defaults (no communication model) and with each named setting of
:data:`formation_env.comm.COMM_PRESETS` plus all three at once; the contenders alternate over
``--rounds`` rounds (the machine is shared) and the median rates and the median and range of the
per-round ratios are printed.  The target: with communication on, >= 75 % of the rate without.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from formation_env.comm import COMM_PRESETS
from formation_env.vector import FormationVectorEnv

SETTINGS = {"off": {}, **COMM_PRESETS, "all three": {k: v for p in COMM_PRESETS.values() for k, v in p.items()}}


def stepper(B: int, n: int, kw: dict) -> Callable[[], int]:
    env = FormationVectorEnv(B, scenario="paper_passage", num_uavs=n, **kw)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    box = env.single_action_space
    acts = [rng.uniform(box.low, box.high, (B, *box.shape)).astype(np.float32) for _ in range(4)]

    def run() -> int:
        for a in acts:
            env.step(a)
        return B * len(acts)
    return run


def rate(run: Callable[[], int], seconds: float) -> float:
    n, t0 = 0, time.perf_counter()
    while (dt := time.perf_counter() - t0) < seconds:
        n += run()
    return n / dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--B", type=int, default=4096)
    p.add_argument("--uavs", type=int, default=8)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=1.5)
    a = p.parse_args()
    runs = {name: stepper(a.B, a.uavs, kw) for name, kw in SETTINGS.items()}
    for r in runs.values():
        r()  # compile and warm
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(a.rounds):
        for name, r in runs.items():
            rates[name].append(rate(r, a.seconds))
    print(f"## FormationVectorEnv env-steps/s, paper_passage, B={a.B}, N={a.uavs}, {a.rounds} rounds")
    for name in runs:
        ratios = [x / y for x, y in zip(rates[name], rates["off"], strict=True)]
        kw = SETTINGS[name]
        print(f"  {name} {kw if kw else ''}: {statistics.median(rates[name]):.0f} env-steps/s; "
              f"/ off: median {statistics.median(ratios):.3f} (range {min(ratios):.3f} to {max(ratios):.3f})")


if __name__ == "__main__":
    main()
