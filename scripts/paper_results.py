#!/usr/bin/env python
"""Reproduce the README's results table and figures.

    python scripts/paper_results.py [--out runs/paper] [--figures docs/figures] [--policies mpc,random]

Runs ``paper_passage`` (1 episode) and ``paper_gathering`` (seeds 0 to 4) for
each policy and both weight presets, prints one markdown table, and copies the
default-preset MPC figures to ``--figures``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from baselines.policies import check_policy_spec, policy_factory
from formation_env.evaluation import evaluate

RUNS = (("paper_passage", 1), ("paper_gathering", 5))
HEADER = ("| scenario | weights | policy | episodes | reached | separation violations | min separation [m] "
          "| UAV-obstacle hits | cost | max overlap | max area dev. | gather step (rate) | inside fraction | return "
          "| policy ms/step |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def row(scenario: str, weights: str, policy: str, s: dict[str, Any]) -> str:
    g = "-" if s["gather_steps"] is None else f"{s['gather_steps']:.0f}"
    return (f"| {scenario} | `{weights}` | {policy} | {s['episodes']} | {s['reached_target']:.0%} "
            f"| {s['separation_violations']:.1f} | {s['min_separation']:.1f} | {s['uav_obstacle_hits']:.1f} "
            f"| {s['cost']:.1f} "
            f"| {s['structure_overlap_max']:.4f} | {s['area_deviation_max']:.3f} | {g} ({s['gathered_rate']:.0%}) "
            f"| {s['inside_fraction']:.4f} | {s['return_mean']:.4g} | {s['policy_ms_per_step']:.2f} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/paper")
    p.add_argument("--figures", default="docs/figures")
    p.add_argument("--policies", default="mpc,random")
    args = p.parse_args(argv)
    out, rows = Path(args.out), []
    for policy in args.policies.split(","):
        check_policy_spec(policy)
    for scenario, episodes in RUNS:
        for weights in ("default", "paper"):
            for policy in args.policies.split(","):
                d = out / f"{scenario}_{weights}_{policy.replace(':', '_').replace('/', '_')}"
                r = evaluate(policy_factory(policy), scenario, episodes, 0, d, plots=True, name=policy, weights=weights)
                rows.append(row(scenario, weights, policy, r["summary"]))
                if weights == "default" and policy == "mpc":
                    _copy_figures(d, Path(args.figures), scenario)
    table = HEADER + "\n" + "\n".join(rows)
    (out / "results.md").write_text(table + "\n")
    print(table)
    print(json.dumps({"wrote": str(out / "results.md")}))
    return 0


def _copy_figures(src: Path, dst: Path, scenario: str) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    names = ["trajectories", "deformation_inputs", "area_separation"] if scenario == "paper_passage" else ["gathering"]
    for name in names:
        shutil.copy(src / f"{name}.png", dst / f"{scenario}_{name}.png")


if __name__ == "__main__":
    sys.exit(main())
