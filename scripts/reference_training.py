#!/usr/bin/env python
"""The training runs of the reference-results table (issue 21): every row's exact command and budget.

    OMP_NUM_THREADS=1 python scripts/reference_training.py --row all --seed 0,1,2
    OMP_NUM_THREADS=1 python scripts/reference_training.py --row ppo_scratch --seed 0

Each run trains with a fixed agent-step (frame) budget, not a time limit, so a rerun
repeats it, into ``runs/ref/<row>/seed<k>/``, and writes there ``run.json``:
``row``, ``seed``, ``command`` (the exact shell command), ``wall_s``, ``agent_steps``,
``policy`` (a ``scripts/evaluate.py`` policy spec, paths relative to the repository root)
and ``checkpoints`` (``[{"agent_steps", "policy"}]``, for learning curves).

All rows train on the ``random`` family's training levels 0..POOL-1 (plan them once first:
``python -m formation_env.plan --family random --seeds 0:POOL --workers 1``); the held-out
test split (levels from 1,000,000) is never trained on.  ``ppo_finetune`` starts from the
same seed's ``imitation`` run, so that one must exist.  ``--smoke`` runs a tiny version of
each row (seconds of training, into ``runs/ref_smoke/``) to catch errors.  The BenchMARL
rows run under ``--clients-python`` (the virtualenv with torchrl and benchmarl).

Budgets (fixed, per run) and the wall time they took on the 2-core machine (two runs at a time, the
second core busy with another training or evaluation; 2026-12-18): ``ppo_scratch`` 10,027,008
agent-steps (306 rollouts), 186-201 s; ``imitation`` 300 k teacher-flown agent-steps + 3 DAgger
rounds of 100 k (whole episodes: 610-613 k flown), 395-515 s; ``ppo_finetune`` 3,014,656
agent-steps (92 rollouts, the first 4 train the critic only), 321-422 s; ``mappo`` / ``ippo``
1,253,376 frames (10,027,008 agent-steps, as ``ppo_scratch``), 899-964 s / 478-558 s.  All 15 runs:
122 min of run time (about 61 min of wall time two at a time) of the 3 h budget.
Planning the 200 levels once took 81 s (``--workers 1``).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: Training levels 0..POOL-1 of the ``random`` family (--smoke: the first SMOKE_POOL, planned first).
POOL, SMOKE_POOL = 200, 4
#: Snapshots per run (the last one is the final model).
CHECKPOINTS = 5
#: Every SB3 row: 64 sub-envs x 8 UAVs x 64 steps = one PPO rollout of 32,768 agent-steps.
ROLLOUT = 64 * 8 * 64
#: BenchMARL: 256 sub-envs x 24 steps per iteration (train_benchmarl.py's default batch).
BATCH_FRAMES = 6144
UAVS = 8  # the random family's team size: one BenchMARL frame is 8 agent-steps

SB3_COMMON = ["--scenario", "random", "--eval-every", "0", "--eval-scenario", "paper_passage", "--no-progress",
              "--quiet"]
IMITATION_NET = ["--net-arch", "256,256,256", "--activation", "relu", "--log-std-init", "-2.0"]


@dataclass(frozen=True)
class Row:
    """One table row: its trainer's flags and budget (``budget``: agent-steps, or frames for BenchMARL)."""

    name: str
    trainer: str  # sb3 | imitation | benchmarl
    budget: int
    flags: tuple[str, ...]
    smoke_budget: int
    smoke_flags: tuple[str, ...] = ()


def _rollouts(agent_steps: int) -> int:
    """``agent_steps`` rounded up to whole PPO rollouts (what SB3 trains)."""
    return -(-agent_steps // ROLLOUT) * ROLLOUT


def _batches(frames: int) -> int:
    return -(-frames // BATCH_FRAMES) * BATCH_FRAMES


PPO_SCRATCH_STEPS = _rollouts(10_000_000)
FINETUNE_STEPS = _rollouts(3_000_000)
FINETUNE_WARMUP = 4 * ROLLOUT
#: Imitation: behaviour cloning on IMITATION_SAMPLES teacher-flown agent-steps, then DAGGER_ROUNDS rounds
#: of DAGGER_SAMPLES, IMITATION_EPOCHS fit epochs each (the shipped recipe flies 1.2 M + 2 x 0.8 M; this
#: one 600 k, a fifth of it, to leave the 3 h budget room for three seeds of every row).
IMITATION_SAMPLES, DAGGER_ROUNDS, DAGGER_SAMPLES, IMITATION_EPOCHS = 300_000, 3, 100_000, 8
#: BenchMARL rows: the ppo_scratch budget in agent-steps (one frame = UAVS agent-steps), and the settings
#: that make PPO learn here as SB3's does (probes of 2026-12-18, README §Reference results): a Gaussian
#: policy clipped by the env instead of BenchMARL's TanhNormal (which saturated and collapsed), SB3's
#: initial std, cost penalty and GAE lambda, and SB3's gradient steps per sample (4096-agent-step
#: minibatches, 5 passes).  MAPPO's critic: one per agent, on every agent's observation (BenchMARL's default
#: is one network on the global state, in SI units, whose single value every agent gets; the rewards here
#: are per agent).
MARL_FRAMES = _batches(PPO_SCRATCH_STEPS // UAVS)
MARL_FLAGS = ("--no-tanh-normal", "--init-std", "0.37", "--cost-penalty", "1500", "--gae-lambda", "0.95",
              "--minibatch-size", "512", "--minibatch-iters", "5")

ROWS = {r.name: r for r in (
    Row("ppo_scratch", "sb3", PPO_SCRATCH_STEPS,
        ("--cost-penalty", "1500", "--log-std-init", "-1.0"), 2 * ROLLOUT),
    Row("imitation", "imitation", IMITATION_SAMPLES + DAGGER_ROUNDS * DAGGER_SAMPLES,
        ("--imitate", "mpc", "--team-sizes", "6,8,12,14,20", "--timesteps", "0",
         "--dagger-rounds", str(DAGGER_ROUNDS), "--imitation-samples", str(IMITATION_SAMPLES),
         "--dagger-samples", str(DAGGER_SAMPLES), "--imitation-epochs", str(IMITATION_EPOCHS),
         *IMITATION_NET, "--n-envs", "4", "--checkpoint-every", "0"), 4000,
        ("--imitate", "mpc", "--team-sizes", "6,8", "--timesteps", "0", "--dagger-rounds", "1",
         "--imitation-samples", "2000", "--dagger-samples", "2000", "--imitation-epochs", "1", *IMITATION_NET,
         "--n-envs", "4", "--checkpoint-every", "0")),
    Row("ppo_finetune", "sb3", FINETUNE_STEPS,
        ("--cost-penalty", "1500", *IMITATION_NET, "--actor-warmup", str(FINETUNE_WARMUP)), 2 * ROLLOUT,
        ("--cost-penalty", "1500", *IMITATION_NET, "--actor-warmup", str(ROLLOUT))),
    Row("mappo", "benchmarl", MARL_FRAMES,
        ("--algorithm", "mappo", *MARL_FLAGS, "--critic-observations", "--critic-per-agent"), 2 * BATCH_FRAMES),
    Row("ippo", "benchmarl", MARL_FRAMES, ("--algorithm", "ippo", *MARL_FLAGS), 2 * BATCH_FRAMES),
)}
ORDER = ("imitation", "ppo_finetune", "ppo_scratch", "mappo", "ippo")


def _rel(path: Path) -> str:
    return os.path.relpath(path, ROOT)


def command(row: Row, seed: int, out: Path, python: str, clients_python: str, smoke: bool) -> list[str]:
    """The argv of one run."""
    budget = row.smoke_budget if smoke else row.budget
    flags = list(row.smoke_flags if smoke and row.smoke_flags else row.flags)
    pool = str(SMOKE_POOL if smoke else POOL)
    if row.trainer == "benchmarl":
        every = max(budget // CHECKPOINTS // BATCH_FRAMES, 1) * BATCH_FRAMES
        return [clients_python, "scripts/train_benchmarl.py", *flags, "--scenario", "random",
                "--random-pool", pool, "--frames", str(budget), "--seed", str(seed),
                "--checkpoint-every", str(every), "--eval-every", str(budget), "--eval-episodes", "4",
                "--out", _rel(out)]
    argv = [python, "scripts/train_sb3.py", *SB3_COMMON, "--random-pool", pool, "--seed", str(seed), *flags,
            "--out", _rel(out)]
    if row.trainer == "sb3":
        every = max(budget // ROLLOUT // CHECKPOINTS, 1) * ROLLOUT  # whole rollouts
        argv += ["--timesteps", str(budget), "--checkpoint-every", str(every)]
    if row.name == "ppo_finetune":
        argv += ["--init-model", _rel(out.parents[1] / "imitation" / f"seed{seed}" / "model.zip")]
    return argv


def _sb3_checkpoints(out: Path) -> tuple[int, list[dict[str, Any]]]:
    """(trained agent-steps, checkpoints) of a train_sb3.py PPO run."""
    steps = int(json.loads((out / "training_summary.json").read_text())["timesteps"])
    ck = []
    for p in (out / "checkpoints").glob("ppo_*_steps.zip"):
        ck.append({"agent_steps": int(p.stem.split("_")[1]), "policy": f"sb3:{_rel(p)}"})
    return steps, sorted(ck, key=lambda c: c["agent_steps"])


def _imitation_checkpoints(out: Path) -> tuple[int, list[dict[str, Any]]]:
    """(agent-steps flown in all rounds, the model after each round at its cumulative agent-steps)."""
    rounds = json.loads((out / "imitation.json").read_text())["rounds"]
    ck, total = [], 0
    for r, stats in enumerate(rounds):
        total += int(stats["agent_steps"])
        ck.append({"agent_steps": total, "policy": f"sb3:{_rel(out / 'checkpoints' / f'imitation_round{r}.zip')}"})
    return total, ck


def _benchmarl_checkpoints(out: Path) -> tuple[int, list[dict[str, Any]]]:
    summary = json.loads((out / "summary.json").read_text())
    ck = [{"agent_steps": f * UAVS, "policy": f"benchmarl:{_rel(out / 'checkpoints' / f'frames_{f}')}"}
          for f in summary["checkpoints"]]
    return int(summary["agent_steps"]), ck


RESULTS: dict[str, Callable[[Path], tuple[int, list[dict[str, Any]]]]] = {
    "sb3": _sb3_checkpoints, "imitation": _imitation_checkpoints, "benchmarl": _benchmarl_checkpoints}


def final_summary(row: Row, out: Path) -> dict[str, Any]:
    """What the trainer printed at the end: its own final evaluation (return, cost) and rates."""
    if row.trainer == "benchmarl":
        s = json.loads((out / "summary.json").read_text())
        return {k: s[k] for k in ("frames", "agent_steps", "wall_s", "frames_per_s", "final_eval_return",
                                  "final_eval_cost")}
    s = json.loads((out / "training_summary.json").read_text())
    keep = ("timesteps", "wall_s", "agent_steps_per_s", "env_share", "final_eval", "imitation_s",
            "imitation_agent_steps")
    return {k: s[k] for k in keep if k in s}


def run(row: Row, seed: int, root: Path, python: str, clients_python: str, smoke: bool) -> dict[str, Any]:
    """Train one row/seed and write its run.json (raises CalledProcessError if the trainer fails)."""
    out = root / row.name / f"seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    argv = command(row, seed, out, python, clients_python, smoke)
    env_prefix = "OMP_NUM_THREADS=1"
    cmd = f"{env_prefix} {shlex.join(argv)}"
    print(f"[{time.strftime('%H:%M:%S')}] {row.name} seed {seed}: {cmd}", flush=True)
    t0 = time.perf_counter()
    with open(out / "train.log", "w") as log:
        subprocess.run(argv, cwd=ROOT, check=True, stdout=log, stderr=subprocess.STDOUT,
                       env={**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)})
    wall = time.perf_counter() - t0
    steps, checkpoints = RESULTS[row.trainer](out)
    if row.trainer == "benchmarl":
        policy = f"benchmarl:{_rel(out)}"
    else:
        policy = f"sb3:{_rel(out / 'model.zip')}"
    record = {"row": row.name, "seed": seed, "command": cmd, "wall_s": round(wall, 1), "agent_steps": steps,
              "budget": row.smoke_budget if smoke else row.budget,
              "budget_unit": "frames" if row.trainer == "benchmarl" else "agent-steps",
              "policy": policy, "checkpoints": checkpoints, "training_summary": final_summary(row, out)}
    (out / "run.json").write_text(json.dumps(record, indent=1))
    print(f"[{time.strftime('%H:%M:%S')}] {row.name} seed {seed}: {wall:.0f} s, {steps} agent-steps, "
          f"{len(checkpoints)} checkpoints; {json.dumps(record['training_summary'])}", flush=True)
    return record


def _seeds(text: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be comma-separated integers, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--row", default="all", help=f"comma-separated rows of {', '.join(ORDER)}, or all")
    p.add_argument("--seed", type=_seeds, default=[0, 1, 2], help="comma-separated seeds (default 0,1,2)")
    p.add_argument("--out", default=None, help="root folder (default runs/ref, with --smoke runs/ref_smoke)")
    p.add_argument("--python", default=sys.executable, help="interpreter of the SB3 rows")
    p.add_argument("--clients-python", default=str(ROOT / ".venv-clients" / "bin" / "python"),
                   help="interpreter of the BenchMARL rows (torchrl + benchmarl)")
    p.add_argument("--smoke", action="store_true", help="tiny budgets, to check that every row runs")
    p.add_argument("--keep-going", action="store_true", help="go on with the next run when one fails")
    p.add_argument("--list", action="store_true", help="print the commands only")
    args = p.parse_args(argv)
    names = list(ORDER) if args.row == "all" else [r for r in args.row.split(",") if r]
    unknown = [r for r in names if r not in ROWS]
    if unknown:
        p.error(f"unknown row(s) {', '.join(unknown)}; rows: {', '.join(ORDER)}")
    root = Path(args.out or ("runs/ref_smoke" if args.smoke else "runs/ref"))
    root = root if root.is_absolute() else ROOT / root
    failed = []
    for seed in args.seed:  # per seed: imitation before ppo_finetune (ORDER)
        for name in sorted(names, key=ORDER.index):
            row = ROWS[name]
            if args.list:
                print(shlex.join(command(row, seed, root / name / f"seed{seed}", args.python, args.clients_python,
                                         args.smoke)))
                continue
            try:
                run(row, seed, root, args.python, args.clients_python, args.smoke)
            except (subprocess.CalledProcessError, FileNotFoundError, KeyError, ValueError) as e:
                print(f"[{time.strftime('%H:%M:%S')}] {name} seed {seed} FAILED: {e} "
                      f"(log: {root / name / f'seed{seed}' / 'train.log'})", flush=True)
                failed.append(f"{name}/seed{seed}")
                if not args.keep_going:
                    return 1
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
