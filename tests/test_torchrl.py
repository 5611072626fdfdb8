"""TorchRL's PettingZooWrapper and BenchMARL take the env as it is (flat numeric infos, the same
keys at reset and at step).  A rollout through the wrapper, across episode ends, matches the
same actions replayed on the bare env.  BenchMARL needs the ``benchmarl`` extra
(``make test-clients``); TorchRL is in the dev extra."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import MarlGroupMapType, check_env_specs  # noqa: E402

import formation_env  # noqa: E402

try:  # BenchMARL pickles the task: its class must live at module level
    from benchmarl.environments.pettingzoo.common import PettingZooClass
except ImportError:
    PettingZooClass = None

if PettingZooClass is not None:

    class FormationTask(PettingZooClass):
        """BenchMARL's PettingZoo task logic, on the formation env (continuous actions, global state)."""

        def get_env_fun(self, num_envs, continuous_actions, seed, device):
            config = dict(self.config)
            return lambda: PettingZooWrapper(env=formation_env.parallel_env(**config), return_state=True,
                                             seed=seed, device=device)

        def supports_continuous_actions(self) -> bool:
            return True

        def supports_discrete_actions(self) -> bool:
            return False

        def has_state(self) -> bool:
            return True

        @staticmethod
        def env_name() -> str:
            return "formation"


SCENARIO = "paper_passage"
MAX_CYCLES = 60  # 200 steps cross three episode ends
STEPS = 200
N = 8
GROUPINGS = {"uav": None, "per_agent": MarlGroupMapType.ONE_GROUP_PER_AGENT}


def _env() -> formation_env.FormationEnv:
    return formation_env.parallel_env(SCENARIO, max_cycles=MAX_CYCLES)


def _controller(env: formation_env.FormationEnv) -> tuple[np.ndarray, np.ndarray]:
    """A fixed linear map obs -> action (deterministic, different per agent) and the action bound."""
    dim = env.observation_space("uav_0").shape[0]
    return np.random.default_rng(7).normal(0.0, 0.3, (2, dim)), env.action_space("uav_0").high


def _act(w: np.ndarray, high: np.ndarray, obs: np.ndarray) -> np.ndarray:
    return (high * np.tanh(obs.astype(np.float64) @ w.T)).astype(np.float32)


def _replay(seed: int, steps: int) -> dict[str, np.ndarray]:
    """The bare env under the same controller, reset without a seed at each episode end (as TorchRL does)."""
    env = _env()
    w, high = _controller(env)
    obs, _ = env.reset(seed=seed)
    rewards, dones, states = [], [], []
    for _ in range(steps):
        actions = {a: _act(w, high, o) for a, o in obs.items()}
        obs, r, term, trunc, _ = env.step(actions)
        rewards.append([r[a] for a in env.possible_agents])
        dones.append(all(term.values()) or all(trunc.values()))
        states.append(env.state())
        if dones[-1]:
            obs, _ = env.reset()
    return {"reward": np.array(rewards), "done": np.array(dones), "state": np.array(states)}


def _policy(wrapped: PettingZooWrapper, w: np.ndarray, high: np.ndarray):
    def policy(td):
        for group, agents in wrapped.group_map.items():
            obs = td[group, "observation"].numpy().reshape(len(agents), -1)
            td[group, "action"] = torch.from_numpy(_act(w, high, obs))
        return td

    return policy


@pytest.mark.parametrize("return_state", [False, True])
@pytest.mark.parametrize("grouping", list(GROUPINGS))
def test_wrapper_specs_and_rollout_match_the_bare_env(grouping: str, return_state: bool) -> None:
    env = _env()
    wrapped = PettingZooWrapper(env=env, group_map=GROUPINGS[grouping], return_state=return_state)
    expected_groups = ["uav"] if grouping == "uav" else list(env.possible_agents)
    assert list(wrapped.group_map) == expected_groups
    check_env_specs(wrapped, seed=0)
    w, high = _controller(env)
    td = wrapped.reset(seed=11)
    out = wrapped.rollout(STEPS, _policy(wrapped, w, high), auto_reset=False, tensordict=td,
                          break_when_any_done=False)
    assert out.batch_size == torch.Size([STEPS])
    ref = _replay(11, STEPS)
    assert ref["done"].sum() == STEPS // MAX_CYCLES  # the rollout crossed episode ends
    np.testing.assert_array_equal(out["next", "done"].numpy().reshape(STEPS), ref["done"])
    rewards = np.concatenate([out["next", g, "reward"].numpy().reshape(STEPS, -1) for g in wrapped.group_map], 1)
    np.testing.assert_allclose(rewards, ref["reward"].astype(np.float32), rtol=1e-5, atol=1e-4)
    for g in wrapped.group_map:  # flat numeric infos arrive as tensors, one per key
        info = out["next", g, "info"]
        assert set(info.keys()) == set(formation_env.formation_v0.INFO_KEYS)
        assert info["J_t"].shape[:1] == (STEPS,)
    if return_state:
        np.testing.assert_allclose(out["next", "state"].numpy(), ref["state"], rtol=1e-5, atol=1e-3)


def test_aec_env_with_mask_passes_the_spec_check() -> None:
    wrapped = PettingZooWrapper(env=formation_env.env(SCENARIO, max_cycles=MAX_CYCLES), use_mask=True)
    check_env_specs(wrapped, seed=0)
    out = wrapped.rollout(3 * N, break_when_any_done=False)
    assert out.batch_size == torch.Size([3 * N])


def test_benchmarl_mappo_trains_two_iterations(tmp_path) -> None:
    if PettingZooClass is None:
        pytest.skip("benchmarl is not installed (make test-clients installs it)")
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames, cfg.max_n_iters = None, 2
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = 100, 1
    cfg.on_policy_minibatch_size, cfg.on_policy_n_minibatch_iters = 50, 1
    cfg.loggers, cfg.create_json, cfg.evaluation, cfg.render = [], False, False, False
    cfg.checkpoint_interval, cfg.checkpoint_at_end, cfg.save_folder = 0, False, str(tmp_path)
    task = FormationTask("formation", {"scenario": SCENARIO, "max_cycles": 50, "reward_scale": 1e-4})
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=cfg)
    before = [p.detach().clone() for p in experiment.policy.parameters()]
    experiment.run()
    assert experiment.n_iters_performed == 2 and experiment.total_frames == 200
    after = list(experiment.policy.parameters())
    assert any(not torch.equal(b, a) for b, a in zip(before, after, strict=True))  # it trained


# ------------------------------------------------ the batched env: formation_env.torchrl_env
from formation_env.torchrl_env import GROUP, FormationTorchRLEnv  # noqa: E402
from formation_env.vector import FormationVectorEnv  # noqa: E402

B = 3
BATCH_CYCLES = 12  # 40 steps cross three episode ends per sub-env


def _batched_policy(w: np.ndarray, high: np.ndarray):
    def policy(td):
        obs = td[GROUP, "observation"].numpy()
        td[GROUP, "action"] = torch.from_numpy(_act(w, high, obs))
        return td

    return policy


def _leaf_specs(env) -> dict:
    """Every leaf key of the env's specs -> (shape without the batch dims, dtype)."""
    out = {}
    for spec in (env.full_observation_spec, env.full_action_spec, env.full_reward_spec, env.full_done_spec):
        for key, leaf in spec.items(include_nested=True, leaves_only=True):
            out[key] = (tuple(leaf.shape[len(env.batch_size):]), leaf.dtype)
    return out


def test_batched_env_has_the_key_layout_of_the_wrapper_plus_the_cost() -> None:
    ours = FormationTorchRLEnv(B, SCENARIO, max_cycles=MAX_CYCLES)
    theirs = PettingZooWrapper(env=_env(), return_state=True)
    assert ours.batch_size == torch.Size([B]) and ours.group_map == theirs.group_map
    mine, ref = _leaf_specs(ours), _leaf_specs(theirs)
    assert mine.pop((GROUP, "cost")) == ((N, 1), torch.float32)  # the Safety-Gymnasium cost, beside the reward
    assert mine == ref
    assert ours.reward_keys == theirs.reward_keys and set(ours.done_keys) == set(theirs.done_keys)


def test_batched_env_passes_the_spec_check_and_seeds_like_the_env() -> None:
    env = FormationTorchRLEnv(B, SCENARIO, max_cycles=MAX_CYCLES, reward_scale=1e-4)
    check_env_specs(env, seed=0)
    env.set_seed(5)
    td = env.reset()
    w, high = _controller(_env())
    td = env.step(_batched_policy(w, high)(td))["next"]
    for k in range(B):  # sub-env k flies the episode of parallel_env(...).reset(seed=5 + k)
        one = formation_env.parallel_env(SCENARIO, max_cycles=MAX_CYCLES, reward_scale=1e-4)
        obs, _ = one.reset(seed=5 + k)
        obs, r, *_, infos = one.step({a: _act(w, high, o) for a, o in obs.items()})
        np.testing.assert_array_equal(td[GROUP, "observation"][k].numpy(), np.stack(list(obs.values())))
        np.testing.assert_allclose(td[GROUP, "reward"][k, :, 0].numpy(), list(r.values()), rtol=1e-6)
        np.testing.assert_allclose(td[GROUP, "cost"][k, :, 0].numpy(), [i["cost"] for i in infos.values()])
        np.testing.assert_allclose(td["state"][k].numpy(), one.state(), rtol=1e-6, atol=1e-6)


def _vector_sequences(seed: int, steps: int, reset_at: int, reset_mask: np.ndarray, w, high):
    """Per sub-env, the observations acted on and the final observation of each episode, from
    FormationVectorEnv with its next-step autoreset (the step after an end ignores the actions)."""
    vec = FormationVectorEnv(B, SCENARIO, max_cycles=BATCH_CYCLES)
    obs, _ = vec.reset(seed=seed)
    acted, finals, rewards = [[] for _ in range(B)], [[] for _ in range(B)], [[] for _ in range(B)]
    ended = np.zeros(B, bool)
    for t in range(steps + 10):
        if t == reset_at:
            new, _ = vec.reset(options={"reset_mask": reset_mask})
            obs = np.where(reset_mask[:, None, None], new, obs)
        for k in np.flatnonzero(~ended):
            acted[k].append(obs[k].copy())
        obs, r, term, trunc, _ = vec.step(_act(w, high, obs))
        for k in np.flatnonzero(~ended):
            rewards[k].append(r[k].astype(np.float32))
        new_ended = term | trunc
        for k in np.flatnonzero(new_ended):
            finals[k].append(obs[k].copy())
        ended = new_ended
    return acted, finals, rewards


def test_batched_rollout_across_episode_ends_matches_the_vector_env() -> None:
    env = FormationTorchRLEnv(B, SCENARIO, max_cycles=BATCH_CYCLES)
    w, high = _controller(_env())
    policy = _batched_policy(w, high)
    reset_at, steps = 5, 40
    mask = np.array([False, True, False])
    env.set_seed(3)
    td = env.reset()
    first = env.rollout(reset_at, policy, auto_reset=False, tensordict=td, break_when_any_done=False)
    td = first[..., -1]["next"].clone()  # the last step's next state, then a partial reset of sub-env 1
    td["_reset"] = torch.from_numpy(mask)[:, None]
    td = env.reset(td)
    second = env.rollout(steps - reset_at, policy, auto_reset=False, tensordict=td, break_when_any_done=False)
    out = torch.cat([first, second], 1)
    acted, finals, rewards = _vector_sequences(3, steps, reset_at, mask, w, high)
    done = out["next", "done"][..., 0].numpy()
    assert done.sum(1).tolist() == [3, 2, 3]  # sub-env 1 restarted at step 5: its ends come later
    for k in range(B):
        np.testing.assert_array_equal(out[GROUP, "observation"][k].numpy(), np.stack(acted[k][:steps]))
        np.testing.assert_array_equal(out["next", GROUP, "observation"][k][done[k]].numpy(),
                                      np.stack(finals[k][: done[k].sum()]))
        np.testing.assert_array_equal(out["next", GROUP, "reward"][k, ..., 0].numpy(), np.stack(rewards[k][:steps]))
        group_done = out["next", GROUP, "done"][k, :, :, 0].numpy()
        assert (group_done == done[k][:, None]).all()


def test_batched_env_rejects_bad_actions_and_names_the_missing_extra() -> None:
    import subprocess
    import sys

    env = FormationTorchRLEnv(2, SCENARIO, max_cycles=MAX_CYCLES)
    td = env.reset()
    td[GROUP, "action"] = torch.full((2, N, 2), float("nan"))
    with pytest.raises(ValueError):
        env.step(td)
    code = "import sys; sys.modules['torchrl'] = None; import formation_env.torchrl_env"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and 'formation_env[torchrl]' in r.stderr
