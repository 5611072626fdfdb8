"""The README's communication table: policies against communication range, delay and loss.

    python scripts/comm_table.py [--policies mpc,pursuit,sb3:baselines/models/ppo_formation/model.zip]
                                 [--sizes 8,16] [--seeds 3] [--settings table] [--workers 2]
                                 [--out comm_table.jsonl]

Settings: delay {0, 1, 2, 4} and loss {0, 0.1, 0.3} at infinite range, range {inf, 200, 100} m at no
delay and no loss (``none`` is the shared zero setting); ``--settings all`` adds the edges of the
distributed MPC's target range (loss 0.2, range 150 m, and all three limits at once with delay 2).
Each row of ``--out`` is one episode; the table prints, per layout, team size, policy and setting:
separation violations (pair-steps closer than d1) / UAV-steps inside obstacles, both summed over the
seeds, / the lowest inside fraction / the mean return.  The learned policy was trained without
communication: it reads the observation without the age block
(:func:`formation_env.comm.own_features`), its neighbour slots the messages heard.
Rows already in ``--out`` are not run again, so an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
from pathlib import Path
from typing import Any

import numpy as np

SETTINGS: dict[str, dict[str, Any]] = {
    "none": {},
    "delay 1": {"comm_delay": 1},
    "delay 2": {"comm_delay": 2},
    "delay 4": {"comm_delay": 4},
    "loss 0.1": {"comm_loss": 0.1},
    "loss 0.3": {"comm_loss": 0.3},
    "range 200": {"comm_range": 200.0},
    "range 100": {"comm_range": 100.0},
    # The edges of the distributed MPC's target range (the named presets), not columns of the README table.
    "loss 0.2": {"comm_loss": 0.2},
    "range 150": {"comm_range": 150.0},
    "all three": {"comm_delay": 2, "comm_loss": 0.2, "comm_range": 150.0},
}
TABLE = ("none", "delay 1", "delay 2", "delay 4", "loss 0.1", "loss 0.3", "range 200", "range 100")
LAYOUTS = {"paper_passage": "paper_passage", "three_gates": "scripts/scenarios/three_gates.json"}
LEARNED = "sb3:baselines/models/ppo_formation/model.zip"


class _OwnFeatures:
    """A policy trained without communication, fed the observation without the age block."""

    def __init__(self, policy: Any, cfg: Any) -> None:
        self.policy, self.cfg = policy, cfg

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        from formation_env.comm import own_features

        return self.policy.act({a: own_features(o, self.cfg) for a, o in observations.items()})


def episode(task: tuple[str, str, str, int, int]) -> dict[str, Any]:
    setting, policy, layout, n, seed = task
    from baselines.policies import make_policy
    from formation_env import parallel_env
    from formation_env.evaluation import run_episode

    env = parallel_env(LAYOUTS[layout], num_uavs=n, **SETTINGS[setting])
    if policy.startswith("sb3:"):  # loaded against the env it was trained on: no age block
        pol = _OwnFeatures(make_policy(policy, parallel_env(LAYOUTS[layout], num_uavs=n)), env.cfg)
    else:
        pol = make_policy(policy, env)
    m, _ = run_episode(env, pol, seed=seed)
    keys = ("separation_violations", "uav_obstacle_hits", "inside_fraction", "return_mean", "reached_target",
            "min_separation")
    return {"setting": setting, "policy": policy, "layout": layout, "num_uavs": n, "seed": seed,
            **{k: m[k] for k in keys}}


def table(rows: list[dict[str, Any]], policies: list[str], sizes: list[int], settings: list[str]) -> str:
    lines = ["| layout | N | policy | " + " | ".join(settings) + " |", "|---|---|---|" + "---|" * len(settings)]
    for layout in LAYOUTS:
        for n in sizes:
            for policy in policies:
                cells = []
                for s in settings:
                    eps = [r for r in rows if (r["layout"], r["num_uavs"], r["policy"], r["setting"]) ==
                           (layout, n, policy, s)]
                    if not eps:
                        cells.append("")
                        continue
                    viol = sum(int(e["separation_violations"]) for e in eps)
                    hits = sum(int(e["uav_obstacle_hits"]) for e in eps)
                    inside = min(float(e["inside_fraction"]) for e in eps)
                    ret = float(np.mean([e["return_mean"] for e in eps]))
                    cells.append(f"{viol} / {hits} / {inside:.3f} / {ret:.0f}" + ("" if len(eps) > 2 else
                                                                                  f" ({len(eps)} seeds)"))
                name = "learned" if policy == LEARNED else policy
                lines.append(f"| `{layout}` | {n} | `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", default=f"mpc,pursuit,{LEARNED}")
    p.add_argument("--sizes", default="8,16")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--settings", default="table",
                   help="comma-separated names of SETTINGS, or table (the README's columns) or all")
    p.add_argument("--layouts", default=",".join(LAYOUTS))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="comm_table.jsonl")
    p.add_argument("--print-only", action="store_true", help="print the table of --out, run nothing")
    a = p.parse_args()
    policies, sizes = a.policies.split(","), [int(s) for s in a.sizes.split(",")]
    settings = {"all": list(SETTINGS), "table": list(TABLE)}.get(a.settings) or a.settings.split(",")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        p.error(f"unknown settings {unknown}; choose from {list(SETTINGS)}")
    out = Path(a.out)
    rows = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    done = {(r["setting"], r["policy"], r["layout"], r["num_uavs"], r["seed"]) for r in rows}
    tasks = [(s, pol, lay, n, k) for pol in policies for n in sizes for lay in a.layouts.split(",")
             for s in settings for k in range(a.seeds)]
    tasks = [t for t in tasks if t not in done]
    if tasks and not a.print_only:
        with multiprocessing.get_context("spawn").Pool(max(1, min(a.workers, 2))) as pool, out.open("a") as f:
            for row in pool.imap_unordered(episode, tasks):
                rows.append(row)
                f.write(json.dumps(row) + "\n")
                f.flush()
    print(table(rows, policies, sizes, settings))


if __name__ == "__main__":
    main()
