"""PPO training through SuperSuit, the SB3 policy loader and reproducibility (short runs, CPU)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

import torch
from pettingzoo.test import parallel_api_test

from baselines.policies import policy_factory
from baselines.sb3_policy import SETTINGS_FILE, ActionScaling, SB3Policy
from baselines.training import RolloutRecorder, ScaledActionEnv, make_vec_env, train
from formation_env.env import FormationEnv
from formation_env.evaluation import EPISODE_METRICS, evaluate
from formation_env.policy import Policy

SCEN = "paper_gathering"  # seeded scattered starts: the first observations depend on the seed
SHORT = {"n_envs": 1, "num_cpus": 0, "max_cycles": 24, "n_steps": 32, "batch_size": 128, "n_epochs": 2,
         "progress_bar": False, "verbose": 0, "eval_max_cycles": 24}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    rec = RolloutRecorder()
    r = train(SCEN, timesteps=512, out=out, seed=0, eval_every=256, checkpoint_every=256, callbacks=[rec], **SHORT)
    return r, rec


def test_train_writes_model_settings_and_logs(trained):
    r, _ = trained
    out = r.out
    assert r.timesteps == 512
    for name in ("model.zip", SETTINGS_FILE, "best_model.zip", "progress.csv", "monitor.csv", "evaluations.json"):
        assert (out / name).is_file(), name
    assert sorted(p.name for p in (out / "checkpoints").glob("*.zip")) == ["ppo_256_steps.zip", "ppo_512_steps.zip"]
    settings = json.loads((out / SETTINGS_FILE).read_text())
    env = FormationEnv(SCEN)
    u_max = env.action_space("uav_0").high
    np.testing.assert_allclose(settings["action_scaling"]["high"], u_max)
    np.testing.assert_allclose(settings["action_scaling"]["low"], -u_max)
    header = (out / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("eval/return_mean", "eval/inside_fraction", "eval/separation_violations", "time/fps"):
        assert key in header
    evals = json.loads((out / "evaluations.json").read_text())
    assert [e["timesteps"] for e in evals] == [256, 512]
    assert r.fps > 0 and r.env_share is not None and 0 < r.env_share < 1


def test_evaluate_loads_sb3_model(trained, tmp_path):
    r, _ = trained
    for path in (r.model_path, r.out / "checkpoints" / "ppo_256_steps.zip"):
        res = evaluate(policy_factory(f"sb3:{path}"), SCEN, episodes=1, seed=0, out=tmp_path / path.stem,
                       plots=False, max_cycles=24)
        ep = res["episodes"][0]
        assert set(EPISODE_METRICS) <= set(ep)
        assert ep["steps"] == 24
        assert {"return_mean", "inside_fraction", "separation_violations"} <= set(res["summary"])
        assert (tmp_path / path.stem / "metrics.json").is_file()


def test_sb3_policy_obeys_policy_interface(trained):
    r, _ = trained
    policy = SB3Policy(r.model_path)
    assert isinstance(policy, Policy)
    env = FormationEnv(SCEN, max_cycles=24)
    obs, _ = env.reset(seed=1)
    policy.reset(1)
    box = env.action_space("uav_0")
    for _ in range(3):
        act = policy.act(obs)
        assert set(act) == set(env.agents)
        for a in act.values():
            assert isinstance(a, np.ndarray) and a.dtype == np.float32 and a.shape == (2,)
            assert np.all(a >= box.low) and np.all(a <= box.high)
        obs, *_ = env.step(act)
    sub = {a: obs[a] for a in ["uav_3", "uav_1"]}
    assert list(policy.act(sub)) == ["uav_3", "uav_1"]
    assert policy.act({}) == {}
    again = SB3Policy(r.model_path)  # deterministic: same observation, same action
    np.testing.assert_array_equal(again.act(sub)["uav_3"], policy.act(sub)["uav_3"])
    with pytest.raises(ValueError, match="observation size"):
        policy.act({"uav_0": np.zeros(5, np.float32)})


def test_reproducible_for_a_seed(trained, tmp_path):
    r0, rec0 = trained
    rec1 = RolloutRecorder()
    r1 = train(SCEN, timesteps=512, out=tmp_path / "again", seed=0, eval_every=0, checkpoint_every=0,
               callbacks=[rec1], save=False, **SHORT)
    a, b = rec0.rollouts[0], rec1.rollouts[0]
    for k in ("observations", "actions", "rewards"):
        np.testing.assert_array_equal(a[k], b[k])
    s0, s1 = r0.model.policy.state_dict(), r1.model.policy.state_dict()
    assert s0.keys() == s1.keys()
    assert all(torch.equal(s0[k], s1[k]) for k in s0)

    rec2 = RolloutRecorder()
    train(SCEN, timesteps=256, out=tmp_path / "other", seed=1, eval_every=0, checkpoint_every=0, callbacks=[rec2],
          save=False, **SHORT)
    assert not np.array_equal(a["observations"][0], rec2.rollouts[0]["observations"][0])


def test_vec_env_copies_get_distinct_seeds_for_any_num_cpus():
    first = {}
    for cpus in (0, 2):
        vec, _ = make_vec_env(SCEN, n_envs=2, num_cpus=cpus, seed=5, max_cycles=24)
        try:
            first[cpus] = vec.reset()  # continues the generators seeded with 5 and 6
        finally:
            vec.close()
    np.testing.assert_array_equal(first[0], first[2])
    assert first[0].shape[0] == 16
    assert not np.array_equal(first[0][:8], first[0][8:])  # the two copies differ


def test_scaled_action_env():
    env = ScaledActionEnv(FormationEnv(SCEN, max_cycles=20))
    parallel_api_test(env, num_cycles=25)
    s = env.scaling
    np.testing.assert_allclose(s.to_env([[-1, -1], [1, 1], [0, 0], [3, -3]]),
                               [s.low, s.high, (s.low + s.high) / 2, [s.high[0], s.low[1]]], rtol=1e-6)
    np.testing.assert_allclose(s.to_normalized(s.to_env([0.25, -0.5])), [0.25, -0.5], rtol=1e-6)
    with pytest.raises(ValueError):
        ActionScaling([1.0, 0.0], [0.0, 1.0])
