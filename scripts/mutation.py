"""A mutation campaign: bugs planted one at a time in a copy of the tree, each against a few tests.

    OMP_NUM_THREADS=1 python scripts/mutation.py [--only NAME,...] [--list] [--out FILE]

Each mutant is a one-place source patch (``old`` must occur exactly once in its file) in the
simulator, the compiled primitives, the cost terms, the vector env, the guidance or the UAV MPC,
with the small test selection that should catch it.  The tree (git's tracked and untracked, not
ignored files) is copied to a temporary folder; the unmutated selections must pass there first
(that run also warms numba's cache).  A mutant is *killed* when its selection fails (or runs past
``--timeout``), *survives* when it passes.  The kill rate is printed at the end
(docs/model.md §Tests at the seams).

numba caches compiled kernels per source file: a patched file recompiles its own kernels, but a
kernel that inlines a patched primitive lives in another file, so a mutant of
``formation_env/primitives.py`` runs with an empty cache.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]  #: pytest arguments (files, node ids, -k expressions)


# One -k per selection (pytest keeps only the last).
SIM = ("tests/test_simulator.py", "-k", "equals_reference_float64 or numba_disabled")
SIM_ENV = ("tests/test_simulator.py", "tests/test_seams.py", "-k",
           "vector or equals_reference_float64 or numba_disabled")
PRIM = ("tests/test_primitives.py",)
_COST_TESTS = "uav_term or structure_term or time_weights or obstacle_areas"
COSTS = ("tests/test_core.py", "-k", _COST_TESTS)
COSTS_PINNED = ("tests/test_core.py", "tests/test_seams.py", "-k", f"{_COST_TESTS} or pinned")
VEC = ("tests/test_seams.py", "-k", "vector")
GUIDE = ("tests/test_seams.py", "tests/test_guidance.py", "-k",
         "guidance or plan_key or path_runs or blocked_layout or smallest_half_width")
MPC = ("tests/test_uav_mpc.py", "tests/test_seams.py", "-k",
       "kernel_equals or consistency or blocked or rollout_kernel or messages or pinned or cutoff")

MUTANTS: tuple[Mutant, ...] = (
    # --- the three planted bugs
    # (the plan ends at the step it reaches the target, so the step limit is then that step too:
    # letting the truncation test win reports the reach as a truncation)
    Mutant("vector: reaching the target reported as truncation", "formation_env/vector.py",
           "        terminated = stepped & (t >= self._reach)\n"
           "        truncated = stepped & ~terminated & (t >= self._limit)\n",
           "        truncated = stepped & (t >= self._limit)\n"
           "        terminated = stepped & ~truncated & (t >= self._reach)\n", VEC),
    Mutant("guidance: path cache key loses l1", "formation_env/guidance.py",
           "key = (scenario.structure_key(), cfg.l1, cfg.a0,", "key = (scenario.structure_key(), cfg.a0,",
           GUIDE),
    Mutant("uav_mpc: constraint weight (H+1-k) -> (H-k)", "baselines/uav_mpc.py",
           "((H + 1 - np.arange(1, H + 1)) / H) ** 2", "((H - np.arange(1, H + 1)) / H) ** 2", MPC),
    # --- vector env
    Mutant("vector: no autoreset after a truncation", "formation_env/vector.py",
           "self._needs_reset = terminated | truncated", "self._needs_reset = terminated", VEC),
    Mutant("vector: step limit one too late", "formation_env/vector.py",
           "self._limit[b] = min(int(self._env.max_cycles), plan.T)",
           "self._limit[b] = min(int(self._env.max_cycles), plan.T) + 1", VEC),
    # --- guidance
    Mutant("guidance: clearance radius 0.8 of the pass width's half", "formation_env/guidance.py",
           "    r_min = (pass_width(cfg) if width is None else width) / 2\n    grid",
           "    r_min = 0.8 * (pass_width(cfg) if width is None else width) / 2\n    grid", GUIDE),
    Mutant("guidance: path cache key loses a0", "formation_env/guidance.py",
           "cfg.l1, cfg.a0, cfg.b0, cfg.dt,", "cfg.l1, cfg.b0, cfg.dt,",
           GUIDE),
    # --- cost terms (the numpy oracle)
    Mutant("costs: horizon weight (HP-k) -> (HP+1-k)", "formation_env/costs.py",
           "return (HP - k) / HP", "return (HP + 1 - k) / HP", COSTS_PINNED),
    Mutant("costs: g(d_M) without the -1 inside", "formation_env/costs.py",
           "np.where(d > 1.0, d, d - 1.0)", "np.where(d > 1.0, d, d)", COSTS),
    Mutant("costs: J_col blend arguments swapped", "formation_env/costs.py",
           "f_blend(d_ij, d1, d2)", "f_blend(d_ij, d2, d1)", COSTS),
    Mutant("costs: J_n2 heading error not wrapped", "formation_env/costs.py",
           "wrap_angle(heading_err) ** 2", "heading_err ** 2", COSTS),
    Mutant("costs: J_u over HC + 1", "formation_env/costs.py",
           "return _sum(U**2, axis=(-1, -2)) / HC", "return _sum(U**2, axis=(-1, -2)) / (HC + 1)", COSTS),
    Mutant("costs: J_v signed", "formation_env/costs.py",
           "np.abs(np.pi * traj[..., SA] * traj[..., SB] - area0)", "(np.pi * traj[..., SA] * traj[..., SB] - area0)",
           COSTS),
    Mutant("costs: J_constraint depth sign", "formation_env/costs.py",
           "np.maximum(limit - clearance, 0.0)", "np.maximum(clearance - limit, 0.0)", COSTS_PINNED),
    # --- compiled primitives
    Mutant("primitives: blend cosine sign", "formation_env/primitives.py",
           "return 0.5 * (1.0 + math.cos(math.pi * s))", "return 0.5 * (1.0 - math.cos(math.pi * s))", PRIM),
    Mutant("primitives: wrap of a far angle to [0, 2 pi)", "formation_env/primitives.py",
           "    return math.pi - y % (2.0 * math.pi)", "    return y % (2.0 * math.pi)", PRIM),
    Mutant("primitives: speed ceiling v_max + 1", "formation_env/primitives.py",
           "clip(v + dt * u1, v_min, v_max)", "clip(v + dt * u1, v_min, v_max + 1.0)", PRIM),
    Mutant("primitives: closest point keeps the farthest edge", "formation_env/primitives.py",
           "            if d < best:\n", "            if d > best or best == math.inf:\n", PRIM),
    Mutant("primitives: edge-table closest point keeps the farthest edge", "formation_env/primitives.py",
           "            if d < best:  # strictly: the first of equally close edges wins\n",
           "            if d > best or best == math.inf:  # strictly: the first of equally close edges wins\n",
           ("tests/test_s23_edges.py",)),
    Mutant("primitives: Mahalanobis second axis divided by a", "formation_env/primitives.py",
           "w = (-s * dx + c * dy) / b", "w = (-s * dx + c * dy) / a", PRIM),
    Mutant("primitives: eq. (3) semi-axis floor dropped", "formation_env/primitives.py",
           "max(b + dt * u_b, axis_min)", "b + dt * u_b", PRIM),
    # --- simulator (the compiled step)
    Mutant("simulator: reward without J_u", "formation_env/simulator.py",
           "((((j_t + j_col) + j_n1) + j_n2) + j_u)", "(((j_t + j_col) + j_n1) + j_n2)", SIM),
    Mutant("simulator: safety cost at d2 instead of d1", "formation_env/simulator.py",
           "(1.0 if nearest < d1 else 0.0)", "(1.0 if nearest < d2 else 0.0)", SIM),
    Mutant("simulator: J_col cutoff at d2", "formation_env/simulator.py",
           "far2 = (d1 + d2) * (d1 + d2) * (1.0 + 1e-12)", "far2 = d2 * d2", SIM),
    Mutant("simulator: neighbour velocity not relative", "formation_env/simulator.py",
           "dvx, dvy = vel[oj, 0] - vel[i, 0], vel[oj, 1] - vel[i, 1]", "dvx, dvy = vel[oj, 0], vel[oj, 1]", SIM),
    Mutant("primitives: nearest-first insertion skips the first slot", "formation_env/primitives.py",
           "while pos > 0 and d < dist[order[pos - 1]]:", "while pos > 1 and d < dist[order[pos - 1]]:", SIM),
    Mutant("simulator: a reset also charges the terms", "formation_env/simulator.py",
           "stepping = mode[b] == 1", "stepping = mode[b] >= 1", SIM_ENV),
    Mutant("simulator: a reset advances the plan row", "formation_env/simulator.py",
           "np.add(self.rows, self.mode == 1, out=self.rows)", "np.add(self.rows, self.mode >= 1, out=self.rows)",
           SIM_ENV),
    # --- UAV MPC
    Mutant("uav_mpc: blocked agents pay no alignment anywhere", "baselines/uav_mpc.py",
           "if not (blocked[b] and dm > 1.0):", "if not blocked[b]:", MPC),
    Mutant("uav_mpc: half-plane normal towards the obstacle", "baselines/uav_mpc.py",
           "n = np.where(ok[..., None], -points / np.where(ok, r, 1.0)[..., None], 0.0)\n    return",
           "n = np.where(ok[..., None], points / np.where(ok, r, 1.0)[..., None], 0.0)\n    return", MPC),
    Mutant("uav_mpc: consistency clearance delta - dev", "baselines/uav_mpc.py",
           "cons += constraint_penalty(2.0 * delta - dev, delta, tw_c[k])",
           "cons += constraint_penalty(delta - dev, delta, tw_c[k])", MPC),
    Mutant("uav_mpc: messages not shifted", "baselines/uav_mpc.py",
           "shifted = self.plans[:, 1:]", "shifted = self.plans[:, :-1]", MPC),
    Mutant("uav_mpc: separation limit d1 instead of d1 + margin", "baselines/uav_mpc.py",
           "else:\n                sep += constraint_penalty(d, d_safe, tw)",
           "else:\n                sep += constraint_penalty(d, d1, tw)", MPC),
)


def _tree_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    return [p for p in out.splitlines() if (ROOT / p).is_file()]


def _pytest(tree: Path, args: tuple[str, ...], cache: Path, timeout: float) -> tuple[int | None, float, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1",
           "SDL_VIDEODRIVER": "dummy"}
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *args], cwd=tree,
                           env=env, capture_output=True, text=True, timeout=timeout)
        return p.returncode, time.perf_counter() - t0, (p.stdout + p.stderr)[-2000:]
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - t0, "timeout"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", help="comma-separated substrings of mutant names")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run (past it: killed)")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    args = ap.parse_args()
    mutants = [m for m in MUTANTS if not args.only or any(s in m.name for s in args.only.split(","))]
    if args.list:
        for m in mutants:
            print(f"{m.name:60s} {m.path}")
        return 0
    for m in mutants:  # every patch applies to today's tree exactly once
        n = (ROOT / m.path).read_text().count(m.old)
        if n != 1:
            raise SystemExit(f"mutant {m.name!r}: its text occurs {n} times in {m.path} (expected once)")
    with tempfile.TemporaryDirectory(prefix="mutation-") as tmp:
        tree, warm = Path(tmp) / "tree", Path(tmp) / "numba-warm"
        for rel in _tree_files():
            (tree / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, tree / rel)
        selections = sorted({m.tests for m in mutants})
        for sel in selections:  # the unmutated tree passes each selection (and warms the cache)
            rc, dt, log = _pytest(tree, sel, warm, args.timeout)
            print(f"baseline {' '.join(sel)}: rc={rc} ({dt:.0f} s)", flush=True)
            if rc != 0:
                print(log)
                raise SystemExit("the unmutated tree fails a selection: fix that first")
        results = []
        for m in mutants:
            path = tree / m.path
            text, st = path.read_text(), path.stat()
            cache = Path(tmp) / "numba-mutant"
            shutil.rmtree(cache, ignore_errors=True)
            if not m.path.endswith("primitives.py"):
                shutil.copytree(warm, cache)
            path.write_text(text.replace(m.old, m.new))
            try:
                rc, dt, log = _pytest(tree, m.tests, cache, args.timeout)
            finally:
                path.write_text(text)
                os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # the warm cache stays valid
            status = "survived" if rc == 0 else ("killed (timeout)" if rc is None else
                                                 "error (no tests)" if rc == 5 else "killed")
            results.append({"name": m.name, "file": m.path, "status": status, "seconds": round(dt, 1)})
            print(f"{status:17s} {dt:6.0f} s  {m.name}", flush=True)
    killed = sum(r["status"].startswith("killed") for r in results)
    counted = sum(not r["status"].startswith("error") for r in results)
    rate = killed / max(counted, 1)
    print(f"\nkill rate: {killed}/{counted} = {100 * rate:.0f} %")
    for r in results:
        if r["status"] == "survived":
            print(f"  survived: {r['name']} ({r['file']})")
    if args.out:
        args.out.write_text(json.dumps({"kill_rate": rate, "killed": killed, "mutants": counted,
                                        "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
