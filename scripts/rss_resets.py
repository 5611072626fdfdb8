#!/usr/bin/env python
"""RSS of the vector env over many sub-env resets on a warm 1,000-layout pool (issue 23, bounded memory).

    OMP_NUM_THREADS=1 python scripts/rss_resets.py [--resets 2400] [--every 200]

B = 256 sub-envs of ``scripts/benchmark.py``'s ``bench_open`` family (40-step episodes), each
``reset(seed=i)`` redrawing all 256 levels; prints RSS and the plan table's size every ``--every``
batch resets.  The benchmark's memory row reads RSS at two points only; this shows whether it keeps
growing or stays within a band while the table is trimmed.
"""

from __future__ import annotations

import argparse
import tempfile
import warnings

import benchmark as bench

from formation_env import parallel_env
from formation_env.families import FunctionFamily, register_family
from formation_env.vector import FormationVectorEnv


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resets", type=int, default=2400, help="batch resets (each redraws 256 sub-envs)")
    p.add_argument("--every", type=int, default=200)
    args = p.parse_args()
    warnings.simplefilter("ignore")
    register_family(FunctionFamily("bench_open", bench._open_field), replace=True)
    with tempfile.TemporaryDirectory() as root:
        parallel_env("bench_open", num_levels=1000, num_uavs=8, plan_cache=root, plan_workers=2,
                     max_cycles=40).reset(seed=0)  # plans the pool
        v = FormationVectorEnv(256, "bench_open", num_levels=1000, num_uavs=8, plan_cache=root, max_cycles=40)
        for i in range(1, args.resets + 1):
            v.reset(seed=i)
            if i % args.every == 0 or i in (10, 39):
                rss, table = bench._rss_mb(), len(v._sim.table)
                print(f"{i * 256} sub-env resets: RSS {rss:.0f} MiB, plan table {table} layouts", flush=True)


if __name__ == "__main__":
    main()
