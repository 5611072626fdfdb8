"""A permutation-invariant encoder of the observation for SB3 policies (docs/model.md §Learned policy).

The observation (:mod:`formation_env.observation`) is one ``own + structure``
block, ``J`` neighbour slots of 5 numbers and ``S`` obstacle slots of 3, each
slot with a presence flag.  :class:`SlotEncoder` embeds every present
neighbour with one shared MLP and pools the embeddings by masked sum and
masked max (DeepSets), and the obstacles the same way with a second MLP.  The
features then mean the same for any number of UAVs: a slot left empty
(``N - 1 < J``) adds nothing, and the sum grows with the number of close
neighbours as J_col does.  Slot positions are rescaled by ``slot_scale``
(``a0 / d2`` at Table I) so that the J_col range spans about one unit.
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from formation_env.observation import NEIGHBOUR_BLOCK, OBSTACLE_BLOCK

#: [-] multiplies slot positions (in units of a0): a0 / d2 = 5 at Table I.
SLOT_SCALE = 5.0


def _mlp(n_in: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())


class SlotEncoder(BaseFeaturesExtractor):
    """Features ``[own + structure, sum_j phi(n_j), max_j phi(n_j), sum_m psi(w_m), max_m psi(w_m)]``.

    ``neighbours`` and ``obstacle_slots`` are the env's ``J`` and ``S`` (the
    observation length fixes the rest); ``width`` is the embedding size.
    """

    def __init__(self, observation_space: gymnasium.spaces.Box, neighbours: int = 7, obstacle_slots: int = 4,
                 width: int = 64, slot_scale: float = SLOT_SCALE) -> None:
        dim = int(observation_space.shape[0])
        head = dim - NEIGHBOUR_BLOCK * neighbours - OBSTACLE_BLOCK * obstacle_slots
        if head < 1:
            raise ValueError(f"observation of length {dim} cannot hold {neighbours} neighbour and "
                             f"{obstacle_slots} obstacle slots")
        super().__init__(observation_space, head + 4 * width)
        self.head, self.J, self.S, self.slot_scale = head, neighbours, obstacle_slots, float(slot_scale)
        self.phi = _mlp(NEIGHBOUR_BLOCK - 1, width)
        self.psi = _mlp(OBSTACLE_BLOCK - 1, width)

    def _pool(self, slots: torch.Tensor, net: nn.Module) -> torch.Tensor:
        """Masked sum and max of ``net`` over slots ``(B, n, k)`` whose last entry is the presence flag."""
        present = slots[..., -1:]
        x = slots[..., :-1].clone()
        x[..., :2] = x[..., :2] * self.slot_scale
        e = net(x) * present
        # ReLU embeddings are >= 0, so the max over absent (zeroed) slots is a harmless 0.
        return torch.cat([e.sum(1), e.max(1).values], -1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        o = self.head + NEIGHBOUR_BLOCK * self.J
        n = obs[:, self.head:o].reshape(-1, self.J, NEIGHBOUR_BLOCK)
        w = obs[:, o:].reshape(-1, self.S, OBSTACLE_BLOCK)
        return torch.cat([obs[:, :self.head], self._pool(n, self.phi), self._pool(w, self.psi)], -1)
