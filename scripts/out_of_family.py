#!/usr/bin/env python
"""Issue 21's point 4: is a learned model safe out of family?  Paired episodes against ``mpc``.

    OMP_NUM_THREADS=1 python scripts/out_of_family.py --policy sb3:baselines/models/ppo_formation/model.zip

Sets: the held-out test split of ``--family`` (default ``drawn``, the hand-drawn families the
structure was not tuned on), one test level per episode (episode e flies level 1,000,000 + e from
reset seed e; ``--first-level F``: 1,000,000 + F + e), at each of ``--num-uavs`` (default 8, 10,
16); and ``paper_gathering``.  Each
episode of the policy pairs with the MPC's on the same layout and reset seed.  Per set, against
the issue's targets:

- safe episodes (no separation violation, no obstacle hit) >= 95 %;
- mean return >= 90 % of the MPC's (the ratio of the sums over the paired episodes);
- inside fraction (mean over episodes) >= 0.97;
- on ``paper_gathering`` the return target only.

The MPC's episodes are cached in ``--out`` (``mpc_<set>.json``) and reused while the settings match.
Writes ``--out/<name>.json`` and prints one table; exits 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from baselines.policies import policy_factory  # noqa: E402
from formation_env.evaluation import evaluate  # noqa: E402
from formation_env.families import TEST_LEVELS_START, family_names  # noqa: E402

SAFE, RETURN, INSIDE = 0.95, 0.90, 0.97  #: the issue's targets
KEYS = ("return_mean", "separation_violations", "uav_obstacle_hits", "inside_fraction", "min_separation")


def episodes(spec: str, scenario: str, n: int, num_uavs: int | None, workers: int,
             first: int = 0) -> list[dict[str, Any]]:
    """Per-episode metrics (``KEYS``) of ``spec``; a family flies test level 1,000,000 + first + e in
    episode e (from reset seed e)."""
    levels = [TEST_LEVELS_START + first + e for e in range(n)] if scenario in family_names() else None
    kw = {} if num_uavs is None else {"num_uavs": num_uavs}
    r = evaluate(policy_factory(spec), scenario, episodes=n, seed=0, plots=False, workers=workers, levels=levels,
                 **kw)
    return [{k: e[k] for k in KEYS} for e in r["episodes"]]


def cached_mpc(out: Path, key: dict[str, Any], workers: int) -> list[dict[str, Any]]:
    path = out / f"mpc_{key['set']}.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        if saved["key"] == key:
            return saved["episodes"]
    eps = episodes("mpc", key["scenario"], key["episodes"], key["num_uavs"], workers, key.get("first_level", 0))
    path.write_text(json.dumps({"key": key, "episodes": eps}, indent=1))
    return eps


def verdict(eps: list[dict[str, Any]], ref: list[dict[str, Any]], gathering: bool) -> dict[str, Any]:
    """The set's figures and which targets they meet."""
    safe = sum(e["separation_violations"] == 0 and e["uav_obstacle_hits"] == 0 for e in eps) / len(eps)
    ret = sum(e["return_mean"] for e in eps) / sum(r["return_mean"] for r in ref)
    inside = sum(e["inside_fraction"] for e in eps) / len(eps)
    met = {"return": ret >= RETURN} if gathering else {"safe": safe >= SAFE, "return": ret >= RETURN,
                                                        "inside": inside >= INSIDE}
    return {"safe": safe, "return_fraction": ret, "inside_fraction": inside,
            "inside_min": min(e["inside_fraction"] for e in eps),
            "violations": sum(e["separation_violations"] for e in eps),
            "hits": sum(e["uav_obstacle_hits"] for e in eps),
            "min_separation": min(e["min_separation"] for e in eps), "met": met}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="policy spec, e.g. sb3:PATH")
    p.add_argument("--family", default="drawn", help="family whose test split is flown (default drawn)")
    p.add_argument("--num-uavs", default="8,10,16", help="comma-separated team sizes")
    p.add_argument("--episodes", type=int, default=20, help="episodes (test levels) per team size")
    p.add_argument("--first-level", type=int, default=0,
                   help="episode e flies test level 1,000,000 + FIRST + e (another held-out sample of layouts)")
    p.add_argument("--gathering-episodes", type=int, default=3, help="paper_gathering episodes (0: skip)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="runs/out_of_family")
    p.add_argument("--name", default=None, help="results file stem (default: from the policy path)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"_from{args.first_level}" if args.first_level else ""
    sets = [{"set": f"{args.family}_n{n}{tag}", "scenario": args.family, "num_uavs": int(n),
             "episodes": args.episodes, "first_level": args.first_level} for n in args.num_uavs.split(",") if n]
    if args.gathering_episodes:
        sets.append({"set": "paper_gathering", "scenario": "paper_gathering", "num_uavs": None,
                     "episodes": args.gathering_episodes})
    results, ok = {}, True
    print(f"{'set':<18} {'safe':>6} {'return/MPC':>10} {'inside':>7} {'in min':>7} {'viol':>5} {'hits':>5} "
          f"{'min sep':>7}  targets")
    for key in sets:
        t0 = time.perf_counter()
        ref = cached_mpc(out, key, args.workers)
        eps = episodes(args.policy, key["scenario"], key["episodes"], key["num_uavs"], args.workers,
                       key.get("first_level", 0))
        v = verdict(eps, ref, key["set"] == "paper_gathering")
        v["wall_s"] = time.perf_counter() - t0
        results[key["set"]] = {**v, "episodes": eps}
        ok &= all(v["met"].values())
        miss = [k for k, m in v["met"].items() if not m]
        print(f"{key['set']:<18} {v['safe']:>6.0%} {v['return_fraction']:>10.1%} {v['inside_fraction']:>7.3f} "
              f"{v['inside_min']:>7.3f} {v['violations']:>5} {v['hits']:>5} {v['min_separation']:>7.2f}  "
              f"{'met' if not miss else 'missed: ' + ', '.join(miss)}", flush=True)
    name = args.name or Path(args.policy.split(":", 1)[-1]).parent.name or "policy"
    (out / f"{name}.json").write_text(json.dumps({"policy": args.policy, "argv": sys.argv[1:], "sets": results,
                                                  "all_met": ok}, indent=1))
    print("every target met" if ok else "some target missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
