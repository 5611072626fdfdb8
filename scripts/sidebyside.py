"""Side-by-side timing, shared by the benchmarks (scripts/benchmark.py, scripts/bench_clients.py).

The machine is shared and its load changes from second to second, so a ratio is measured by
alternating the contenders over rounds: each round times one after the other, the per-round
ratios share that round's load, and their median (with its range) is the figure printed.

    from sidebyside import rate, side_by_side

    r = side_by_side(lambda: rate(ours_run, 1.0), lambda: rate(ref_run, 1.0), rounds=3)
    print(f"ours {r.ours:.0f}/s, reference {r.ref:.0f}/s, ratio {r.line()}")

- :func:`rate`: units per second of a callable that returns how many units it did, repeated for
  at least ``min_s`` seconds;
- :func:`side_by_side`: two rate callables (each returns a rate: higher is better) alternated over
  ``rounds``, as a :class:`SideBySide` (median rates, median and range of the per-round ratios);
- :func:`compare`: the same statistics from rates already measured in alternation (several
  contenders against one baseline: call each in turn per round, then ``compare(xs, baseline)``);
- :func:`vector_stepper`: a :func:`rate` callable stepping a ``FormationVectorEnv`` with four
  fixed batches of random actions (env-steps per call), for the vector-env rows.

A script in scripts/ imports it by name (the script's folder is on ``sys.path``).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


def rate(run: Callable[[], float], min_s: float, clock: Callable[[], float] = time.perf_counter) -> float:
    """Units per second of ``run()`` (it returns the units it did) repeated for at least ``min_s`` seconds
    of ``clock`` (wall time by default; ``time.process_time`` or ``time.thread_time`` for CPU time)."""
    n, t0 = 0.0, clock()
    while True:
        n += run()
        dt = clock() - t0
        if dt >= min_s:
            return n / dt


class CheckoutWorker:
    """A worker process running ``script --worker ARGS`` with ``PYTHONPATH`` set to a checkout: its first
    JSON line (kept as ``info``) says it is ready; then it answers each ``name seconds`` line with one JSON
    line holding ``rate`` (the ``worker`` functions of scripts/step_speed.py and scripts/comm_benchmark.py)."""

    def __init__(self, script: str | Path, checkout: Path, args: Sequence[str]) -> None:
        env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
        self.proc = subprocess.Popen([sys.executable, str(script), "--worker", *args], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker exited with {self.proc.wait()}")
        return json.loads(line)

    def rate(self, name: str, seconds: float) -> float:
        self.proc.stdin.write(f"{name} {seconds}\n")
        self.proc.stdin.flush()
        return self._read()["rate"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


@dataclass(frozen=True)
class SideBySide:
    """Two contenders' rates over rounds: ``ours`` and ``ref`` the median rates, ``ratio`` the median of
    the per-round ratios ours / ref, ``lo`` and ``hi`` their range."""

    ours: float
    ref: float
    ratio: float
    lo: float
    hi: float

    def line(self) -> str:
        """``"1.23x (median of rounds; range 1.10-1.30x; ratio of median rates 1.21x)"``."""
        return (f"{self.ratio:.2f}x (median of rounds; range {self.lo:.2f}-{self.hi:.2f}x; "
                f"ratio of median rates {self.ours / self.ref:.2f}x)")


def compare(ours: Sequence[float], ref: Sequence[float]) -> SideBySide:
    """The statistics of two contenders' rates measured in alternation (round ``i`` is ``ours[i], ref[i]``)."""
    ratios = [x / y for x, y in zip(ours, ref, strict=True)]
    return SideBySide(statistics.median(ours), statistics.median(ref), statistics.median(ratios),
                      min(ratios), max(ratios))


def side_by_side(ours: Callable[[], float], ref: Callable[[], float], rounds: int) -> SideBySide:
    """Alternate two rate measurements (``ours()`` then ``ref()``) over ``rounds`` rounds."""
    a, b = [], []
    for _ in range(rounds):
        a.append(ours())
        b.append(ref())
    return compare(a, b)


def vector_stepper(B: int, scenario: str = "paper_passage", seed: int = 0, **kw: Any) -> Callable[[], int]:
    """``FormationVectorEnv(B, scenario=scenario, **kw)`` reset with ``seed``; each call steps it with
    four batches of uniform random actions (drawn once, from ``seed``) and returns ``4 B`` env-steps."""
    from formation_env.vector import FormationVectorEnv

    env = FormationVectorEnv(B, scenario=scenario, **kw)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    box = env.single_action_space
    acts = [rng.uniform(box.low, box.high, (B, *box.shape)).astype(np.float32) for _ in range(4)]

    def run() -> int:
        for a in acts:
            env.step(a)
        return B * len(acts)
    return run


class RandomVector:
    """FormationVectorEnv on ``random``: steps before any sub-env ended, then in steady state."""

    def __init__(self, B: int, seed: int = 0) -> None:
        from formation_env.vector import FormationVectorEnv

        self.B, self.env = B, FormationVectorEnv(B, scenario="random")
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        self.acts = [rng.uniform(-1, 1, (B, self.env.num_uavs, 2)).astype(np.float32) for _ in range(8)]
        self.i, self.ends = 0, 0

    def run(self, steps: int = 4) -> int:
        for _ in range(steps):
            _, _, te, tr, _ = self.env.step(self.acts[self.i % 8])
            self.i += 1
            self.ends += int((te | tr).sum())
        return self.B * steps

    def before_any_end(self, steps: int) -> float:
        t0 = time.perf_counter()
        self.run(steps)
        rate = self.B * steps / (time.perf_counter() - t0)
        assert self.ends == 0, "a sub-env ended inside the before-any-end window"
        return rate

    def to_steady_state(self) -> None:
        """Step until every sub-env has ended at least once."""
        ended = np.zeros(self.B, bool)
        while not ended.all():
            _, _, te, tr, _ = self.env.step(self.acts[self.i % 8])
            self.i += 1
            ended |= te | tr
