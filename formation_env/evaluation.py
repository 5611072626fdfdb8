"""Evaluation: roll any policy through the env and measure it on one yardstick.

:func:`run_episode` returns the per-episode metrics (keys documented in
:data:`EPISODE_METRICS`) and the recorded trajectory; :func:`evaluate` runs
several episodes, writes ``metrics.json`` and, optionally, plots and a video.
Both take policy objects (or, for :func:`evaluate`, a factory ``env -> Policy``);
policies by name come from ``baselines.policies`` (``scripts/evaluate.py``, a
thin CLI over :func:`evaluate`, resolves them there).
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba.core import event as numba_event
from numpy.typing import NDArray

from .config import FormationConfig
from .costs import UAV_TERMS, structure_obstacle_areas
from .dynamics import SA, SB
from .formation_v0 import FormationEnv
from .plan import Progress
from .plan import _context as worker_context
from .policy import Policy, PolicyFactory, resolve_policy
from .scenarios import scenario_to_dict

FloatArray = NDArray[np.float64]

#: Meaning of every per-episode metric (units in brackets).
EPISODE_METRICS = {
    "seed": "reset seed",
    "reached_target": "the structure reached the target (episode terminated, not truncated)",
    "steps": "steps taken",
    "min_separation": "[m] smallest distance between any two UAVs over the episode",
    "separation_violations": "pair-steps closer than d1",
    "uav_obstacle_hits": "UAV-steps inside an obstacle",
    "structure_overlap_max": "largest total structure/obstacle intersection area, fraction of the ellipse area",
    "gather_steps": "first step at which every UAV is inside the ellipse (null if never)",
    "inside_fraction": "UAV-steps inside / all UAV-steps, counted from gather_steps on (0 if never gathered)",
    "area_deviation_max": "max |pi a b - pi a0 b0| / (pi a0 b0)",
    "cost_terms": "each J_d term summed over steps and agents",
    "cost": "Safety-Gymnasium cost summed over steps and agents (per agent and step: 1 if its nearest "
            "other UAV is closer than d1, +1 if it is inside an obstacle)",
    "return_mean": "mean over agents of the episode return",
    "policy_ms_per_step": "[ms] wall-clock time of the policy for all agents, per step (compilation excluded)",
    "env_ms_per_step": "[ms] (reset + all env.step) time / steps, compilation excluded; reset plans the structure "
                       "(uncached on first use)",
    "compile_ms": "[ms] one-time numba compilation and cache loading inside the episode (env and policy; "
                  "in the summary: the total over episodes)",
}


class _CompileClock(numba_event.Listener):
    """Wall time numba holds its compiler lock (compiling or loading a cached kernel).

    Steady-state calls of compiled kernels never take the lock, so subtracting this clock
    from a timed section leaves what a warm process pays (docs/model.md §Evaluation).
    """

    def __init__(self) -> None:
        self.total = 0.0
        self._depth = 0
        self._t0 = 0.0

    def on_start(self, event: numba_event.Event) -> None:
        if self._depth == 0:
            self._t0 = time.perf_counter()
        self._depth += 1

    def on_end(self, event: numba_event.Event) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.total += time.perf_counter() - self._t0


@dataclass
class EpisodeRecord:
    """What an episode did, for plots: world states per step (t = 0..T)."""

    structure: FloatArray  # (T+1, 7)
    uavs: FloatArray  # (T+1, N, 4)
    actions: FloatArray  # (T, N, 2)
    structure_inputs: FloatArray  # (T, 5) the structure MPC's applied inputs
    min_separation: FloatArray  # (T,)
    inside: NDArray[np.bool_]  # (T, N)
    obstacles: list[FloatArray] = field(default_factory=list)
    target: tuple[float, float] = (0.0, 0.0)
    frames: list[NDArray[np.uint8]] = field(default_factory=list)


def run_episode(env: FormationEnv, policy: Policy, seed: int | None = None,
                video_every: int = 0) -> tuple[dict[str, Any], EpisodeRecord]:
    """Run one episode; ``video_every > 0`` keeps every k-th rgb_array frame.

    The timings exclude numba's one-time compilation, reported on its own as ``compile_ms``.
    """
    clock = _CompileClock()
    with numba_event.install_listener("numba:compiler_lock", clock):
        return _run_episode(env, policy, seed, video_every, clock)


def _run_episode(env: FormationEnv, policy: Policy, seed: int | None, video_every: int,
                 clock: _CompileClock) -> tuple[dict[str, Any], EpisodeRecord]:
    t0, c0 = time.perf_counter(), clock.total
    obs, _ = env.reset(seed=seed)
    env_s, pol_s = time.perf_counter() - t0 - (clock.total - c0), 0.0
    policy.reset(seed)
    cfg, N = env.cfg, env.num_uavs
    s, x = env.world_state()
    structures, uavs, actions, seps, inside = [s], [x], [], [], []
    terms = dict.fromkeys(UAV_TERMS, 0.0)
    returns = np.zeros(N)
    hits = viol = 0
    cost = 0.0
    frames = [env.render()] if video_every else []
    reached = False
    while env.agents:
        t1, c1 = time.perf_counter(), clock.total
        act = policy.act(obs)
        t2, c2 = time.perf_counter(), clock.total
        obs, rew, term, _, info = env.step(act)
        env_s += time.perf_counter() - t2 - (clock.total - c2)
        pol_s += t2 - t1 - (c2 - c1)
        s, x = env.world_state()
        structures.append(s)
        uavs.append(x)
        actions.append(np.stack([np.asarray(act[a], float) for a in env.possible_agents]))
        for i, a in enumerate(env.possible_agents):
            returns[i] += rew[a]
            for k in UAV_TERMS:
                terms[k] += info[a][k]
            cost += info[a]["cost"]
        inside.append([info[a]["inside"] for a in env.possible_agents])
        hits += sum(info[a]["in_obstacle"] for a in env.possible_agents)
        d = np.hypot(*(x[:, None, :2] - x[None, :, :2]).transpose(2, 0, 1))[np.triu_indices(N, 1)]
        viol += int(np.sum(d < cfg.d1))
        seps.append(d.min() if d.size else np.inf)
        reached = reached or any(term.values())
        if video_every and len(structures) % video_every == 0:
            frames.append(env.render())
    steps = len(actions)
    rec = EpisodeRecord(
        structure=np.array(structures), uavs=np.array(uavs), actions=np.array(actions),
        structure_inputs=np.asarray(env.plan.inputs[:steps]), min_separation=np.array(seps),
        inside=np.array(inside, bool), obstacles=list(env.layout.obstacles),
        target=env.layout.target, frames=[f for f in frames if f is not None],
    )
    metrics = _episode_metrics(env, rec, terms, returns, hits, viol, reached, seed)
    metrics["cost"] = float(cost)
    metrics["policy_ms_per_step"] = 1e3 * pol_s / max(steps, 1)
    metrics["env_ms_per_step"] = 1e3 * env_s / max(steps, 1)
    metrics["compile_ms"] = 1e3 * clock.total
    return metrics, rec


def _episode_metrics(env: FormationEnv, rec: EpisodeRecord, terms: dict[str, float], returns: FloatArray,
                     hits: int, viol: int, reached: bool, seed: int | None) -> dict[str, Any]:
    cfg = env.cfg
    S = rec.structure
    area = np.pi * S[:, SA] * S[:, SB]
    overlap = 0.0
    if rec.obstacles:
        inter = structure_obstacle_areas(S[:, None, :], env.layout.packed_obstacles)[:, 0].sum(-1)
        overlap = float(np.max(inter / area))
    all_in = rec.inside.all(axis=1)
    gather = int(np.argmax(all_in)) + 1 if all_in.any() else None
    return {
        "seed": seed,
        "reached_target": bool(reached),
        "steps": len(rec.actions),
        "min_separation": float(rec.min_separation.min()) if len(rec.min_separation) else float("inf"),
        "separation_violations": viol,
        "uav_obstacle_hits": int(hits),
        "structure_overlap_max": overlap,
        "gather_steps": gather,
        "inside_fraction": float(rec.inside[gather - 1 :].mean()) if gather else 0.0,
        "area_deviation_max": float(np.max(np.abs(area - cfg.area0)) / cfg.area0),
        "cost_terms": {k: float(v) for k, v in terms.items()},
        "return_mean": float(returns.mean()),
    }


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over episodes (booleans as rates; gather_steps over gathered episodes)."""
    out: dict[str, Any] = {"episodes": len(episodes)}
    for k, v in episodes[0].items():
        if k in ("seed", "level"):
            continue
        if k == "cost_terms":
            out[k] = {t: float(np.mean([e[k][t] for e in episodes])) for t in v}
        elif k == "gather_steps":
            g = [e[k] for e in episodes if e[k] is not None]
            out[k] = float(np.mean(g)) if g else None
            out["gathered_rate"] = len(g) / len(episodes)
        elif k == "min_separation":
            out[k] = float(np.min([e[k] for e in episodes]))
        elif k == "compile_ms":
            out[k] = float(np.sum([e[k] for e in episodes]))
        else:
            out[k] = float(np.mean([float(e[k]) for e in episodes]))
    return out


def evaluate(policy: Policy | PolicyFactory, scenario: Any = "paper_passage", episodes: int = 1, seed: int = 0,
             out: str | Path | None = None, video: bool = False, plots: bool = True,
             progress: bool = False, name: str | None = None, workers: int = 1,
             levels: Sequence[int] | None = None, **env_kwargs: Any) -> dict[str, Any]:
    """Evaluate ``policy`` (a :class:`Policy`, or a factory ``env -> Policy`` called with the
    env built here, e.g. ``baselines.policies.policy_factory("mpc")``) on a scenario.

    Seeds are ``seed, seed+1, ...``.  ``levels`` (a family's level seeds, one per episode): episode
    ``e`` flies level ``levels[e]`` alone, so that every episode is a different, known layout (else a
    family's reset draws its level from the pool).  ``workers > 1`` runs the episodes in that many
    processes, each with its own env and policy (``policy`` must then pickle); every episode's
    metrics are those of ``workers=1`` but for the timings.  ``name`` labels the results (default:
    the policy's class name).  Writes ``out/metrics.json``; with ``video`` a GIF (or MP4 if
    imageio-ffmpeg is installed) of the first episode; with ``plots`` PNG figures (see
    :mod:`formation_env.plots`).  ``progress``: a bar on stderr.  Returns the metrics dict.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if levels is not None:
        levels = [int(v) for v in levels]
        if len(levels) != episodes:
            raise ValueError(f"levels gives one level per episode: {len(levels)} levels for {episodes} episodes")
    runner = _EpisodeRunner(policy, scenario, video, env_kwargs)
    env, pol = runner.open(None if levels is None else levels[0])  # checks the env keywords and the policy
    name = name or type(pol).__name__
    jobs = [(e, seed + e, None if levels is None else levels[e], bool(e == 0 and (video or plots)))
            for e in range(episodes)]
    workers = min(workers, episodes)
    if workers > 1 and levels is None:
        env.episodes.prepare()  # plan a pool's missing levels once (disk cache), not once per worker
    meta = {"scenario": env.scenario.name, "scenario_spec": _jsonable(scenario_to_dict(env.scenario)),
            "config": _jsonable(dataclasses.asdict(env.cfg))}
    if levels is not None:
        meta["scenario_spec"]["random_pool"] = levels
    bar = progress_bar(episodes, f"{name} on {env.scenario.name}", progress)
    try:
        done = _run_serial(runner, jobs, bar) if workers == 1 else _run_parallel(runner, jobs, workers, bar)
    finally:
        bar.close()
        runner.close()
    eps = [m for m, _ in done]
    if levels is not None:
        for m, lvl in zip(eps, levels, strict=True):
            m["level"] = lvl
    result = {**meta, "policy": name, "metric_definitions": EPISODE_METRICS, "episodes": eps,
              "summary": summarize(eps)}
    if levels is not None:
        result["levels"] = levels
    if out is not None:
        _write_outputs(Path(out), result, done[0][1], env.metadata["render_fps"], env.cfg, video, plots)
    return result


#: Per-episode keys that are timings (differ between runs; everything else is a function of the seed).
TIMING_METRICS = ("policy_ms_per_step", "env_ms_per_step", "compile_ms")


class _EpisodeRunner:
    """Runs episodes ``(index, seed, level, keep_record)`` with its own env and policy, built on
    first use (in a worker process: there); one env per level when levels are given."""

    def __init__(self, policy: Policy | PolicyFactory, scenario: Any, video: bool, env_kwargs: dict[str, Any]) -> None:
        self.policy, self.scenario, self.video, self.env_kwargs = policy, scenario, video, env_kwargs
        self._env: FormationEnv | None = None
        self._pol: Policy | None = None
        self._level: int | None = None

    def __getstate__(self) -> dict[str, Any]:  # a worker builds its own env and policy
        return {**self.__dict__, "_env": None, "_pol": None, "_level": None}

    def open(self, level: int | None) -> tuple[FormationEnv, Policy]:
        """The env (for ``level``, if given) and the policy built for it."""
        if self._env is not None and level == self._level:
            return self._env, self._pol  # type: ignore[return-value]
        self.close()
        kw = dict(self.env_kwargs)
        if level is not None:
            kw["random_pool"] = (level,)
        env = FormationEnv(self.scenario, render_mode="rgb_array" if self.video else None,
                           render_camera="overview" if self.video else "follow", **kw)
        try:
            self._pol = resolve_policy(self.policy, env)
        except BaseException:
            env.close()
            raise
        self._env, self._level = env, level
        return env, self._pol

    def run(self, job: tuple[int, int, int | None, bool]) -> tuple[dict[str, Any], EpisodeRecord | None]:
        index, seed, level, keep = job
        env, pol = self.open(level)
        m, rec = run_episode(env, pol, seed, video_every=2 if (self.video and index == 0) else 0)
        return m, rec if keep else None

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = self._pol = self._level = None


def _run_serial(runner: _EpisodeRunner, jobs: list, bar: Any) -> list[tuple[dict[str, Any], EpisodeRecord | None]]:
    done = []
    for job in jobs:
        done.append(runner.run(job))
        bar.update()
    return done


_WORKER: _EpisodeRunner | None = None


def _worker_init(runner: _EpisodeRunner) -> None:
    global _WORKER
    runner.env_kwargs.setdefault("plan_workers", 0)  # no process pools inside a worker
    _WORKER = runner


def _worker_run(job: tuple[int, int, int | None, bool]) -> tuple[dict[str, Any], EpisodeRecord | None]:
    assert _WORKER is not None
    return _WORKER.run(job)


def _run_parallel(runner: _EpisodeRunner, jobs: list, workers: int,
                  bar: Any) -> list[tuple[dict[str, Any], EpisodeRecord | None]]:
    """The jobs in ``workers`` processes (forked where safe, else spawned), results in job order."""
    try:
        pickle.dumps(runner)
    except Exception as e:
        raise TypeError(f"workers > 1 needs a picklable policy or factory (e.g. baselines.policies.policy_factory"
                        f"(spec)), got {type(runner.policy).__name__}: {e}") from None
    runner.close()  # the main process's env is not needed while the workers run
    done: dict[int, tuple[dict[str, Any], EpisodeRecord | None]] = {}
    with ProcessPoolExecutor(workers, mp_context=worker_context(), initializer=_worker_init,
                             initargs=(runner,)) as pool:
        futures = {pool.submit(_worker_run, job): job[0] for job in jobs}
        for f in as_completed(futures):
            done[futures[f]] = f.result()
            bar.update()
    return [done[i] for i in range(len(jobs))]


def progress_bar(total: int, desc: str, enabled: bool = True) -> Any:
    """A bar with ``update()`` / ``close()`` on stderr: tqdm when installed, else a plain line
    (:class:`formation_env.plan.Progress`); a silent one when not ``enabled``."""
    if enabled:
        try:
            from tqdm.auto import tqdm

            return tqdm(total=total, desc=desc, unit="episode")
        except ImportError:
            pass
    return Progress(total, desc, enabled)


def _write_outputs(out: Path, result: dict[str, Any], rec: EpisodeRecord | None, fps: int,
                   cfg: FormationConfig, video: bool, plots: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=2))
    if rec is None:
        return
    if video and rec.frames:
        write_video(rec.frames, out / "episode", fps=fps)
    if plots:
        from .plots import plot_episode

        plot_episode(rec, cfg, out, title=f"{result['policy']} on {result['scenario']}")


def write_video(frames: list[NDArray[np.uint8]], stem: Path, fps: int = 20) -> Path:
    """Write frames as MP4 when an ffmpeg backend is available, else as GIF."""
    import imageio.v2 as imageio

    try:
        import imageio_ffmpeg  # noqa: F401

        path = stem.with_suffix(".mp4")
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    except ImportError:
        path = stem.with_suffix(".gif")
        imageio.mimsave(path, frames, duration=1000 / fps, loop=0)
    return path


def comparison_table(results: list[dict[str, Any]]) -> str:
    """A markdown table comparing several policies' summaries."""
    cols = ["reached_target", "steps", "separation_violations", "min_separation", "uav_obstacle_hits", "cost",
            "inside_fraction", "gather_steps", "structure_overlap_max", "area_deviation_max", "return_mean",
            "policy_ms_per_step"]
    terms = list(UAV_TERMS)
    head = "| policy | " + " | ".join(cols + terms) + " |"
    rows = [head, "|" + "---|" * (len(cols) + len(terms) + 1)]
    for r in results:
        s = r["summary"]
        vals = [_fmt(s.get(c)) for c in cols] + [_fmt(s["cost_terms"][t]) for t in terms]
        rows.append(f"| {r['policy']} | " + " | ".join(vals) + " |")
    return "\n".join(rows)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
