"""Imitation of the MPC into an SB3 actor, and the permutation-invariant slot encoder (short CPU runs)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium
import torch

from baselines.encoders import SlotEncoder
from baselines.imitation import ImitationSettings, collect, fit, learner_of, make_env, make_teacher, mean_action
from formation_env import FormationEnv
from formation_env.observation import NEIGHBOUR_BLOCK, block_offsets, observation_bounds

TINY = ImitationSettings(teacher="pursuit", scenario="paper_gathering", team_sizes=(3, 4), samples=120,
                         dagger_samples=60, epochs=3, batch_size=32, holdout=10)


def _space(cfg):
    lo, hi = observation_bounds(cfg)
    return gymnasium.spaces.Box(lo, hi, dtype=np.float32)


@pytest.fixture(scope="module")
def env():
    return FormationEnv("paper_passage", num_uavs=9, max_cycles=40)  # all 7 neighbour slots filled


@pytest.fixture(scope="module")
def observations(env):
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step({a: env.action_space(a).sample() * 0 for a in env.agents})
    return torch.as_tensor(np.stack([obs[a] for a in env.possible_agents]))


def test_slot_encoder_is_invariant_to_the_order_of_neighbour_slots(env, observations):
    torch.manual_seed(0)
    enc = SlotEncoder(_space(env.cfg), env.cfg.neighbours, env.cfg.obstacle_slots)
    o, w = block_offsets(env.cfg)
    x = observations.clone()
    slots = x[:, o:w].reshape(len(x), -1, NEIGHBOUR_BLOCK)
    shuffled = x.clone()
    shuffled[:, o:w] = slots[:, [4, 2, 0, 1, 3, 6, 5]].reshape(len(x), -1)
    assert not torch.equal(shuffled, x)
    torch.testing.assert_close(enc(shuffled), enc(x))
    assert enc(x).shape == (len(x), enc.features_dim)


def test_slot_encoder_ignores_empty_slots_but_not_present_ones(env, observations):
    torch.manual_seed(0)
    enc = SlotEncoder(_space(env.cfg), env.cfg.neighbours, env.cfg.obstacle_slots)
    o, _ = block_offsets(env.cfg)
    last = o + NEIGHBOUR_BLOCK * (env.cfg.neighbours - 1)
    emptied = observations.clone()
    emptied[:, last:last + NEIGHBOUR_BLOCK] = torch.tensor([0.3, -0.2, 0.1, 0.0, 0.0])  # absent: flag 0
    garbage = emptied.clone()
    garbage[:, last:last + 4] = torch.tensor([1.5, 1.0, -0.4, 0.7])
    torch.testing.assert_close(enc(garbage), enc(emptied))
    assert not torch.allclose(enc(emptied), enc(observations))


def test_slot_encoder_rejects_an_observation_too_short_for_its_slots():
    with pytest.raises(ValueError, match="cannot hold 30 neighbour"):
        SlotEncoder(gymnasium.spaces.Box(-1, 1, (40,), np.float32), neighbours=30, obstacle_slots=4)


def test_settings_name_the_bad_field():
    with pytest.raises(ValueError, match="learner_share"):
        ImitationSettings(learner_share=1.5)
    with pytest.raises(ValueError, match="team_sizes"):
        ImitationSettings(team_sizes=())
    with pytest.raises(ValueError, match="noise"):
        ImitationSettings(noise=float("nan"))


def test_teacher_margins_reach_the_mpc_teacher_and_nothing_else():
    env = FormationEnv("paper_gathering", num_uavs=3)
    wide = make_teacher(ImitationSettings(teacher_separation_margin=7.0, teacher_obstacle_margin=6.0), env)
    assert (wide.settings.separation_margin, wide.settings.obstacle_margin) == (7.0, 6.0)
    plain = make_teacher(ImitationSettings(), env).settings
    assert (plain.separation_margin, plain.obstacle_margin) == (3.0, 2.0)
    assert make_teacher(ImitationSettings(teacher_obstacle_margin=4.0), env).settings.separation_margin == 3.0
    with pytest.raises(ValueError, match="mpc teacher only"):
        ImitationSettings(teacher="pursuit", teacher_separation_margin=7.0)
    with pytest.raises(ValueError, match="teacher_obstacle_margin"):
        ImitationSettings(teacher_obstacle_margin=-1.0)


def test_every_family_scenario_draws_from_the_imitation_layouts_a_fixed_one_has_none():
    assert make_env(ImitationSettings(scenario="broad", layouts=7), 4).scenario.random_pool == range(7)
    assert make_env(ImitationSettings(scenario="random", layouts=5), 4).scenario.random_pool == range(5)
    assert not make_env(ImitationSettings(scenario="paper_passage"), 4).scenario.random_pool


def test_collect_labels_every_agent_step_with_the_teacher_and_is_seeded():
    o1, a1, _, st = collect(TINY, 120, seed=5)
    o2, a2, _, _ = collect(TINY, 120, seed=5)
    assert len(o1) == len(a1) == st["agent_steps"] >= 120
    assert o1.shape[1] == FormationEnv("paper_gathering", num_uavs=3).observation_space("uav_0").shape[0]
    assert np.all(np.abs(a1) <= 1.0) and a1.std() > 0
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(a1, a2)
    o3, _, _, _ = collect(TINY, 120, seed=6)
    assert not np.array_equal(o1[:50], o3[:50])


def test_learner_share_one_flies_the_learner_and_labels_stay_the_teachers():
    from baselines.policies import PursuitPolicy
    from baselines.sb3_policy import ActionScaling

    zero = lambda x: np.zeros((len(x), 2), np.float32)  # noqa: E731
    s = ImitationSettings(**{**TINY.__dict__, "learner_share": 1.0, "noise": 0.0, "team_sizes": (3,)})
    o_learner, a_learner, _, _ = collect(s, 60, seed=1, learner=zero)
    o_teacher, _, _, _ = collect(s, 60, seed=1)
    # same first observations (same resets), then the flights differ
    np.testing.assert_array_equal(o_learner[:3], o_teacher[:3])
    assert not np.array_equal(o_learner, o_teacher[:len(o_learner)])
    # the labels on the learner's states are the (stateless) pursuit teacher's actions there
    env = FormationEnv("paper_gathering", num_uavs=3)
    box = env.action_space("uav_0")
    want = ActionScaling(box.low, box.high).to_normalized(PursuitPolicy(env.cfg, 3).act_batch(o_learner))
    np.testing.assert_allclose(a_learner, want, atol=1e-6)


def test_fit_drives_the_actor_mean_to_the_teacher_actions():
    from stable_baselines3 import PPO

    from baselines.training import make_vector_vec_env

    vec = make_vector_vec_env("paper_gathering", n_envs=1, seed=0, env_kwargs={"num_uavs": 3})
    model = PPO("MlpPolicy", vec, device="cpu", seed=0, n_steps=8, batch_size=8,
                policy_kwargs={"features_extractor_class": SlotEncoder, "share_features_extractor": False,
                               "net_arch": [64, 64]})
    obs, act, _, _ = collect(TINY, 400, seed=2)
    critic_before = [p.detach().clone() for p in model.policy.value_net.parameters()]
    critic_all = [p.detach().clone() for p in critic_parameters(model.policy)]
    before = float(((mean_action(model.policy, torch.as_tensor(obs)) - torch.as_tensor(act)) ** 2).mean())
    s = ImitationSettings(**{**TINY.__dict__, "epochs": 30, "batch_size": 64, "holdout": 40})
    rows = fit(model.policy, obs, act, s, seed=0, log=lambda _: None)
    after = float(((torch.as_tensor(learner_of(model.policy)(obs)) - torch.as_tensor(act)) ** 2).mean())
    assert after < 0.5 * before
    assert rows[-1]["train_mse"] < rows[0]["train_mse"]
    for p, q in zip(model.policy.value_net.parameters(), critic_before, strict=True):
        torch.testing.assert_close(p, q)  # the critic is not touched
    for p, q in zip(critic_parameters(model.policy), critic_all, strict=True):
        torch.testing.assert_close(p, q)


def test_collect_records_the_observed_nearest_distance_and_close_samples_weigh_more():
    from baselines.imitation import sample_weights
    from formation_env.observation import decode_observation

    obs, _, near, _ = collect(TINY, 200, seed=3)
    cfg = FormationEnv("paper_gathering", num_uavs=3).cfg
    nearest_seen = np.linalg.norm(decode_observation(obs, cfg)["others"][:, 0], axis=-1)
    np.testing.assert_allclose(near, nearest_seen, rtol=1e-3)  # the distance of the labelled state
    assert sample_weights(TINY, near) is None  # close_weight 1: plain MSE
    s = ImitationSettings(**{**TINY.__dict__, "close_weight": 5.0, "close_distance": float(np.median(near))})
    w = sample_weights(s, near)
    assert set(np.unique(w)) == {1.0, 5.0} and np.all((w == 5.0) == (near < s.close_distance))
    with pytest.raises(ValueError, match="close_weight"):
        ImitationSettings(close_weight=0.0)


def test_weighted_fit_fits_the_heavy_samples_better():
    from stable_baselines3 import PPO

    from baselines.training import make_vector_vec_env

    obs, act, _, _ = collect(TINY, 400, seed=2)
    heavy = np.arange(len(obs)) % 2 == 0
    act = np.where(heavy[:, None], act, -act)  # contradictory labels on the light half
    s = ImitationSettings(**{**TINY.__dict__, "epochs": 20, "batch_size": 64, "holdout": 40})
    errs = []
    for w in (None, np.where(heavy, 20.0, 1.0).astype(np.float32)):
        vec = make_vector_vec_env("paper_gathering", n_envs=1, seed=0, env_kwargs={"num_uavs": 3})
        model = PPO("MlpPolicy", vec, device="cpu", seed=0, n_steps=8, batch_size=8)
        fit(model.policy, obs, act, s, seed=0, log=lambda _: None, weights=w)
        errs.append(float(((learner_of(model.policy)(obs[heavy]) - act[heavy]) ** 2).mean()))
    assert errs[1] < 0.5 * errs[0]


def _short_settings(**changes):
    from baselines.training import PPOSettings, TrainSettings

    base = TrainSettings(scenario="paper_gathering", timesteps=0, n_envs=2, max_cycles=24, eval_max_cycles=24,
                         env_kwargs={"num_uavs": 3}, ppo=PPOSettings(n_steps=16, batch_size=64, n_epochs=2,
                                                                      encoder="slots", activation="relu"),
                         progress_bar=False, verbose=0, log_formats=("csv",), eval_every=0, checkpoint_every=0,
                         imitation=TINY)
    return base.replace(**changes)


def test_train_with_imitation_only_saves_a_model_that_loads_with_its_encoder(tmp_path):
    import json

    from baselines.sb3_policy import SB3Policy
    from baselines.training import IMITATION_FILE, train

    r = train(_short_settings(), tmp_path)
    report = json.loads((tmp_path / IMITATION_FILE).read_text())
    assert [x["agent_steps"] for x in report["rounds"]] == r.summary["imitation_agent_steps"]
    assert len(report["rounds"]) == TINY.dagger_rounds + 1 and r.timesteps == 0
    assert all(np.isfinite(x["eval"]["return_mean"]) and x["eval"]["steps"] == 24 for x in report["rounds"])
    assert (tmp_path / "imitation_curve.png").stat().st_size > 0
    obs, _, _, _ = collect(TINY, 30, seed=9)
    loaded = SB3Policy(tmp_path / "model.zip")
    assert isinstance(loaded.model.policy.pi_features_extractor, SlotEncoder)
    got = loaded.act({f"uav_{i}": o for i, o in enumerate(obs[:3])})
    want = loaded.scaling.to_env(learner_of(r.model.policy)(obs[:3]))
    np.testing.assert_allclose(np.stack(list(got.values())), want, rtol=1e-5, atol=1e-6)


def critic_parameters(policy):
    return [policy.log_std, *policy.value_net.parameters(), *policy.mlp_extractor.value_net.parameters(),
            *policy.vf_features_extractor.parameters()]


def test_actor_parameters_include_a_shared_extractor():
    from stable_baselines3 import PPO

    from baselines.imitation import actor_parameters
    from baselines.training import make_vector_vec_env

    vec = make_vector_vec_env("paper_gathering", n_envs=1, seed=0, env_kwargs={"num_uavs": 3})
    for share in (True, False):
        model = PPO("MlpPolicy", vec, device="cpu", n_steps=8, batch_size=8, policy_kwargs={
            "features_extractor_class": SlotEncoder, "share_features_extractor": share})
        ids = {id(p) for p in actor_parameters(model.policy)}
        assert {id(p) for p in model.policy.pi_features_extractor.parameters()} <= ids
        assert id(model.policy.log_std) not in ids
        assert not ids & {id(p) for p in model.policy.value_net.parameters()}


def test_actor_warmup_of_one_rollout_freezes_the_first_update(tmp_path):
    from baselines.imitation import actor_parameters
    from baselines.training import make_model, make_vector_vec_env, train

    s = _short_settings(imitation=None, timesteps=96, actor_warmup=96)  # one rollout: 16 steps x 2 envs x 3 UAVs
    torch.manual_seed(0)
    init = make_model(s, make_vector_vec_env(s.scenario, s.n_envs, s.seed, s.max_cycles, s.env_kwargs))
    r = train(s, tmp_path)
    assert r.timesteps == 96
    assert all(torch.equal(p, q) for p, q in zip(actor_parameters(r.model.policy), actor_parameters(init.policy),
                                                 strict=True))
    assert all(p.requires_grad for p in actor_parameters(r.model.policy))  # unfrozen after training


def test_actor_warmup_trains_the_critic_only(tmp_path):
    from baselines.imitation import actor_parameters
    from baselines.training import make_model, make_vector_vec_env, train

    s = _short_settings(imitation=None, timesteps=192, actor_warmup=10_000)
    torch.manual_seed(0)
    init = make_model(s, make_vector_vec_env(s.scenario, s.n_envs, s.seed, s.max_cycles, s.env_kwargs))
    r = train(s, tmp_path)
    same = [torch.equal(p, q) for p, q in zip(actor_parameters(r.model.policy), actor_parameters(init.policy),
                                               strict=True)]
    assert all(same)
    assert not torch.equal(r.model.policy.value_net.weight, init.policy.value_net.weight)
    r2 = train(s.replace(actor_warmup=0), tmp_path / "b")
    assert not all(torch.equal(p, q) for p, q in zip(actor_parameters(r2.model.policy),
                                                     actor_parameters(init.policy), strict=True))


def test_imitation_settings_survive_replace_and_to_dict():
    s = _short_settings()
    t = s.replace(imitation={"dagger_rounds": 0, "team_sizes": [5, 7]})
    assert t.imitation.dagger_rounds == 0 and t.imitation.team_sizes == (5, 7) and t.imitation.teacher == "pursuit"
    d = t.to_dict()
    assert d["imitation"]["team_sizes"] == [5, 7] and d["imitation"]["scenario"] == "paper_gathering"
    with pytest.raises(ValueError, match="imitation must be an ImitationSettings"):
        s.replace(imitation="mpc")


def test_cli_imitation_flags(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "train_sb3.py"
    spec = importlib.util.spec_from_file_location("train_sb3_cli", path)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    args = cli._parser().parse_args(["--imitate", "mpc", "--team-sizes", "4,9", "--dagger-rounds", "3",
                                     "--timesteps", "0", "--encoder", "slots", "--activation", "relu",
                                     "--random-pool", "50"])
    s = cli.settings_from_args(args)
    assert s.imitation.team_sizes == (4, 9) and s.imitation.dagger_rounds == 3 and s.timesteps == 0
    assert s.ppo.encoder == "slots" and s.env_kwargs["random_pool"] == range(50)
    for bad, msg in ((["--dagger-rounds", "3"], "--dagger-rounds need --imitate"),
                     (["--random-pool", "0"], "--random-pool must be >= 1"),
                     (["--imitate", "mpc", "--team-sizes", "1"], "imitation flags: .*team_sizes")):
        with pytest.raises(ValueError, match=msg):
            cli.settings_from_args(cli._parser().parse_args(bad))
    with pytest.raises(SystemExit) as e:  # not integers: refused while parsing
        cli._parser().parse_args(["--imitate", "mpc", "--team-sizes", "a"])
    assert e.value.code == 2 and "argument --team-sizes: must be comma-separated integers" in capsys.readouterr().err


@pytest.mark.parametrize("model", ["ppo_formation", "imitation_broad"])
def test_shipped_model_flies_an_unseen_team_size_without_cost(model):
    """A shipped model (an imitation of mpc trained without 10-UAV teams) on the passage's first 150 steps."""
    from pathlib import Path

    from baselines.sb3_policy import SB3Policy

    path = Path(__file__).resolve().parents[1] / "baselines" / "models" / model / "model.zip"
    policy = SB3Policy(path)
    env = FormationEnv("paper_passage", num_uavs=10, max_cycles=150)
    obs, _ = env.reset(seed=0)
    cost, reward, steps = 0.0, 0.0, 0
    while env.agents:
        obs, rew, _, _, info = env.step(policy.act(obs))
        cost += sum(i["cost"] for i in info.values())
        reward += sum(rew.values())
        steps += 1
    assert steps == 150 and cost == 0.0
    assert reward / (10 * steps) > 0.0  # on average inside the ellipse (J_t < 0 dominates)
