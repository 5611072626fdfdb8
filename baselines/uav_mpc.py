"""The paper's decentralized UAV MPC (eq. 14 to 24), the reference baseline.

Each agent minimizes its own J_d over its HC_uav inputs ``(u1, u2)`` (held to
HP_uav), from its own observation only: its speed, the structure's current
and predicted states, and the others' current positions.  All agents'
problems are solved together as one batch, each warm-started from its
previous solution.  The cost is :func:`formation_env.costs.uav_cost_terms`,
the same function the env's reward uses.

Optimizer: J_t has a deliberate jump of w_t * (HP - k)/HP at the ellipse
boundary (eq. 18), so gradients are useless exactly where the decision matters
(whether a predicted position ends inside).  As in the structure layer, a
batched sampling search copes with it: warm start, zero input and constant
"primitive" inputs, a few cross-entropy iterations, then a compass polish,
keeping the best candidate ever seen — never worse than the warm start or
zero input.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from formation_env.config import FormationConfig
from formation_env.costs import total, uav_cost_terms
from formation_env.dynamics import uav_rollout_blocked
from formation_env.observation import decode_observation

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class UAVMPCSettings:
    """Optimizer settings (not part of the paper)."""

    n_samples: int = 24  #: Gaussian samples per agent per cross-entropy iteration
    n_iters: int = 2  #: cross-entropy iterations
    n_elite: int = 6
    std0: float = 0.4  #: initial std as a fraction of the bounds
    std_decay: float = 0.6  #: std multiplier per iteration
    n_polish: int = 1  #: compass-search iterations
    polish_step: float = 0.2
    seed: int = 0


class UAVMPC:
    """Batched solver for B independent UAV problems (one per agent)."""

    def __init__(self, cfg: FormationConfig, settings: UAVMPCSettings = UAVMPCSettings()) -> None:
        self.cfg, self.settings = cfg, settings
        self.u_max = np.asarray(cfg.uav_u_max, float)
        levels = list(itertools.product((-1.0, 0.0, 1.0), (-1.0, -0.4, 0.0, 0.4, 1.0)))
        self.primitives = np.repeat((np.array(levels) * self.u_max)[:, None, :], cfg.HC_uav, 1)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(self.settings.seed if seed is None else seed)
        self.U_prev: FloatArray | None = None

    def cost(self, x0: FloatArray, structure: FloatArray, others: FloatArray, U: FloatArray) -> FloatArray:
        """J_d ``(B, S)`` for candidates ``U`` ``(B, S, HC, 2)``; x0 ``(B, 4)``,
        structure ``(B, HP, 7)`` at t+1..t+HP, others ``(B, M, 2)``."""
        traj = uav_rollout_blocked(x0[:, None], U, self.cfg.HP_uav, self.cfg)
        terms = uav_cost_terms(traj, structure[:, None], others[:, None], U, self.cfg)
        return total(terms)

    def solve(self, x0: FloatArray, structure: FloatArray, others: FloatArray) -> FloatArray:
        """Optimal blocked inputs ``(B, HC, 2)``; apply ``[:, 0]``."""
        B, hc = len(x0), self.cfg.HC_uav
        if self.U_prev is None or len(self.U_prev) != B:
            self.U_prev = np.zeros((B, hc, 2))
        warm = np.concatenate([self.U_prev[:, 1:], self.U_prev[:, -1:]], 1)
        cands = np.concatenate([warm[:, None], np.zeros((B, 1, hc, 2)),
                                np.broadcast_to(self.primitives, (B,) + self.primitives.shape)], 1)
        best_U, best_J = self._best(x0, structure, others, cands)
        best_U, best_J = self._cem(x0, structure, others, best_U, best_J)
        best_U, best_J = self._polish(x0, structure, others, best_U, best_J)
        self.U_prev = best_U
        return best_U

    def _best(self, x0: FloatArray, structure: FloatArray, others: FloatArray,
              cands: FloatArray) -> tuple[FloatArray, FloatArray]:
        J = self.cost(x0, structure, others, cands)
        return self._merge(cands, J, None, None)

    def _cem(self, x0: FloatArray, structure: FloatArray, others: FloatArray,
             best_U: FloatArray, best_J: FloatArray) -> tuple[FloatArray, FloatArray]:
        st = self.settings
        mean, std = best_U.copy(), np.broadcast_to(st.std0 * self.u_max, best_U.shape).copy()
        for _ in range(st.n_iters):
            noise = self.rng.standard_normal((len(mean), st.n_samples) + mean.shape[1:]) * std[:, None]
            S = np.clip(mean[:, None] + noise, -self.u_max, self.u_max)
            J = self.cost(x0, structure, others, S)
            elite = np.take_along_axis(S, np.argsort(J, 1)[:, : st.n_elite, None, None], 1)
            best_U, best_J = self._merge(S, J, best_U, best_J)
            mean = 0.5 * (elite.mean(1) + best_U)
            std = 0.5 * (elite.std(1) + std) * st.std_decay
        return best_U, best_J

    @staticmethod
    def _merge(S: FloatArray, J: FloatArray, best_U: FloatArray | None,
               best_J: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """Per agent, the better of the batch's best candidate and the incumbent."""
        r, i = np.arange(len(J)), np.argmin(J, 1)
        if best_U is None or best_J is None:
            return S[r, i].copy(), J[r, i]
        better = J[r, i] < best_J
        return np.where(better[:, None, None], S[r, i], best_U), np.where(better, J[r, i], best_J)

    def _polish(self, x0: FloatArray, structure: FloatArray, others: FloatArray,
                U: FloatArray, J: FloatArray) -> tuple[FloatArray, FloatArray]:
        hc = self.cfg.HC_uav
        n = 2 * hc
        step = np.full(len(U), self.settings.polish_step)
        k, j = np.divmod(np.arange(n), 2)
        for _ in range(self.settings.n_polish):
            moves = np.zeros((len(U), 2 * n, hc, 2))
            moves[:, np.arange(n), k, j] = step[:, None] * self.u_max[j]
            moves[:, n:] = -moves[:, :n]
            cands = np.clip(U[:, None] + moves, -self.u_max, self.u_max)
            Jc = self.cost(x0, structure, others, cands)
            U_new, J_new = self._merge(cands, Jc, U, J)
            step = np.where(J_new < J, step, 0.5 * step)
            U, J = U_new, J_new
        return U, J


class MPCPolicy:
    """The UAV MPC as a :class:`formation_env.policy.Policy`: acts from the
    egocentric observations alone (decoded by
    :func:`formation_env.observation.decode_observation`), all agents in one batch."""

    def __init__(self, cfg: FormationConfig, num_uavs: int, settings: UAVMPCSettings = UAVMPCSettings()) -> None:
        self.cfg, self.num_uavs = cfg, num_uavs
        self.mpc = UAVMPC(cfg, settings)
        self._keys: list[str] = []

    def reset(self, seed: int | None = None) -> None:
        self.mpc.reset(seed)
        self._keys = []

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        keys = list(observations)
        if keys != self._keys:  # a different set of agents: warm starts no longer match
            self.mpc.U_prev, self._keys = None, keys
        U = self.act_batch(np.stack([observations[k] for k in keys]))
        return {k: U[i] for i, k in enumerate(keys)}

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``(B, 2)`` float32 for observations ``(B, D)``."""
        dec = decode_observation(obs, self.cfg, self.num_uavs)
        U = self.mpc.solve(dec["own"], dec["structure"][:, 1:], dec["others"])
        return U[:, 0].astype(np.float32)
