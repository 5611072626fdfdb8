"""The training figures: the training curve (``monitor.csv``, ``evaluations.json``) and the
imitation curve (``imitation.json``).  matplotlib is optional and imported when a figure is drawn."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .monitor import read_monitor


def _pyplot() -> Any:
    """matplotlib's pyplot on the headless Agg backend (matplotlib is optional: imported here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write (creating the folder) and close a training figure."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
    return path


def _moving_mean(y: np.ndarray, window: int) -> tuple[np.ndarray, int]:
    w = min(window, len(y))
    return np.convolve(y, np.ones(w) / w, mode="valid"), w


def plot_training_curve(run_dir: str | Path, path: str | Path, window: int = 400) -> Path:
    """Episode return (per agent, the env's reward) and, when logged, the summed cost vs agent-steps."""
    plt = _pyplot()
    run_dir, path = Path(run_dir), Path(path)
    mon = read_monitor(run_dir / "monitor.csv")
    if not len(mon["r"]):
        raise ValueError("no finished episodes in monitor.csv")
    has_cost = "cost" in mon
    fig, axes = plt.subplots(2 if has_cost else 1, 1, figsize=(8, 7 if has_cost else 4.5), sharex=True,
                             squeeze=False)
    ax, ts = axes[0, 0], mon["timesteps"]
    ret = mon.get("raw_return", mon["r"])
    ax.plot(ts, ret, ".", ms=2, alpha=0.25, color="tab:blue", label="episode return (one agent)")
    mean, w = _moving_mean(ret, window)
    ax.plot(ts[w - 1:], mean, color="tab:blue", lw=2, label=f"moving mean ({w} agent-episodes)")
    ev = run_dir / "evaluations.json"
    hist = json.loads(ev.read_text()) if ev.is_file() else []
    if hist:
        ax.plot([h["timesteps"] for h in hist], [h["return_mean"] for h in hist], "o-", color="tab:red",
                label="evaluation return_mean (deterministic, fixed seed)")
    ax.set_ylabel("episode return  (sum of -J_d terms)")
    ax.set_yscale("symlog", linthresh=1e3)
    lo, hi = ret.min(), ret.max()
    decades = [10.0**k for k in range(3, 10)]
    ticks = [0.0] + [-d for d in decades if -d >= 10 * min(lo, 0)] + [d for d in decades if d <= 10 * max(hi, 0)]
    ax.set_yticks(sorted(ticks))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("PPO (shared policy) training curve")
    if has_cost:
        cx = axes[1, 0]
        cost, w = _moving_mean(mon["cost"], window)
        cx.plot(ts[w - 1:], cost, color="tab:orange", lw=2, label=f"episode cost, moving mean ({w})")
        cx.set_ylabel("episode cost (one agent)")
        cx.grid(alpha=0.3)
        cx.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("agent-steps")
    return _save_figure(fig, path)


def plot_imitation_curve(report: str | Path, path: str | Path) -> Path:
    """Per imitation round: the evaluation's return and cost, and the holdout MSE over the fit epochs."""
    plt = _pyplot()
    rounds = json.loads(Path(report).read_text())["rounds"]
    steps = np.cumsum([r["agent_steps"] for r in rounds])
    fig, (ax, cx, mx) = plt.subplots(3, 1, figsize=(8, 8))
    ev = [r.get("eval", {}) for r in rounds]
    ax.plot(steps, [e.get("return_mean", np.nan) for e in ev], "o-", color="tab:blue")
    ax.set_ylabel("evaluation return_mean")
    ax.set_title("imitation: evaluation after each round (deterministic, fixed seed)")
    cx.plot(steps, [e.get("cost", np.nan) for e in ev], "o-", color="tab:orange")
    cx.set_ylabel("evaluation cost")
    cx.set_xlabel("agent-steps of teacher-labelled data")
    epochs = [row["holdout_mse"] for r in rounds for row in r["fit"]]
    mx.plot(np.arange(1, len(epochs) + 1), epochs, ".-", color="tab:green")
    mx.set_xlabel("fit epoch (all rounds)")
    mx.set_ylabel("holdout MSE")
    for a in (ax, cx, mx):
        a.grid(alpha=0.3)
    return _save_figure(fig, path)
