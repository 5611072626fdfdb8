"""Reading ``monitor.csv``, the per agent-episode log that SB3's ``VecMonitor`` writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_monitor(path: str | Path) -> dict[str, np.ndarray]:
    """``monitor.csv`` (one row per agent-episode, in finishing order) as arrays ``r``, ``l``, ``t``,
    the cumulative agent-steps ``timesteps``, and ``cost`` / ``raw_return`` when the vector backend wrote them."""
    import warnings

    with open(path) as f, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # no finished episode yet: "Empty input file"
        lines = [line for line in f if not line.startswith("#")]  # the JSON header line
        table = np.atleast_1d(np.genfromtxt(lines, delimiter=",", names=True, dtype=float))
    table = table[np.argsort(table["t"], kind="stable")]
    out = {name: np.asarray(table[name], float) for name in table.dtype.names}
    out["l"] = out["l"].astype(int)
    out["timesteps"] = np.cumsum(out["l"])
    return out
