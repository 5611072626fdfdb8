#!/usr/bin/env python
"""Speed and optimality benchmarks; every ratio is measured side by side in one run.

    OMP_NUM_THREADS=1 python scripts/benchmark.py [--quick] [--only area,structure,env,vector,train,uav,episode]

``make bench`` installs the references (MPE2, VMAS) first.  Torch runs on one
thread (``torch.set_num_threads(1)``).  Speed rows alternate the contenders over
several rounds (the machine is shared) and print the median rates and the
median and range of the per-round ratios.

Sections (each prints its figures and, where there is a reference, the ratio):
- area: exact ellipse/polygon area, batched, vs shapely 2 vectorized on 64-gons;
- structure: structure-MPC ms per solve on paper_passage and its optimality
  gap against a high-effort solve of the same problems;
- env: ParallelEnv steps/s (random actions, warm structure cache) vs PettingZoo
  MPE2 ``simple_spread_v4`` with N=8;
- vector: FormationVectorEnv env-steps/s vs VMAS ``simple_spread`` N=8 on the CPU
  at B = 1024, 4096, 8192;
- train: PPO agent-steps/s end to end (vector env + SB3 adapter, the training
  defaults) vs the same PPO on a zero-cost dummy VecEnv of the same shape;
- uav: UAV-MPC ms per step (all agents batched) and its optimality gap at N = 8, 16 and 24;
- episode: a full paper_passage episode with the MPC baseline, end to end.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from formation_env.config import FormationConfig
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import StructureMPC, StructureMPCSettings, plan_structure

HIGH_EFFORT_STRUCTURE = StructureMPCSettings(n_samples=1500, n_iters=12, n_elite=40, n_polish=8)
N_UAVS = 8


def _rate(run: Callable[[], int], min_s: float) -> float:
    """Units per second of ``run()`` (returns units done) repeated for at least ``min_s`` seconds."""
    n, t0 = 0, time.perf_counter()
    while True:
        n += run()
        dt = time.perf_counter() - t0
        if dt >= min_s:
            return n / dt


def _side_by_side(ours: Callable[[], float], ref: Callable[[], float], rounds: int) -> dict[str, float]:
    """Alternate two rate measurements over ``rounds``: median rates, median/min/max per-round ratio."""
    a, b = [], []
    for _ in range(rounds):
        a.append(ours())
        b.append(ref())
    ratios = [x / y for x, y in zip(a, b, strict=True)]
    return {"ours": statistics.median(a), "ref": statistics.median(b), "ratio": statistics.median(ratios),
            "ratio_min": min(ratios), "ratio_max": max(ratios)}


def _ratio_line(r: dict[str, float]) -> str:
    return (f"{r['ratio']:.2f}x (median of rounds; range {r['ratio_min']:.2f}-{r['ratio_max']:.2f}x; "
            f"ratio of median rates {r['ours'] / r['ref']:.2f}x)")


def bench_area(quick: bool) -> None:
    from bench_geometry import bench_area as run

    r = run(n_pairs=5000 if quick else 20000, repeats=3 if quick else 5)
    print("## exact ellipse/polygon area vs shapely (64-gon), same pairs")
    for k, v in r.items():
        print(f"  {k}: {v:.6g}" if isinstance(v, float) else f"  {k}: {v}")


def _gap_stats(fast: list[float], ref: list[float], non_target: list[float]) -> dict[str, float]:
    f, r, nt = np.array(fast), np.array(ref), np.array(non_target)
    gap = (f - r) / np.abs(r)
    gap_nt = (f - r) / np.maximum(np.abs(nt), 1e-9)
    return {"median_gap": float(np.median(gap)), "p95_gap": float(np.percentile(gap, 95)),
            "max_gap": float(gap.max()), "median_gap_excl_target": float(np.median(gap_nt))}


def bench_structure(quick: bool) -> None:
    cfg = FormationConfig()
    scen = make_scenario("paper_passage")
    plan = plan_structure(scen, cfg, use_cache=False)
    fast = StructureMPC(cfg, scen.packed_obstacles, scen.target)
    ref = StructureMPC(cfg, scen.packed_obstacles, scen.target, HIGH_EFFORT_STRUCTURE)
    stride = 20 if quick else 5
    fc, rc, nt, ms = [], [], [], []
    for t in range(0, plan.T, stride):
        warm = plan.inputs[t - 1] if t else np.zeros(5)
        for m in (fast, ref):
            m.U_prev = np.tile(warm, (cfg.HC_ell, 1))
        t0 = time.perf_counter()
        a = fast.solve(plan.states[t])
        ms.append(1e3 * (time.perf_counter() - t0))
        b = ref.solve(plan.states[t])
        fc.append(a.cost)
        rc.append(b.cost)
        nt.append(b.cost - b.terms["J_target"])
    g = _gap_stats(fc, rc, nt)
    print("## structure MPC on paper_passage (default preset)")
    print(f"  closed-loop median solve: {np.median(plan.solve_ms):.2f} ms over {plan.T} steps")
    print(f"  sampled solves: median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms")
    print(f"  optimality gap vs high-effort ({len(fc)} states): median {100 * g['median_gap']:.3f} %, "
          f"p95 {100 * g['p95_gap']:.2f} %, max {100 * g['max_gap']:.2f} %; "
          f"median gap relative to the non-target terms {100 * g['median_gap_excl_target']:.2f} %")


def _parallel_stepper(env: Any, seed: int = 0) -> Callable[[], int]:
    """A closure that steps ``env`` 256 times with pre-drawn random actions (resetting when done)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    acts = [{a: rng.uniform(s.low, s.high).astype(np.float32) for a, s in spaces.items()} for _ in range(256)]

    def run() -> int:
        for a in acts:
            if not env.agents:
                env.reset()
            env.step(a)
        return len(acts)
    return run


def bench_env(quick: bool) -> None:
    from mpe2 import simple_spread_v4

    from formation_env import parallel_env

    ours = _parallel_stepper(parallel_env("paper_passage"))  # the reset plans (and caches) the structure
    mpe = _parallel_stepper(simple_spread_v4.parallel_env(N=N_UAVS, max_cycles=10**9, continuous_actions=True))
    min_s = 0.5 if quick else 1.5
    r = _side_by_side(lambda: _rate(ours, min_s), lambda: _rate(mpe, min_s), 3)
    print(f"## ParallelEnv steps/s, random actions, N={N_UAVS}")
    print(f"  formation_env paper_passage: {r['ours']:.0f} steps/s ({N_UAVS * r['ours']:.0f} agent-steps/s)")
    print(f"  MPE2 simple_spread_v4 N={N_UAVS}: {r['ref']:.0f} steps/s")
    print(f"  ratio formation_env / MPE2: {_ratio_line(r)}")


def _vector_stepper(B: int, seed: int = 0) -> Callable[[], int]:
    from formation_env.vector import FormationVectorEnv

    env = FormationVectorEnv(B, scenario="paper_passage")
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    box = env.single_action_space
    acts = [rng.uniform(box.low, box.high, (B, *box.shape)).astype(np.float32) for _ in range(4)]

    def run() -> int:
        for a in acts:
            env.step(a)
        return B * len(acts)
    return run


def _vmas_stepper(B: int, seed: int = 0) -> Callable[[], int]:
    import torch
    import vmas

    env = vmas.make_env("simple_spread", num_envs=B, device="cpu", continuous_actions=True, n_agents=N_UAVS,
                        seed=seed)
    env.reset()
    gen = torch.Generator().manual_seed(seed)
    acts = [[2 * torch.rand(B, 2, generator=gen) - 1 for _ in range(N_UAVS)] for _ in range(4)]

    def run() -> int:
        for a in acts:
            env.step(a)
        return B * len(acts)
    return run


def bench_vector(quick: bool) -> None:
    print(f"## vector env env-steps/s (one env-step = {N_UAVS} UAVs), random actions, CPU, 1 torch thread")
    min_s = 0.5 if quick else 1.0
    for B in (1024, 4096, 8192):
        ours, ref = _vector_stepper(B), _vmas_stepper(B)
        ours(), ref()  # warm-up (compilation, allocations)
        r = _side_by_side(lambda o=ours: _rate(o, min_s), lambda v=ref: _rate(v, min_s), 2 if quick else 3)
        print(f"  B={B}: FormationVectorEnv paper_passage {r['ours']:.0f}, VMAS simple_spread N={N_UAVS} "
              f"{r['ref']:.0f} env-steps/s; ratio {_ratio_line(r)}")


def _dummy_vec_env(num_envs: int, obs_space: Any, act_space: Any) -> Any:
    """A zero-cost SB3 VecEnv: fixed random observations, zero rewards, never done, empty infos."""
    from stable_baselines3.common.vec_env import VecEnv

    class _Dummy(VecEnv):
        def __init__(self) -> None:
            self.render_mode = None
            super().__init__(num_envs, obs_space, act_space)
            rng = np.random.default_rng(0)
            self.obs = rng.uniform(-1, 1, (num_envs, *obs_space.shape)).astype(np.float32)
            self.rew = np.zeros(num_envs, np.float32)
            self.done = np.zeros(num_envs, bool)

        def reset(self) -> np.ndarray:
            return self.obs

        def step_async(self, actions: np.ndarray) -> None:
            pass

        def step_wait(self) -> tuple:
            return self.obs, self.rew, self.done, [{} for _ in range(num_envs)]

        def close(self) -> None:
            pass

        def get_attr(self, attr_name: str, indices: Any = None) -> list:
            return [getattr(self, attr_name, None)] * num_envs

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            pass

        def env_method(self, *args: Any, **kwargs: Any) -> list:
            return [None] * num_envs

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list:
            return [False] * num_envs

    return _Dummy()


def _wrap_like_training(vec: Any, gamma: float) -> Any:
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    return VecNormalize(VecMonitor(vec), norm_obs=False, norm_reward=True, gamma=gamma)


def bench_train(quick: bool) -> None:
    from baselines.training import EnvTimeCallback, TrainSettings, build_env, make_model

    s = TrainSettings(scenario="paper_passage", verbose=0)
    stack = build_env(s, None)
    vec = stack.vec
    dummy = _wrap_like_training(_dummy_vec_env(vec.num_envs, vec.observation_space, vec.action_space), s.ppo.gamma)
    rollout = s.ppo.n_steps * vec.num_envs
    models = {"ours": make_model(s, vec), "dummy": make_model(s, dummy)}
    for m in models.values():
        m.learn(rollout, reset_num_timesteps=True)  # warm-up: compilation, first update
    timers = {"ours": stack.env_time, "dummy": None}
    splits: dict[str, list[EnvTimeCallback]] = {k: [] for k in models}

    def learn(name: str) -> float:
        cb = EnvTimeCallback(timers[name])
        m = models[name]
        n0, t0 = m.num_timesteps, time.perf_counter()
        m.learn((2 if quick else 3) * rollout, callback=cb, reset_num_timesteps=False)
        splits[name].append(cb)
        return (m.num_timesteps - n0) / (time.perf_counter() - t0)

    r = _side_by_side(lambda: learn("ours"), lambda: learn("dummy"), 2 if quick else 5)
    ours = splits["ours"]
    share = statistics.median(c.env_s / c.wall_s for c in ours)
    p = s.ppo
    print(f"## PPO training agent-steps/s (paper_passage, {s.n_envs} sub-envs x {stack.num_uavs} UAVs = "
          f"{vec.num_envs} SB3 envs; n_steps {p.n_steps}, batch {p.batch_size}, {p.n_epochs} epochs, "
          f"net {list(p.net_arch)}, 1 torch thread)")
    print(f"  end to end (FormationVectorEnv + SB3VecEnv): {r['ours']:.0f} agent-steps/s, "
          f"env share {100 * share:.0f} %")
    print(f"  SB3 PPO on a zero-cost dummy VecEnv, same shape and settings: {r['ref']:.0f} agent-steps/s")
    print(f"  ratio end to end / dummy: {_ratio_line(r)}")
    for name, cbs in splits.items():
        c = statistics.median(x.collect_s / x.wall_s for x in cbs)
        print(f"  {name}: collection {100 * c:.0f} %, PPO update {100 * (1 - c):.0f} % of wall")
    vec.close()


def bench_uav(quick: bool) -> None:
    """dmpc ms per step and median optimality gap against a high-effort solve of the same
    problems (same warm start), N = 8, 16, 24 on paper_passage's layout, closed loop."""
    from baselines.uav_mpc import UAVMPC, MPCPolicy
    from formation_env import parallel_env
    from formation_env.observation import decode_observation
    from formation_env.optim import SamplingSettings

    def run(n: int, seed: int, stride: int) -> tuple[list[float], list[float]]:
        env = parallel_env("paper_passage", num_uavs=n)
        obs, _ = env.reset(seed=seed)
        pol = MPCPolicy(env.cfg, env.num_uavs)
        pol.reset(seed)
        fast = pol.settings
        # High effort: 400 x 6 cross-entropy, 8 compass steps; every agent near others refined twice.
        ref = UAVMPC(env.cfg, dataclasses.replace(
            fast, optim=dataclasses.replace(fast.optim, n_samples=400, n_iters=6, n_elite=20, n_polish=8,
                                            keep_best_in_samples=True),
            refine=SamplingSettings(n_samples=64, n_iters=3, n_elite=8, std0=0.35, std_decay=0.6, n_polish=4,
                                    polish_step=0.1, primitives=False),
            refine_col=0.0, refine_again_col=0.0))
        ms, gaps, t = [], [], 0
        while env.agents:
            probe = t % stride == 0
            if probe:
                x = np.stack([obs[a] for a in env.possible_agents])
                problem = pol.problem(decode_observation(x, env.cfg, env.num_uavs))
                warm = None if pol.mpc.U_prev is None else pol.mpc.U_prev.copy()
            t0 = time.perf_counter()
            act = pol.act(obs)
            ms.append(1e3 * (time.perf_counter() - t0))
            if probe:
                ref.U_prev = warm
                f = pol.mpc.cost(problem, pol.mpc.U_prev[:, None])[:, 0]
                r = pol.mpc.cost(problem, ref.solve(problem)[:, None])[:, 0]
                gaps += list((f - r) / np.maximum(np.abs(r), 1.0))
            obs, *_ = env.step(act)
            t += 1
        return ms, gaps

    seeds, stride = ((0,), 25) if quick else ((0, 1), 10)
    print(f"## UAV MPC (MPCPolicy, dmpc), all agents batched, paper_passage's layout closed loop, seeds {seeds}")
    for n in (8, 16, 24):
        ms, gaps = [], []
        for seed in seeds:
            m, g = run(n, seed, stride)
            ms, gaps = ms + m, gaps + g
        g = 100 * np.array(gaps)
        print(f"  N={n}: median {np.median(ms):.2f} ms per step (decode included), p95 {np.percentile(ms, 95):.2f} ms; "
              f"optimality gap vs high-effort ({len(g)} agent problems, every {stride}th step): "
              f"median {np.median(g):.2f} %, p95 {np.percentile(g, 95):.1f} %  (gap / max(|J_ref|, 1))")


def bench_episode(quick: bool) -> None:
    from baselines.uav_mpc import MPCPolicy
    from formation_env import parallel_env
    from formation_env.structure_mpc import clear_plan_cache

    print("## full paper_passage episode with the MPC baseline (simulated time = steps * dt)")
    for label, clear in (("uncached structure plan", True), ("cached structure plan", False)):
        if clear:
            clear_plan_cache()
        t0 = time.perf_counter()
        env = parallel_env("paper_passage")
        obs, _ = env.reset(seed=0)
        pol = MPCPolicy(env.cfg, env.num_uavs)
        steps = 0
        while env.agents:
            obs, *_ = env.step(pol.act(obs))
            steps += 1
        wall = time.perf_counter() - t0
        print(f"  {label}: {wall:.2f} s wall for {steps * env.cfg.dt:.0f} s simulated "
              f"({steps * env.cfg.dt / wall:.0f}x real time)")


SECTIONS = {"area": bench_area, "structure": bench_structure, "env": bench_env, "vector": bench_vector,
            "train": bench_train, "uav": bench_uav, "episode": bench_episode}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    args = p.parse_args(argv)
    names = [s for s in args.only.split(",") if s]
    unknown = [s for s in names if s not in SECTIONS]
    if unknown:
        p.error(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    import torch

    torch.set_num_threads(1)
    for name in names:
        t0 = time.perf_counter()
        SECTIONS[name](args.quick)
        print(f"  ({name}: {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
