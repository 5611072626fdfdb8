"""rank_first_padded (the step kernel's neighbour order) against a stable argsort, the numpy reference."""

from __future__ import annotations

import numpy as np

from formation_env import primitives as prim


def test_rank_first_padded_equals_stable_argsort() -> None:
    """The first min(n, k) indices of a stable argsort of dist[:n], in order, ties and inf included; a NaN
    falls back on nearest_first (a stable argsort has no answer to compare with there)."""
    rng = np.random.default_rng(23)
    seen_nan = 0
    for _ in range(800):
        n, k = int(rng.integers(0, 17)), int(rng.integers(0, 17))
        w = (n + 3) // 4 * 4 + 4 * int(rng.integers(0, 2))  # whole vectors, sometimes one more
        dist = np.full(max(w, 1), np.inf)
        dist[:n] = rng.integers(0, 5, n).astype(float)  # many ties
        if n and rng.random() < 0.2:
            dist[rng.integers(n)] = np.inf
        nan = bool(n) and rng.random() < 0.1
        if nan:
            dist[rng.integers(n)] = np.nan
            seen_nan += 1
        got = np.full(max(k, 1), -1, np.int64)
        kept = prim.rank_first_padded(dist, n, w, k, got)
        if nan:
            want = np.full(max(k, 1), -1, np.int64)
            assert kept == prim.nearest_first(dist, n, k, want)
        else:
            ref = np.argsort(dist[:n], kind="stable")[:k]
            assert kept == len(ref)
            want = np.full(max(k, 1), -1, np.int64)
            want[:len(ref)] = ref
        assert np.array_equal(got, want)
    assert seen_nan > 0
