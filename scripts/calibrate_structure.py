#!/usr/bin/env python
"""Run the structure layer alone on a scenario for both weight presets and
print the calibration table of the README.

    python scripts/calibrate_structure.py [--scenario paper_passage] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from formation_env.config import WEIGHT_PRESETS, FormationConfig
from formation_env.costs import structure_obstacle_areas
from formation_env.dynamics import VC, XC, A, B
from formation_env.scenarios import Scenario, make_scenario
from formation_env.structure_mpc import plan_structure


def structure_report(scenario: Scenario, cfg: FormationConfig) -> dict[str, Any]:
    """Closed-loop facts of the structure layer on one scenario."""
    plan = plan_structure(scenario, cfg, use_cache=False)
    S = plan.states
    area = np.pi * S[:, A] * S[:, B]
    overlap = np.zeros(len(S))
    if scenario.obstacles:
        overlap = structure_obstacle_areas(S[:, None, :], scenario.packed_obstacles)[:, 0].sum(-1) / area
        xs = np.concatenate([o[:, 0] for o in scenario.obstacles])
        near = (S[:, XC] + S[:, B] > xs.min()) & (S[:, XC] - S[:, B] < xs.max())
    else:
        near = np.ones(len(S), bool)
    return {
        "reached_step": plan.reached_step,
        "stalled": _stalled(S, scenario),
        "overlap_max": float(overlap.max()),
        "area_deviation_max": float(np.max(np.abs(area - cfg.A0)) / cfg.A0),
        "min_a_passage": float(S[near, A].min()),
        "max_b_passage": float(S[near, B].max()),
        "min_speed": float(S[:, VC].min()),
        "solve_ms_median": float(np.median(plan.solve_ms)),
    }


def _stalled(S: np.ndarray, scenario: Scenario, window: int = 50, min_rate: float = 1.0) -> bool:
    """True when, over some ``window`` steps before arrival, the centre closed its distance
    to the target by less than ``min_rate`` m/s on average."""
    dist = np.hypot(S[:, XC] - scenario.target[0], S[:, 1] - scenario.target[1])
    if len(dist) <= window:
        return False
    progress = dist[:-window] - dist[window:]
    return bool(np.any(progress < min_rate * window))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper_passage")
    p.add_argument("--json", default=None, help="also write the reports as JSON")
    args = p.parse_args(argv)
    scen = make_scenario(args.scenario, max_cycles=600)
    reports = {name: structure_report(scen, FormationConfig.from_kwargs(weights=name)) for name in WEIGHT_PRESETS}
    print("| preset | reaches target (step) | stalls (< 1 m/s progress over 50 s) "
          "| max overlap / ellipse area | max area deviation "
          "| min a in passage [m] | max b in passage [m] | min v_c [m/s] | median solve [ms] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in reports.items():
        reached = f"yes ({r['reached_step']})" if r["reached_step"] else "no"
        print(f"| `{name}` | {reached} | {'yes' if r['stalled'] else 'no'} | {100 * r['overlap_max']:.2f} % "
              f"| {100 * r['area_deviation_max']:.1f} % | {r['min_a_passage']:.1f} | {r['max_b_passage']:.1f} "
              f"| {r['min_speed']:.2f} | {r['solve_ms_median']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(reports, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
