"""BenchMARL client: scripts/train_benchmarl.py trains on the batched TorchRL env for a few hundred
frames, writes its summary, curve and policy, and the policy flies the env through
``make_policy("benchmarl:DIR")``.  Needs the ``benchmarl`` extra (``make test-clients``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl")
torch = pytest.importorskip("torch")

import formation_env  # noqa: E402
from baselines.benchmarl_policy import POLICY_FILE, BenchMARLPolicy, FormationTask  # noqa: E402
from baselines.policies import make_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO, MAX_CYCLES = "paper_passage", 20


def _train(out: Path, algorithm: str, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "scripts" / "train_benchmarl.py"), "--algorithm", algorithm,
           "--scenario", SCENARIO, "--max-cycles", str(MAX_CYCLES), "--frames", "320", "--num-envs", "16",
           "--frames-per-batch", "160", "--minibatch-size", "80", "--minibatch-iters", "2",
           "--off-policy-steps", "4", "--off-policy-batch", "64", "--memory-size", "1000",
           "--eval-episodes", "2", "--eval-every", "160", "--net-arch", "32", "--seed", "1", "--out", str(out),
           *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("benchmarl")
    run = _train(out, "mappo")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out


def test_training_writes_summary_curve_logs_and_policy(trained: Path) -> None:
    s = json.loads((trained / "summary.json").read_text())
    assert s["frames"] == 320 and s["algorithm"] == "mappo" and s["torch_threads"] == 1
    assert s["frames_per_s"] == pytest.approx(s["frames"] / s["wall_s"])
    assert 0 < s["collection_s"] + s["training_s"] + s["evaluation_s"] < s["wall_s"]
    assert [c["frames"] for c in s["curve"]] == [160, 320]  # an evaluation per batch, the last one final
    assert s["final_eval_return"] == s["curve"][-1]["return"] and np.isfinite(s["final_eval_return"])
    assert s["final_eval_cost"] >= 0
    assert (trained / "learning_curve.png").stat().st_size > 1000 and (trained / POLICY_FILE).is_file()
    assert list(Path(s["benchmarl_folder"]).rglob("*.csv"))  # BenchMARL's own logs


def test_policy_flies_the_env_deterministically(trained: Path) -> None:
    env = formation_env.parallel_env(SCENARIO, max_cycles=MAX_CYCLES)
    policy = make_policy(f"benchmarl:{trained}", env)
    assert isinstance(policy, BenchMARLPolicy)
    box = env.action_space("uav_0")
    obs, _ = env.reset(seed=0)
    first, again = policy.act(obs), policy.act(obs)
    assert all(np.array_equal(first[a], again[a]) for a in obs)
    assert not np.allclose(first["uav_0"], first["uav_1"])
    steps = 0
    while env.agents:
        actions = policy.act(obs)
        assert set(actions) == set(obs) and all(box.contains(a) for a in actions.values())
        obs, *_ = env.step(actions)
        steps += 1
    assert steps == MAX_CYCLES


def test_policy_checks_the_env_and_the_folder(trained: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="observation size"):
        BenchMARLPolicy(trained, formation_env.parallel_env(SCENARIO, neighbours=3))
    with pytest.raises(FileNotFoundError, match="train_benchmarl"):
        BenchMARLPolicy(tmp_path, formation_env.parallel_env(SCENARIO))


def test_task_specs_split_observation_state_and_infos() -> None:
    task = FormationTask("formation", {"scenario": SCENARIO, "max_cycles": MAX_CYCLES})
    env = task.get_env_fun(num_envs=4, continuous_actions=True, seed=0, device="cpu")()
    assert env.batch_size == torch.Size([4]) and task.max_steps(env) == MAX_CYCLES
    assert set(task.observation_spec(env)["uav"].keys()) == {"observation"}
    assert task.state_spec(env)["state"].shape == (7 + 4 * 8 + 1,)
    assert {"info", "cost"} <= set(task.info_spec(env)["uav"].keys())
    assert task.action_spec(env)["uav", "action"].shape == (8, 2)


def test_cost_penalty_task_shapes_the_reward_by_the_cost_and_nothing_else() -> None:
    from tensordict import TensorDict

    # d1 = 50 m: the UAVs start closer than that to their nearest other, so the cost is 1 everywhere
    kw = {"scenario": SCENARIO, "max_cycles": MAX_CYCLES, "reward_scale": 1e-3, "d1": 50.0}
    envs = [FormationTask("formation", {**kw, **extra}).get_env_fun(2, True, 0, "cpu")()
            for extra in ({}, {"cost_penalty": 50.0})]
    steps = []
    for env in envs:
        env.reset()
        action = TensorDict({"uav": TensorDict({"action": torch.zeros(2, 8, 2)}, batch_size=(2, 8))},
                            batch_size=(2,))
        steps.append(env.step(action)["next"])
    plain, shaped = steps
    cost = plain["uav", "cost"]
    assert torch.all(cost == 1.0) and torch.equal(shaped["uav", "cost"], cost)
    torch.testing.assert_close(shaped["uav", "reward"], plain["uav", "reward"] - 50.0 * 1e-3 * cost)
    torch.testing.assert_close(shaped["uav", "observation"], plain["uav", "observation"])
    with pytest.raises(ValueError, match="cost penalty"):
        FormationTask("formation", {**kw, "cost_penalty": -1.0}).get_env_fun(2, True, 0, "cpu")()


def test_the_reference_rows_settings_train_a_gaussian_policy_that_flies_inside_the_box(tmp_path: Path) -> None:
    run = _train(tmp_path, "mappo", "--no-tanh-normal", "--init-std", "2.0", "--cost-penalty", "1500",
                 "--gae-lambda", "0.95", "--critic-observations", "--critic-per-agent")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())["settings"]
    assert s["no_tanh_normal"] and s["init_std"] == 2.0 and s["cost_penalty"] == 1500.0 and s["critic_per_agent"]
    env = formation_env.parallel_env(SCENARIO, max_cycles=MAX_CYCLES)
    policy = make_policy(f"benchmarl:{tmp_path}", env)
    obs, _ = env.reset(seed=0)
    box = env.action_space("uav_0")
    actions = policy.act(obs)  # a Gaussian's mean is unbounded: clipped to the box, as the env clips
    assert all(box.contains(a) for a in actions.values())


def test_an_off_policy_algorithm_trains(tmp_path: Path) -> None:
    run = _train(tmp_path, "masac")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["frames"] == 320 and np.isfinite(s["final_eval_return"])
