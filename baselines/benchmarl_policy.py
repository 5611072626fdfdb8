"""BenchMARL on the batched env: the task class, and a trained run as a :class:`~formation_env.policy.Policy`.

:class:`FormationTask` is a BenchMARL task over :class:`formation_env.torchrl_env.FormationTorchRLEnv`
(what ``VmasClass`` is to VMAS): BenchMARL's ``n_envs_per_worker`` becomes the env's batch, the
global ``"state"`` feeds centralized critics, and the infos (with ``cost``) are logged as BenchMARL's
info keys.  ``scripts/train_benchmarl.py`` trains with it and writes DIR/policy.pt
(the trained collection policy, pickled whole) and DIR/benchmarl_settings.json;
:class:`BenchMARLPolicy` flies it (``scripts/evaluate.py --policy benchmarl:DIR``) with
deterministic actions, as BenchMARL evaluates.  Needs the ``benchmarl`` extra.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchmarl.environments.common import TaskClass
from benchmarl.experiment.callback import Callback
from numpy.typing import NDArray

POLICY_FILE = "policy.pt"
SETTINGS_FILE = "benchmarl_settings.json"
GROUP = "uav"
#: FormationTask config keys that shape training and are not env keywords.
TRAINING_KEYS = ("cost_penalty", "critic_state")


class FormationTask(TaskClass):
    """BenchMARL task: ``config`` holds the env keywords (``scenario``, ``max_cycles``, ``reward_scale``, ...)
    and, optionally, ``cost_penalty``: the training shaping ``reward -= cost_penalty * cost`` (in the env's
    unscaled reward units, as SB3's ``--cost-penalty``), applied by a :func:`cost_penalty_transform`, and
    ``critic_state`` (default True): False hides the global state, so that a centralized critic (MAPPO's) sees
    every agent's observation instead (the state is in SI units, unnormalized: docs/model.md §Observation)."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any) -> Any:
        config = {k: v for k, v in self.config.items() if k not in TRAINING_KEYS}
        penalty = float(self.config.get("cost_penalty", 0.0))

        def make() -> Any:
            from formation_env.torchrl_env import FormationTorchRLEnv

            env = FormationTorchRLEnv(num_envs, device=device, **config)
            if seed is not None:
                env.set_seed(seed)
            if penalty:
                from torchrl.envs import TransformedEnv

                env = TransformedEnv(env, cost_penalty_transform(penalty * env.reward_scale))
            return env

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: Any) -> bool:
        return False

    def max_steps(self, env: Any) -> int:
        return int(env.max_cycles)

    def group_map(self, env: Any) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: Any) -> Any:
        spec = env.full_observation_spec_unbatched.clone()
        for key in ("info", "cost"):
            del spec[(GROUP, key)]
        del spec["state"]
        return spec

    def info_spec(self, env: Any) -> Any:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "observation")]
        del spec["state"]
        return spec

    def state_spec(self, env: Any) -> Any:
        from torchrl.data import Composite

        if not self.config.get("critic_state", True):
            return None
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: Any) -> Any:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: Any) -> None:
        return None

    @staticmethod
    def env_name() -> str:
        return "formation"


def cost_penalty_transform(weight: float) -> Any:
    """A TorchRL transform: each UAV's ``reward -= weight * cost`` (``weight`` in the env's scaled units)."""
    from torchrl.envs import Transform

    class CostPenalty(Transform):
        def __init__(self) -> None:
            super().__init__(in_keys=[(GROUP, "reward"), (GROUP, "cost")], out_keys=[(GROUP, "reward")])

        def _step(self, tensordict: Any, next_tensordict: Any) -> Any:
            reward = next_tensordict.get((GROUP, "reward")) - weight * next_tensordict.get((GROUP, "cost"))
            return next_tensordict.set((GROUP, "reward"), reward)

    if not (weight >= 0 and np.isfinite(weight)):
        raise ValueError(f"cost penalty must be a finite number >= 0, got {weight}")
    return CostPenalty()


class TrainingTimer(Callback):
    """Splits an experiment's wall time into collection, training and evaluation, and records the
    evaluation curve: frames, return and cost per UAV (the return divided by ``reward_scale``, with the
    training's ``cost_penalty`` shaping added back, so that it is the env's own return)."""

    def __init__(self, reward_scale: float, cost_penalty: float = 0.0) -> None:
        super().__init__()
        self.reward_scale, self.cost_penalty = reward_scale, cost_penalty
        self.seconds = {"collection": 0.0, "training": 0.0, "evaluation": 0.0}
        self.first_batch_s: float | None = None
        self.curve: list[dict[str, float]] = []
        self._t = time.perf_counter()

    def _lap(self, what: str) -> float:
        now = time.perf_counter()
        dt, self._t = now - self._t, now
        self.seconds[what] += dt
        return dt

    def on_setup(self) -> None:
        self._t = time.perf_counter()

    def on_batch_collected(self, batch: Any) -> None:
        dt = self._lap("collection")
        if self.first_batch_s is None:
            self.first_batch_s = dt

    def on_train_end(self, training_td: Any, group: str) -> None:
        self._lap("training")

    def on_evaluation_end(self, rollouts: list[Any]) -> None:
        self._lap("evaluation")
        ret, cost = episode_means(rollouts)
        self.curve.append({"frames": int(self.experiment.total_frames),
                           "return": ret / self.reward_scale + self.cost_penalty * cost, "cost": cost})


class PolicySnapshots(Callback):
    """Saves the policy every ``every`` frames (at the first train end at or past each multiple) into
    ``folder/frames_<frames>/`` with :func:`save_policy`: each folder is a ``benchmarl:`` policy of its own
    (learning curves).  ``saved`` lists ``{"frames", "path"}`` of each snapshot."""

    def __init__(self, folder: Path, every: int, env_kwargs: dict[str, Any], algorithm: str) -> None:
        super().__init__()
        if every < 1:
            raise ValueError(f"snapshot interval must be >= 1 frame, got {every}")
        self.folder, self.every, self.env_kwargs, self.algorithm = Path(folder), every, env_kwargs, algorithm
        self.saved: list[dict[str, Any]] = []
        self._next = every

    def on_train_end(self, training_td: Any, group: str) -> None:
        exp = self.experiment
        frames = int(exp.total_frames)
        if frames < self._next:
            return
        self._next = (frames // self.every + 1) * self.every
        out = self.folder / f"frames_{frames}"
        out.mkdir(parents=True, exist_ok=True)
        save_policy(exp.policy, out, self.env_kwargs, self.algorithm, len(exp.group_map[GROUP]),
                    int(exp.observation_spec[GROUP, "observation"].shape[-1]))
        self.saved.append({"frames": frames, "path": str(out)})


def episode_means(rollouts: list[Any]) -> tuple[float, float]:
    """Mean over rollouts (one per evaluation sub-env) and UAVs of the first episode's reward and cost sums."""
    import torch

    rets, costs = [], []
    for r in rollouts:  # (T, ...)
        done = r["next", "done"].reshape(-1).long()
        first = torch.cumsum(done, 0) - done == 0  # the steps up to and including the first end
        rets.append(r["next", GROUP, "reward"][first].sum(0).mean().item())
        costs.append(r["next", GROUP, "cost"][first].sum(0).mean().item())
    return sum(rets) / len(rets), sum(costs) / len(costs)


def save_policy(policy: Any, out: Path, env_kwargs: dict[str, Any], algorithm: str, num_uavs: int,
                obs_dim: int) -> None:
    """Write what :class:`BenchMARLPolicy` needs: the policy module and its settings."""
    import torch

    torch.save(policy, out / POLICY_FILE)
    (out / SETTINGS_FILE).write_text(json.dumps(
        {"algorithm": algorithm, "env": env_kwargs, "num_uavs": num_uavs, "observation_size": obs_dim}, indent=2))


class BenchMARLPolicy:
    """A policy trained by ``scripts/train_benchmarl.py``: deterministic actions of its collection policy."""

    def __init__(self, path: Path | str, env: Any) -> None:
        import torch

        folder = Path(path)
        if not (folder / POLICY_FILE).is_file() or not (folder / SETTINGS_FILE).is_file():
            raise FileNotFoundError(f"{folder} holds no {POLICY_FILE} and {SETTINGS_FILE} "
                                    "(written by scripts/train_benchmarl.py)")
        self.settings = json.loads((folder / SETTINGS_FILE).read_text())
        dim = int(env.observation_space(env.possible_agents[0]).shape[0])
        if env.num_uavs != self.settings["num_uavs"] or dim != self.settings["observation_size"]:
            raise ValueError(f"policy trained for {self.settings['num_uavs']} UAVs with observation size "
                             f"{self.settings['observation_size']}; this env has {env.num_uavs} and {dim}")
        self.agents = list(env.possible_agents)
        box = env.action_space(self.agents[0])
        self.low, self.high = box.low, box.high  # a Gaussian policy's action is clipped, as the env does
        self.policy = torch.load(folder / POLICY_FILE, weights_only=False)
        self.policy.eval()

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, observations: dict[str, NDArray[np.float32]]) -> dict[str, NDArray[np.float32]]:
        if not observations:
            return {}
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        # The team acts as one group: absent (finished) agents get zero rows, their actions are dropped.
        obs = np.zeros((len(self.agents), len(next(iter(observations.values())))), np.float32)
        index = {a: i for i, a in enumerate(self.agents)}
        for a, o in observations.items():
            obs[index[a]] = o
        td = TensorDict({GROUP: TensorDict({"observation": torch.from_numpy(obs)[None]}, batch_size=(1, len(obs)))},
                        batch_size=(1,))
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            u = np.clip(self.policy(td)[GROUP, "action"][0].numpy(), self.low, self.high).astype(np.float32)
        return {a: u[index[a]] for a in sorted(observations)}
