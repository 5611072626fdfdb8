"""Structure planning speed, this checkout against an older one, side by side in one run.

Each side plans in its own subprocess (``PYTHONPATH`` = that checkout), without the plan
cache, timed in CPU seconds (``time.process_time``) after one short warm-up plan that loads
the compiled kernel; the two sides alternate layout by layout, so that load hits both alike.
Prints, per set (paper_passage, paper_gathering, three_gates and the random layouts of seeds
1000..1029, as scripts/calibrate_structure.py draws them), the median ratio old/new of the
per-layout times, and whether the plans are identical (states, inputs and costs arrays equal).
Each timed plan includes its reference path (the guidance's path cache is cleared first: drawing
a random layout plans and caches it; ``--cached-paths`` times the plans without it)::

    git -C /work/main archive fa0347c | tar -x -C /tmp/main-export   # the old side
    python scripts/plan_speed.py --old /tmp/main-export [--seeds 1000:1030] [--rounds 1]

``--settings n_samples=32,n_iters=2,n_polish=2`` plans the new side with other optimizer
settings (the plans then differ by design) and also prints their optimality gap against the
high-effort solve of ``scripts/benchmark.py`` (its ``bench_structure`` method, on every
``--gap-stride``-th state of each named layout's plan); ``--gap`` prints it for the defaults.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NAMED = {"paper_passage": "paper_passage", "paper_gathering": "paper_gathering",
         "three_gates": str(ROOT / "scripts" / "scenarios" / "three_gates.json")}


def _parse_settings(text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--settings entries must be name=value, got {item!r}")
        out[key.strip()] = float(value) if "." in value else int(value)
    return out


def _layouts(seeds: range) -> list[tuple[str, str, Any]]:
    """(set, name, scenario) of every layout, built in the calling checkout."""
    from formation_env.layouts import random_layout
    from formation_env.scenarios import make_scenario

    rows: list[tuple[str, str, Any]] = [(k, k, make_scenario(v)) for k, v in NAMED.items()]
    rows += [("random", f"random{s}", random_layout(s)) for s in seeds]
    return rows


def worker(seeds: range, settings: dict[str, Any], out_dir: Path, fresh_paths: bool = True) -> None:
    """Plan the layouts named on stdin, one a line; per layout write its arrays to ``out_dir``
    and a JSON line (name, CPU seconds) to stdout.  ``ready`` once the kernel is loaded.
    ``fresh_paths``: the reference path is planned within the timed plan (its cache cleared)."""
    from formation_env import FormationConfig, guidance
    from formation_env.structure_mpc import StructureMPCSettings, plan_structure

    cfg, st = FormationConfig(), StructureMPCSettings(**settings)
    rows = {name: scen for _, name, scen in _layouts(seeds)}
    plan_structure(rows["paper_passage"].with_(max_cycles=2), cfg, st, use_cache=False)  # load / compile
    print("ready", flush=True)
    for line in sys.stdin:
        name = line.strip()
        if fresh_paths:  # drawing a random layout planned (and cached) its path: plan it again, as for a new layout
            getattr(guidance, "_PATHS", {}).clear()
        t0 = time.process_time()
        plan = plan_structure(rows[name], cfg, st, use_cache=False)
        dt = time.process_time() - t0
        np.savez(out_dir / f"{name}.npz", states=plan.states, inputs=plan.inputs, costs=plan.costs)
        print(json.dumps([name, dt]), flush=True)


class _Side:
    """One checkout's worker process."""

    def __init__(self, checkout: Path, seeds: range, settings: str, out_dir: Path, cached_paths: bool) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1",
               "FORMATION_ENV_PLAN_CACHE": str(out_dir / "cache"), "PYTHONWARNINGS": "ignore"}
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--seeds", f"{seeds.start}:{seeds.stop}",
               "--settings", settings, "--out", str(out_dir)] + (["--cached-paths"] if cached_paths else [])
        self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._read()

    def _read(self) -> str:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker exited with {self.proc.wait()}")
        return line

    def plan(self, name: str) -> float:
        assert self.proc.stdin is not None
        self.proc.stdin.write(name + "\n")
        self.proc.stdin.flush()
        return float(json.loads(self._read())[1])

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait()


def _identical(a: Path, b: Path) -> bool:
    with np.load(a) as x, np.load(b) as y:
        return all(np.array_equal(x[k], y[k]) for k in ("states", "inputs", "costs"))


def gap_table(settings: dict[str, Any], stride: int) -> dict[str, dict[str, float]]:
    """Optimality gap of ``settings`` against the high-effort solve, per named layout, as
    ``scripts/benchmark.py``'s bench_structure measures it (same warm start for both)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark import HIGH_EFFORT_STRUCTURE, _gap_stats

    from formation_env import FormationConfig
    from formation_env.structure_mpc import StructureMPC, StructureMPCSettings, plan_structure

    cfg, out = FormationConfig(), {}
    for name, scen in ((n, s) for _, n, s in _layouts(range(0)) if n in NAMED):
        plan = plan_structure(scen, cfg, use_cache=False)
        fast = StructureMPC(cfg, scen.packed_obstacles, scen.target, StructureMPCSettings(**settings))
        ref = StructureMPC(cfg, scen.packed_obstacles, scen.target, HIGH_EFFORT_STRUCTURE)
        fc, rc, nt = [], [], []
        for t in range(0, plan.T, stride):
            warm = plan.inputs[t - 1] if t else np.zeros(5)
            for m in (fast, ref):
                m.U_prev = np.tile(warm, (cfg.HC_ell, 1))
            a, b = fast.solve(plan.states[t]), ref.solve(plan.states[t])
            fc.append(a.cost)
            rc.append(b.cost)
            nt.append(b.cost - b.terms["J_target"])
        out[name] = _gap_stats(fc, rc, nt)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--old", default="/tmp/main-export", help="the older checkout (an export of main)")
    p.add_argument("--seeds", default="1000:1030", help="random layouts' seeds, start:stop")
    p.add_argument("--rounds", type=int, default=1, help="old/new pairs of runs (the median time per layout)")
    p.add_argument("--settings", default="", help="optimizer settings of the new side, name=value,...")
    p.add_argument("--gap-stride", type=int, default=10, help="every n-th state for the gap (with --settings)")
    p.add_argument("--gap", action="store_true", help="also print the gap of the new side's settings")
    p.add_argument("--cached-paths", action="store_true",
                   help="time the plans without their reference paths (as drawing the layouts cached them)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    start, _, stop = args.seeds.partition(":")
    seeds = range(int(start), int(stop))
    settings = _parse_settings(args.settings)
    if args.worker:
        worker(seeds, settings, Path(args.out), not args.cached_paths)
        return 0
    old = Path(args.old)
    if not (old / "formation_env").is_dir():
        raise SystemExit(f"{old} holds no formation_env: git -C /work/main archive fa0347c | tar -x -C {old}")
    names = {n: s for s, n in _set_names(seeds)}
    t_old: dict[str, list[float]] = {n: [] for n in names}
    t_new: dict[str, list[float]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory() as tmp:
        old_side = _Side(old, seeds, "", Path(tmp) / "old", args.cached_paths)
        new_side = _Side(ROOT, seeds, args.settings, Path(tmp) / "new", args.cached_paths)
        for r in range(args.rounds):
            for i, n in enumerate(names):  # alternating per layout, the first side too, so load hits both alike
                first, second = ((old_side, t_old), (new_side, t_new))[:: 1 if (i + r) % 2 == 0 else -1]
                first[1][n].append(first[0].plan(n))
                second[1][n].append(second[0].plan(n))
        old_side.close()
        new_side.close()
        same = {n: _identical(Path(tmp) / "old" / f"{n}.npz", Path(tmp) / "new" / f"{n}.npz") for n in names}
    print("| set | layouts | old s/plan (median) | new s/plan (median) | median ratio old/new | plans identical |")
    print("|---|---|---|---|---|---|")
    for s in dict.fromkeys(names.values()):
        ns = [n for n, k in names.items() if k == s]
        o = np.array([np.median(t_old[n]) for n in ns])
        w = np.array([np.median(t_new[n]) for n in ns])
        print(f"| {s} | {len(ns)} | {np.median(o):.3f} | {np.median(w):.3f} | {np.median(o / w):.2f} | "
              f"{sum(same[n] for n in ns)}/{len(ns)} |")
    if settings or args.gap:
        print(f"\noptimality gap of {settings} against the high-effort solve (every {args.gap_stride}th state):")
        for name, g in gap_table(settings, args.gap_stride).items():
            print(f"  {name}: median {100 * g['median_gap']:.3f} %, p95 {100 * g['p95_gap']:.2f} %, "
                  f"max {100 * g['max_gap']:.2f} %, "
                  f"median rel. to non-target {100 * g['median_gap_excl_target']:.2f} %")
    return 0


def _set_names(seeds: range) -> list[tuple[str, str]]:
    return [(k, k) for k in NAMED] + [("random", f"random{s}") for s in seeds]


if __name__ == "__main__":
    raise SystemExit(main())
