"""Every policy by name, and the simple ones.

:func:`make_policy` is the one registry the CLIs, the evaluation and the
one-learner view use:

==========================  ===================================================
spec                        policy
==========================  ===================================================
``mpc``                     the collision-free distributed UAV MPC (default baseline)
``mpc_eq19``                the paper's UAV MPC with eq. (19) as printed
``random``                  uniform in the action box, seeded by ``reset(seed)``
``pursuit``                 :class:`PursuitPolicy`, a hand-written sanity baseline
``sb3:PATH``                a Stable-Baselines3 model zip (:mod:`baselines.sb3_policy`)
``rllib:CHECKPOINT_DIR``    an RLlib checkpoint (:mod:`baselines.rllib_policy`)
``benchmarl:DIR``            a ``scripts/train_benchmarl.py`` run (:mod:`baselines.benchmarl_policy`)
==========================  ===================================================

Every policy implements :class:`formation_env.policy.Policy`.  Heavy
dependencies (SB3, Ray, BenchMARL) are imported only when their spec is asked for.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_env.comm import extrapolated_others, inbox_reader
from formation_env.config import FormationConfig
from formation_env.dynamics import SA, SB, THETA
from formation_env.geometry import f_blend, mahalanobis
from formation_env.gym_views import OneLearnerEnv
from formation_env.observation import decode_observation
from formation_env.policy import CallablePolicy, Policy, PolicyFactory, as_policy

__all__ = [
    "POLICY_NAMES",
    "CallablePolicy",
    "Policy",
    "PursuitPolicy",
    "RandomPolicy",
    "as_policy",
    "check_policy_spec",
    "make_policy",
    "mpc_policy",
    "one_learner_env",
    "policy_factory",
]

FloatArray = NDArray[np.float64]
POLICY_NAMES = ("mpc", "mpc_eq19", "random", "pursuit", "sb3:PATH", "rllib:CHECKPOINT_DIR", "benchmarl:DIR")


def check_policy_spec(spec: str) -> None:
    """Raise (naming the problem) unless ``spec`` is a known name or points to an existing model;
    builds nothing, so a CLI can check every spec before running any."""
    if not isinstance(spec, str):
        raise TypeError(f"policy spec must be a string, got {type(spec).__name__}")
    if spec.startswith("sb3:"):
        if not Path(spec[4:]).is_file():
            raise FileNotFoundError(f"SB3 model not found: {spec[4:]}")
    elif spec.startswith("rllib:"):
        if not Path(spec[6:]).is_dir():
            raise FileNotFoundError(f"RLlib checkpoint directory not found: {spec[6:]}")
    elif spec.startswith("benchmarl:"):
        if not Path(spec[10:]).is_dir():
            raise FileNotFoundError(f"BenchMARL run directory not found: {spec[10:]}")
    elif spec not in ("mpc", "mpc_eq19", "random", "pursuit"):
        raise ValueError(f"unknown policy {spec!r}; choose one of {POLICY_NAMES}")


def make_policy(spec: str, env: Any) -> Policy:
    """A policy for ``env`` (anything with ``cfg`` and ``num_uavs``) from its name (see the table above)."""
    check_policy_spec(spec)
    if spec in ("mpc", "mpc_eq19"):
        return mpc_policy(env, mode="dmpc" if spec == "mpc" else "eq19")
    if spec == "random":
        return RandomPolicy(env.cfg)
    if spec == "pursuit":
        return PursuitPolicy(env.cfg, env.num_uavs)
    if spec.startswith("sb3:"):
        from .sb3_policy import SB3Policy

        return SB3Policy(Path(spec[4:]), env=env)
    if spec.startswith("benchmarl:"):
        from .benchmarl_policy import BenchMARLPolicy

        return BenchMARLPolicy(Path(spec[10:]), env)
    from .rllib_policy import RLlibPolicy

    return RLlibPolicy(Path(spec[6:]), env)


def mpc_policy(env: Any, mode: str = "dmpc", settings: Any = None) -> Policy:
    """The UAV MPC for ``env``, reading its inboxes (communication limits); ``settings`` a
    :class:`baselines.uav_mpc.UAVMPCSettings` (None: the mode's defaults)."""
    from .uav_mpc import MPCPolicy

    return MPCPolicy(env.cfg, env.num_uavs, settings=settings, mode=mode, inbox=inbox_reader(env))


def policy_factory(spec: str) -> PolicyFactory:
    """``env -> make_policy(spec, env)``, checked now and picklable (for constructors that take a factory)."""
    check_policy_spec(spec)
    return functools.partial(make_policy, spec)


def one_learner_env(others: str = "mpc", **kwargs: Any) -> OneLearnerEnv:
    """Entry point of ``formation_env/FormationOneLearner-v0``: the other UAVs fly ``others``
    (a :func:`make_policy` spec, default the MPC); every other keyword goes to :class:`OneLearnerEnv`."""
    return OneLearnerEnv(others_policy=policy_factory(others), **kwargs)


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
        d_M = mahalanobis(np.zeros(2), c_now, S[..., 0, SA], S[..., 0, SB], S[..., 0, THETA])
        pull = self.pull * np.maximum(d_M - self.inner, 0.0)[..., None] * _unit(c_ahead)
        p = extrapolated_others(dec, self.cfg)  # with communication: the last messages flown on for their age
        if "others_mask" in dec:  # padded neighbour slots (decoded far away) push nothing
            p = np.where(dec["others_mask"][..., None], p, np.inf)
        near = f_blend(np.hypot(p[..., 0], p[..., 1]), self.cfg.d1, self.cfg.d2)
        push = self.push * np.sum(near[..., None] * _unit(np.where(np.isfinite(p), p, 0.0)), -2)
        return v_struct + pull - push


def _unit(v: FloatArray) -> FloatArray:
    """Unit vectors along ``(..., 2)`` (zero where the vector is zero)."""
    n = np.hypot(v[..., 0], v[..., 1])[..., None]
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)
