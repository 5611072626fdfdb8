#!/usr/bin/env python
"""The reference-results table (docs/results.md): learned runs and the non-learned baselines on held-out layouts.

    OMP_NUM_THREADS=1 python scripts/reference_results.py --workers 2

Rows: every learned run under ``--runs-root`` (``runs/ref/<row>/seed<k>/run.json``, written by
``scripts/reference_training.py``) and the policies ``pursuit``, ``random``, ``mpc`` and
``mpc_eq19``, whose ``--seeds`` evaluation seeds stand in for training seeds.  Evaluation sets
(``--sets``): the held-out test split of the ``random`` and ``drawn`` families, one test level per
episode (episode e flies level 1,000,000 + e), and the fixed scenarios ``paper_passage`` and
``paper_gathering``.  Seed index j (the j-th training seed of a row) flies episode e from reset
seed 1000 j + e, so every row meets the same layouts and starts and each episode pairs with the
MPC's on the same layout and seed: its return is reported as a fraction of that MPC episode's.

Each metric is aggregated over seeds x episodes as an interquartile mean with a 95 %
stratified-bootstrap interval (:mod:`formation_env.stats`, after Agarwal et al. 2021); the safe
share (episodes with no separation violation and no obstacle hit) as a plain mean with the same
interval.  Evaluations are kept per (row, seed, set) under ``--cache`` and reused while the
policy files and settings are unchanged, so rows can be added as their runs finish.  A
``benchmarl:`` row needs BenchMARL: when this interpreter lacks it the row is evaluated by
``--clients-python`` running this script for that row alone.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from baselines.policies import policy_factory  # noqa: E402
from formation_env.evaluation import evaluate  # noqa: E402
from formation_env.families import TEST_LEVELS_START, family_names  # noqa: E402
from formation_env.stats import DEFAULT_REPS, Estimate, iqm, iqm_ci, stratified_bootstrap_ci  # noqa: E402

#: Learned rows in table order (others found under runs/ref follow, sorted).
LEARNED = ("ppo_scratch", "ppo_finetune", "imitation", "mappo", "ippo")
BASELINES = ("pursuit", "random", "mpc", "mpc_eq19")
SETS = ("random", "drawn", "paper_passage", "paper_gathering")
#: The row every return is a fraction of.
REFERENCE = "mpc"
#: Seed index j flies its episodes from reset seeds SEED_STRIDE * j + e.
SEED_STRIDE = 1000
#: (episode key, table label, format scale, aggregate): "iqm" or "mean" (a 0/1 share).
METRICS = (
    ("return_fraction", "return [% of MPC]", 100.0, "iqm"),
    ("cost", "cost", 1.0, "iqm"),
    ("separation_violations", "separation violations", 1.0, "iqm"),
    ("uav_obstacle_hits", "obstacle hits", 1.0, "iqm"),
    ("inside_fraction", "inside fraction", 1.0, "iqm"),
    ("safe", "safe episodes [%]", 100.0, "mean"),
)
ROW_NOTES = {
    "ppo_scratch": "SB3 PPO from scratch", "ppo_finetune": "SB3 PPO fine-tuned from the imitation",
    "imitation": "imitation of the MPC (BC + DAgger)", "mappo": "BenchMARL MAPPO", "ippo": "BenchMARL IPPO",
    "pursuit": "hand-written pursuit", "random": "uniform random actions", "mpc": "distributed UAV MPC",
    "mpc_eq19": "paper's UAV MPC, eq. (19)",
}


@dataclass
class Run:
    """One seed of a row: its policy spec (paths absolute), and for learned runs what run.json says."""

    row: str
    seed: int
    index: int
    spec: str
    learned: bool = False
    command: str = ""
    wall_s: float | None = None
    agent_steps: int | None = None
    checkpoints: list[dict[str, Any]] = field(default_factory=list)
    given: str = ""  # the spec as run.json writes it


def resolve_spec(spec: str, root: Path) -> str:
    """``spec`` with a relative model path made absolute against ``root`` (run.json's convention)."""
    for prefix in ("sb3:", "rllib:", "benchmarl:"):
        if spec.startswith(prefix):
            path = Path(spec[len(prefix):])
            return prefix + str(path if path.is_absolute() else (root / path).resolve())
    return spec


def learned_runs(runs_root: Path) -> dict[str, list[Run]]:
    """The runs under ``runs_root/runs/ref/<row>/seed<k>/run.json``, by row, seeds sorted."""
    found: dict[str, list[dict[str, Any]]] = {}
    for path in sorted((runs_root / "runs" / "ref").glob("*/seed*/run.json")):
        try:
            d = json.loads(path.read_text())
            found.setdefault(str(d["row"]), []).append(d)
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"error: unreadable run file {path}: {e}") from None
    rows = {}
    for row, ds in found.items():
        ds.sort(key=lambda d: int(d["seed"]))
        rows[row] = [Run(row, int(d["seed"]), j, resolve_spec(d["policy"], runs_root), True, d.get("command", ""),
                         d.get("wall_s"), d.get("agent_steps"),
                         [{**c, "policy": resolve_spec(c["policy"], runs_root)} for c in d.get("checkpoints", [])],
                         d["policy"])
                     for j, d in enumerate(ds)]
    return {r: rows[r] for r in sorted(rows, key=lambda r: (LEARNED.index(r) if r in LEARNED else len(LEARNED), r))}


def baseline_runs(seeds: int) -> dict[str, list[Run]]:
    return {row: [Run(row, j, j, row) for j in range(seeds)] for row in BASELINES}


@dataclass(frozen=True)
class Cell:
    """The episodes of one policy, seed index and evaluation set."""

    spec: str
    scenario: str
    index: int
    episodes: int
    max_cycles: int | None = None

    @property
    def seed(self) -> int:
        return SEED_STRIDE * self.index

    @property
    def levels(self) -> list[int] | None:
        """One held-out level per episode on a family; None on a fixed scenario."""
        if self.scenario not in family_names():
            return None
        return [TEST_LEVELS_START + e for e in range(self.episodes)]

    def key(self) -> dict[str, Any]:
        """What the cached episodes depend on (the episode count aside: a longer run holds a shorter)."""
        return {"spec": self.spec, "scenario": self.scenario, "seed": self.seed, "max_cycles": self.max_cycles,
                "model": model_fingerprint(self.spec)}

    def command(self, workers: int = 1) -> str:
        """The same evaluation as a ``scripts/evaluate.py`` command."""
        cmd = (f"python scripts/evaluate.py --policy {self.spec} --scenario {self.scenario} "
               f"--episodes {self.episodes} --seed {self.seed}")
        if self.levels is not None:
            cmd += " --level-per-episode"
        if self.max_cycles:
            cmd += f" --max-cycles {self.max_cycles}"
        return cmd + f" --workers {workers} --no-plots"


def model_fingerprint(spec: str) -> str | None:
    """Size and modification time of a learned policy's files (None for a policy by name)."""
    if ":" not in spec:
        return None
    path = Path(spec.split(":", 1)[1])
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    return ";".join(f"{p.name}:{p.stat().st_size}:{p.stat().st_mtime_ns}" for p in files if p.exists())


def cell_path(cache: Path, row: str, index: int, scenario: str, sub: str = "") -> Path:
    return cache / row / f"seed{index}" / sub / f"{scenario}.json"


def load_cell(path: Path, cell: Cell) -> list[dict[str, Any]] | None:
    """The cached episodes of ``cell`` (the first ``cell.episodes`` of a longer run), else None."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if d.get("key") != cell.key() or len(d.get("episodes", ())) < cell.episodes:
        return None
    return d["episodes"][: cell.episodes]


def evaluate_cell(cell: Cell, path: Path, workers: int, progress: bool, name: str) -> list[dict[str, Any]]:
    """The episodes of ``cell``: from the cache, else evaluated here and stored."""
    eps = load_cell(path, cell)
    if eps is not None:
        return eps
    t0 = time.perf_counter()
    kw = {} if cell.max_cycles is None else {"max_cycles": cell.max_cycles}
    r = evaluate(policy_factory(cell.spec), cell.scenario, cell.episodes, cell.seed, plots=False, progress=progress,
                 name=name, workers=workers, levels=cell.levels, **kw)
    wall = time.perf_counter() - t0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": cell.key(), "command": cell.command(workers), "wall_s": wall,
                                "episodes": r["episodes"]}, indent=1))
    return r["episodes"]


def cell_wall_s(path: Path) -> float:
    try:
        return float(json.loads(path.read_text())["wall_s"])
    except (OSError, ValueError, KeyError):
        return 0.0


def needs_clients(spec: str) -> bool:
    """A BenchMARL policy in an interpreter without BenchMARL."""
    return spec.startswith("benchmarl:") and importlib.util.find_spec("benchmarl") is None


def clients_python(given: str | None) -> str:
    """The interpreter that has the client libraries (``--clients-python``, else .venv-clients)."""
    for cand in (given, ROOT / ".venv-clients" / "bin" / "python"):
        if cand and Path(cand).exists():
            return str(cand)
    raise SystemExit("error: a benchmarl: row needs BenchMARL, missing here; pass --clients-python "
                     "(the interpreter of `make setup-clients`, .venv-clients/bin/python)")


def run_rows_elsewhere(script: Path, argv: Sequence[str], rows: Sequence[str], python: str) -> None:
    """Evaluate ``rows`` (cache only) by ``script`` under ``python``, one row per process."""
    for row in rows:
        cmd = [python, str(script), *argv, "--rows", row, "--eval-only"]
        print(f"[{row}] evaluated by {python}", file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True)


# ------------------------------------------------------------------ aggregation

def episode_scores(eps: list[dict[str, Any]], ref: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Per-episode metrics of one cell, the return as a fraction of the paired MPC episode's."""
    for e, r in zip(eps, ref, strict=True):
        if (e["seed"], e.get("level")) != (r["seed"], r.get("level")):
            raise ValueError(f"unpaired episodes: seed/level {e['seed']}/{e.get('level')} vs "
                             f"{r['seed']}/{r.get('level')}")
        if r["return_mean"] <= 0:
            raise ValueError(f"the MPC's return is {r['return_mean']:.4g} <= 0 on seed {r['seed']}, "
                             f"level {r.get('level')}: no fraction of it")
    out = {k: np.array([float(e[k]) for e in eps]) for k, *_ in METRICS if k in eps[0]}
    out["return_fraction"] = np.array([e["return_mean"] / r["return_mean"] for e, r in zip(eps, ref, strict=True)])
    out["safe"] = np.array([float(e["separation_violations"] == 0 and e["uav_obstacle_hits"] == 0) for e in eps])
    return out


def aggregate(per_seed: list[dict[str, np.ndarray]], reps: int, seed: int = 0) -> dict[str, Estimate]:
    """Each metric over seeds x episodes (runs x tasks): IQM or mean with its stratified-bootstrap interval."""
    out = {}
    for i, (k, _, _, how) in enumerate(METRICS):
        x = np.stack([s[k] for s in per_seed])
        rng = np.random.default_rng([seed, i])
        out[k] = (iqm_ci(x, reps=reps, rng=rng) if how == "iqm"
                  else stratified_bootstrap_ci(x, lambda b: b.mean(axis=(1, 2)), reps=reps, rng=rng))
    return out


# ------------------------------------------------------------------ report

def _steps(n: float | None) -> str:
    return "-" if n is None else f"{n / 1e6:.2f}M"


def _runs_summary(runs: list[Run]) -> tuple[str, str]:
    walls = [r.wall_s for r in runs if r.wall_s is not None]
    steps = [r.agent_steps for r in runs if r.agent_steps is not None]
    wall = f"{np.mean(walls) / 60:.1f} ({min(walls) / 60:.1f}-{max(walls) / 60:.1f})" if walls else "-"
    return wall, (_steps(float(np.mean(steps))) if steps else "-")


def compact_table(table: dict[str, dict[str, dict[str, Estimate]]], runs: dict[str, list[Run]],
                  sets: Sequence[str]) -> str:
    """Rows x sets: return [% of MPC] and safe episodes, IQM / mean with 95 % intervals."""
    head = "| row | seeds | train min | agent-steps | " + " | ".join(
        f"{s}: return % MPC | {s}: safe %" for s in sets) + " |"
    lines = [head, "|" + "---|" * (4 + 2 * len(sets))]
    for row, by_set in table.items():
        wall, steps = _runs_summary(runs[row])
        cells = []
        for s in sets:
            est = by_set.get(s)
            cells += [est["return_fraction"].fmt(100), est["safe"].fmt(100)] if est else ["-", "-"]
        lines.append(f"| {row} | {len(runs[row])} | {wall} | {steps} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def set_table(table: dict[str, dict[str, dict[str, Estimate]]], s: str,
              by_seed: dict[str, dict[str, list[float]]] | None = None) -> str:
    """One set's metrics; with ``by_seed`` a last column of each seed's own return IQM (:func:`seed_iqms`):
    the aggregate's interval says how the IQM over seeds varies, not where one seed's run falls."""
    seeds = by_seed is not None
    head = "| row | " + " | ".join(label for _, label, _, _ in METRICS) + (" | return per seed [% of MPC]" * seeds)
    lines = [head + " |", "|" + "---|" * (1 + len(METRICS) + seeds)]
    for row, by_set in table.items():
        if s in by_set:
            cells = [by_set[s][k].fmt(scale) for k, _, scale, _ in METRICS]
            if seeds:
                cells.append(" / ".join(f"{100 * v:.3g}" for v in by_seed.get(row, {}).get(s, [])) or "-")
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def seed_iqms(per_seed: list[dict[str, np.ndarray]]) -> list[float]:
    """Each seed's IQM of its episodes' return fractions, in seed order."""
    return [float(iqm(x["return_fraction"])) for x in per_seed]


def write_doc(path: Path, table: dict, runs: dict[str, list[Run]], args: argparse.Namespace, argv: Sequence[str],
              eval_wall: dict[str, float], sets: Sequence[str],
              by_seed: dict[str, dict[str, list[float]]] | None = None) -> None:
    cmd = "OMP_NUM_THREADS=1 python scripts/reference_results.py " + " ".join(argv)
    ex = Cell("SPEC", "random", 0, args.episodes, args.max_cycles)
    lines = [
        "# Reference results",
        "",
        f"Made by `{cmd.strip()}` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{platform.machine()}, the shared 2-core machine). Learned runs: `runs/ref/<row>/seed<k>/run.json`, "
        "written by `scripts/reference_training.py`.",
        "",
        "## Method",
        "",
        f"- **Episodes.** Per row and seed, {args.episodes} episodes on each set. On the families (`random`, "
        f"`drawn`) episode e flies held-out test level {TEST_LEVELS_START:,} + e alone (one level each, "
        "never in a training split); `paper_passage` and `paper_gathering` are fixed layouts. The j-th seed "
        f"of a row flies episode e from reset seed {SEED_STRIDE} j + e: every row meets the same layouts and "
        f"starts. Non-learned rows use {args.seeds} evaluation seeds in place of training seeds.",
        "- **Return** is each episode's mean return over agents as a fraction of the `mpc` row's return on the "
        "same layout and reset seed (paired episodes; the `mpc` row is 100 % by construction). **Cost** is the "
        "Safety-Gymnasium cost summed over steps and agents; separation violations are pair-steps closer than "
        "d1, obstacle hits UAV-steps inside an obstacle, inside fraction the UAV-steps inside the ellipse from "
        "the first full gathering on (docs/model.md §Evaluation). **Safe** episodes have no violation and no "
        "hit.",
        "- **Aggregation** after R. Agarwal, M. Schwarzer, P. S. Castro, A. Courville, M. G. Bellemare, "
        "\"Deep Reinforcement Learning at the Edge of the Statistical Precipice\", NeurIPS 2021 (rliable): the "
        "scores of a row on a set form a seeds x episodes matrix (runs x tasks); the point estimate is the "
        "interquartile mean (IQM: the mean of the middle 50 % of all entries, floor(n/4) cut at each end), "
        "the safe share a plain mean; the interval is the 95 % percentile interval of "
        f"{args.reps} stratified-bootstrap replicates (the seeds resampled with replacement within each "
        "episode's layout, seeded generator; `formation_env/stats.py`). It shows seed-to-seed variation on "
        "these layouts. Written as `IQM [low, high]`. The interval is the aggregate's: one seed's own IQM "
        "(the per-set tables' last column, seed by seed) can fall outside it where seeds differ widely.",
        f"- **One cell** (row, seed j, set) is the same evaluation as `{ex.command(args.workers)}` "
        f"with `--seed {SEED_STRIDE} j` (and without `--level-per-episode` on the fixed scenarios); cells are "
        f"cached under `{args.cache}` while the model files are unchanged.",
        "",
        "## Summary",
        "",
        compact_table(table, runs, sets),
        "",
    ]
    for s in sets:
        lines += [f"## {s}", "", set_table(table, s, by_seed), ""]
    lines += curves_section(path.parent / "figures" / "learning_curves.json")
    lines += ["## Rows: training commands, wall time, agent-steps", ""]
    for row, rs in runs.items():
        if row not in table:
            continue
        wall = eval_wall.get(row, 0.0)
        lines.append(f"### {row}: {ROW_NOTES.get(row, row)}")
        lines.append("")
        lines.append(f"Evaluation: {wall / 60:.1f} min wall for all its cells (when they were computed).")
        lines.append("")
        if not rs[0].learned:
            lines += [f"Not trained: evaluation seeds 0..{len(rs) - 1} stand in for training seeds "
                      f"(`--policy {row}`).", ""]
            continue
        lines += ["| seed | wall [min] | agent-steps | policy | command |", "|---|---|---|---|---|"]
        for r in rs:
            wall_min = f"{r.wall_s / 60:.1f}" if r.wall_s is not None else "-"
            lines.append(f"| {r.seed} | {wall_min} | {_steps(r.agent_steps)} | `{r.given}` | "
                         f"`{r.command}` |")
        lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def curves_section(data_path: Path) -> list[str]:
    """The learning curves (``scripts/learning_curves.py``'s figure and data), if made."""
    try:
        d = json.loads(data_path.read_text())
    except (OSError, ValueError):
        return []
    lines = ["## Learning curves", "", f"`{d['command']}`: each point flies {d['episodes']} held-out "
             f"`{d['scenario']}` layouts per seed (the first episodes of the table's cells); mean over seeds x "
             "episodes with its 95 % stratified-bootstrap interval.", "",
             f"![learning curves](figures/{data_path.with_suffix('.png').name})", "",
             "| row | agent-steps | return [% of MPC] | cost |", "|---|---|---|---|"]
    for row, pts in d["curves"].items():
        for p in pts:
            r, c = Estimate(*p["return_fraction"]), Estimate(*p["cost"])
            lines.append(f"| {row} | {_steps(p['agent_steps'])} | {r.fmt(100)} | {c.fmt()} |")
    return [*lines, ""]


# ------------------------------------------------------------------ main

def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs-root", type=Path, default=ROOT, help="folder holding runs/ref/<row>/seed<k>/run.json")
    p.add_argument("--rows", default=None, help="comma-separated rows to include (default: all found)")
    p.add_argument("--sets", default=",".join(SETS), help="evaluation sets (families or scenarios)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per seed and set")
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds of the non-learned rows")
    p.add_argument("--max-cycles", type=int, default=None, help="episode length override (tests)")
    p.add_argument("--workers", type=int, default=1, help="processes per evaluation")
    p.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap replicates")
    p.add_argument("--cache", type=Path, default=ROOT / "runs" / "ref_eval", help="evaluations kept per cell")
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "results.md", help="markdown report")
    p.add_argument("--clients-python", default=None, help="interpreter with BenchMARL for benchmarl: rows")
    p.add_argument("--eval-only", action="store_true", help="evaluate into the cache; no report")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seeds < 1 or args.workers < 1 or args.reps < 1:
        p.error("--episodes, --seeds, --workers and --reps must be >= 1")
    if args.episodes > SEED_STRIDE:
        p.error(f"--episodes must be <= {SEED_STRIDE}")
    return args


def collect_runs(args: argparse.Namespace) -> dict[str, list[Run]]:
    runs = {**learned_runs(args.runs_root), **baseline_runs(args.seeds)}
    if args.rows:
        want = [r for r in args.rows.split(",") if r]
        unknown = sorted(set(want) - set(runs))
        if unknown:
            raise SystemExit(f"error: no such row(s) {unknown}; found {sorted(runs)}")
        runs = {r: runs[r] for r in runs if r in want}
    return runs


@dataclass
class Results:
    """What :func:`build` measured: the table (row -> set -> metric -> estimate) and its inputs."""

    runs: dict[str, list[Run]]
    sets: list[str]
    episodes: dict[str, dict[str, list[list[dict[str, Any]]]]]
    eval_wall: dict[str, float]
    table: dict[str, dict[str, dict[str, Estimate]]]
    #: row -> set -> each seed's own return IQM (:func:`seed_iqms`)
    by_seed: dict[str, dict[str, list[float]]] = field(default_factory=dict)


def build(args: argparse.Namespace, argv: Sequence[str] = ()) -> Results:
    """Evaluate every cell (cached ones are read) and, unless ``--eval-only``, aggregate the table;
    ``argv`` re-runs this script for the rows another interpreter evaluates."""
    sets = [s for s in args.sets.split(",") if s]
    runs = collect_runs(args)
    n_ref = max(len(rs) for rs in runs.values())
    elsewhere = [] if args.eval_only else [row for row, rs in runs.items() if any(needs_clients(r.spec) for r in rs)]
    python = clients_python(args.clients_python) if elsewhere else ""
    todo = dict(runs)
    if not args.eval_only:  # the reference on every seed index a row uses, first
        todo = {REFERENCE: baseline_runs(n_ref)[REFERENCE], **{r: v for r, v in runs.items() if r != REFERENCE}}
    res = Results(runs, sets, {}, {}, {})
    for row, rs in todo.items():
        if row in elsewhere:  # into the cache, read below
            run_rows_elsewhere(Path(__file__), argv, [row], python)
        for s in sets:
            for r in rs:
                cell = Cell(r.spec, s, r.index, args.episodes, args.max_cycles)
                path = cell_path(args.cache, row, r.index, s)
                eps = evaluate_cell(cell, path, args.workers, not args.no_progress, f"{row} seed {r.seed}")
                res.episodes.setdefault(row, {}).setdefault(s, []).append(eps)
                res.eval_wall[row] = res.eval_wall.get(row, 0.0) + cell_wall_s(path)
    if args.eval_only:
        return res
    for row in runs:
        for s in sets:
            ref = res.episodes[REFERENCE][s]
            per_seed = [episode_scores(eps, ref[j]) for j, eps in enumerate(res.episodes[row][s][: len(runs[row])])]
            res.table.setdefault(row, {})[s] = aggregate(per_seed, args.reps)
            res.by_seed.setdefault(row, {})[s] = seed_iqms(per_seed)
    return res


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse(argv)
    res = build(args, argv)
    if args.eval_only:
        return 0
    write_doc(args.doc, res.table, res.runs, args, argv, res.eval_wall, res.sets, res.by_seed)
    print(compact_table(res.table, res.runs, res.sets))
    print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
