"""RLlib client: scripts/train_rllib.py trains one small PPO iteration on local Ray, and the
checkpoint flies the env through baselines.rllib_policy.RLlibPolicy and make_policy.

Needs the ``rllib`` extra (``make test-clients`` sets up .venv-clients with it)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
pytest.importorskip("torch")

import formation_env
from baselines.policies import make_policy
from baselines.rllib_policy import SETTINGS_FILE, RLlibPolicy, resolve_checkpoint

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "paper_passage"


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rllib")
    cmd = [sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--scenario", SCENARIO, "--iterations", "1",
           "--out", str(out), "--num-cpus", "1", "--train-batch-size", "200", "--minibatch-size", "100",
           "--num-epochs", "1", "--max-cycles", "50", "--net-arch", "32", "--seed", "3"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAY_DEDUP_LOGS": "0"}
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out


def test_training_writes_checkpoint_settings_and_progress(trained: Path) -> None:
    assert (trained / "checkpoint_000001" / "learner_group").is_dir()
    settings = json.loads((trained / SETTINGS_FILE).read_text())
    assert settings["env"] == {"scenario": SCENARIO, "weights": "default", "reward_scale": 1e-4, "max_cycles": 50}
    rows = [json.loads(line) for line in (trained / "progress.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["iteration"] == 1
    assert rows[0]["env_steps"] >= 200 and np.isfinite(rows[0]["vf_loss"])


def test_checkpoint_flies_the_env(trained: Path) -> None:
    env = formation_env.parallel_env(SCENARIO, max_cycles=30)
    policy = make_policy(f"rllib:{trained}", env)  # a training folder resolves to its newest checkpoint
    assert isinstance(policy, RLlibPolicy) and policy.checkpoint == resolve_checkpoint(trained)
    box = env.action_space("uav_0")
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    steps = 0
    while env.agents:
        actions = policy.act(obs)
        assert set(actions) == set(obs)
        for a in actions.values():
            assert a.shape == (2,) and a.dtype == np.float32 and box.contains(a)
        obs, *_ = env.step(actions)
        steps += 1
    assert steps == 30


def test_deterministic_actions_repeat_and_depend_on_the_observation(trained: Path) -> None:
    env = formation_env.parallel_env(SCENARIO)
    policy = RLlibPolicy(trained / "checkpoint_000001", env)
    obs, _ = env.reset(seed=1)
    first, again = policy.act(obs), policy.act(obs)
    assert all(np.array_equal(first[a], again[a]) for a in obs)
    assert not np.allclose(first["uav_0"], first["uav_1"])  # different UAVs see different things
    assert policy.act({}) == {}


def test_mismatched_env_and_bad_folders_are_named(trained: Path, tmp_path: Path) -> None:
    wider = formation_env.parallel_env(SCENARIO, neighbours=3)
    with pytest.raises(ValueError, match="observation size"):
        RLlibPolicy(trained, wider)
    env = formation_env.parallel_env(SCENARIO)
    with pytest.raises(FileNotFoundError, match="neither an RLlib algorithm checkpoint"):
        RLlibPolicy(tmp_path, env)
    bare = tmp_path / "copy"
    shutil.copytree(trained / "checkpoint_000001", bare / "checkpoint_000001")
    with pytest.raises(FileNotFoundError, match=SETTINGS_FILE):
        RLlibPolicy(bare, env)


def test_rllib_wrapper_renders() -> None:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    wrapped = ParallelPettingZooEnv(formation_env.parallel_env(SCENARIO, render_mode="rgb_array"))
    wrapped.reset(seed=0)
    frame = wrapped.render()  # RLlib passes its own render_mode positionally
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    wrapped.close()


# ---------------------------------------------- the vector route: native vector env per env runner
def _train_rllib_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("train_rllib", ROOT / "scripts" / "train_rllib.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_team_vector_env_is_the_vector_env_flattened() -> None:
    from formation_env.vector import FormationVectorEnv

    team = _train_rllib_module().make_team_vector_env({"scenario": SCENARIO, "max_cycles": 5, "num_envs": 3})
    ref = FormationVectorEnv(3, SCENARIO, max_cycles=5)
    obs, _ = team.reset(seed=4)
    obs_ref, _ = ref.reset(seed=4)
    assert team.single_observation_space.shape == (obs_ref.shape[1] * obs_ref.shape[2],)
    np.testing.assert_array_equal(obs, obs_ref.reshape(3, -1))
    u = np.random.default_rng(0).uniform(-1, 1, (3, 16)).astype(np.float32)
    obs, r, term, trunc, infos = team.step(u)
    obs_ref, r_ref, term_ref, trunc_ref, _ = ref.step(u.reshape(3, 8, 2))
    np.testing.assert_array_equal(obs, obs_ref.reshape(3, -1))
    np.testing.assert_allclose(r, r_ref.mean(1))
    assert infos == {} and (term == term_ref).all() and (trunc == trunc_ref).all()


def test_vector_route_trains_and_its_team_module_acts(tmp_path: Path) -> None:
    cmd = [sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--scenario", SCENARIO, "--iterations", "1",
           "--out", str(tmp_path), "--num-cpus", "1", "--route", "vector", "--envs-per-runner", "4",
           "--train-batch-size", "200", "--minibatch-size", "100", "--num-epochs", "1", "--max-cycles", "50",
           "--net-arch", "32", "--seed", "3"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAY_DEDUP_LOGS": "0"}
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    rows = [json.loads(line) for line in (tmp_path / "progress.jsonl").read_text().splitlines()]
    assert rows[0]["env_steps"] >= 200 and np.isfinite(rows[0]["vf_loss"])
    settings = json.loads((tmp_path / SETTINGS_FILE).read_text())
    assert settings["route"] == "vector" and settings["module_id"] == "default_policy"
    import torch
    from ray.rllib.core import Columns
    from ray.rllib.core.rl_module.rl_module import RLModule

    module = RLModule.from_checkpoint(resolve_checkpoint(tmp_path) / "learner_group" / "learner" / "rl_module"
                                      / "default_policy")
    one = formation_env.parallel_env(SCENARIO)
    obs, _ = one.reset(seed=0)
    team_obs = torch.from_numpy(np.concatenate([obs[a] for a in one.possible_agents])[None])
    out = module.forward_inference({Columns.OBS: team_obs})
    assert out[Columns.ACTION_DIST_INPUTS].shape == (1, 2 * 8 * 2)  # mean and log-std of every UAV's 2 inputs
    with pytest.raises(ValueError, match="observation size"):  # rllib:DIR flies per-UAV modules only
        RLlibPolicy(tmp_path, one)
