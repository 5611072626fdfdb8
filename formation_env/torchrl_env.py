"""A batched TorchRL env over :class:`~formation_env.vector.FormationVectorEnv` (docs/model.md §Batched TorchRL env).

:class:`FormationTorchRLEnv` is to this env what TorchRL's ``VmasEnv`` is to VMAS: ``num_envs``
formation envs stepped by one compiled call, ``batch_size == (num_envs,)``, with the key layout that
``PettingZooWrapper(env=formation_env.parallel_env(...), return_state=True)`` gives one env, so a
policy trained on one runs on the other:

=================================  ===============  ==========================================
key                                shape            content
=================================  ===============  ==========================================
``("uav", "observation")``         ``(B, N, D)``    each UAV's observation (float32)
``("uav", "action")``              ``(B, N, 2)``    each UAV's input, bounded by ``uav_u_max``
``("uav", "reward")``              ``(B, N, 1)``    each UAV's reward (``reward_scale`` applied)
``("uav", "cost")``                ``(B, N, 1)``    the Safety-Gymnasium cost (``infos["cost"]``)
``("uav", "info", k)``             ``(B, N)``       every key of the env's infos, float32
``"state"``                        ``(B, S)``       :meth:`FormationEnv.state` per sub-env
``done/terminated/truncated``      ``(B, 1)``       the episode's end flags
``("uav", done/terminated/...)``   ``(B, N, 1)``    the same flags per UAV (all end together)
=================================  ===============  ==========================================

Partial resets go through ``"_reset"``; ``set_seed(s)`` makes the next reset
``FormationVectorEnv.reset(seed=s)``, so sub-env ``k`` flies the episodes of
``parallel_env(...).reset(seed=s + k)``.  Needs torchrl (``pip install "formation_env[torchrl]"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as exc:  # torchrl is optional
    raise ImportError(
        "formation_env.torchrl_env needs torch and torchrl: pip install \"formation_env[torchrl]\""
    ) from exc

from .formation_v0 import INFO_KEYS, FormationEnv
from .vector import FormationVectorEnv

__all__ = ["GROUP", "FormationTorchRLEnv"]

#: The one agent group, as ``PettingZooWrapper`` names it for agents ``uav_0 ... uav_{N-1}``.
GROUP = "uav"
_DONE_KEYS = ("done", "terminated", "truncated")


class FormationTorchRLEnv(EnvBase):
    """``num_envs`` formation envs as one TorchRL env (key layout in the module docstring).

    ``scenario`` and every other keyword go to :class:`FormationVectorEnv` (and so to
    :func:`formation_env.parallel_env`).  Tensors live on ``device``; on the CPU the
    observations share the vector env's arrays (``torch.from_numpy``, no copy).
    """

    batch_locked = True

    def __init__(self, num_envs: int, scenario: Any = "paper_passage", device: Any = "cpu", **kwargs: Any) -> None:
        self.vector = FormationVectorEnv(num_envs, scenario, **kwargs)
        # One plain env for what the vector env does not publish: max_cycles and the state bounds.
        template = FormationEnv(scenario, **{k: v for k, v in kwargs.items() if k != "render_mode"})
        self.num_uavs, self.max_cycles = self.vector.num_uavs, int(template.max_cycles)
        self.reward_scale = float(template.cfg.reward_scale)  # reward = -reward_scale * J_d
        #: As ``PettingZooWrapper``'s: the group and its agents.
        self.group_map = {GROUP: list(template.possible_agents)}
        state_space = template.state_space
        template.close()
        super().__init__(device=device, batch_size=torch.Size([self.vector.num_envs]))
        self._build_specs(state_space)
        self._seed: int | None = None
        self._last_obs: np.ndarray | None = None

    # ------------------------------------------------------------------ specs
    def _build_specs(self, state_space: Any) -> None:
        B, N = self.vector.num_envs, self.num_uavs
        obs_box, act_box = self.vector.single_observation_space, self.vector.single_action_space
        D, dev = obs_box.shape[-1], self.device

        def bounded(low: np.ndarray, high: np.ndarray, shape: tuple[int, ...]) -> Bounded:
            low_t = torch.as_tensor(np.broadcast_to(low, shape).copy(), device=dev)
            high_t = torch.as_tensor(np.broadcast_to(high, shape).copy(), device=dev)
            return Bounded(low_t, high_t, shape=shape, dtype=torch.float32, device=dev)

        def flags(shape: tuple[int, ...]) -> dict[str, Categorical]:
            return {k: Categorical(2, shape=shape, dtype=torch.bool, device=dev) for k in _DONE_KEYS}

        info = Composite({k: Unbounded((B, N), dtype=torch.float32, device=dev) for k in INFO_KEYS}, shape=(B, N))
        self.observation_spec = Composite(
            {GROUP: Composite(observation=bounded(obs_box.low, obs_box.high, (B, N, D)),
                              cost=Unbounded((B, N, 1), dtype=torch.float32, device=dev), info=info, shape=(B, N)),
             "state": bounded(state_space.low, state_space.high, (B, *state_space.shape))},
            shape=(B,))
        self.action_spec = Composite(
            {GROUP: Composite(action=bounded(act_box.low, act_box.high, (B, N, 2)), shape=(B, N))}, shape=(B,))
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded((B, N, 1), dtype=torch.float32, device=dev), shape=(B, N))},
            shape=(B,))
        self.done_spec = Composite({**flags((B, 1)), GROUP: Composite(flags((B, N, 1)), shape=(B, N))}, shape=(B,))

    # ------------------------------------------------------------- env steps
    def _set_seed(self, seed: int | None) -> None:
        self._seed = None if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        if kwargs.get("seed") is not None:
            self._set_seed(kwargs["seed"])
        mask = self._reset_mask(tensordict)
        if mask is None or mask.all() or self._last_obs is None:
            seed, self._seed = self._seed, None
            obs, infos = self.vector.reset(seed=seed)
        else:
            obs, infos = self.vector.reset(options={"reset_mask": mask})
        false = np.zeros(self.vector.num_envs, bool)
        return self._output(obs, infos, None, false, false)

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The sub-envs to reset (root ``"_reset"`` or the group's), or None for all."""
        if tensordict is None:
            return None
        mask = None
        for key in ("_reset", (GROUP, "_reset")):
            r = tensordict.get(key, None)
            if r is not None:
                m = r.reshape(r.shape[0], -1).any(-1).cpu().numpy()
                mask = m if mask is None else mask | m
        return mask

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        obs, reward, terminated, truncated, infos = self.vector.step(action.detach().cpu().numpy())
        return self._output(obs, infos, reward, terminated, truncated)

    def _output(self, obs: np.ndarray, infos: dict[str, np.ndarray], reward: np.ndarray | None,
                terminated: np.ndarray, truncated: np.ndarray) -> TensorDictBase:
        B, N = self.vector.num_envs, self.num_uavs
        if self._last_obs is not None and np.may_share_memory(obs, self._last_obs):
            obs = obs.copy()  # the vector env reused its buffer: keep the previous step's tensors intact
        self._last_obs = obs
        dev = self.device
        info = {k: torch.from_numpy(np.asarray(v, np.float32)).to(dev) for k, v in infos.items()}
        group: dict[str, Any] = {
            "observation": torch.from_numpy(obs).to(dev),
            "cost": info["cost"].unsqueeze(-1),
            "info": TensorDict(info, batch_size=(B, N), device=dev),
        }
        end = {"terminated": torch.from_numpy(terminated).to(dev).unsqueeze(-1),
               "truncated": torch.from_numpy(truncated).to(dev).unsqueeze(-1)}
        end["done"] = end["terminated"] | end["truncated"]
        for k, v in end.items():
            group[k] = v.unsqueeze(-1).expand(B, N, 1)
        if reward is not None:
            group["reward"] = torch.from_numpy(reward.astype(np.float32)).to(dev).unsqueeze(-1)
        return TensorDict({GROUP: TensorDict(group, batch_size=(B, N), device=dev), "state": self._state(), **end},
                          batch_size=(B,), device=dev)

    def _state(self) -> torch.Tensor:
        """:meth:`FormationEnv.state` of every sub-env, ``(B, 7 + 4 N + 1)`` float32."""
        structure, uavs, t = self.vector.world_state()
        s = np.concatenate([structure, uavs.reshape(len(t), -1), (t / self.max_cycles)[:, None]], 1)
        box = self.observation_spec["state"].space
        return torch.from_numpy(s.astype(np.float32)).to(self.device).clamp_(box.low, box.high)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.vector.close()
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # torchrl < 0.12 takes no argument
            super().close()
