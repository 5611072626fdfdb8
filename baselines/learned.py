"""What the learned policies (:mod:`baselines.sb3_policy`, :mod:`baselines.rllib_policy`) share:
one forward pass for all agents (:class:`SharedPolicy`), the agents' observations stacked for it,
the seeding of their sampling, and the observation layout a model records and is checked against."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray


def stack_observations(observations: Mapping[str, NDArray], obs_dim: int) -> tuple[list[str], NDArray[np.float32]]:
    """The agents in order and their observations as one ``(N, obs_dim)`` float32 batch; a
    different observation size raises, naming both sizes."""
    agents = list(observations)
    obs = np.stack([np.asarray(observations[a], np.float32).reshape(-1) for a in agents])
    if obs.shape[1] != obs_dim:
        raise ValueError(f"observation size {obs.shape[1]} does not match the policy's {obs_dim} "
                         "(trained with other HP_uav, neighbours or obstacle_slots settings?)")
    return agents, obs


def seed_sampling(seed: int | None, deterministic: bool) -> None:
    """Seed torch's global generator, which a stochastic policy's ``dist.sample()`` draws from."""
    if seed is not None and not deterministic:
        import torch

        torch.manual_seed(seed)


class SharedPolicy:
    """One policy shared by every UAV: :meth:`act` stacks the agents' observations, calls
    :meth:`actions` once on the ``(N, obs_dim)`` batch and hands row ``i`` to agent ``i``.

    Subclasses set ``obs_dim`` and ``deterministic`` and implement :meth:`actions`.
    """

    obs_dim: int
    deterministic: bool

    def reset(self, seed: int | None = None) -> None:
        seed_sampling(seed, self.deterministic)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        agents, obs = stack_observations(observations, self.obs_dim)
        u = np.asarray(self.actions(obs), np.float32).reshape(len(agents), -1)
        return {ag: u[i] for i, ag in enumerate(agents)}

    def actions(self, obs: NDArray[np.float32]) -> NDArray:
        """Env actions ``(N, 2)`` [SI units] for observations ``(N, obs_dim)``."""
        raise NotImplementedError


def observation_layout(cfg: Any) -> list[str]:
    """The name of every observation entry for ``cfg`` (what a saved model records)."""
    from formation_env.observation import observation_labels

    return list(observation_labels(cfg))


def _some(labels: Sequence[str], n: int = 6) -> str:
    shown = ", ".join(labels[:n])
    return shown + (f", ... ({len(labels)} in all)" if len(labels) > n else "")


def check_observation_layout(trained: Sequence[str] | None, cfg: Any, where: str) -> None:
    """Raise ValueError naming the difference when the env's layout for ``cfg`` is not ``trained``
    (the layout ``where`` records); ``None`` (a model saved before layouts were recorded) passes."""
    if trained is None:
        return
    trained, here = list(trained), observation_layout(cfg)
    if trained == here:
        return
    first = next((i for i, (a, b) in enumerate(zip(trained, here, strict=False)) if a != b),
                 min(len(trained), len(here)))

    def at(labels: list[str]) -> str:
        return repr(labels[first]) if first < len(labels) else "nothing"

    only_model = [x for x in trained if x not in set(here)]
    only_here = [x for x in here if x not in set(trained)]
    parts = [f"the observation layout differs from the one {where} was trained on: {len(trained)} entries "
             f"there, {len(here)} here; first difference at entry {first} ({at(trained)} there, {at(here)} here)"]
    if only_model:
        parts.append(f"only in the model: {_some(only_model)}")
    if only_here:
        parts.append(f"only here: {_some(only_here)}")
    raise ValueError("; ".join(parts) + " (check the env's HP_uav, neighbours and obstacle_slots)")
