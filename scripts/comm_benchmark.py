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

from sidebyside import compare, rate, vector_stepper

from formation_env.comm import COMM_PRESETS

SETTINGS = {"off": {}, **COMM_PRESETS, "all three": {k: v for p in COMM_PRESETS.values() for k, v in p.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--B", type=int, default=4096)
    p.add_argument("--uavs", type=int, default=8)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=1.5)
    a = p.parse_args()
    runs = {name: vector_stepper(a.B, num_uavs=a.uavs, **kw) for name, kw in SETTINGS.items()}
    for r in runs.values():
        r()  # compile and warm
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(a.rounds):
        for name, r in runs.items():
            rates[name].append(rate(r, a.seconds))
    print(f"## FormationVectorEnv env-steps/s, paper_passage, B={a.B}, N={a.uavs}, {a.rounds} rounds")
    for name in runs:
        kw = SETTINGS[name]
        print(f"  {name} {kw if kw else ''}: {statistics.median(rates[name]):.0f} env-steps/s; "
              f"/ off: {compare(rates[name], rates['off']).line()}")


if __name__ == "__main__":
    main()
