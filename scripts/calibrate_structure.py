#!/usr/bin/env python
"""Calibration of the structure layer alone (``make calibrate``).

1. The paper's scenarios for both weight presets (the README's calibration table).
2. Fresh layouts of the ``random`` family, ``literal`` (eq. 7) against ``path``
   guidance on the same layouts: share reaching the target, largest overlap
   (share of the ellipse area), largest area deviation, plan time.
3. Planning speed, side by side in one run: the numpy reference against the
   compiled kernel (:func:`planning_speed`, also for ``scripts/benchmark.py``).

    python scripts/calibrate_structure.py [--layouts 100] [--seed0 1000] [--json out.json]
                                          [--guidance path,literal] [--no-speed]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from formation_env.config import WEIGHT_PRESETS, FormationConfig
from formation_env.costs import structure_obstacle_areas
from formation_env.dynamics import SA, SB, VC, XC, YC
from formation_env.layouts import random_layout
from formation_env.scenarios import Scenario, make_scenario
from formation_env.structure_mpc import plan_structure


def structure_report(scenario: Scenario, cfg: FormationConfig, backend: str = "auto") -> dict[str, Any]:
    """Closed-loop facts of the structure layer on one scenario."""
    t0 = time.process_time()
    plan = plan_structure(scenario, cfg, use_cache=False, backend=backend)
    cpu = time.process_time() - t0
    S = plan.states
    area = np.pi * S[:, SA] * S[:, SB]
    overlap = np.zeros(len(S))
    if scenario.obstacles:
        overlap = structure_obstacle_areas(S[:, None, :], scenario.packed_obstacles)[:, 0].sum(-1) / area
    return {
        "reached_step": plan.reached_step,
        "stalled": _stalled(S, scenario),
        "overlap_max": float(overlap.max()),
        "area_deviation_max": float(np.max(np.abs(area - cfg.area0)) / cfg.area0),
        "min_a": float(S[:, SA].min()),
        "max_b": float(S[:, SB].max()),
        "min_speed": float(S[:, VC].min()),
        "solve_ms_median": float(np.median(plan.solve_ms)),
        "plan_cpu_s": cpu,
        "steps": plan.T,
    }


def _stalled(S: np.ndarray, scenario: Scenario, window: int = 50, min_rate: float = 1.0) -> bool:
    """True when, over some ``window`` steps before arrival, the centre closed its distance
    to the target by less than ``min_rate`` m/s on average."""
    dist = np.hypot(S[:, XC] - scenario.target[0], S[:, YC] - scenario.target[1])
    if len(dist) <= window:
        return False
    progress = dist[:-window] - dist[window:]
    return bool(np.any(progress < min_rate * window))


def paper_table(scenario: str = "paper_passage") -> str:
    scen = make_scenario(scenario, max_cycles=600)
    rows = ["| preset | guidance | reaches target (step) | stalls | max overlap | max area deviation "
            "| min a [m] | max b [m] | min v_c [m/s] | median solve [ms] |", "|---" * 10 + "|"]
    for name in WEIGHT_PRESETS:
        for guidance in ("path", "literal"):
            r = structure_report(scen, FormationConfig.from_kwargs(weights=name, guidance=guidance))
            reached = f"yes ({r['reached_step']})" if r["reached_step"] else "no"
            rows.append(f"| `{name}` | {guidance} | {reached} | {'yes' if r['stalled'] else 'no'} "
                        f"| {100 * r['overlap_max']:.2f} % | {100 * r['area_deviation_max']:.1f} % "
                        f"| {r['min_a']:.1f} | {r['max_b']:.1f} | {r['min_speed']:.2f} | {r['solve_ms_median']:.2f} |")
    return "\n".join(rows)


def family_report(seeds: list[int], guidance: str) -> dict[str, Any]:
    """Summary over fresh random layouts, and the per-layout facts."""
    cfg = FormationConfig(guidance=guidance)
    per = {s: structure_report(random_layout(s), cfg) for s in seeds}
    reached = [r["reached_step"] is not None for r in per.values()]
    return {
        "guidance": guidance,
        "layouts": len(seeds),
        "reached_share": float(np.mean(reached)),
        "not_reached": [s for s, r in per.items() if r["reached_step"] is None],
        "overlap_max": max(r["overlap_max"] for r in per.values()),
        "area_deviation_max": max(r["area_deviation_max"] for r in per.values()),
        "plan_cpu_s_median": float(np.median([r["plan_cpu_s"] for r in per.values()])),
        "plan_cpu_s_total": float(sum(r["plan_cpu_s"] for r in per.values())),
        "per_layout": per,
    }


def planning_speed(scenario: str = "paper_passage", repeats: int = 3) -> dict[str, float]:
    """CPU seconds of one full plan with the numpy reference and with the compiled kernel,
    interleaved in one run (best of ``repeats``), and their ratio."""
    scen, cfg = make_scenario(scenario), FormationConfig()
    plan_structure(scen.with_(max_cycles=2), cfg, use_cache=False)  # compile / load the kernel
    best = {"numpy": np.inf, "numba": np.inf}
    for _ in range(repeats):
        for backend in best:
            t0 = time.process_time()
            plan = plan_structure(scen, cfg, use_cache=False, backend=backend)
            best[backend] = min(best[backend], time.process_time() - t0)
    return {"scenario": scenario, "steps": plan.T, "numpy_s": best["numpy"], "numba_s": best["numba"],
            "speedup": best["numpy"] / best["numba"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper_passage")
    p.add_argument("--layouts", type=int, default=100, help="fresh random layouts (0: skip)")
    p.add_argument("--seed0", type=int, default=1000, help="first layout seed (the family was built on others)")
    p.add_argument("--json", default=None, help="also write the reports as JSON")
    p.add_argument("--guidance", default="path,literal", help="guidance modes of the layout table")
    p.add_argument("--no-speed", action="store_true", help="skip the numpy-against-compiled timing")
    args = p.parse_args(argv)
    out: dict[str, Any] = {}
    print(paper_table(args.scenario), flush=True)
    if not args.no_speed:
        speed = out["speed"] = planning_speed(args.scenario)
        print(f"\nplanning {speed['scenario']} ({speed['steps']} steps), CPU s, best of 3, one run: numpy reference "
              f"{speed['numpy_s']:.2f} s, compiled {speed['numba_s']:.2f} s, speedup {speed['speedup']:.1f}x",
              flush=True)
    if args.layouts:
        seeds = list(range(args.seed0, args.seed0 + args.layouts))
        print(f"\n{args.layouts} fresh random layouts (seeds {seeds[0]}..{seeds[-1]}):")
        print("| guidance | reached | largest overlap | largest area deviation | plan CPU s (median, total) "
              "| not reached (seeds) |\n|---|---|---|---|---|---|")
        for guidance in args.guidance.split(","):
            r = out[guidance] = family_report(seeds, guidance)
            print(f"| {guidance} | {100 * r['reached_share']:.0f} % | {100 * r['overlap_max']:.2f} % "
                  f"| {100 * r['area_deviation_max']:.1f} % | {r['plan_cpu_s_median']:.2f}, "
                  f"{r['plan_cpu_s_total']:.0f} | {r['not_reached'][:12]} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
