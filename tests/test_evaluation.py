"""The evaluation's metrics against an independent recount of a short episode, and its inputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.stats as scipy_stats
import shapely

from baselines.policies import RandomPolicy, make_policy, policy_factory
from formation_env.costs import UAV_TERMS
from formation_env.evaluation import EPISODE_METRICS, TIMING_METRICS, evaluate, run_episode, summarize
from formation_env.families import TEST_LEVELS_START, FunctionFamily, register_family
from formation_env.formation_v0 import FormationEnv
from formation_env.scenario import Scenario
from formation_env.scenarios import PASSAGE_OBSTACLES

ROOT = Path(__file__).resolve().parents[1]
BLOCK = [[140.0, -20.0], [180.0, -20.0], [180.0, 20.0], [140.0, 20.0]]
#: Two UAVs 3 m apart (closer than d1 = 6 m) and one inside the obstacle: the cost is non-zero.
#: The crowded set-up starts the ellipse against the block, which the path guidance's flight check
#: refuses (formation_env/contract.py); the metrics under test do not depend on the guidance.
LITERAL = {"guidance": "literal"}
CROWDED = {
    "name": "crowded", "obstacles": [BLOCK], "num_uavs": 3,
    "uav_start": [[100.0, 0.0, 4.0, 0.0], [100.0, 3.0, 4.0, 0.0], [160.0, 0.0, 2.0, 0.0]], "max_cycles": 6,
}


def recount(env: FormationEnv, seed: int) -> dict[str, float]:
    """Replay the episode run_episode runs (same seed, same policy seeding) and count by hand:
    the infos' terms, rewards and cost, and the safety facts from the world state (shapely oracle)."""
    policy = RandomPolicy(env.cfg)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    block = shapely.Polygon(BLOCK)
    out = dict.fromkeys([*UAV_TERMS, "cost", "oracle_cost", "violations", "hits", "steps"], 0.0)
    returns = np.zeros(env.num_uavs)
    while env.agents:
        obs, rew, _, _, infos = env.step(policy.act(obs))
        _, x = env.world_state()
        d = np.hypot(*(x[:, None, :2] - x[None, :, :2]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        inside = np.array([block.covers(shapely.Point(p)) for p in x[:, :2]])
        out["oracle_cost"] += float(np.sum(d.min(1) < env.cfg.d1) + np.sum(inside))
        out["violations"] += float(np.sum(np.triu(d < env.cfg.d1, 1)))
        out["hits"] += float(np.sum(inside))
        out["steps"] += 1
        for i, a in enumerate(env.possible_agents):
            returns[i] += rew[a]
            out["cost"] += infos[a]["cost"]
            for k in UAV_TERMS:
                out[k] += infos[a][k]
    out["return_mean"] = float(returns.mean())
    return out


def test_episode_metrics_match_a_recount() -> None:
    env = FormationEnv(CROWDED, **LITERAL)
    m, rec = run_episode(env, RandomPolicy(env.cfg), seed=3)
    ref = recount(env, seed=3)
    assert set(EPISODE_METRICS) <= set(m)
    assert m["steps"] == ref["steps"] == 6 and rec.uavs.shape == (7, 3, 4)
    assert ref["cost"] == ref["oracle_cost"] > 0
    assert m["cost"] == pytest.approx(ref["cost"])
    assert m["separation_violations"] == ref["violations"] > 0
    assert m["uav_obstacle_hits"] == ref["hits"] > 0
    for k in UAV_TERMS:
        assert m["cost_terms"][k] == pytest.approx(ref[k], rel=1e-12)
    assert m["return_mean"] == pytest.approx(ref["return_mean"], rel=1e-12)
    assert m["min_separation"] < env.cfg.d1


def test_evaluate_reports_each_episode_cost_and_the_mean(tmp_path: Path) -> None:
    res = evaluate(policy_factory("random"), CROWDED, episodes=3, seed=0, out=tmp_path, plots=False, name="rnd",
                   **LITERAL)
    costs = [e["cost"] for e in res["episodes"]]
    assert len(costs) == 3 and all(c > 0 for c in costs)
    assert res["summary"]["cost"] == pytest.approx(np.mean(costs))
    assert res["policy"] == "rnd" and [e["seed"] for e in res["episodes"]] == [0, 1, 2]
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["summary"]["cost"] == pytest.approx(res["summary"]["cost"]) and "cost" in saved["metric_definitions"]


def test_summarize_means_rates_and_minima() -> None:
    eps = [{"seed": 0, "cost": 2.0, "reached_target": True, "gather_steps": 4, "min_separation": 3.0,
            "cost_terms": {"J_t": 1.0}},
           {"seed": 1, "cost": 4.0, "reached_target": False, "gather_steps": None, "min_separation": 5.0,
            "cost_terms": {"J_t": 3.0}}]
    s = summarize(eps)
    assert s == {"episodes": 2, "cost": 3.0, "reached_target": 0.5, "gather_steps": 4.0, "gathered_rate": 0.5,
                 "min_separation": 3.0, "cost_terms": {"J_t": 2.0}}


def test_evaluate_takes_a_policy_object_and_rejects_non_policies() -> None:
    env = FormationEnv(CROWDED, **LITERAL)
    res = evaluate(RandomPolicy(env.cfg), CROWDED, episodes=1, seed=3, **LITERAL)
    assert res["policy"] == "RandomPolicy"
    assert res["episodes"][0]["cost"] == run_episode(env, RandomPolicy(env.cfg), seed=3)[0]["cost"]
    with pytest.raises(TypeError, match="factory returned ndarray"):
        evaluate(lambda obs: np.zeros(2), CROWDED, **LITERAL)
    with pytest.raises(TypeError, match="Policy"):
        evaluate(3, CROWDED, **LITERAL)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="episodes"):
        evaluate(policy_factory("random"), CROWDED, episodes=0, **LITERAL)


def test_cli_rejects_a_missing_rllib_checkpoint_before_running(tmp_path: Path) -> None:
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", f"random,rllib:{tmp_path / 'nope'}",
           "--out", str(out), "--no-plots"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "RLlib checkpoint directory not found" in r.stderr
    assert not out.exists()


def test_timings_exclude_compilation_and_report_it_apart() -> None:
    """A policy whose first act() compiles a fresh (uncached) numba kernel: the compilation shows up
    in compile_ms and not in policy_ms_per_step; a second episode compiles nothing."""
    import numba

    @numba.njit(cache=False)
    def _scaled(u, k):  # pragma: no cover - compiled
        return u * k

    class CompilingPolicy(RandomPolicy):
        def act(self, obs):
            return {a: _scaled(u, 0.5) for a, u in super().act(obs).items()}

    env = FormationEnv(CROWDED, **LITERAL)
    first, _ = run_episode(env, CompilingPolicy(env.cfg), seed=0)
    second, _ = run_episode(env, CompilingPolicy(env.cfg), seed=0)
    assert first["compile_ms"] > 10.0  # compiling even a one-line kernel takes tens of ms
    assert first["policy_ms_per_step"] * first["steps"] < first["compile_ms"] / 2
    assert second["compile_ms"] == 0.0
    assert summarize([first, second])["compile_ms"] == pytest.approx(first["compile_ms"])


def test_cli_evaluates_a_family_on_held_out_levels_by_default(tmp_path: Path) -> None:
    def pool(*extra: str) -> list[int]:
        out = tmp_path / "_".join(extra or ("default",))
        cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", "random", "--scenario", "random",
               "--episodes", "2", "--max-cycles", "5", "--out", str(out), "--no-plots", *extra]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        return json.loads((out / "metrics.json").read_text())["scenario_spec"]["random_pool"]

    assert pool() == [1_000_000, 1_000_001]  # the test split, one level per episode
    assert pool("--split", "train", "--num-levels", "3") == [0, 1, 2]


def _no_timings(episodes: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if k not in TIMING_METRICS} for e in episodes]


def test_workers_give_the_serial_results() -> None:
    serial = evaluate(policy_factory("random"), CROWDED, episodes=3, seed=4, **LITERAL)
    parallel = evaluate(policy_factory("random"), CROWDED, episodes=3, seed=4, workers=2, **LITERAL)
    assert [e["seed"] for e in parallel["episodes"]] == [4, 5, 6]
    assert _no_timings(parallel["episodes"]) == _no_timings(serial["episodes"])
    assert len({e["return_mean"] for e in serial["episodes"]}) == 3  # the seeds matter: a real comparison
    with pytest.raises(TypeError, match="picklable"):
        evaluate(lambda env: RandomPolicy(env.cfg), CROWDED, episodes=2, workers=2, **LITERAL)
    with pytest.raises(ValueError, match="workers"):
        evaluate(policy_factory("random"), CROWDED, workers=0, **LITERAL)


def test_workers_on_a_layout_pool_give_the_serial_results() -> None:
    kw = {"split": "test", "num_levels": 3, "max_cycles": 4}
    serial = evaluate(policy_factory("pursuit"), "random", episodes=3, seed=2, **kw)
    parallel = evaluate(policy_factory("pursuit"), "random", episodes=3, seed=2, workers=3, **kw)
    assert _no_timings(parallel["episodes"]) == _no_timings(serial["episodes"])


def test_one_level_per_episode_flies_each_level_alone_in_any_worker() -> None:
    lv = [TEST_LEVELS_START + 3, TEST_LEVELS_START + 5]
    res = evaluate(policy_factory("pursuit"), "random", episodes=2, seed=1, levels=lv, workers=2, max_cycles=5)
    assert res["levels"] == lv == [e["level"] for e in res["episodes"]]
    assert res["scenario_spec"]["random_pool"] == lv
    for e, lvl in zip(res["episodes"], lv, strict=True):  # the same episode as an env holding that level only
        env = FormationEnv("random", random_pool=(lvl,), max_cycles=5)
        ref, _ = run_episode(env, make_policy("pursuit", env), seed=e["seed"])
        assert _no_timings([ref]) == _no_timings([{k: v for k, v in e.items() if k != "level"}])
        assert env.layout.name == f"random[{lvl}]"
    with pytest.raises(ValueError, match="one level per episode"):
        evaluate(policy_factory("pursuit"), "random", episodes=3, levels=lv)


def test_cli_runs_workers_one_level_each_and_silences_progress(tmp_path: Path) -> None:
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", "random", "--scenario", "random",
           "--episodes", "2", "--max-cycles", "4", "--level-per-episode", "--start-level", "7", "--workers", "2",
           "--no-progress", "--no-plots", "--out", str(tmp_path)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "episode/s" not in r.stderr and "it/s" not in r.stderr
    assert json.loads((tmp_path / "metrics.json").read_text())["levels"] == [TEST_LEVELS_START + 7,
                                                                               TEST_LEVELS_START + 8]
    bad = subprocess.run(cmd[:4] + ["--scenario", "paper_passage", "--level-per-episode"], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "needs a scenario family" in bad.stderr


# ---------------------------------------------------------------- reference results and learning curves

sys.path.insert(0, str(ROOT / "scripts"))
import learning_curves as lc  # noqa: E402
import reference_results as rr  # noqa: E402

MODEL = ROOT / "baselines" / "models" / "ppo_formation"


def _gap_level(seed: int, cfg) -> Scenario:  # UAVs start inside the ellipse: positive returns from step 1
    dy = 10.0 * (seed % 5 - 2)
    return Scenario(name=f"gap_test[{seed}]", uav_start="line",
                    obstacles=tuple(tuple((x, y + dy) for x, y in o) for o in PASSAGE_OBSTACLES))


register_family(FunctionFamily("gap_test", _gap_level), replace=True)


def _learned_root(tmp_path: Path, seeds: int = 2) -> Path:
    """runs/ref/imitation/seed<k>/run.json with relative paths, two checkpoints (the shipped model)."""
    for k in range(seeds):
        d = tmp_path / "runs" / "ref" / "imitation" / f"seed{k}"
        d.mkdir(parents=True)
        for f in ("model.zip", "formation_sb3.json"):
            (d / f).write_bytes((MODEL / f).read_bytes())
        rel = f"sb3:runs/ref/imitation/seed{k}/model.zip"
        (d / "run.json").write_text(json.dumps({
            "row": "imitation", "seed": 10 + k, "command": f"train --seed {10 + k}", "wall_s": 60.0 * (k + 1),
            "agent_steps": 2_000_000, "policy": rel,
            "checkpoints": [{"agent_steps": 1_000_000, "policy": rel}, {"agent_steps": 2_000_000, "policy": rel}]}))
    return tmp_path


def _args(root: Path, *extra: str) -> list[str]:
    return ["--runs-root", str(root), "--episodes", "2", "--seeds", "2", "--max-cycles", "4", "--reps", "300",
            "--cache", str(root / "cache"), "--no-progress", *extra]


def test_reference_table_pairs_each_episode_with_the_mpc_and_caches_cells(tmp_path: Path, monkeypatch) -> None:
    root = _learned_root(tmp_path)
    argv = _args(root, "--rows", "imitation,pursuit", "--sets", "gap_test,paper_passage", "--doc",
                 str(root / "results.md"))
    assert rr.main(argv) == 0
    res = rr.build(rr.parse(argv))  # every cell from the cache now
    assert list(res.table) == ["imitation", "pursuit"] and [r.seed for r in res.runs["imitation"]] == [10, 11]
    for s in ("gap_test", "paper_passage"):
        mpc = np.array([[e["return_mean"] for e in eps] for eps in res.episodes["mpc"][s]])
        for row in ("imitation", "pursuit"):
            eps = res.episodes[row][s]
            assert [[e["seed"] for e in x] for x in eps] == [[0, 1], [1000, 1001]]
            ratio = np.array([[e["return_mean"] for e in x] for x in eps]) / mpc
            est = res.table[row][s]["return_fraction"]
            assert est.value == pytest.approx(scipy_stats.trim_mean(ratio.ravel(), 0.25))
            assert est.low <= est.value <= est.high
            assert res.by_seed[row][s] == pytest.approx([scipy_stats.trim_mean(r, 0.25) for r in ratio])
    assert [e["level"] for e in res.episodes["pursuit"]["gap_test"][1]] == [TEST_LEVELS_START, TEST_LEVELS_START + 1]
    doc = (root / "results.md").read_text()
    assert "| imitation | 2 | 1.5 (1.0-2.0) | 2.00M |" in doc and "`train --seed 11`" in doc
    assert "Agarwal" in doc and "--level-per-episode" in doc
    seeds = " / ".join(f"{100 * v:.3g}" for v in res.by_seed["pursuit"]["gap_test"])
    assert "| return per seed [% of MPC] |" in doc and f" | {seeds} |" in doc
    cached = json.loads(rr.cell_path(root / "cache", "imitation", 1, "gap_test").read_text())
    assert cached["command"].startswith("python scripts/evaluate.py --policy sb3:")
    assert "--seed 1000 " in cached["command"]

    monkeypatch.setattr(rr, "evaluate", lambda *a, **k: pytest.fail("a cached cell was evaluated again"))
    rr.build(rr.parse(argv))
    (root / "runs" / "ref" / "imitation" / "seed0" / "model.zip").touch()  # a retrained model: evaluated again
    with pytest.raises(BaseException, match="evaluated again"):
        rr.build(rr.parse(argv))


def test_reference_scores_refuse_unpaired_or_non_positive_references() -> None:
    ep = {"seed": 0, "level": 5, "return_mean": 10.0, "cost": 0.0, "separation_violations": 0,
          "uav_obstacle_hits": 0, "inside_fraction": 1.0}
    s = rr.episode_scores([ep], [{**ep, "return_mean": 20.0}])
    assert s["return_fraction"].tolist() == [0.5] and s["safe"].tolist() == [1.0]
    with pytest.raises(ValueError, match="unpaired"):
        rr.episode_scores([ep], [{**ep, "level": 6}])
    with pytest.raises(ValueError, match="<= 0"):
        rr.episode_scores([ep], [{**ep, "return_mean": -1.0}])


def test_a_row_another_interpreter_needs_is_evaluated_by_it(tmp_path: Path, monkeypatch) -> None:
    """A benchmarl: row where BenchMARL is missing: the script runs itself for that row under
    --clients-python (here a wrapper that logs and runs this interpreter) and reads its cells."""
    root = _learned_root(tmp_path, seeds=1)
    log = tmp_path / "calls.log"
    wrapper = tmp_path / "python"
    wrapper.write_text(f"#!/bin/sh\necho \"$@\" >> {log}\nexec {sys.executable} \"$@\"\n")
    wrapper.chmod(0o755)
    monkeypatch.setattr(rr, "needs_clients", lambda spec: spec.startswith("sb3:"))
    argv = _args(root, "--rows", "imitation", "--sets", "paper_passage", "--seeds", "1", "--episodes", "1",
                 "--clients-python", str(wrapper), "--doc", str(root / "r.md"))
    assert rr.main(argv) == 0
    calls = log.read_text().splitlines()
    assert len(calls) == 1 and calls[0].endswith("--rows imitation --eval-only")
    assert json.loads(rr.cell_path(root / "cache", "imitation", 0, "paper_passage").read_text())["episodes"]


def test_learning_curves_plot_each_checkpoint_against_the_paired_mpc(tmp_path: Path) -> None:
    root = _learned_root(tmp_path)
    out = root / "fig" / "curves.png"
    argv = ["--runs-root", str(root), "--scenario", "gap_test", "--episodes", "2", "--max-cycles", "4",
            "--reps", "300", "--cache", str(root / "cache"), "--out", str(out), "--no-progress"]
    assert lc.main(argv) == 0
    assert out.stat().st_size > 10_000
    data = json.loads(out.with_suffix(".json").read_text())
    pts = data["curves"]["imitation"]
    assert [p["agent_steps"] for p in pts] == [1e6, 2e6] and pts[0]["seeds"] == 2
    mpc = [rr.load_cell(rr.cell_path(root / "cache", "mpc", j, "gap_test"),
                        rr.Cell("mpc", "gap_test", j, 2, 4)) for j in (0, 1)]
    own = [rr.load_cell(rr.cell_path(root / "cache", "imitation", j, "gap_test", "curve/1000000"),
                        rr.Cell(f"sb3:{(root / 'runs/ref/imitation' / f'seed{j}' / 'model.zip').resolve()}",
                                "gap_test", j, 2, 4)) for j in (0, 1)]
    ratio = [e["return_mean"] / m["return_mean"] for o, r in zip(own, mpc, strict=True)
             for e, m in zip(o, r, strict=True)]
    assert pts[0]["return_fraction"][0] == pytest.approx(np.mean(ratio))
    assert pts[0]["return_fraction"][1] <= pts[0]["return_fraction"][0] <= pts[0]["return_fraction"][2]
    assert set(data["pursuit"]) == {"return_fraction", "cost"}


import out_of_family as oof  # noqa: E402


def test_out_of_family_check_pairs_with_the_mpc_and_names_each_missed_target() -> None:
    ep = {"return_mean": 90.0, "separation_violations": 0, "uav_obstacle_hits": 0, "inside_fraction": 0.99,
          "min_separation": 20.0}
    ref = [{"return_mean": 100.0}] * 20
    assert oof.verdict([ep] * 20, ref, False)["met"] == {"safe": True, "return": True, "inside": True}
    hit = {**ep, "uav_obstacle_hits": 1}
    v = oof.verdict([ep] * 18 + [hit] * 2, ref, False)  # 90 % safe
    assert v["safe"] == pytest.approx(0.9) and v["met"]["safe"] is False and v["hits"] == 2
    low = {**ep, "return_mean": 80.0, "inside_fraction": 0.9}
    assert oof.verdict([low] * 20, ref, True)["met"] == {"return": False}  # gathering: the return only
    assert oof.verdict([low] * 20, ref, False)["met"] == {"safe": True, "return": False, "inside": False}


def test_out_of_family_cli_reuses_the_mpc_episodes_and_exits_on_a_miss(tmp_path: Path) -> None:
    argv = ["--policy", "random", "--family", "gap_test", "--num-uavs", "3", "--episodes", "1",
            "--gathering-episodes", "0", "--workers", "1", "--out", str(tmp_path), "--name", "r"]
    assert oof.main(argv) == 1  # random actions miss the targets
    cached = json.loads((tmp_path / "mpc_gap_test_n3.json").read_text())
    assert cached["key"]["num_uavs"] == 3 and len(cached["episodes"]) == 1
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["all_met"] is False and res["sets"]["gap_test_n3"]["met"]["return"] is False
    doctored = {**cached["episodes"][0], "return_mean": 1e-9}
    (tmp_path / "mpc_gap_test_n3.json").write_text(json.dumps({**cached, "episodes": [doctored]}))
    oof.main(argv)  # the cache (same key) is read, not recomputed: the doctored return stays
    assert json.loads((tmp_path / "mpc_gap_test_n3.json").read_text())["episodes"] == [doctored]
    assert oof.main([*argv[:-4], "--episodes", "2", *argv[-4:]]) == 1  # another key: recomputed
    assert len(json.loads((tmp_path / "mpc_gap_test_n3.json").read_text())["episodes"]) == 2
