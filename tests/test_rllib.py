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
