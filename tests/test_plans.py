"""The plan cache on disk (docs/model.md §Plan cache) and planning pools in worker processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_env import FormationConfig, parallel_env
from formation_env import plans as pc
from formation_env.families import _DRAWN, drawn_layout, get_family
from formation_env.layouts import random_layout
from formation_env.plan import plan_many
from formation_env.scenarios import make_scenario
from formation_env.structure_mpc import StructureMPCSettings, plan_structure

ROOT = Path(__file__).resolve().parents[1]


def test_cache_dir_follows_the_variable_the_keyword_and_xdg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(pc.CACHE_ENV)
    assert pc.cache_dir() == tmp_path / "xdg" / "formation_env" / "plans"  # on by default
    for off in ("0", "off", "OFF", "false", "no", ""):
        monkeypatch.setenv(pc.CACHE_ENV, off)
        assert pc.cache_dir() is None
        assert pc.cache_dir(True) == pc.default_cache_dir()
    monkeypatch.setenv(pc.CACHE_ENV, str(tmp_path / "mine"))
    assert pc.cache_dir() == tmp_path / "mine" and pc.cache_dir(False) is None
    assert pc.cache_dir(str(tmp_path / "kw")) == tmp_path / "kw" and pc.cache_dir("off") is None
    with pytest.raises(TypeError, match="plan_cache"):
        pc.cache_dir(3)


def test_env_keyword_turns_the_disk_off_and_a_truncated_file_is_planned_again(tmp_path: Path) -> None:
    e = parallel_env("random", random_pool=[2], max_cycles=6, num_uavs=2, plan_cache=False)
    e.reset(seed=0)
    assert e.episodes.root is None
    kw = {"random_pool": [2], "max_cycles": 7, "num_uavs": 2, "plan_cache": tmp_path}
    e = parallel_env("random", **kw)
    e.reset(seed=0)
    files = sorted(tmp_path.glob("plan-*.npz"))
    assert len(files) == 1
    assert not list(tmp_path.glob("*.tmp"))  # written to a temporary name, then renamed
    first = e.plan.states.copy()
    files[0].write_bytes(files[0].read_bytes()[:100])  # truncated
    pc.clear_plan_cache()
    with pytest.warns(RuntimeWarning, match="unreadable"):
        e2 = parallel_env("random", **kw)
        e2.reset(seed=0)
    np.testing.assert_array_equal(e2.plan.states, first)
    assert pc._disk_load(files[0].name[5:-4], tmp_path) is not None  # stored again, whole


def test_a_stored_layout_is_the_drawn_one_bit_for_bit(tmp_path: Path) -> None:
    fam, cfg = get_family("random"), FormationConfig()
    _DRAWN.clear()
    a = drawn_layout(fam, 11, cfg, tmp_path)
    assert len(list(tmp_path.glob("layout-*.json"))) == 1
    _DRAWN.clear()
    b = drawn_layout(fam, 11, cfg, tmp_path)  # from the file
    assert a is not b and a.structure_key() == b.structure_key() == random_layout(11).structure_key()
    assert all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles, strict=True))


def test_the_disk_cache_keeps_under_its_cap(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scen, cfg = make_scenario("paper_gathering", max_cycles=12), FormationConfig()
    plans = [plan_structure(scen.with_(goal_radius=30.0 + k), cfg, use_cache=False) for k in range(4)]
    pc._disk_store("probe", plans[0], tmp_path)
    size = (tmp_path / "plan-probe.npz").stat().st_size
    (tmp_path / "plan-probe.npz").unlink()
    monkeypatch.setenv(pc.CACHE_MB_ENV, str(2.5 * size / 2**20))
    for k, p in enumerate(plans):
        pc._disk_store(f"k{k}", p, tmp_path)
        os.utime(tmp_path / f"plan-k{k}.npz", (k + 10.0, k + 10.0))  # distinct ages
    names = sorted(f.name for f in tmp_path.glob("plan-*.npz"))
    assert names == ["plan-k2.npz", "plan-k3.npz"]  # the oldest went first
    assert pc.disk_usage(tmp_path)[1] <= 2.5 * size
    monkeypatch.setenv(pc.CACHE_MB_ENV, "-1")
    with pytest.raises(ValueError, match=pc.CACHE_MB_ENV):
        pc.disk_cap()


def test_plans_from_worker_processes_equal_serial_ones(tmp_path: Path) -> None:
    cfg, st = FormationConfig(), StructureMPCSettings()
    scens = [random_layout(s).with_(max_cycles=15) for s in (20, 21, 22)]
    jobs = [(s, pc.plan_key(s, cfg, st)) for s in scens]
    got: dict[str, pc.StructurePlan] = {}
    n = plan_many(iter(jobs), 3, cfg, st, tmp_path, workers=2, on_plan=got.__setitem__, progress=False)
    assert n == 3 and len(list(tmp_path.glob("plan-*.npz"))) == 3
    for s, key in jobs:
        ref = plan_structure(s, cfg, st, use_cache=False)
        np.testing.assert_array_equal(got[key].states, ref.states)
        np.testing.assert_array_equal(got[key].predictions, ref.predictions)


def test_the_command_fills_the_cache_that_the_env_then_finds(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "formation_env.plan", "--family", "random", "--seeds", "30:33", "--workers", "2",
           "--max-cycles", "12", "--cache-dir", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    assert "3 levels, 3 planned" in out.stdout and len(list(tmp_path.glob("plan-*.npz"))) == 3
    pc.clear_plan_cache()
    _DRAWN.clear()
    e = parallel_env("random", random_pool=range(30, 33), max_cycles=12, plan_cache=tmp_path)
    assert e.episodes.prepare() == 0  # nothing left to plan
    bad = subprocess.run([*cmd[:5], "3-4"], capture_output=True, text=True, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert bad.returncode != 0 and "--seeds" in bad.stderr


def test_progress_falls_back_to_a_stderr_line_without_tqdm(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    import formation_env.plan as plan_mod

    monkeypatch.setitem(sys.modules, "tqdm.auto", None)  # import fails
    monkeypatch.setattr(plan_mod, "PROGRESS_AFTER_S", 0.0)
    bar = plan_mod.Progress(3, "planning")
    for _ in range(3):
        bar.update()
    bar.close()
    assert "planning: 3/3" in capsys.readouterr().err
    quiet = plan_mod.Progress(3, "planning", enabled=False)
    quiet.update(3)
    quiet.close()
    assert capsys.readouterr().err == ""


_PARENT = os.getpid()


def _crash_in_workers(*args: object) -> object:
    """_plan_one that kills a worker process (as a worker that cannot start would) but plans in the parent."""
    import formation_env.plan as plan_mod

    if os.getpid() != _PARENT:
        os._exit(3)
    return plan_mod._real_plan_one(*args)


def test_broken_workers_fall_back_to_planning_in_this_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import formation_env.plan as plan_mod

    if plan_mod._context().get_start_method() != "fork":
        pytest.skip("the crash is injected through a forked worker")
    cfg, st = FormationConfig(), StructureMPCSettings()
    scens = [random_layout(s).with_(max_cycles=6) for s in (40, 41, 42)]
    jobs = [(s, pc.plan_key(s, cfg, st)) for s in scens]
    monkeypatch.setattr(plan_mod, "_real_plan_one", plan_mod._plan_one, raising=False)
    monkeypatch.setattr(plan_mod, "_plan_one", _crash_in_workers)
    got: dict[str, pc.StructurePlan] = {}
    with pytest.warns(RuntimeWarning, match="planning in this process"):
        n = plan_many(iter(jobs), 3, cfg, st, tmp_path, workers=2, on_plan=got.__setitem__, progress=False)
    assert n == 3 and set(got) == {k for _, k in jobs}
