"""The one policy interface every controller implements, and simple controllers.

A :class:`Policy` maps the observation dict of the live agents to an action
dict.  A plain per-agent callable ``f(obs) -> action`` is adapted by
:func:`as_policy`.  :class:`PursuitPolicy` is a hand-written controller that
acts from the egocentric observation alone (decoded by
:func:`formation_env.observation.decode_observation`); the MPC baseline in
``baselines/`` implements the same interface.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import FormationConfig
from .dynamics import THETA, A, B
from .geometry import f_blend, mahalanobis
from .observation import decode_observation

FloatArray = NDArray[np.float64]


@runtime_checkable
class Policy(Protocol):
    """Acts for any subset of the agents from their observations."""

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (seed any internal randomness)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One action per agent key of ``observations``."""


class CallablePolicy:
    """Wrap a per-agent callable ``f(obs) -> action`` (applied to each agent independently)."""

    def __init__(self, fn: Callable[[np.ndarray], ArrayLike]) -> None:
        self.fn = fn

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: np.asarray(self.fn(o), dtype=np.float32) for a, o in observations.items()}


def as_policy(policy: Policy | Callable[[np.ndarray], ArrayLike]) -> Policy:
    """A :class:`Policy` from a policy or a per-agent callable."""
    if isinstance(policy, Policy):
        return policy
    if callable(policy):
        return CallablePolicy(policy)
    raise TypeError(f"expected a Policy (reset/act) or a callable obs -> action, got {type(policy).__name__}")


class RandomPolicy:
    """Uniform random actions within the bounds, from its own generator (pass ``seed``, or call
    ``reset(seed)``, for reproducible draws; the evaluation does)."""

    def __init__(self, cfg: FormationConfig, seed: int | None = None) -> None:
        self.u_max = np.asarray(cfg.uav_u_max, float)
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self.rng.uniform(-self.u_max, self.u_max).astype(np.float32) for a in sorted(observations)}


class PursuitPolicy:
    """Fly with the structure: match its velocity, get pulled in when near or past its edge,
    and be pushed away from close neighbours.

    In the agent frame the desired velocity is

        v_des = v_structure + pull * max(d_M - inner, 0) * unit(c_ahead) - push * sum_j f(d_j, d1, d2) * unit(p_j)

    where ``v_structure`` is the centre's velocity over the next ``lookahead``
    predicted steps and ``c_ahead`` the centre ``lookahead`` steps ahead.  Heading
    and speed errors to ``v_des`` are closed with proportional gains, clipped to
    the input bounds.  Deterministic; not optimal: a sanity baseline.
    """

    def __init__(
        self,
        cfg: FormationConfig,
        num_uavs: int,
        lookahead: int = 3,
        inner: float = 0.6,
        pull: float = 3.0,
        push: float = 4.0,
        heading_gain: float = 1.0,
        speed_gain: float = 0.5,
    ) -> None:
        self.cfg, self.num_uavs = cfg, num_uavs
        self.lookahead = int(np.clip(lookahead, 1, cfg.HP_uav))
        self.inner, self.pull, self.push = inner, pull, push
        self.heading_gain, self.speed_gain = heading_gain, speed_gain

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        agents = list(observations)
        u = self.act_batch(np.stack([observations[a] for a in agents]))
        return {a: u[i] for i, a in enumerate(agents)}

    def act_batch(self, obs: ArrayLike) -> NDArray[np.float32]:
        """Actions ``(..., 2)`` for observations ``(..., D)``."""
        cfg, dec = self.cfg, decode_observation(obs, self.cfg, self.num_uavs)
        v_des = self._desired_velocity(dec)
        heading_err = np.arctan2(v_des[..., 1], v_des[..., 0])  # agent frame: the error itself
        speed = np.clip(np.hypot(v_des[..., 0], v_des[..., 1]), cfg.v_min, cfg.v_max)
        u1 = self.speed_gain * (speed - dec["v"]) / cfg.dt
        u2 = self.heading_gain * heading_err / cfg.dt
        u = np.stack([u1, u2], -1)
        return np.clip(u, -np.asarray(cfg.uav_u_max), np.asarray(cfg.uav_u_max)).astype(np.float32)

    def _desired_velocity(self, dec: dict[str, FloatArray]) -> FloatArray:
        S, k = dec["structure"], self.lookahead
        c_now, c_ahead = S[..., 0, :2], S[..., k, :2]
        v_struct = (c_ahead - c_now) / (k * self.cfg.dt)
        d_M = mahalanobis(np.zeros(2), c_now, S[..., 0, A], S[..., 0, B], S[..., 0, THETA])
        pull = self.pull * np.maximum(d_M - self.inner, 0.0)[..., None] * _unit(c_ahead)
        p = dec["others"]
        dist = np.hypot(p[..., 0], p[..., 1])
        push = self.push * np.sum(f_blend(dist, self.cfg.d1, self.cfg.d2)[..., None] * _unit(p), -2)
        return v_struct + pull - push


def _unit(v: FloatArray) -> FloatArray:
    """Unit vectors along ``(..., 2)`` (zero where the vector is zero)."""
    n = np.hypot(v[..., 0], v[..., 1])[..., None]
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)
