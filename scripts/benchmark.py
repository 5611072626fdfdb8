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
- episode: a full paper_passage episode with the MPC baseline, end to end;
- resets: what episode ends cost on ``random`` (docs/model.md §Layout pool): a reset on random vs
  paper_passage; the ParallelEnv's rate over whole episodes (resets included) vs its steps alone;
  the vector env at B = 256 in steady state with autoresets vs before any end, and at B = 4096 in
  steady state vs VMAS; the first reset of a 16-layout pool with a cold and a warm plan cache (fresh
  processes); plans per second on 2 workers vs 1; RSS over 100,000 resets of a 1,000-layout pool;
- train_random: PPO agent-steps/s and env share on random vs paper_passage, alternated.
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
from sidebyside import RandomVector, rate, side_by_side, vector_stepper

from formation_env.config import FormationConfig
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import StructureMPC, StructureMPCSettings, plan_structure

HIGH_EFFORT_STRUCTURE = StructureMPCSettings(n_samples=1500, n_iters=12, n_elite=40, n_polish=8)
N_UAVS = 8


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
    r = side_by_side(lambda: rate(ours, min_s), lambda: rate(mpe, min_s), 3)
    print(f"## ParallelEnv steps/s, random actions, N={N_UAVS}")
    print(f"  formation_env paper_passage: {r.ours:.0f} steps/s ({N_UAVS * r.ours:.0f} agent-steps/s)")
    print(f"  MPE2 simple_spread_v4 N={N_UAVS}: {r.ref:.0f} steps/s")
    print(f"  ratio formation_env / MPE2: {r.line()}")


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
        ours, ref = vector_stepper(B), _vmas_stepper(B)
        ours(), ref()  # warm-up (compilation, allocations)
        r = side_by_side(lambda o=ours: rate(o, min_s), lambda v=ref: rate(v, min_s), 2 if quick else 3)
        print(f"  B={B}: FormationVectorEnv paper_passage {r.ours:.0f}, VMAS simple_spread N={N_UAVS} "
              f"{r.ref:.0f} env-steps/s; ratio {r.line()}")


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

    r = side_by_side(lambda: learn("ours"), lambda: learn("dummy"), 2 if quick else 5)
    ours = splits["ours"]
    share = statistics.median(c.env_s / c.wall_s for c in ours)
    p = s.ppo
    print(f"## PPO training agent-steps/s (paper_passage, {s.n_envs} sub-envs x {stack.num_uavs} UAVs = "
          f"{vec.num_envs} SB3 envs; n_steps {p.n_steps}, batch {p.batch_size}, {p.n_epochs} epochs, "
          f"net {list(p.net_arch)}, 1 torch thread)")
    print(f"  end to end (FormationVectorEnv + SB3VecEnv): {r.ours:.0f} agent-steps/s, "
          f"env share {100 * share:.0f} %")
    print(f"  SB3 PPO on a zero-cost dummy VecEnv, same shape and settings: {r.ref:.0f} agent-steps/s")
    print(f"  ratio end to end / dummy: {r.line()}")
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


# --------------------------------------------------------------------------
# Episode ends (issue 23)
# --------------------------------------------------------------------------

def _episode_rates(env: Any, episodes: int, seed: int = 0) -> tuple[float, float, float, int]:
    """(steps/s over whole episodes with their resets, steps/s of the steps alone, ms per reset, steps)."""
    rng = np.random.default_rng(seed)
    acts = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.possible_agents} for _ in range(64)]
    t_reset = t_step = 0.0
    steps = 0
    for _ in range(episodes):
        t0 = time.perf_counter()
        env.reset()
        t1 = time.perf_counter()
        t_reset += t1 - t0
        while env.agents:
            env.step(acts[steps % 64])
            steps += 1
        t_step += time.perf_counter() - t1
    return steps / (t_reset + t_step), steps / t_step, 1e3 * t_reset / episodes, steps


def _reset_ms(env: Any, n: int) -> float:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        env.reset()
        out.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(out)


_FIRST_RESET = """
import sys, time
t0 = time.perf_counter()
import formation_env
t1 = time.perf_counter()
env = formation_env.parallel_env("random")
env.reset(seed=0)
print(t1 - t0, time.perf_counter() - t1)
"""


def _first_reset_s(cache_home: str) -> tuple[float, float]:
    """(import s, constructor + first reset s) of parallel_env("random") in a fresh process."""
    import os
    import subprocess

    env = {**os.environ, "XDG_CACHE_HOME": cache_home, "OMP_NUM_THREADS": "1"}
    env.pop("FORMATION_ENV_PLAN_CACHE", None)
    out = subprocess.run([sys.executable, "-c", _FIRST_RESET], capture_output=True, text=True, env=env, check=True)
    a, b = out.stdout.split()
    return float(a), float(b)


def _open_field(seed: int, cfg: Any) -> Any:
    """A cheap family for the memory row: no obstacles, the target 300 to 600 m away in any direction
    (flown for 40 steps only: the env's ``max_cycles=40`` is the caller's choice, so the flight check
    asks for the bounds, not the reach, and each plan costs a few ms)."""
    from formation_env import Scenario

    rng = np.random.default_rng(seed)
    r, h = rng.uniform(300.0, 600.0), rng.uniform(-np.pi, np.pi)
    return Scenario(name=f"open[{seed}]", start=(0.0, 0.0), target=(r * np.cos(h), r * np.sin(h)),
                    uav_start="scattered", scatter=200.0)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def bench_resets(quick: bool) -> None:
    import os
    import tempfile

    from formation_env import parallel_env
    from formation_env.families import FunctionFamily, register_family
    from formation_env.plan import plan_many
    from formation_env.plans import plan_key
    from formation_env.vector import FormationVectorEnv

    print("## episode ends on random (16-layout pool, plans in the user's cache after the first run)")
    rnd, pas, gat = parallel_env("random"), parallel_env("paper_passage"), parallel_env("paper_gathering")
    for e in (rnd, pas, gat):
        e.reset(seed=0)
    n = 30 if quick else 100
    r_ms, p_ms, g_ms = _reset_ms(rnd, n), _reset_ms(pas, n), _reset_ms(gat, n)
    print(f"  reset (plan cached): random {r_ms:.3f} ms, paper_passage {p_ms:.3f} ms (ratio {r_ms / p_ms:.2f}x), "
          f"paper_gathering {g_ms:.3f} ms (ratio {r_ms / g_ms:.2f}x; random and gathering draw scattered starts)")
    rows = [_episode_rates(rnd, 4 if quick else 12, seed=k) for k in range(2 if quick else 3)]
    ratio = statistics.median(w / s for w, s, _, _ in rows)
    w, st, ms, steps = rows[-1]
    print(f"  ParallelEnv random, whole episodes incl. resets: {w:.0f} steps/s; steps alone: {st:.0f} steps/s; "
          f"ratio {ratio:.3f} (median of {len(rows)} rounds; target >= 0.95; {ms:.2f} ms per reset, "
          f"{steps} steps in the last round)")

    ratios, befores, steadies = [], [], []
    for k in range(1 if quick else 2):
        v = RandomVector(256, seed=k)
        v.run(2)  # warm
        before = v.before_any_end(100)
        v.to_steady_state()
        v.ends = 0
        steady = rate(v.run, 1.0 if quick else 2.0)
        befores.append(before)
        steadies.append(steady)
        ratios.append(steady / before)
    print(f"  FormationVectorEnv B=256 random: before any end {statistics.median(befores):.0f} env-steps/s, "
          f"steady state with autoresets {statistics.median(steadies):.0f} ({v.ends} ends in the last window); "
          f"ratio {statistics.median(ratios):.2f} (target >= 0.8)")

    big = RandomVector(4096)
    t0 = time.perf_counter()
    big.to_steady_state()
    settle = time.perf_counter() - t0
    ref = _vmas_stepper(4096)
    ref()
    big.ends = 0
    r = side_by_side(lambda: rate(big.run, 1.0), lambda: rate(ref, 1.0), 2 if quick else 3)
    print(f"  B=4096 random in steady state (after every sub-env ended once, {settle:.0f} s): {r.ours:.0f} "
          f"env-steps/s ({big.ends} autoresets), VMAS simple_spread N={N_UAVS} 1 thread {r.ref:.0f}; "
          f"ratio {r.line()} (target >= 3.5x)")

    with tempfile.TemporaryDirectory() as home:
        cold = _first_reset_s(home)
        warm = _first_reset_s(home)
    print(f"  first reset of parallel_env('random') (16 levels) in a fresh process: cold cache {cold[1]:.1f} s, "
          f"warm cache {warm[1]:.2f} s (ratio {cold[1] / warm[1]:.0f}x; import {warm[0]:.1f} s not included)")

    from formation_env.config import FormationConfig
    from formation_env.layouts import random_layout
    from formation_env.structure_mpc import StructureMPCSettings

    cfg, st, k = FormationConfig(), StructureMPCSettings(), 4 if quick else 8
    rates = {}
    for workers, first in ((1, 500), (2, 600)):  # fresh layouts, different for each
        jobs = []
        for s in range(first, first + k):
            scen = random_layout(s).with_(max_cycles=1466)
            jobs.append((scen, plan_key(scen, cfg, st)))
        with tempfile.TemporaryDirectory() as root:
            t0 = time.perf_counter()
            plan_many(iter(jobs), k, cfg, st, root, workers=workers, progress=False)
            rates[workers] = k / (time.perf_counter() - t0)
    print(f"  planning {k} fresh random layouts: {rates[2]:.2f} plans/s on 2 workers, {rates[1]:.2f} serially; "
          f"ratio {rates[2] / rates[1]:.2f}x (worker start included; {os.cpu_count()} CPUs)")

    register_family(FunctionFamily("bench_open", _open_field), replace=True)
    total = 20_000 if quick else 100_000
    with tempfile.TemporaryDirectory() as root:
        e = parallel_env("bench_open", num_levels=1000, num_uavs=8, plan_cache=root, plan_workers=2,
                         max_cycles=40)
        t0 = time.perf_counter()
        e.reset(seed=0)
        prep = time.perf_counter() - t0
        marks = {}
        for i in range(1, total + 1):
            e.reset()
            if i in (total // 10, total):
                marks[i] = _rss_mb()
        v = FormationVectorEnv(256, "bench_open", num_levels=1000, num_uavs=8, plan_cache=root, max_cycles=40)
        vm = {}
        for i in range(1, total // 256 + 1):
            v.reset(seed=i)
            if i in (total // 2560, total // 256):
                vm[i * 256] = _rss_mb()
    (a, ra), (b, rb) = sorted(marks.items())
    (c, rc), (d, rd) = sorted(vm.items())
    print(f"  memory, a pool of 1,000 layouts (planned in {prep:.0f} s): RSS {ra:.0f} MiB after {a} ParallelEnv "
          f"resets, {rb:.0f} MiB after {b}; vector env B=256: {rc:.0f} MiB after {c} sub-env resets, "
          f"{rd:.0f} MiB after {d} (plan table {len(v._sim.table)} layouts)")


def bench_train_random(quick: bool) -> None:
    from baselines.training import EnvTimeCallback, TrainSettings, build_env, make_model

    stacks, models = {}, {}
    for name in ("random", "paper_passage"):
        s = TrainSettings(scenario=name, verbose=0)
        stacks[name] = (s, build_env(s, None))  # random: its first reset plans (or loads) the 16 levels
        models[name] = make_model(s, stacks[name][1].vec)
    rollout = {k: s.ppo.n_steps * st.vec.num_envs for k, (s, st) in stacks.items()}
    for k, m in models.items():
        m.learn(rollout[k], reset_num_timesteps=True)  # warm-up
    splits: dict[str, list] = {k: [] for k in models}

    def learn(name: str) -> float:
        cb = EnvTimeCallback(stacks[name][1].env_time)
        m = models[name]
        n0, t0 = m.num_timesteps, time.perf_counter()
        m.learn((2 if quick else 4) * rollout[name], callback=cb, reset_num_timesteps=False)
        splits[name].append(cb)
        return (m.num_timesteps - n0) / (time.perf_counter() - t0)

    r = side_by_side(lambda: learn("random"), lambda: learn("paper_passage"), 2 if quick else 4)
    share = {k: statistics.median(c.env_s / c.wall_s for c in v) for k, v in splits.items()}
    print("## PPO (the training defaults) on random vs paper_passage, alternated, 1 torch thread")
    print(f"  random: {r.ours:.0f} agent-steps/s, env share {100 * share['random']:.1f} % (target <= 5 %); "
          f"paper_passage: {r.ref:.0f} agent-steps/s, env share {100 * share['paper_passage']:.1f} %")
    print(f"  ratio random / paper_passage: {r.line()} (target >= 0.9)")
    for _, st in stacks.values():
        st.vec.close()


SECTIONS = {"area": bench_area, "structure": bench_structure, "env": bench_env, "vector": bench_vector,
            "train": bench_train, "uav": bench_uav, "episode": bench_episode,
            "resets": bench_resets, "train_random": bench_train_random}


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
