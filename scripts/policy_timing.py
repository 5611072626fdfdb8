"""UAV MPC policy CPU time per step at several team sizes, interleaved in one run (README).

    python scripts/policy_timing.py [--steps 200] [--reps 3] [--sizes 8,16,24] [--policies mpc,mpc_eq19]

Closed loop on ``paper_passage``; CPU time (``time.process_time``) of ``policy.act``,
mean over the steps, best over the repetitions; ratios against the smallest team.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines.policies import make_policy
from formation_env import FormationEnv


def cpu_ms_per_step(policy: str, n: int, steps: int) -> float:
    env = FormationEnv("paper_passage", num_uavs=n, max_cycles=steps)
    obs, _ = env.reset(seed=0)
    pol = make_policy(policy, env)
    pol.act(obs)  # compile and warm up before timing
    pol.reset(0)
    times = []
    while env.agents:
        t0 = time.process_time()
        actions = pol.act(obs)
        times.append(time.process_time() - t0)
        obs, *_ = env.step(actions)
    return 1e3 * float(np.mean(times))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--sizes", default="8,16,24")
    p.add_argument("--policies", default="mpc,mpc_eq19")
    a = p.parse_args()
    sizes, policies = [int(s) for s in a.sizes.split(",")], a.policies.split(",")
    best: dict[tuple[str, int], float] = {}
    for _ in range(a.reps):
        for n in sizes:
            for policy in policies:
                ms = cpu_ms_per_step(policy, n, a.steps)
                best[policy, n] = min(best.get((policy, n), np.inf), ms)
    for policy in policies:
        row = " / ".join(f"{best[policy, n]:.2f}" for n in sizes)
        ratio = best[policy, sizes[-1]] / best[policy, sizes[0]]
        print(f"{policy}: {row} ms per step at N = {' / '.join(map(str, sizes))}; "
              f"N = {sizes[-1]} / N = {sizes[0]}: {ratio:.2f}x")


if __name__ == "__main__":
    main()
