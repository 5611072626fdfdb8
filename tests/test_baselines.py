"""The UAV MPC baseline, the policy factory and the evaluation CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines.policies import make_policy, policy_factory
from baselines.uav_mpc import UAVMPC, MPCPolicy, UAVProblem
from formation_env import FormationConfig
from formation_env.evaluation import EPISODE_METRICS, evaluate, run_episode
from formation_env.formation_v0 import parallel_env
from formation_env.simulator import others_positions

ROOT = Path(__file__).resolve().parents[1]
# A short custom mission: a 300 m gate 500 m ahead, reached in about 150 steps.
GATE = {
    "name": "short_gate",
    "start": [0.0, 0.0],
    "target": [700.0, 0.0],
    "obstacles": [
        [[350, 150], [450, 150], [450, 450], [350, 450]],
        [[350, -450], [450, -450], [450, -150], [350, -150]],
    ],
    "num_uavs": 5,
    "uav_start": "line",
    "max_cycles": 250,
}


def _problem(seed: int, n: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray, FormationConfig]:
    """A random UAV-layer problem: states, structure prediction, others."""
    cfg = FormationConfig()
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-250, 250, (n, 2)), rng.uniform(2, 6, n), rng.uniform(-np.pi, np.pi, n)])
    s = np.array([0.0, 0.0, 4.0, 0.1, 1.4, 180.0, 110.0])
    pred = np.stack([s + k * np.array([4.0, 0.4, 0, 0, 0, -1.0, 1.0]) for k in range(1, cfg.HP_uav + 1)])
    return x, np.broadcast_to(pred, (n,) + pred.shape), others_positions(x[None])[0], cfg


@pytest.mark.parametrize("seed", range(5))
def test_mpc_never_worse_than_zero_or_warm_start(seed: int) -> None:
    x, pred, others, cfg = _problem(seed)
    mpc = UAVMPC(cfg)
    rng = np.random.default_rng(100 + seed)
    warm = rng.uniform(-1, 1, (len(x), cfg.HC_uav, 2)) * np.asarray(cfg.uav_u_max)
    mpc.U_prev = warm.copy()
    problem = UAVProblem(x, pred, others)
    U = mpc.solve(problem)
    shifted = np.concatenate([warm[:, 1:], warm[:, -1:]], 1)
    J = mpc.cost(problem, np.stack([U, np.zeros_like(U), shifted], 1))
    assert np.all(J[:, 0] <= J[:, 1] + 1e-9)
    assert np.all(J[:, 0] <= J[:, 2] + 1e-9)
    assert np.all(np.abs(U) <= np.asarray(cfg.uav_u_max) + 1e-12)


def test_mpc_is_decentralized_per_agent() -> None:
    """Solving agents together gives each the solution of its own problem."""
    x, pred, others, cfg = _problem(7, n=4)
    first = UAVProblem(x[:1], pred[:1], others[:1])
    together = UAVMPC(cfg).solve(UAVProblem(x, pred, others))
    alone = UAVMPC(cfg).solve(first)
    # Sampling noise is drawn for the whole batch, so compare costs, not inputs.
    mpc = UAVMPC(cfg)
    j_together = mpc.cost(first, together[:1, None])[0, 0]
    j_alone = mpc.cost(first, alone[:, None])[0, 0]
    assert abs(j_together - j_alone) <= 0.02 * max(abs(j_alone), 1.0)


def test_mpc_policy_rollout_keeps_formation() -> None:
    env = parallel_env(GATE)
    metrics, rec = run_episode(env, MPCPolicy(env.cfg, env.num_uavs), seed=0)
    assert metrics["reached_target"]
    assert metrics["separation_violations"] == 0
    assert metrics["uav_obstacle_hits"] == 0
    assert metrics["min_separation"] >= env.cfg.d1
    assert metrics["inside_fraction"] >= 0.97
    assert metrics["structure_overlap_max"] <= 0.005
    assert rec.uavs.shape == (metrics["steps"] + 1, 5, 4)


def test_mpc_beats_random_on_the_yardstick() -> None:
    env = parallel_env(GATE, max_cycles=60)
    mpc, _ = run_episode(env, make_policy("mpc", env), seed=1)
    rnd, _ = run_episode(env, make_policy("random", env), seed=1)
    assert mpc["return_mean"] > rnd["return_mean"]
    assert sum(mpc["cost_terms"].values()) < sum(rnd["cost_terms"].values())


def test_evaluate_library_writes_metrics_and_plots(tmp_path: Path) -> None:
    r = evaluate(policy_factory("pursuit"), GATE, episodes=2, seed=3, out=tmp_path, video=True, plots=True,
                 max_cycles=40, name="pursuit")
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["policy"] == "pursuit" and data["scenario"] == "short_gate"
    assert len(data["episodes"]) == 2 and [e["seed"] for e in data["episodes"]] == [3, 4]
    assert set(EPISODE_METRICS) <= set(data["episodes"][0])
    assert data["summary"]["episodes"] == 2
    assert r["summary"]["steps"] == 40
    for name in ("trajectories", "gathering", "deformation_inputs", "area_separation"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    videos = list(tmp_path.glob("episode.*"))
    assert videos and videos[0].stat().st_size > 1000


def test_evaluate_cli_end_to_end(tmp_path: Path) -> None:
    scen = tmp_path / "gate.json"
    scen.write_text(json.dumps({**GATE, "max_cycles": 30}))
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", "mpc,random", "--scenario", str(scen),
           "--episodes", "1", "--seed", "0", "--out", str(out), "--no-plots"]
    res = subprocess.run(cmd, capture_output=True, text=True, env={"SDL_VIDEODRIVER": "dummy", "PATH": ""},
                         timeout=300)
    assert res.returncode == 0, res.stderr
    table = (out / "comparison.md").read_text()
    assert "| mpc |" in table and "| random |" in table
    assert json.loads((out / "mpc" / "metrics.json").read_text())["summary"]["steps"] == 30


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--policy", "nonsense"], "unknown policy 'nonsense'"),
        (["--policy", "sb3:/no/such/model.zip"], "SB3 model not found"),
        (["--scenario", "nowhere"], "unknown scenario 'nowhere'"),
    ],
)
def test_evaluate_cli_clear_errors(tmp_path: Path, args: list[str], message: str) -> None:
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--out", str(tmp_path), "--no-plots", *args]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert message in res.stderr


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"bogus_key": 1}', "bogus_key"),
        ('{"obstacles": [[[0, 0], [2, 0], [1, 1], [2, 2], [0, 2]]]}', "not convex"),
    ],
)
def test_malformed_scenario_files(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises((ValueError, TypeError), match=message):
        evaluate(policy_factory("random"), str(path), episodes=1, out=None)
