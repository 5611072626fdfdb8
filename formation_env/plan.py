"""Planning many layouts at once (docs/model.md §Plan cache): in worker processes, with progress.

    python -m formation_env.plan --family random --seeds 0:1000 --workers 2

fills the plan cache (:mod:`formation_env.plans`) with the plans that
``parallel_env(FAMILY, random_pool=range(0, 1000))`` will look up, so that every later process (SB3
workers, RLlib env runners, a new session) finds them.  An env does the same for the missing plans
of its pool at its first reset (:meth:`formation_env.episodes.EpisodeFactory.prepare`).

Workers are forked where that is safe (Linux, torch not imported: forking its thread pools can
hang), else spawned (each then imports the package once, a second or two).
Progress is a tqdm bar when tqdm is installed (the ``rl`` extra), else a line on stderr, shown only
once planning has taken :data:`PROGRESS_AFTER_S` seconds.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from .config import FormationConfig
from .optim import SamplingSettings
from .plans import StructurePlan, _disk_store
from .scenario import Scenario

#: Progress appears once planning has run this long [s].
PROGRESS_AFTER_S = 2.0


class Progress:
    """A progress display that appears only after :data:`PROGRESS_AFTER_S` (tqdm, else a stderr line)."""

    def __init__(self, total: int, what: str, enabled: bool = True) -> None:
        self.total, self.what, self.enabled = total, what, enabled
        self.done, self.t0, self._bar, self._last = 0, time.perf_counter(), None, 0.0

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if self._bar is None and now - self.t0 < PROGRESS_AFTER_S:
            return
        if self._bar is None:
            try:
                from tqdm.auto import tqdm

                self._bar = tqdm(total=self.total, initial=self.done, desc=self.what, unit="plan")
                return
            except ImportError:
                self._bar = False
        if self._bar is not False:
            self._bar.update(n)
        elif now - self._last >= 1.0 or self.done == self.total:
            self._last = now
            rate = self.done / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / max(rate, 1e-9)
            print(f"\r{self.what}: {self.done}/{self.total} ({rate:.2f}/s, {eta:.0f} s left)", end="",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar:
            self._bar.close()
        elif self._bar is False:
            print(file=sys.stderr)


def _plan_one(scen: Scenario, cfg: FormationConfig, settings: SamplingSettings, key: str,
              root: Path | None, send: bool = True) -> tuple[str, StructurePlan | None]:
    """Worker: plan one layout (no cache lookups: the caller found it missing) and store it; the plan
    goes back with its key when ``send`` (else None: about 1 MB of pickle less per plan)."""
    from .structure_mpc import plan_structure

    plan = plan_structure(scen, cfg, settings, use_cache=False)
    _disk_store(key, plan, root)
    return key, plan if send else None


def _context() -> multiprocessing.context.BaseContext:
    fork = sys.platform.startswith("linux") and "torch" not in sys.modules
    return multiprocessing.get_context("fork" if fork else "spawn")


def default_workers() -> int:
    """One worker per CPU this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


Job = tuple[Scenario, str] | Callable[[], Any]


def _run_job(job: Job, cfg: FormationConfig, settings: SamplingSettings, root: Path | None) -> Any:
    """One job here: a ``(scenario, key)`` is planned (:func:`_plan_one`), a callable is called."""
    if callable(job):
        return job()
    return _plan_one(job[0], cfg, settings, job[1], root)


def _submit(ex: ProcessPoolExecutor, job: Job, cfg: FormationConfig, settings: SamplingSettings,
            root: Path | None, send: bool = True) -> Future:
    if callable(job):
        return ex.submit(job)
    return ex.submit(_plan_one, job[0], cfg, settings, job[1], root, send)


def plan_many(jobs: Iterable[Job | None], total: int, cfg: FormationConfig,
              settings: SamplingSettings, root: Path | None, workers: int | None = None,
              on_plan: Callable[[str, StructurePlan], None] | None = None, progress: bool = True,
              what: str = "planning layouts", min_parallel: int = 2,
              on_result: Callable[[Any], None] | None = None) -> int:
    """Plan every ``(scenario, key)`` of ``jobs`` (``total`` items; None marks one already cached),
    ``workers`` at a time in worker processes (None: one per CPU; 0 or 1: in this process), storing
    each under ``root`` and handing it to ``on_plan``.  A job may also be a picklable callable (a pool's
    level: drawn, checked against the contract and planned where it runs, :mod:`formation_env.episodes`):
    its result goes to ``on_result``.  ``jobs`` is consumed lazily, so drawing overlaps planning; workers
    start only once ``min_parallel`` jobs are waiting (starting one costs about a second), else this
    process runs them.  An exception of a job (a level the contract refuses) is raised here.  Returns
    the number of jobs run."""
    workers = default_workers() if workers is None else int(workers)
    serial = workers <= 1 or multiprocessing.current_process().daemon  # daemons may not start processes
    bar = Progress(total, what, progress)
    done = 0

    def finish(job: Job, result: Any) -> None:
        nonlocal done
        if callable(job):
            if on_result is not None:
                on_result(result)
        elif on_plan is not None:
            on_plan(*result)
        done += 1
        bar.update()

    ex: ProcessPoolExecutor | None = None
    running: dict[Future, Job] = {}
    pending: list[Job] = []

    def collect(limit: int) -> bool:
        """Finish jobs until at most ``limit`` run; True if the workers broke (their jobs go back to
        ``pending``): e.g. a spawned worker re-ran an unguarded ``__main__`` script."""
        while len(running) > limit:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for f in finished:
                job = running.pop(f)
                try:
                    finish(job, f.result())
                except BrokenProcessPool as e:
                    warnings.warn(f"planning workers failed ({e}); planning in this process instead",
                                  RuntimeWarning, stacklevel=4)
                    pending.extend([job, *running.values()])
                    running.clear()
                    return True
        return False

    try:
        for job in jobs:
            if job is None:
                bar.update()
                continue
            if serial:
                finish(job, _run_job(job, cfg, settings, root))
                continue
            pending.append(job)
            if ex is None and len(pending) < max(min_parallel, 2):
                continue
            if ex is None:
                ex = ProcessPoolExecutor(max_workers=workers, mp_context=_context())
            submitted = 0
            try:
                for j in pending:
                    running[_submit(ex, j, cfg, settings, root, on_plan is not None)] = j
                    submitted += 1
            except BrokenProcessPool:
                serial = True
            del pending[:submitted]
            serial = collect(2 * workers - 1) or serial  # keep every worker busy, draw no further ahead
        collect(0)
        for job in pending:  # too few for workers, or the workers broke
            finish(job, _run_job(job, cfg, settings, root))
        return done
    finally:
        if ex is not None:
            ex.shutdown(cancel_futures=True)
        bar.close()


def _seeds(text: str) -> range | list[int]:
    """``A:B`` (range, B exclusive) or a comma-separated list."""
    try:
        if ":" in text:
            a, b = text.split(":")
            return range(int(a), int(b))
        return [int(s) for s in text.split(",") if s]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds must be A:B or a list a,b,c of seeds, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    from . import plans
    from .formation_v0 import FormationEnv

    p = argparse.ArgumentParser(prog="python -m formation_env.plan", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--family", default="random", help="a registered scenario family (default random)")
    p.add_argument("--seeds", type=_seeds, default=range(16), help="levels, A:B (B exclusive) or a,b,c; default 0:16")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per CPU; 1: serial)")
    p.add_argument("--cache-dir", default=None, help="the plan cache directory (default: the user's cache dir)")
    p.add_argument("--weights", default="default", help="weight preset of the envs that will use the plans")
    p.add_argument("--max-cycles", type=int, default=None, help="the envs' max_cycles, if they set one")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config value of the envs (repeatable), e.g. --set l1=80 (parsed as a number if it is one)")
    args = p.parse_args(argv)
    config: dict[str, Any] = {}
    for item in args.set:
        k, _, v = item.partition("=")
        try:
            config[k] = int(v) if v.lstrip("-").isdigit() else float(v)
        except ValueError:
            config[k] = v
    env = FormationEnv(args.family, random_pool=args.seeds, weights=args.weights, max_cycles=args.max_cycles,
                       plan_cache=args.cache_dir if args.cache_dir else True, plan_workers=args.workers, **config)
    root = env.episodes.root
    t0 = time.perf_counter()
    n = env.episodes.prepare(force=True)
    wall = time.perf_counter() - t0
    files, size = plans.disk_usage(root)
    print(f"{args.family}: {len(args.seeds)} levels, {n} planned in {wall:.1f} s "
          f"({n / wall if n else 0:.2f} plans/s); cache {root}: {files} files, {size / 2**20:.0f} MiB "
          f"(cap {plans.disk_cap() / 2**20:.0f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
