#!/usr/bin/env python
"""What the communication model costs the vector env, side by side in one run.

    OMP_NUM_THREADS=1 python scripts/comm_benchmark.py [--B 4096] [--uavs 8] [--rounds 5] [--seconds 1.5]
                                                        [--clock cpu] [--old /tmp/main-export]

Env-steps/s of :class:`formation_env.vector.FormationVectorEnv` on paper_passage (random actions,
warm structure cache) with the defaults (no communication model) and with each named setting of
:data:`formation_env.comm.COMM_PRESETS` plus all three at once; the contenders alternate over
``--rounds`` rounds (the machine is shared) and the median rates and the median and range of the
per-round ratios are printed.  The target: with communication on, >= 75 % of the rate without.

``--clock cpu``: rates per second of this thread's CPU time (``time.thread_time``) instead of wall time,
steadier on a loaded machine (the env is single-threaded with ``OMP_NUM_THREADS=1``).

``--old``: another checkout (for example an export of main made with ``git archive``) measured in the
same rounds; each checkout runs in its own worker process (``PYTHONPATH`` set to it), one measurement
at a time, alternating, and each setting's ratio to ``off`` is printed for both, with new / old.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from sidebyside import CheckoutWorker, compare, rate, vector_stepper  # scripts/ is on sys.path: the script's own folder

ROOT = Path(__file__).resolve().parents[1]
#: ``--clock``: wall time, or this thread's CPU time (the env is single-threaded with OMP_NUM_THREADS=1).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.thread_time}


def settings() -> dict[str, dict]:
    """The settings by name: ``off``, each preset, and all three at once."""
    from formation_env.comm import COMM_PRESETS

    return {"off": {}, **COMM_PRESETS, "all three": {k: v for p in COMM_PRESETS.values() for k, v in p.items()}}


def build(B: int, uavs: int) -> dict[str, Callable[[], int]]:
    runs = {name: vector_stepper(B, num_uavs=uavs, **kw) for name, kw in settings().items()}
    for r in runs.values():
        r()  # compile and warm
    return runs


def worker(B: int, uavs: int, clock: str) -> None:
    """Build every setting, then answer ``name seconds`` lines on stdin with one JSON rate each."""
    import formation_env

    runs = build(B, uavs)
    timer = CLOCKS[clock]
    print(json.dumps({"ready": formation_env.__file__}), flush=True)
    for line in sys.stdin:
        name, seconds = line.rsplit(" ", 1)
        print(json.dumps({"rate": rate(runs[name], float(seconds), timer)}), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--B", type=int, default=4096)
    p.add_argument("--uavs", type=int, default=8)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=1.5)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall", help="time rates by (default: wall)")
    p.add_argument("--old", type=Path, help="a checkout to compare against, in worker processes")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        worker(a.B, a.uavs, a.clock)
        return
    names = list(settings())
    print(f"## FormationVectorEnv env-steps/s ({a.clock} time), paper_passage, B={a.B}, N={a.uavs}, {a.rounds} rounds")
    if a.old is None:
        runs = build(a.B, a.uavs)
        measure: dict[str, Callable[[str], float]] = {"": lambda name: rate(runs[name], a.seconds, CLOCKS[a.clock])}
    else:
        args = ["--B", str(a.B), "--uavs", str(a.uavs), "--clock", a.clock]
        workers = {"new": CheckoutWorker(__file__, ROOT, args), "old": CheckoutWorker(__file__, a.old, args)}
        for who, w in workers.items():
            print(f"  {who}: {w.info['ready']}")
        measure = {who: (lambda name, w=w: w.rate(name, a.seconds)) for who, w in workers.items()}
    rates: dict[tuple[str, str], list[float]] = {(who, n): [] for who in measure for n in names}
    for _ in range(a.rounds):
        for name in names:
            for who, m in measure.items():
                rates[who, name].append(m(name))
    for who in measure:
        for name in names:
            kw = settings()[name]
            print(f"  {who + ' ' if who else ''}{name} {kw if kw else ''}: {statistics.median(rates[who, name]):.0f} "
                  f"env-steps/s; / off: {compare(rates[who, name], rates[who, 'off']).line()}")
    if a.old is not None:
        for name in names[1:]:
            new = [x / y for x, y in zip(rates["new", name], rates["new", "off"], strict=True)]
            old = [x / y for x, y in zip(rates["old", name], rates["old", "off"], strict=True)]
            print(f"  {name}: (new / off) / (old / off) {compare(new, old).line()}")
        for name in names:
            print(f"  {name}: new / old rate {compare(rates['new', name], rates['old', name]).line()}")
        for w in workers.values():
            w.close()


if __name__ == "__main__":
    main()
