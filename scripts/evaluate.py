#!/usr/bin/env python
"""Evaluate policies on a scenario: metrics.json, plots, and optionally a video.

    python scripts/evaluate.py --policy mpc --scenario paper_passage --episodes 1 --seed 0 --out runs/demo --video

Policies by name (baselines.policies.make_policy): mpc, mpc_eq19, random,
pursuit, sb3:PATH (a model zip), rllib:CHECKPOINT_DIR, benchmarl:DIR.  Several policies
(``--policy mpc,random``) write one sub-folder each and a ``comparison.md``
table in ``--out``.  ``--workers N`` runs the episodes in N processes (same
metrics as one, but for the timings); a progress bar goes to stderr unless
``--no-progress``.  On a family (e.g. ``random``), ``--level-per-episode`` flies
episode e on held-out level start+e alone:

    python scripts/evaluate.py --policy pursuit --scenario drawn --episodes 10 --level-per-episode --workers 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from baselines.policies import POLICY_NAMES, check_policy_spec, policy_factory
from formation_env.evaluation import comparison_table, evaluate
from formation_env.families import family_names
from formation_env.families import levels as family_levels


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="mpc", help=f"{' | '.join(POLICY_NAMES)} (comma-separated for several)")
    p.add_argument("--scenario", default="paper_passage", help="scenario name or JSON path")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/eval", help="output folder")
    p.add_argument("--weights", default="default", help="weight preset: default | paper")
    p.add_argument("--max-cycles", type=int, default=None)
    p.add_argument("--num-uavs", type=int, default=None, help="team size (default: the scenario's)")
    p.add_argument("--split", default="test", choices=("train", "test"),
                   help="levels of a scenario family (e.g. random): the held-out test split by default")
    p.add_argument("--num-levels", type=int, default=None, help="levels of a family (default: one per episode)")
    p.add_argument("--start-level", type=int, default=0, help="first level of a family's split")
    p.add_argument("--level-per-episode", action="store_true",
                   help="a family: episode e flies level start+e of the split alone (a different layout each)")
    p.add_argument("--workers", type=int, default=1, help="processes running the episodes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--video", action="store_true", help="write a GIF/MP4 of the first episode")
    p.add_argument("--no-plots", action="store_true")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if args.workers < 1:
        p.error("--workers must be >= 1")
    family = args.scenario in family_names()
    if args.level_per_episode and (not family or args.num_levels is not None):
        p.error("--level-per-episode needs a scenario family and replaces --num-levels")
    policies = [s for s in args.policy.split(",") if s]
    try:  # every spec, before running any
        for spec in policies:
            check_policy_spec(spec)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    env_kw = {"weights": args.weights}
    if args.max_cycles:
        env_kw["max_cycles"] = args.max_cycles
    if args.num_uavs is not None:
        env_kw["num_uavs"] = args.num_uavs
    levels = None
    if args.level_per_episode:  # one env per level: each episode a known, different layout
        levels = list(family_levels(args.episodes, args.start_level, args.split))
    elif family:  # a family: measure generalization on held-out levels by default
        env_kw.update(split=args.split, num_levels=args.num_levels or args.episodes, start_level=args.start_level)
    results = []
    for spec in policies:
        sub = out if len(policies) == 1 else out / spec.replace(":", "_").replace("/", "_")
        try:
            r = evaluate(policy_factory(spec), args.scenario, args.episodes, args.seed, sub, video=args.video,
                         plots=not args.no_plots, progress=not args.no_progress, name=spec, workers=args.workers,
                         levels=levels, **env_kw)
        except (ValueError, FileNotFoundError, TypeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        except ImportError as e:
            print(f"error: {e}; plots and videos need the viz extra (pip install -e '.[viz]'), "
                  "SB3 models the rl extra, RLlib checkpoints ray[rllib]; or pass --no-plots", file=sys.stderr)
            return 2
        results.append(r)
        print(f"{spec}: {json.dumps(r['summary'], indent=1)}")
    if len(results) > 1:
        table = comparison_table(results)
        (out / "comparison.md").write_text(table + "\n")
        print(table)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
