#!/usr/bin/env python
"""The RL clients' speed, side by side in one run, one torch thread (README §Scaling out).

    .venv-clients/bin/python -m pip install --no-deps "vmas>=1.4" "gym==0.26.2"   # the VMAS reference
    OMP_NUM_THREADS=1 .venv-clients/bin/python scripts/bench_clients.py [--quick] [--only SECTION,...]

Sections:
- torchrl: :class:`~formation_env.torchrl_env.FormationTorchRLEnv` rollout frames/s at B = 1024 on
  ``random`` (random actions; episode ends and partial resets included, the plan cache warm) vs
  TorchRL's ``VmasEnv("simple_spread", n_agents=8)`` at the same B; the cold start (building the
  env and its first reset, which plans the family's layouts) is printed apart;
- pettingzoo: ``PettingZooWrapper(parallel_env("random"), return_state=True).rollout`` frames/s,
  the route BenchMARL took before the batched env (the baseline of the next section);
- benchmarl: ``scripts/train_benchmarl.py`` (MAPPO, its CPU-sized defaults, ``random``): collection
  frames/s and end-to-end frames/s (start-up, training and evaluation included) as ratios to the
  pettingzoo rollout measured in this run;
- rllib: PPO env-steps/s for 0, 1 and 2 env runners, steps over iteration time (sampling and a
  one-epoch update, so a lower bound on sampling): the vector route (``--route vector``) vs the
  PettingZoo route with today's settings (one env per runner).

Rows alternate the contenders over rounds (the machine is shared); ratios are medians of the
per-round ratios.  A frame is one sub-env step (all UAVs), an env-step likewise.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sidebyside import side_by_side

ROOT = Path(__file__).resolve().parents[1]
N_UAVS = 8
SCENARIO = "random"
ENV_KW = {"reward_scale": 1e-4}


def _continuing(env: Any, steps: int) -> Callable[[], float]:
    """A closure timing ``steps`` random-action steps that carry on from the previous call (no reset)."""
    from torchrl.envs.utils import step_mdp

    state = {"td": env.reset()}

    def run() -> float:
        t0 = time.perf_counter()
        out = env.rollout(steps, auto_reset=False, tensordict=state["td"], break_when_any_done=False)
        dt = time.perf_counter() - t0
        state["td"] = step_mdp(out[..., -1], exclude_action=True)
        return out.numel() / dt

    return run


def bench_torchrl(quick: bool) -> None:
    import torch
    from torchrl.envs.libs.vmas import VmasEnv

    from formation_env.torchrl_env import FormationTorchRLEnv

    B, steps = 1024, 32 if quick else 64
    t0 = time.perf_counter()
    ours_env = FormationTorchRLEnv(B, SCENARIO, **ENV_KW)
    ours_env.set_seed(0)
    ours = _continuing(ours_env, steps)
    cold = time.perf_counter() - t0
    vmas = _continuing(VmasEnv("simple_spread", num_envs=B, n_agents=N_UAVS, continuous_actions=True,
                               device="cpu", seed=0), steps)
    ours(), vmas()  # warm-up
    r = side_by_side(ours, vmas, 3 if quick else 5)
    print(f"## TorchRL rollout frames/s, B={B}, random actions, {torch.get_num_threads()} torch thread(s)")
    print(f"  cold start, FormationTorchRLEnv({B}, {SCENARIO!r}) built and reset: {cold:.1f} s")
    print(f"  FormationTorchRLEnv {SCENARIO}: {r.ours:.0f} frames/s ({N_UAVS * r.ours:.0f} agent-steps/s)")
    print(f"  VmasEnv simple_spread N={N_UAVS}: {r.ref:.0f} frames/s")
    print(f"  ratio: {r.line()}  (target >= 2x)")


def _pettingzoo_rate(steps: int) -> Callable[[], float]:
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    import formation_env

    env = PettingZooWrapper(env=formation_env.parallel_env(SCENARIO, **ENV_KW), return_state=True)
    env.set_seed(0)
    return _continuing(env, steps)


def bench_pettingzoo(quick: bool) -> float:
    pz = _pettingzoo_rate(100 if quick else 300)
    pz()
    rates = [pz() for _ in range(2 if quick else 3)]
    rate = statistics.median(rates)
    print(f"## PettingZooWrapper rollout on {SCENARIO}, random actions: {rate:.1f} frames/s "
          f"(rounds {', '.join(f'{x:.1f}' for x in rates)})")
    return rate


def bench_benchmarl(quick: bool, pz_rate: float | None) -> None:
    frames = 2 * 6144 if quick else 20 * 6144
    if pz_rate is None:
        pz_rate = bench_pettingzoo(quick)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(ROOT / "scripts" / "train_benchmarl.py"), "--algorithm", "mappo",
               "--scenario", SCENARIO, "--frames", str(frames), "--out", tmp]
        t0 = time.perf_counter()
        run = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        if run.returncode:
            sys.exit(f"train_benchmarl failed:\n{run.stderr[-3000:]}")
        wall = time.perf_counter() - t0
        s = json.loads((Path(tmp) / "summary.json").read_text())
    pz_after = bench_pettingzoo(quick)
    base = statistics.mean([pz_rate, pz_after])
    print(f"## BenchMARL MAPPO through scripts/train_benchmarl.py ({SCENARIO}, defaults {s['settings']})")
    print(f"  {s['frames']} frames, {wall:.1f} s wall (process), startup {s['startup_s']:.1f} s, "
          f"collection {s['collection_s']:.1f} s, training {s['training_s']:.1f} s, "
          f"evaluation {s['evaluation_s']:.1f} s")
    print(f"  collection: {s['collection_frames_per_s']:.0f} frames/s "
          f"(after the first batch {s['collection_frames_per_s_after_first_batch']:.0f}); "
          f"{s['collection_frames_per_s'] / base:.1f}x the PettingZooWrapper rollout ({base:.1f}) (target >= 30x)")
    print(f"  end to end: {s['frames_per_s']:.0f} frames/s; {s['frames_per_s'] / base:.1f}x (target >= 5x)")
    print(f"  final evaluation: return {s['final_eval_return']:.4g}, cost {s['final_eval_cost']:.3g} per UAV")


def _rllib_rate(route: str, runners: int, iterations: int) -> float:
    """Median env-steps per second of iteration (sampling plus a one-epoch PPO update) over
    iterations 2.. of a short train_rllib.py run (today's settings on the pettingzoo route:
    train batch 4000, one env per runner)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--scenario", "paper_passage",
               "--route", route, "--num-env-runners", str(runners), "--iterations", str(iterations),
               "--num-epochs", "1", "--checkpoint-every", "0", "--out", tmp]
        run = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        if run.returncode:
            sys.exit(f"train_rllib failed:\n{run.stderr[-3000:]}")
        rows = [json.loads(x) for x in (Path(tmp) / "progress.jsonl").read_text().splitlines()]
    rates = [r["env_steps_per_iteration_s"] for r in rows[1:] if r["env_steps_per_iteration_s"]]
    if not rates:
        sys.exit(f"train_rllib reported no env steps after its first iteration: {rows}")
    return statistics.median(rates)


def bench_rllib(quick: bool) -> None:
    print("## RLlib PPO env-steps per iteration second (paper_passage; vector route: 64 sub-envs per runner)")
    its = 2 if quick else 3
    for runners in (0, 1, 2):
        r = side_by_side(lambda n=runners: _rllib_rate("vector", n, its),
                          lambda n=runners: _rllib_rate("pettingzoo", n, its), 1 if quick else 2)
        print(f"  {runners} env runner(s): vector {r.ours:.0f}, pettingzoo (today's settings) {r.ref:.0f}; "
              f"ratio {r.line()}  (target >= 10x)")


SECTIONS = ("torchrl", "pettingzoo", "benchmarl", "rllib")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer rounds and frames")
    p.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated subset of {','.join(SECTIONS)}")
    args = p.parse_args(argv)
    only = [s for s in args.only.split(",") if s]
    bad = sorted(set(only) - set(SECTIONS))
    if bad:
        p.error(f"unknown sections {bad}; choose from {SECTIONS}")
    import torch

    torch.set_num_threads(1)
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")
    pz_rate = None
    if "torchrl" in only:
        bench_torchrl(args.quick)
    if "pettingzoo" in only:
        pz_rate = bench_pettingzoo(args.quick)
    if "benchmarl" in only:
        bench_benchmarl(args.quick, pz_rate)
    if "rllib" in only:
        bench_rllib(args.quick)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
