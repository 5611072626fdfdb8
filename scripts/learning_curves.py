#!/usr/bin/env python
"""Learning curves of the reference rows: return (% of the MPC's) and cost against agent-steps.

    OMP_NUM_THREADS=1 python scripts/learning_curves.py --workers 2

For every learned run under ``--runs-root`` (``runs/ref/<row>/seed<k>/run.json``) each checkpoint
listed in its run.json flies ``--episodes`` held-out test levels of ``--scenario`` (episode e on
level 1,000,000 + e from reset seed 1000 j + e for the j-th seed: the first episodes of the
reference table's cells, so the paired MPC episodes are shared with it).  Each point is the mean
over seeds x episodes with its 95 % stratified-bootstrap interval (seeds resampled within each
layout, :mod:`formation_env.stats`); checkpoints are matched across seeds by their position in
run.json, at the seeds' mean agent-steps.  The ``pursuit`` baseline on the same episodes is drawn
as a dashed line.  Writes ``--out`` (PNG, two panels) and its data beside it (JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import reference_results as rr

from formation_env.stats import DEFAULT_REPS, stratified_bootstrap_ci

PANELS = (("return_fraction", "return [% of MPC]", 100.0), ("cost", "cost (per episode)", 1.0))


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs-root", type=Path, default=rr.ROOT, help="folder holding runs/ref/<row>/seed<k>/run.json")
    p.add_argument("--rows", default=None, help="comma-separated learned rows (default: all found)")
    p.add_argument("--scenario", default="random", help="family whose held-out test levels the points fly")
    p.add_argument("--episodes", type=int, default=5, help="held-out layouts per point and seed")
    p.add_argument("--max-cycles", type=int, default=None, help="episode length override (tests)")
    p.add_argument("--workers", type=int, default=1, help="processes per evaluation")
    p.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap replicates")
    p.add_argument("--cache", type=Path, default=rr.ROOT / "runs" / "ref_eval", help="evaluations kept per cell")
    p.add_argument("--out", type=Path, default=rr.ROOT / "docs" / "figures" / "learning_curves.png")
    p.add_argument("--clients-python", default=None, help="interpreter with BenchMARL for benchmarl: rows")
    p.add_argument("--eval-only", action="store_true", help="evaluate into the cache; no figure")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.workers < 1 or args.reps < 1:
        p.error("--episodes, --workers and --reps must be >= 1")
    if args.scenario not in rr.family_names():
        p.error(f"--scenario must be a family (held-out levels), got {args.scenario!r}")
    return args


def checkpoint_cells(args: argparse.Namespace, runs: list[rr.Run]) -> list[list[tuple[int, rr.Cell, Path]]]:
    """Per seed, its checkpoints as (agent_steps, cell, cache path)."""
    out = []
    for r in runs:
        if not r.checkpoints:
            raise SystemExit(f"error: {r.row} seed {r.seed}: run.json lists no checkpoints")
        out.append([(int(c["agent_steps"]), rr.Cell(c["policy"], args.scenario, r.index, args.episodes,
                                                    args.max_cycles),
                     rr.cell_path(args.cache, r.row, r.index, args.scenario, f"curve/{int(c['agent_steps'])}"))
                    for c in r.checkpoints])
    return out


def reference(args: argparse.Namespace, spec: str, index: int) -> list[dict[str, Any]]:
    """The non-learned ``spec``'s episodes for seed index ``index`` (the table's cell, or its prefix)."""
    cell = rr.Cell(spec, args.scenario, index, args.episodes, args.max_cycles)
    return rr.evaluate_cell(cell, rr.cell_path(args.cache, spec, index, args.scenario), args.workers,
                            not args.no_progress, f"{spec} seed {index}")


def curve(args: argparse.Namespace, runs: list[rr.Run]) -> list[dict[str, Any]]:
    """The points of one row: agent-steps and each panel's mean [low, high] over seeds x episodes."""
    cells = checkpoint_cells(args, runs)
    n = min(len(c) for c in cells)
    points = []
    for k in range(n):
        per_seed = []
        for r, seed_cells in zip(runs, cells, strict=True):
            _, cell, path = seed_cells[k]
            eps = rr.evaluate_cell(cell, path, args.workers, not args.no_progress,
                                   f"{r.row} seed {r.seed} @ {seed_cells[k][0]}")
            per_seed.append(rr.episode_scores(eps, reference(args, rr.REFERENCE, r.index)))
        pt: dict[str, Any] = {"agent_steps": float(np.mean([c[k][0] for c in cells])), "seeds": len(runs)}
        for i, (key, _, _) in enumerate(PANELS):
            est = stratified_bootstrap_ci(np.stack([s[key] for s in per_seed]), lambda b: b.mean(axis=(1, 2)),
                                          reps=args.reps, rng=np.random.default_rng([k, i]))
            pt[key] = [est.value, est.low, est.high]
        points.append(pt)
    return points


def baseline_level(args: argparse.Namespace, spec: str, seeds: int) -> dict[str, float]:
    """``spec``'s mean of each panel over the same episodes (seed indices 0..seeds-1)."""
    per_seed = [rr.episode_scores(reference(args, spec, j), reference(args, rr.REFERENCE, j)) for j in range(seeds)]
    return {key: float(np.mean([s[key] for s in per_seed])) for key, _, _ in PANELS}


def plot(curves: dict[str, list[dict[str, Any]]], floor: dict[str, float] | None, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(11, 4.2))
    for ax, (key, label, scale) in zip(axes, PANELS, strict=True):
        for row, pts in curves.items():
            x = np.array([p["agent_steps"] for p in pts]) / 1e6
            v, lo, hi = (scale * np.array([p[key][i] for p in pts]) for i in range(3))
            (line,) = ax.plot(x, v, marker="o", ms=3, label=f"{row} ({pts[0]['seeds']} seeds)")
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
        if key == "return_fraction":
            ax.axhline(100.0, color="k", lw=0.8, label="mpc")
        if floor is not None:
            ax.axhline(scale * floor[key], color="gray", ls="--", lw=0.8, label="pursuit")
        ax.set_xlabel("agent-steps [M]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse(argv)
    runs = rr.learned_runs(args.runs_root)
    if args.rows:
        runs = {r: v for r, v in runs.items() if r in args.rows.split(",")}
    if not runs:
        raise SystemExit(f"error: no learned runs under {args.runs_root / 'runs' / 'ref'}")
    elsewhere = [row for row, rs in runs.items() if any(rr.needs_clients(c["policy"]) for r in rs
                                                         for c in r.checkpoints)]
    n_seeds = max(len(rs) for rs in runs.values())
    for j in range(n_seeds):  # the reference first (in this interpreter): every point pairs with it
        reference(args, rr.REFERENCE, j)
    if elsewhere and not args.eval_only:
        rr.run_rows_elsewhere(Path(__file__), argv, elsewhere, rr.clients_python(args.clients_python))
    curves = {row: curve(args, rs) for row, rs in runs.items()}
    if args.eval_only:
        return 0
    floor = baseline_level(args, "pursuit", n_seeds)
    title = (f"{args.scenario}: {args.episodes} held-out layouts per point and seed; mean over seeds x episodes, "
             "95 % stratified-bootstrap interval")
    plot(curves, floor, args.out, title)
    data = {"scenario": args.scenario, "episodes": args.episodes, "max_cycles": args.max_cycles,
            "command": "OMP_NUM_THREADS=1 python scripts/learning_curves.py " + " ".join(argv),
            "pursuit": floor, "curves": curves}
    args.out.with_suffix(".json").write_text(json.dumps(data, indent=1))
    for row, pts in curves.items():
        print(row + ": " + ", ".join(f"{p['agent_steps'] / 1e6:.2f}M: {100 * p['return_fraction'][0]:.1f} % / "
                                     f"cost {p['cost'][0]:.3g}" for p in pts))
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
