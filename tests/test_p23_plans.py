"""The disk cache's cap with the per-directory size memory (plans._enforce_cap), and plan_many without on_plan."""

from __future__ import annotations

from pathlib import Path

import pytest

from formation_env import plans as pc
from formation_env.config import FormationConfig
from formation_env.plan import plan_many
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import StructureMPCSettings, plan_structure


def test_files_of_other_processes_count_towards_the_cap(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A file that appears between two writes (another process's) is counted, a deleted one is forgotten,
    and a rewrite of the name just written is measured again."""
    scen, cfg = make_scenario("paper_gathering", max_cycles=12), FormationConfig()
    plan = plan_structure(scen, cfg, use_cache=False)
    pc._disk_store("a", plan, tmp_path)
    size = (tmp_path / "plan-a.npz").stat().st_size
    monkeypatch.setenv(pc.CACHE_MB_ENV, str(2.5 * size / 2**20))
    pc._disk_store("b", plan, tmp_path)  # 2 files: under the cap
    assert len(list(tmp_path.glob("plan-*.npz"))) == 2
    (tmp_path / "plan-other.npz").write_bytes(b"x" * size)  # not through this process's _disk_store
    pc._disk_store("c", plan, tmp_path)  # 4 files' worth: the oldest go until 2.5 sizes remain
    assert pc.disk_usage(tmp_path)[1] <= 2.5 * size and len(list(tmp_path.glob("*.npz"))) == 2
    for f in tmp_path.glob("*.npz"):
        f.unlink()
    pc._disk_store("d", plan, tmp_path)
    assert pc._SIZES[str(tmp_path)] == {"plan-d.npz": size}
    (tmp_path / "plan-d.npz").write_bytes(b"y" * (3 * size))  # rewritten bigger under the same name
    pc._enforce_cap(tmp_path, pc.disk_cap(), "plan-d.npz")
    assert not (tmp_path / "plan-d.npz").exists()  # measured again: over the cap, deleted


def test_plan_many_without_on_plan_stores_the_plans(tmp_path: Path) -> None:
    cfg, st = FormationConfig(), StructureMPCSettings()
    scens = [make_scenario("paper_gathering", max_cycles=8).with_(goal_radius=30.0 + k) for k in range(3)]
    jobs = [(s, pc.plan_key(s, cfg, st)) for s in scens]
    assert plan_many(iter(jobs), 3, cfg, st, tmp_path, workers=2, progress=False) == 3
    for s, key in jobs:
        got = pc._disk_load(key, tmp_path)
        ref = plan_structure(s, cfg, st, use_cache=False)
        assert got is not None and (got.states == ref.states).all() and (got.costs == ref.costs).all()
