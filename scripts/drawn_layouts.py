#!/usr/bin/env python
"""The structure's contract on user-drawn layouts (formation_env/drawn.py), per family: how many
the env accepts, and of those how many the structure flies (reaches the target with overlap
<= 1 % and the area within 25 %), with the README's 100-layout table's columns.  The plan is the
one the env serves: the rotation fallback's where the first plan is not flown and the fallback's is
(formation_env.structure_mpc.plan_structure); the column "by the fallback" counts those.

    python scripts/drawn_layouts.py [--layouts 500] [--seed0 0] [--workers 2] [--families a,b]
                                    [--acceptance] [--json out.json] [--u-theta-fallback 0.03]
                                    [--retry earlier.json]

``--u-theta-fallback 0`` plans without the fallback (the table before it); ``--retry`` runs only the
layouts an earlier ``--json`` output records as accepted and not flown.

Layout ``i`` of a family is ``draw_layout(family, np.random.default_rng([seed0 + i, k]))`` with
``k`` the family's index in DRAWN_FAMILIES.  ``--acceptance`` also runs the issue's eight layouts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from multiprocessing import Pool
from typing import Any

import numpy as np

from formation_env.config import FormationConfig
from formation_env.contract import AREA_OK, OVERLAP_OK, rotates
from formation_env.costs import structure_obstacle_areas
from formation_env.drawn import (
    DRAWN_FAMILIES,
    bent_corridor,
    close_target,
    draw_layout,
    gate,
    long_wall,
    near_block,
    s_bend,
)
from formation_env.dynamics import SA, SB
from formation_env.guidance import check_passable
from formation_env.scenarios import Scenario
from formation_env.structure_mpc import plan_structure


def fly(scenario: Scenario, cfg: FormationConfig | None = None) -> dict[str, Any]:
    """Check, then plan one layout: accepted or the refusal, and the closed-loop facts."""
    if cfg is None:
        cfg = FormationConfig(u_theta_fallback=_FALLBACK[0]) if _FALLBACK else FormationConfig()
    out: dict[str, Any] = {"name": scenario.name}
    try:
        check_passable(scenario, cfg)
    except ValueError as e:
        return {**out, "accepted": False, "message": str(e)}
    except Exception as e:
        return {**out, "accepted": None, "message": f"{type(e).__name__}: {e}"}
    t0 = time.process_time()
    try:
        plan = plan_structure(scenario, cfg, use_cache=False)
    except Exception as e:
        return {**out, "accepted": None, "message": f"{type(e).__name__}: {e}"}
    S = plan.states
    area = np.pi * S[:, SA] * S[:, SB]
    overlap = np.zeros(len(S))
    if scenario.obstacles:
        overlap = structure_obstacle_areas(S[:, None, :], scenario.packed_obstacles)[:, 0].sum(-1) / area
    r = {**out, "accepted": True, "reached_step": plan.reached_step, "overlap_max": float(overlap.max()),
         "area_deviation_max": float(np.max(np.abs(area - cfg.area0)) / cfg.area0),
         "plan_cpu_s": time.process_time() - t0, "steps": plan.T}
    r["flown"] = bool(r["reached_step"] is not None and r["overlap_max"] <= OVERLAP_OK
                      and r["area_deviation_max"] <= AREA_OK)
    r["fallback"] = bool(cfg.u_theta_max == 0 and rotates(plan))  # served the rotation fallback's plan
    return r


#: ``--u-theta-fallback`` (empty: the config's default); set in every worker by :func:`_init`.
_FALLBACK: list[float] = []


def _init(fallback: float | None) -> None:
    _FALLBACK[:] = [] if fallback is None else [fallback]


def _one(job: tuple[str, int]) -> dict[str, Any]:
    warnings.simplefilter("ignore", UserWarning)  # the max_cycles warning: check_passable refuses those
    family, seed = job
    try:
        scen = draw_layout(family, np.random.default_rng([seed, DRAWN_FAMILIES.index(family)]))
    except ValueError as e:  # not a layout at all (the env's families redraw these)
        return {"family": family, "seed": seed, "name": f"{family}[{seed}]", "accepted": False,
                "message": f"invalid draw: {e}"}
    return {"family": family, "seed": seed, **fly(scen)}


def acceptance_layouts() -> dict[str, Scenario]:
    """The issue's eight check layouts (none equal to a layout it measured), the wall also with the
    default ``max_cycles``."""
    return {
        "target 350 m at 90 deg": close_target(350.0, math.pi / 2),
        "target 400 m behind": close_target(400.0, math.pi),
        "280 m corridor, 60 deg bend": bent_corridor(280.0, [math.radians(60.0)]),
        "150 m gap": gate(150.0),
        "160 m gap": gate(160.0),
        "gates 300 m apart": s_bend(300.0, (100.0, -100.0)),
        "block 100 m before the target": near_block("target", 100.0, 0.0, (150.0, 200.0)),
        "3 km wall, 120 m gaps": long_wall([(-800.0, 120.0), (0.0, 120.0), (800.0, 120.0)]),
        "3 km wall, 120 m gaps, max_cycles 600": long_wall([(-800.0, 120.0), (0.0, 120.0),
                                                            (800.0, 120.0)]).with_(max_cycles=600),
    }


def table(rows: list[dict[str, Any]]) -> str:
    """Per family: accepted, refused, crashes, flown of accepted, and the 100-layout table's columns."""
    head = ["| family | layouts | accepted | refused | crashed | flown (of accepted) | by the fallback "
            "| largest overlap | largest area deviation | plan CPU s (median, total) | accepted, not flown (seeds) |",
            "|---" * 11 + "|"]
    for fam in dict.fromkeys(r["family"] for r in rows):
        R = [r for r in rows if r["family"] == fam]
        acc = [r for r in R if r["accepted"]]
        bad = [r["seed"] for r in acc if not r["flown"]]
        cpu = [r["plan_cpu_s"] for r in acc]
        flown = f"{100 * (len(acc) - len(bad)) / len(acc):.1f} %" if acc else "-"
        head.append(
            f"| {fam} | {len(R)} | {len(acc)} | {sum(r['accepted'] is False for r in R)} "
            f"| {sum(r['accepted'] is None for r in R)} | {flown} "
            f"| {sum(bool(r.get('fallback')) for r in acc if r['flown'])} "
            f"| {100 * max((r['overlap_max'] for r in acc), default=0):.2f} % "
            f"| {100 * max((r['area_deviation_max'] for r in acc), default=0):.1f} % "
            f"| {np.median(cpu) if cpu else 0:.2f}, {sum(cpu):.0f} | {bad[:12]}{' ...' if len(bad) > 12 else ''} |")
    return "\n".join(head)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--layouts", type=int, default=500)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="at most 2 on the development machine")
    ap.add_argument("--families", default=",".join(DRAWN_FAMILIES))
    ap.add_argument("--acceptance", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--u-theta-fallback", type=float, default=None,
                    help="the config's u_theta_fallback [rad/s] (default: its default; 0: no fallback)")
    ap.add_argument("--retry", help="only the accepted, not flown layouts of this earlier --json output")
    args = ap.parse_args(argv)
    fams = [f for f in args.families.split(",") if f]
    _init(args.u_theta_fallback)
    out: dict[str, Any] = {}
    if args.acceptance:
        acc = {k: fly(s) for k, s in acceptance_layouts().items()}
        out["acceptance"] = acc
        for k, r in acc.items():
            if r["accepted"]:
                print(f"{k}: accepted, reached {r['reached_step']}, overlap {100 * r['overlap_max']:.2f} %, "
                      f"area {100 * r['area_deviation_max']:.1f} %, flown {r['flown']}")
            else:
                print(f"{k}: {'refused' if r['accepted'] is False else 'CRASHED'}: {r['message']}")
    jobs = [(f, args.seed0 + i) for f in fams for i in range(args.layouts)]
    if args.retry:
        with open(args.retry) as f:
            jobs = [(r["family"], r["seed"]) for r in json.load(f)["rows"]
                    if r["family"] in fams and r["accepted"] and not r["flown"]]
    if jobs:
        with Pool(max(1, args.workers), initializer=_init, initargs=(args.u_theta_fallback,)) as pool:
            rows = pool.map(_one, jobs, chunksize=4)
        out["rows"] = rows
        print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
