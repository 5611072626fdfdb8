"""What the learned policies (:mod:`baselines.sb3_policy`, :mod:`baselines.rllib_policy`) share:
the agents' observations stacked for one forward pass, and the seeding of their sampling."""

from __future__ import annotations

from collections.abc import Mapping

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
