"""What the reference-training runs rely on (scripts/reference_training.py): per-round imitation
checkpoints that load as policies, PPO started from a saved model's weights (``init_model``), and an
evaluation env that does not inherit the training's level pool (short CPU runs)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch
from stable_baselines3.common.callbacks import BaseCallback

from baselines.imitation import ImitationSettings
from baselines.sb3_policy import SB3Policy
from baselines.training import PPOSettings, TrainSettings, train
from baselines.training.run import load_policy_weights

TINY = ImitationSettings(teacher="pursuit", scenario="paper_gathering", team_sizes=(3,), samples=96,
                         dagger_samples=48, dagger_rounds=1, epochs=2, batch_size=32, holdout=8)
BASE = TrainSettings(scenario="paper_gathering", timesteps=32, n_envs=2, max_cycles=24, eval_max_cycles=24,
                     env_kwargs={"num_uavs": 3}, ppo=PPOSettings(n_steps=16, batch_size=64, n_epochs=1),
                     progress_bar=False, verbose=0, log_formats=("csv",), eval_every=0, checkpoint_every=0)


@pytest.fixture(scope="module")
def imitated(tmp_path_factory):
    out = tmp_path_factory.mktemp("imitation")
    return train(BASE.replace(imitation=TINY, timesteps=0), out), out


class StartWeights(BaseCallback):
    """The policy's weights when PPO starts."""

    def _on_training_start(self) -> None:
        self.weights = {k: v.clone() for k, v in self.model.policy.state_dict().items()}

    def _on_step(self) -> bool:
        return True


def _weights(path):
    return SB3Policy(path).model.policy.state_dict()


def test_each_imitation_round_is_saved_as_a_loadable_checkpoint(imitated):
    _, out = imitated
    rounds = sorted((out / "checkpoints").glob("imitation_round*.zip"))
    assert [p.name for p in rounds] == [f"imitation_round{r}.zip" for r in range(TINY.dagger_rounds + 1)]
    last, final = _weights(rounds[-1]), _weights(out / "model.zip")
    assert all(torch.equal(last[k], final[k]) for k in final)  # the last round is the final model
    first = _weights(rounds[0])
    assert any(not torch.equal(first[k], final[k]) for k in final)  # DAgger moved the weights
    obs = SB3Policy(rounds[0]).act({f"uav_{i}": np.zeros(SB3Policy(rounds[0]).model.observation_space.shape,
                                                        np.float32) for i in range(3)})
    assert set(obs) == {"uav_0", "uav_1", "uav_2"}


def test_init_model_starts_from_the_saved_weights_and_refuses_another_network(imitated, tmp_path):
    _, out = imitated
    start = StartWeights()
    train(BASE.replace(init_model=str(out / "model.zip")), tmp_path / "same", callbacks=[start])
    src = _weights(out / "model.zip")
    assert all(torch.equal(src[k], start.weights[k]) for k in src)
    other = train(BASE.replace(ppo=PPOSettings(n_steps=16, batch_size=64, n_epochs=1, net_arch=(32,))),
                  tmp_path / "other")
    with pytest.raises(ValueError, match="differs"):
        load_policy_weights(SB3Policy(other.model_path).model, out / "model.zip")
    with pytest.raises(FileNotFoundError, match="no model zip"):
        load_policy_weights(SB3Policy(other.model_path).model, tmp_path / "missing.zip")


def test_the_evaluation_env_drops_the_training_pool_for_another_scenario(tmp_path, monkeypatch):
    from baselines.training import run

    made = []

    def recording(scenario, *args, **kwargs):
        made.append((scenario, kwargs))
        return real(scenario, *args, **kwargs)

    real = run.FormationEnv
    monkeypatch.setattr(run, "FormationEnv", recording)
    s = BASE.replace(scenario="random", env_kwargs={"num_uavs": 3, "random_pool": [0, 1]},
                     eval_scenario="paper_gathering", eval_every=32)
    r = train(s, tmp_path)
    evals = [kw for scen, kw in made if scen == "paper_gathering"]
    assert evals and all("random_pool" not in kw for kw in evals)  # the pool is the training scenario's
    assert r.summary["final_eval"]["steps"] == 24


def test_a_pool_on_a_fixed_scenario_is_refused_by_name():
    from formation_env import FormationEnv

    with pytest.raises(ValueError, match="'paper_passage' is a fixed scenario"):
        FormationEnv("paper_passage", random_pool=[0, 1])


def test_every_benchmarl_row_parses_at_the_ppo_scratch_agent_step_budget(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # as tests/test_evaluation.py
    import reference_training as ref
    import train_benchmarl as trainer

    rows = [r for r in ref.ROWS.values() if r.trainer == "benchmarl"]
    assert {r.name for r in rows} == {"mappo", "ippo"}
    for row in rows:
        argv = ref.command(row, 0, tmp_path / row.name, "python", "python", smoke=False)
        args = trainer.parse(argv[2:])  # the trainer's own parser accepts every flag of the row
        assert args.frames * ref.UAVS == ref.PPO_SCRATCH_STEPS  # same agent-steps as PPO from scratch
        assert args.no_tanh_normal and args.cost_penalty == 1500.0 and args.init_std == 0.37
        assert args.critic_per_agent == args.critic_observations == (row.name == "mappo")
