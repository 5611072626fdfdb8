"""SB3 training: the vector-env adapter, PPO through it and through SuperSuit, the loader, seeding (short CPU runs)."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.callbacks import BaseCallback

from baselines.imitation import ImitationSettings
from baselines.learned import check_observation_layout
from baselines.policies import policy_factory
from baselines.sb3_policy import SETTINGS_FILE, ActionScaling, SB3Policy
from baselines.sb3_vec import SB3VecEnv
from baselines.training import SUMMARY_FILE, PPOSettings, ScaledActionEnv, TrainSettings, make_supersuit_vec_env, train
from formation_env import FormationEnv
from formation_env.evaluation import EPISODE_METRICS, evaluate
from formation_env.policy import Policy

SCEN = "paper_gathering"  # seeded scattered starts: the first observations depend on the seed
SHORT = TrainSettings(scenario=SCEN, timesteps=512, n_envs=2, max_cycles=24, eval_max_cycles=24,
                      ppo=PPOSettings(n_steps=16, batch_size=128, n_epochs=2), progress_bar=False, verbose=0,
                      log_formats=("csv",), eval_every=256, checkpoint_every=256)


class RolloutRecorder(BaseCallback):
    """Keeps a copy of the first ``n`` rollouts' observations, actions and rewards."""

    def __init__(self, n: int = 1) -> None:
        super().__init__(0)
        self.n = n
        self.rollouts: list[dict[str, np.ndarray]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if len(self.rollouts) < self.n:
            buf = self.model.rollout_buffer
            self.rollouts.append({"observations": buf.observations.copy(), "actions": buf.actions.copy(),
                                  "rewards": buf.rewards.copy()})


class StandInVectorEnv(gymnasium.vector.VectorEnv):
    """B sub-envs x N agents of a 1-d walk: obs = (position, step / T), reward = -|position|,
    cost = 1 when |position| > 1, terminated when |position| > 3, truncated at T steps; next-step autoreset."""

    def __init__(self, num_envs: int, n: int = 3, max_cycles: int = 5) -> None:
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        self.num_envs, self.n, self.T = num_envs, n, max_cycles
        self.single_observation_space = gymnasium.spaces.Box(-10.0, 10.0, (n, 2), np.float32)
        self.single_action_space = gymnasium.spaces.Box(np.tile([-2.0, -0.5], (n, 1)), np.tile([2.0, 0.5], (n, 1)),
                                                        dtype=np.float32)
        self.rngs = [np.random.default_rng(k) for k in range(num_envs)]
        self.x = np.zeros((num_envs, n))
        self.t = np.zeros(num_envs, int)
        self.pending = np.zeros(num_envs, bool)
        self.last_actions = None

    def _reset_one(self, b: int) -> None:
        self.x[b] = self.rngs[b].uniform(-1, 1, self.n)
        self.t[b] = 0
        self.pending[b] = False

    def _obs(self) -> np.ndarray:
        return np.stack([self.x, np.broadcast_to(self.t[:, None] / self.T, self.x.shape)], -1).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        mask = (options or {}).get("reset_mask", np.ones(self.num_envs, bool))
        for b in np.flatnonzero(mask):
            if seed is not None:
                self.rngs[b] = np.random.default_rng(seed + b)
            self._reset_one(b)
        return self._obs(), {"cost": np.zeros((self.num_envs, self.n))}

    def step(self, actions):
        self.last_actions = np.array(actions)
        pending = self.pending.copy()
        self.x += 0.5 * actions[..., 0] + actions[..., 1]
        self.t += 1
        for b in np.flatnonzero(pending):
            self._reset_one(b)
        term = np.any(np.abs(self.x) > 3, axis=1) & ~pending
        trunc = (self.t >= self.T) & ~term & ~pending
        self.pending = term | trunc
        self.last_term = term
        rew = np.where(pending[:, None], 0.0, -np.abs(self.x))
        cost = np.where(pending[:, None], 0.0, (np.abs(self.x) > 1).astype(float))
        return self._obs(), rew, term, trunc, {"cost": cost}


# ---------------------------------------------------------------------------
# The adapter
# ---------------------------------------------------------------------------

def test_adapter_contract_on_stand_in():
    venv = StandInVectorEnv(4, n=3, max_cycles=5)
    vec = SB3VecEnv(venv, cost_penalty=0.5)
    assert vec.num_envs == 12 and vec.observation_space.shape == (2,) and vec.action_space.shape == (2,)
    np.testing.assert_array_equal(vec.action_space.low, [-1, -1])
    vec.seed(7)
    obs = vec.reset()
    assert obs.shape == (12, 2) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[3:6, 0], np.random.default_rng(8).uniform(-1, 1, 3).astype(np.float32))
    rng = np.random.default_rng(0)
    ep_cost = np.zeros(12)
    ep_ret = np.zeros(12)
    seen_trunc = seen_term = False
    for _ in range(12):
        a = rng.uniform(-1.2, 1.2, (12, 2)).astype(np.float32)
        obs, rew, dones, infos = vec.step(a)
        np.testing.assert_allclose(venv.last_actions, ActionScaling(venv.single_action_space.low[0],
                                                                    venv.single_action_space.high[0]).to_env(
                                                                        a.reshape(4, 3, 2)))
        assert obs.shape == (12, 2) and rew.shape == (12,) and rew.dtype == np.float32 and dones.dtype == bool
        assert len(infos) == 12 and all(vec.observation_space.contains(o) for o in obs)
        cost = vec.last_infos["cost"].reshape(-1)
        ep_cost += cost
        ep_ret += rew + 0.5 * cost
        assert not venv.pending.any()  # finished sub-envs were reset in the same call, as SB3 expects
        for k in np.flatnonzero(dones):
            info = infos[k]
            assert info["terminal_observation"].shape == (2,)
            assert info["TimeLimit.truncated"] == (not venv.last_term[k // 3])
            assert obs[k, 1] == 0.0  # the reset observation
            assert info["cost"] == pytest.approx(ep_cost[k]) and info["raw_return"] == pytest.approx(ep_ret[k])
            ep_cost[k] = ep_ret[k] = 0.0
        assert np.all(dones.reshape(4, 3) == dones.reshape(4, 3)[:, :1])  # a sub-env ends for all its agents
        seen_trunc = seen_trunc or any(infos[k]["TimeLimit.truncated"] for k in np.flatnonzero(dones))
        seen_term = seen_term or venv.last_term.any()
    assert seen_trunc and seen_term


def test_adapter_rejects_bad_input():
    with pytest.raises(ValueError, match="cost_penalty"):
        SB3VecEnv(StandInVectorEnv(2), cost_penalty=-1)
    venv = StandInVectorEnv(2)
    venv.single_action_space = gymnasium.spaces.Box(np.array([[-1, -1], [-2, -2], [-1, -1]], np.float32), 2.0)
    with pytest.raises(ValueError, match="differ between agents"):
        SB3VecEnv(venv)
    with pytest.raises(RuntimeError, match="step_async"):
        SB3VecEnv(StandInVectorEnv(2)).step_wait()


def test_adapter_over_vector_env_matches_parallel_envs_across_resets():
    from formation_env.vector import FormationVectorEnv

    B, T = 2, 10
    vec = SB3VecEnv(FormationVectorEnv(B, scenario=SCEN, max_cycles=T), cost_penalty=2.0)
    envs = [FormationEnv(SCEN, max_cycles=T) for _ in range(B)]
    vec.seed(3)
    obs = vec.reset()
    ref = [e.reset(seed=3 + k)[0] for k, e in enumerate(envs)]
    N = envs[0].num_uavs
    rng = np.random.default_rng(0)
    for step in range(2 * T + 3):  # two resets per sub-env
        for k in range(B):
            np.testing.assert_array_equal(obs[k * N:(k + 1) * N], np.stack([ref[k][a] for a in envs[k].agents]))
        a = rng.uniform(-1, 1, (B * N, 2)).astype(np.float32)
        obs, rew, dones, infos = vec.step(a)
        for k, e in enumerate(envs):
            u = vec.scaling.to_env(a[k * N:(k + 1) * N])
            ref[k], r, term, trunc, inf = e.step({ag: u[i] for i, ag in enumerate(e.agents)})
            want = [r[ag] - 2.0 * inf[ag]["cost"] for ag in e.possible_agents]
            np.testing.assert_allclose(rew[k * N:(k + 1) * N], want, rtol=1e-6, atol=1e-6)
            ended = any(term.values()) or any(trunc.values())
            assert dones[k * N:(k + 1) * N].tolist() == [ended] * N, step
            if ended:
                last = np.stack([ref[k][ag] for ag in e.possible_agents])
                np.testing.assert_array_equal(np.stack([infos[k * N + i]["terminal_observation"]
                                                        for i in range(N)]), last)
                assert infos[k * N]["TimeLimit.truncated"] == (not any(term.values()))
                ref[k], _ = e.reset()  # no seed: the generator continues, as in the vector env


# ---------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------

def test_settings_validation_names_the_field():
    with pytest.raises(ValueError, match="backend"):
        TrainSettings(backend="gpu")
    with pytest.raises(ValueError, match="n_envs"):
        TrainSettings(n_envs=0)
    with pytest.raises(ValueError, match="cost_penalty"):
        TrainSettings(cost_penalty=float("nan"))
    with pytest.raises(ValueError, match=r"ppo\.gamma"):
        PPOSettings(gamma=1.5)
    with pytest.raises(ValueError, match="num_cpus"):
        TrainSettings(num_cpus=2)
    s = SHORT.replace(ppo={"n_epochs": 3}, seed=4)
    assert s.ppo.n_epochs == 3 and s.ppo.n_steps == SHORT.ppo.n_steps and s.seed == 4


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    pytest.importorskip("formation_env.vector")
    out = tmp_path_factory.mktemp("ppo")
    rec = RolloutRecorder()
    return train(SHORT.replace(cost_penalty=1.0), out, callbacks=[rec]), rec


def test_train_writes_model_settings_summary_and_logs(trained):
    r, _ = trained
    out = r.out
    assert r.timesteps == 512
    for name in ("model.zip", SETTINGS_FILE, SUMMARY_FILE, "best_model.zip", "progress.csv", "monitor.csv",
                 "evaluations.json"):
        assert (out / name).is_file(), name
    assert sorted(p.name for p in (out / "checkpoints").glob("*.zip")) == ["ppo_256_steps.zip", "ppo_512_steps.zip"]
    settings = json.loads((out / SETTINGS_FILE).read_text())
    u_max = FormationEnv(SCEN).action_space("uav_0").high
    np.testing.assert_allclose(settings["action_scaling"]["high"], u_max)
    np.testing.assert_allclose(settings["action_scaling"]["low"], -u_max)
    assert settings["training"]["cost_penalty"] == 1.0 and settings["training"]["backend"] == "vector"
    header = (out / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("eval/return_mean", "eval/cost", "eval/separation_violations", "time/fps", "rollout/ep_cost_mean"):
        assert key in header
    assert [e["timesteps"] for e in json.loads((out / "evaluations.json").read_text())] == [256, 512]
    summary = json.loads((out / SUMMARY_FILE).read_text())
    assert summary["timesteps"] == 512 and summary["agent_steps_per_s"] > 0 and 0 < summary["env_share"] < 1
    assert "cost,raw_return" in (out / "monitor.csv").read_text().splitlines()[1]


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


@pytest.mark.parametrize("num_uavs", [8, 5])
def test_sb3_policy_obeys_policy_interface_for_any_team_size(trained, num_uavs):
    r, _ = trained
    policy = SB3Policy(r.model_path)
    assert isinstance(policy, Policy)
    env = FormationEnv(SCEN, max_cycles=24, num_uavs=num_uavs)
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
    quiet = {"eval_every": 0, "checkpoint_every": 0, "cost_penalty": 1.0}
    rec1 = RolloutRecorder()
    r1 = train(SHORT.replace(**quiet), tmp_path / "again", callbacks=[rec1], save=False)
    a, b = rec0.rollouts[0], rec1.rollouts[0]
    for k in ("observations", "actions", "rewards"):
        np.testing.assert_array_equal(a[k], b[k])
    s0, s1 = r0.model.policy.state_dict(), r1.model.policy.state_dict()
    assert s0.keys() == s1.keys()
    assert all(torch.equal(s0[k], s1[k]) for k in s0)

    rec2 = RolloutRecorder()
    train(SHORT.replace(timesteps=256, seed=1, **quiet), tmp_path / "other", callbacks=[rec2], save=False)
    assert not np.array_equal(a["observations"][0], rec2.rollouts[0]["observations"][0])


# ---------------------------------------------------------------------------
# The SuperSuit path (an option)
# ---------------------------------------------------------------------------

def test_supersuit_backend_trains(tmp_path):
    pytest.importorskip("supersuit")
    r = train(SHORT.replace(backend="supersuit", n_envs=1, timesteps=256, eval_every=0, checkpoint_every=0),
              tmp_path)
    assert r.timesteps == 256 and (tmp_path / "model.zip").is_file() and 0 < r.env_share < 1


def test_supersuit_copies_get_distinct_seeds_for_any_num_cpus():
    pytest.importorskip("supersuit")
    first = {}
    for cpus in (0, 2):
        vec, _ = make_supersuit_vec_env(SCEN, n_envs=2, num_cpus=cpus, seed=5, max_cycles=24)
        try:
            first[cpus] = vec.reset()  # the first reset of copy k is seeded 5 + k
        finally:
            vec.close()
    np.testing.assert_array_equal(first[0], first[2])
    assert first[0].shape[0] == 16
    assert not np.array_equal(first[0][:8], first[0][8:])  # the two copies differ


def test_scaled_action_env():
    from pettingzoo.test import parallel_api_test

    env = ScaledActionEnv(FormationEnv(SCEN, max_cycles=20))
    parallel_api_test(env, num_cycles=25)
    s = env.scaling
    np.testing.assert_allclose(s.to_env([[-1, -1], [1, 1], [0, 0], [3, -3]]),
                               [s.low, s.high, (s.low + s.high) / 2, [s.high[0], s.low[1]]], rtol=1e-6)
    np.testing.assert_allclose(s.to_normalized(s.to_env([0.25, -0.5])), [0.25, -0.5], rtol=1e-6)
    with pytest.raises(ValueError):
        ActionScaling([1.0, 0.0], [0.0, 1.0])


def test_cli_builds_settings_and_rejects_bad_arguments(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "train_sb3.py"
    spec = importlib.util.spec_from_file_location("train_sb3", path)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    args = cli._parser().parse_args(["--scenario", SCEN, "--n-envs", "3", "--cost-penalty", "2", "--net-arch", "32,16",
                                     "--n-epochs", "4", "--time-budget", "1.5", "--quiet"])
    s = cli.settings_from_args(args)
    assert (s.scenario, s.n_envs, s.cost_penalty, s.time_budget_s) == (SCEN, 3, 2.0, 90.0)
    assert s.ppo.net_arch == (32, 16) and s.ppo.n_epochs == 4 and "stdout" not in s.log_formats
    for bad in (["--net-arch", "a,b"], ["--n-envs", "0"], ["--cost-penalty", "-1"], ["--backend", "x"]):
        with pytest.raises(SystemExit) as e:
            cli.main([*bad, "--out", str(tmp_path)])
        assert e.value.code == 2


# ---------------------------------------------------------------------------
# The observation layout a model records
# ---------------------------------------------------------------------------

def test_saved_model_records_its_layout_and_rejects_another(trained):
    from formation_env.observation import observation_labels

    r, _ = trained
    settings = json.loads((r.out / SETTINGS_FILE).read_text())
    cfg = FormationEnv(SCEN).cfg
    assert settings["observation_layout"] == observation_labels(cfg)
    SB3Policy(r.model_path, env=FormationEnv(SCEN, num_uavs=5))  # same layout, other team size: accepted
    with pytest.raises(ValueError, match=r"observation layout differs .* only in the model: o3\.dx, o3\.dy"):
        SB3Policy(r.model_path, env=FormationEnv(SCEN, neighbours=3))
    layout = settings["observation_layout"]
    moved = [layout[0], *layout[2:], "extra"]  # same size, s0.x_c dropped
    with pytest.raises(ValueError, match=r"entry 1 \('s0\.y_c' there, 's0\.x_c' here\); only in the model: extra; "
                                         r"only here: s0\.x_c"):
        check_observation_layout(moved, cfg, "that model")


def test_a_model_without_a_layout_record_is_checked_by_size():
    """The shipped model predates the record: it loads, and a different observation size is refused."""
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "baselines" / "models" / "ppo_formation" / "model.zip"
    assert "observation_layout" not in json.loads((shipped.parent / SETTINGS_FILE).read_text())
    policy = SB3Policy(shipped, env=FormationEnv("paper_passage"))
    assert policy.obs_dim == FormationEnv("paper_passage").observation_space("uav_0").shape[0]
    with pytest.raises(ValueError, match="observation size 131 of this env does not match the 136"):
        SB3Policy(shipped, env=FormationEnv("paper_passage", neighbours=6))


def test_layout_difference_names_the_horizon_blocks():
    from formation_env.config import FormationConfig
    from formation_env.observation import observation_labels

    trained = observation_labels(FormationConfig(HP_uav=10))
    with pytest.raises(ValueError, match=r"only in the model: s10\.x_c, .*\(8 in all\)") as e:
        check_observation_layout(trained, FormationConfig(HP_uav=9), "m.zip")
    assert "m.zip" in str(e.value) and "only here" not in str(e.value)
    check_observation_layout(trained, FormationConfig(HP_uav=10), "m.zip")
    check_observation_layout(None, FormationConfig(HP_uav=6), "a legacy model")  # no record: passes


# ---------------------------------------------------------------------------
# monitor.csv and the generated CLI
# ---------------------------------------------------------------------------

def test_read_monitor_reads_what_sb3_writes(tmp_path):
    from stable_baselines3.common.monitor import ResultsWriter

    from baselines.training import read_monitor

    writer = ResultsWriter(str(tmp_path / "monitor.csv"), header={"t_start": 0.0}, extra_keys=("cost", "raw_return"))
    rows = [{"r": -3.0, "l": 24, "t": 0.5, "cost": 1.0, "raw_return": -2.0},
            {"r": -1.0, "l": 12, "t": 0.2, "cost": 0.0, "raw_return": -1.0},
            {"r": -2.0, "l": 24, "t": 0.5, "cost": 2.0, "raw_return": -2.0}]
    for row in rows:
        writer.write_row(row)
    writer.close()
    mon = read_monitor(tmp_path / "monitor.csv")
    np.testing.assert_array_equal(mon["t"], [0.2, 0.5, 0.5])  # sorted by time, ties in file order
    np.testing.assert_array_equal(mon["r"], [-1.0, -3.0, -2.0])
    np.testing.assert_array_equal(mon["cost"], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(mon["timesteps"], [12, 36, 60])
    assert mon["l"].dtype.kind == "i"
    empty = ResultsWriter(str(tmp_path / "empty.monitor.csv"), header={"t_start": 0.0})
    empty.close()
    assert len(read_monitor(tmp_path / "empty.monitor.csv")["r"]) == 0


def test_a_new_setting_is_one_line_and_gets_its_flag():
    import argparse
    import dataclasses

    from baselines.cli import add_flags, changed_flags, flag_values, setting

    @dataclasses.dataclass(frozen=True)
    class Demo:
        alpha: float = setting(0.5, "a new setting")
        sizes: tuple[int, ...] = setting((1, 2), "layer sizes")
        on: bool = setting(True, "switch it off", flag="--no-on")
        budget_s: float | None = setting(None, "budget in minutes", flag="--budget", scale=60.0)
        mode: str = setting("a", "a mode", choices=("a", "b"))
        hidden: int = 3  # no help text: no flag

    p = argparse.ArgumentParser()
    add_flags(p, Demo, "demo")
    args = p.parse_args(["--alpha", "0.25", "--sizes", "3,4", "--no-on", "--budget", "2", "--mode", "b"])
    assert Demo(**flag_values(args, Demo, "demo")) == Demo(alpha=0.25, sizes=(3, 4), on=False, budget_s=120.0, mode="b")
    assert changed_flags(args, Demo, "demo") == ["--alpha", "--sizes", "--no-on", "--budget", "--mode"]
    assert Demo(**flag_values(p.parse_args([]), Demo, "demo")) == Demo()
    for bad in (["--hidden", "4"], ["--sizes", "x"], ["--mode", "c"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)


def test_cli_keeps_every_flag_of_the_readme_command():
    """The README's imitation command builds the settings the shipped model records."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("train_sb3", root / "scripts" / "train_sb3.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    line = next(x for x in (root / "README.md").read_text().splitlines()
                if "scripts/train_sb3.py --" in x and "--imitate mpc" in x)
    argv = line.split("scripts/train_sb3.py", 1)[1].split()
    got = cli.settings_from_args(cli._parser().parse_args(argv)).to_dict()
    shipped = json.loads((root / "baselines" / "models" / "ppo_formation" / SETTINGS_FILE).read_text())["training"]
    for d in (got, shipped):
        d.pop("log_formats")
    defaults = TrainSettings().to_dict()  # a setting added after the model was trained: its default
    shipped = {**{k: defaults[k] for k in got.keys() - shipped.keys()}, **shipped}
    imitation = TrainSettings(imitation=ImitationSettings()).to_dict()["imitation"]  # ... and inside the imitation
    shipped["imitation"] = {**{k: imitation[k] for k in got["imitation"].keys() - shipped["imitation"].keys()},
                            **shipped["imitation"]}
    assert got == shipped
