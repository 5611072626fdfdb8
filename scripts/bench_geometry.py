"""Benchmark: exact ellipse ∩ convex polygon areas, ours vs shapely 2.

``bench_area`` times, side by side in one run and on the same random pairs,

(a) ``formation_env.geometry.ellipse_polygon_intersection_areas`` (exact,
    batched: one polygon per ellipse, polygons padded to ``(n, 1, Vmax, 2)``);
(b) shapely 2's vectorized ``shapely.area(shapely.intersection(E, P))`` with
    every ellipse as a 64-gon (the geometry arrays are built outside the timed
    region, so only the intersection and the area are timed).

Every pair overlaps (each polygon is built around a point inside its ellipse),
so the bounding-box fast path that skips far pairs never flatters us.  The
accuracy of both is measured against shapely with 4096-gon ellipses on a subset.

    .venv/bin/python scripts/bench_geometry.py --n-pairs 20000 --repeats 5
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import shapely

from formation_env.geometry import ellipse_polygon_intersection_areas, pack_polygons


def _ellipse_rings(c: np.ndarray, a: np.ndarray, b: np.ndarray, theta: np.ndarray, n: int) -> np.ndarray:
    """Closed-form ellipse n-gons ``(K, n, 2)`` (vertices on the ellipse)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    u, v = np.cos(t), np.sin(t)
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x = c[:, 0:1] + ct * a[:, None] * u - st * b[:, None] * v
    y = c[:, 1:2] + st * a[:, None] * u + ct * b[:, None] * v
    return np.stack([x, y], -1)


def random_pairs(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """``n`` overlapping ellipse / convex polygon pairs at the env's scale (metres).

    Ellipses: semi-axes 20 to 250 m, any orientation.  Polygons: convex, 3 to
    8 vertices, 30 to 400 m across, centred on a point inside the ellipse, so
    every pair overlaps and most cut the boundary.
    """
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1000, 1000, (n, 2))
    a = rng.uniform(20, 250, n)
    b = rng.uniform(20, 250, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    # A point inside each ellipse: radius sqrt(U) in the unit-disc frame.
    r, phi = 0.95 * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    lx, ly = a * r * np.cos(phi), b * r * np.sin(phi)
    inside = c + np.column_stack([np.cos(theta) * lx - np.sin(theta) * ly, np.sin(theta) * lx + np.cos(theta) * ly])
    polys = []
    for i in range(n):
        k = int(rng.integers(3, 9))
        ang = (np.arange(k) + rng.uniform(0.15, 0.85, k)) * 2 * np.pi / k + rng.uniform(0, 2 * np.pi)
        q = np.column_stack([np.cos(ang), np.sin(ang)])
        size = rng.uniform(15, 200)
        ps, pt = rng.uniform(-np.pi, np.pi, 2)
        m = size * _rot(ps) @ np.diag([1.0, rng.uniform(0.3, 1.0)]) @ _rot(pt)
        # Shift so the polygon still contains ``inside`` (its own centre lies inside it).
        polys.append(q @ m.T + inside[i])
    return c, a, b, theta, polys


def _rot(t: float) -> np.ndarray:
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def _shapely_polygons(polys: list[np.ndarray]) -> np.ndarray:
    """Ragged vertex lists to a shapely Polygon array (one call, no Python loop over GEOS)."""
    closed = [np.vstack([p, p[:1]]) for p in polys]
    coords = np.concatenate(closed)
    idx = np.repeat(np.arange(len(closed)), [len(p) for p in closed])
    return shapely.polygons(shapely.linearrings(coords, indices=idx))


def _best_of(fn: Any, repeats: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench_area(n_pairs: int = 20000, repeats: int = 5, n_check: int = 1000, seed: int = 0) -> dict[str, Any]:
    """Pairs per second of our exact batched area and of shapely (64-gon ellipses),
    their ratio, and both methods' max abs error vs a 4096-gon shapely reference."""
    c, a, b, theta, polys = random_pairs(n_pairs, seed)
    packed = pack_polygons(polys)[:, None]  # (n, 1, Vmax, 2): one polygon per ellipse
    ell64 = shapely.polygons(_ellipse_rings(c, a, b, theta, 64))
    obst = _shapely_polygons(polys)

    def ours() -> np.ndarray:
        return ellipse_polygon_intersection_areas(c, a, b, theta, packed)[:, 0]

    def theirs() -> np.ndarray:
        return shapely.area(shapely.intersection(ell64, obst))

    ours(), theirs()  # warm up
    t_ours, area_ours = _best_of(ours, repeats)
    t_shp, area_shp = _best_of(theirs, repeats)

    m = min(n_check, n_pairs)
    ring = _ellipse_rings(c[:m], a[:m], b[:m], theta[:m], 4096)
    ref = shapely.area(shapely.intersection(shapely.polygons(ring), obst[:m]))
    # The 4096-gon itself is short by up to (2 pi / 4096)^2 / 6 ~ 3.9e-7 of the ellipse area; the
    # circumscribed 4096-gon (scaled by 1/cos(pi/4096) about the centre) gives the upper bound.
    grow = 1.0 / np.cos(np.pi / 4096)
    ring_out = c[:m, None] + grow * (ring - c[:m, None])
    ref_hi = shapely.area(shapely.intersection(shapely.polygons(ring_out), obst[:m]))
    violation = np.maximum(0.0, np.maximum(ref - area_ours[:m], area_ours[:m] - ref_hi))
    ell_area = np.pi * a[:m] * b[:m]
    err_ours = np.abs(area_ours[:m] - ref)
    err_shp = np.abs(area_shp[:m] - ref)
    full = np.minimum(np.pi * a * b, shapely.area(obst))
    return {
        "n_pairs": n_pairs,
        "repeats": repeats,
        "overlap_fraction": float(np.mean(area_ours > 0)),
        "partial_fraction": float(np.mean((area_ours > 1e-6 * full) & (area_ours < (1 - 1e-6) * full))),
        "ours_s": t_ours,
        "shapely64_s": t_shp,
        "ours_pairs_per_s": n_pairs / t_ours,
        "shapely64_pairs_per_s": n_pairs / t_shp,
        "ratio": t_shp / t_ours,  # > 1: ours is faster
        "n_check": m,
        "max_abs_err_ours_m2": float(err_ours.max()),
        "max_abs_err_shapely64_m2": float(err_shp.max()),
        "max_rel_err_ours": float(np.max(err_ours / ell_area)),  # relative to the ellipse area
        "max_rel_err_shapely64": float(np.max(err_shp / ell_area)),
        # How far ours falls outside [inscribed, circumscribed] 4096-gon areas (0: consistent with exact).
        "max_bracket_violation_m2": float(violation.max()),
    }


def _table(r: dict[str, Any]) -> str:
    rows = [
        ("method", "pairs/s", "best time [s]", f"max |err| vs 4096-gon [m^2] (n={r['n_check']})", "max rel err"),
        ("ours (exact, batched)", f"{r['ours_pairs_per_s']:,.0f}", f"{r['ours_s']:.4f}",
         f"{r['max_abs_err_ours_m2']:.3g}", f"{r['max_rel_err_ours']:.2g}"),
        ("shapely 2, 64-gon", f"{r['shapely64_pairs_per_s']:,.0f}", f"{r['shapely64_s']:.4f}",
         f"{r['max_abs_err_shapely64_m2']:.3g}", f"{r['max_rel_err_shapely64']:.2g}"),
    ]
    w = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = ["  ".join(cell.ljust(w[i]) for i, cell in enumerate(row)) for row in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    lines.append(f"\nspeed-up of ours over shapely: {r['ratio']:.1f}x on {r['n_pairs']} pairs "
                 f"(best of {r['repeats']}; {100 * r['overlap_fraction']:.0f}% overlap, "
                 f"{100 * r['partial_fraction']:.0f}% partial)")
    lines.append("ours vs 4096-gon: the error is the reference's own polygonization (<= 3.9e-7 relative); "
                 "outside the inscribed/circumscribed 4096-gon bracket by at most "
                 f"{r['max_bracket_violation_m2']:.2g} m^2")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-pairs", type=int, default=20000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--n-check", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    print(_table(bench_area(args.n_pairs, args.repeats, args.n_check, args.seed)))


if __name__ == "__main__":
    main()
