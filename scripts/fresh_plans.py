#!/usr/bin/env python
"""Wall time to plan K fresh random layouts (no plan cache) with W workers, through ``plan_many``.

    OMP_NUM_THREADS=1 python scripts/fresh_plans.py WORKERS FIRST_SEED K

Run it under two checkouts (``PYTHONPATH=...``) on the same seeds to compare, e.g. an export of
fa0347c serially against this code on 2 workers (README, Speed: "200 fresh random layouts").
The layouts are drawn before the clock starts; each is planned with ``max_cycles=1466``.
"""

import sys
import tempfile
import time
import warnings

from formation_env.config import FormationConfig
from formation_env.layouts import random_layout
from formation_env.plan import plan_many
from formation_env.plans import plan_key
from formation_env.structure_mpc import StructureMPCSettings

warnings.simplefilter("ignore")
w, s0, k = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
cfg, st = FormationConfig(), StructureMPCSettings()
jobs = []
for s in range(s0, s0 + k):
    scen = random_layout(s).with_(max_cycles=1466)
    jobs.append((scen, plan_key(scen, cfg, st)))
with tempfile.TemporaryDirectory() as root:
    t0 = time.perf_counter()
    plan_many(iter(jobs), k, cfg, st, root, workers=w, progress=False)
    print(f"{w} workers, {k} layouts: {time.perf_counter() - t0:.1f} s", flush=True)
