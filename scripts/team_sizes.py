"""The README's team-size table: both MPC baselines for N = 8 to 24 on three gate layouts.

    python scripts/team_sizes.py [--sizes 8,12,16,24] [--policies mpc,mpc_eq19]

Each cell: separation violations (pair-steps closer than d1) / UAV-steps inside
obstacles, both summed over the seeds, / the lowest inside fraction, and whether
every episode reached the target.  Seeds 0 to 2 (0 to 4 at N = 24 on the passage
and the 200 m gate).
"""

from __future__ import annotations

import argparse

from baselines.policies import policy_factory
from formation_env.evaluation import evaluate
from formation_env.scenarios import paper_passage

GATE_200 = paper_passage(name="gate_200", obstacles=(
    ((900.0, 100.0), (1100.0, 100.0), (1100.0, 520.0), (900.0, 520.0)),
    ((900.0, -520.0), (1100.0, -520.0), (1100.0, -100.0), (900.0, -100.0))))
LAYOUTS = {"paper_passage": "paper_passage", "gate_200": GATE_200, "three_gates": "scripts/scenarios/three_gates.json"}


def cell(layout: str, n: int, policy: str) -> str:
    seeds = 5 if n == 24 and layout != "three_gates" else 3
    eps = evaluate(policy_factory(policy), LAYOUTS[layout], episodes=seeds, seed=0, plots=False, num_uavs=n)["episodes"]
    viol = sum(int(e["separation_violations"]) for e in eps)
    hits = sum(int(e["uav_obstacle_hits"]) for e in eps)
    inside = min(float(e["inside_fraction"]) for e in eps)
    reached = "" if all(e["reached_target"] for e in eps) else " (not all reached)"
    return f"{viol} / {hits} / {inside:.3f}{reached}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="8,12,16,24")
    p.add_argument("--policies", default="mpc,mpc_eq19")
    a = p.parse_args()
    sizes = [int(s) for s in a.sizes.split(",")]
    print("| layout | policy | " + " | ".join(f"N = {n}" for n in sizes) + " |")
    print("|---|---|" + "---|" * len(sizes))
    for layout in LAYOUTS:
        for policy in a.policies.split(","):
            cells = " | ".join(cell(layout, n, policy) for n in sizes)
            print(f"| `{layout}` | `{policy}` | {cells} |", flush=True)


if __name__ == "__main__":
    main()
