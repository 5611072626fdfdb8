"""Figures in the style of the paper's Figures 6 to 8 (matplotlib, headless).

- ``trajectories.png`` (Fig. 7): obstacles, target, the ellipse at regular
  snapshots and the UAV paths over the whole episode.
- ``gathering.png`` (Fig. 6): the first steps, until every UAV is inside.
- ``deformation_inputs.png`` (Fig. 8): the structure inputs ``u_a``, ``u_b``.
- ``area_separation.png``: area / initial area and the minimum separation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .config import FormationConfig
from .dynamics import SA, SB, THETA, XC, YC
from .geometry import ellipse_boundary


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_world(ax: Any, rec: Any, t_end: int, snapshots: list[int], whole: bool = True) -> None:
    """Obstacles, ellipse snapshots and UAV paths; ``whole=False`` frames only the paths
    and ellipses up to ``t_end`` (obstacles and target outside are not drawn)."""
    from matplotlib.patches import Polygon as MplPolygon

    if whole:
        for o in rec.obstacles:
            ax.add_patch(MplPolygon(o, closed=True, fc="0.6", ec="0.25", zorder=1))
        ax.plot(*rec.target, marker="x", color="green", ms=10, mew=2, zorder=3)
    cmap = _plt().get_cmap("viridis")
    for j, t in enumerate(snapshots):
        s = rec.structure[t]
        ring = ellipse_boundary(s[[XC, YC]], s[SA], s[SB], s[THETA], 128)
        ax.plot(*np.vstack([ring, ring[:1]]).T, color=cmap(j / max(len(snapshots) - 1, 1)), lw=1.2, zorder=2)
        ax.plot(*rec.uavs[t, :, :2].T, ".", color=cmap(j / max(len(snapshots) - 1, 1)), ms=4, zorder=4)
    for i in range(rec.uavs.shape[1]):
        ax.plot(*rec.uavs[: t_end + 1, i, :2].T, lw=0.6, color="tab:red", alpha=0.6, zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_episode(rec: Any, cfg: FormationConfig, out: str | Path, title: str = "") -> list[Path]:
    """Write the four figures for one recorded episode; returns their paths."""
    plt = _plt()
    out = Path(out)
    T = len(rec.actions)
    paths = []

    fig, ax = plt.subplots(figsize=(10, 5))
    _draw_world(ax, rec, T, list(np.linspace(0, T, 8).astype(int)))
    ax.set_title(f"Trajectories and ellipse snapshots (Fig. 7 style) {title}")
    paths.append(_save(fig, out / "trajectories.png"))

    all_in = rec.inside.all(1)
    t_g = int(np.argmax(all_in)) + 1 if all_in.any() else min(T, 200)
    t_g = max(min(t_g + 20, T), 1)
    fig, ax = plt.subplots(figsize=(7, 6))
    _draw_world(ax, rec, t_g, list(np.linspace(0, t_g, 4).astype(int)), whole=False)
    ax.set_title(f"Gathering, steps 0 to {t_g} (Fig. 6 style)")
    paths.append(_save(fig, out / "gathering.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    t = np.arange(len(rec.structure_inputs)) * cfg.dt
    ax.plot(t, rec.structure_inputs[:, 3], label="u_a")
    ax.plot(t, rec.structure_inputs[:, 4], label="u_b")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[m/s]")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title("Structure deformation inputs (Fig. 8 style)")
    paths.append(_save(fig, out / "deformation_inputs.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ts = np.arange(len(rec.structure)) * cfg.dt
    a1.plot(ts, np.pi * rec.structure[:, SA] * rec.structure[:, SB] / cfg.area0)
    a1.set_ylabel("area / initial")
    a1.grid(alpha=0.3)
    a2.plot(ts[1:], rec.min_separation, label="min separation")
    a2.axhline(cfg.d1, color="red", ls="--", label="d1")
    a2.set_ylabel("[m]")
    a2.set_xlabel("time [s]")
    a2.legend()
    a2.grid(alpha=0.3)
    paths.append(_save(fig, out / "area_separation.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path
