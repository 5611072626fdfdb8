"""Policy factory: one name for each policy the evaluation and the gym views know.

``make_policy(spec, env)`` with spec ``"mpc"`` (the paper's UAV MPC),
``"random"`` (uniform in the action box), ``"pursuit"`` (a simple built-in
controller) or ``"sb3:PATH"`` (a Stable-Baselines3 model zip).  Every policy
implements :class:`formation_env.policy.Policy`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from formation_env.policy import Policy, PursuitPolicy, RandomPolicy

from .uav_mpc import MPCPolicy

POLICY_NAMES = ("mpc", "random", "pursuit", "sb3:PATH")


def make_policy(spec: str, env: Any) -> Policy:
    """A policy for ``env`` (anything with ``cfg`` and ``num_uavs``) from its name."""
    if not isinstance(spec, str):
        raise TypeError(f"policy spec must be a string, got {type(spec).__name__}")
    if spec == "mpc":
        return MPCPolicy(env.cfg, env.num_uavs)
    if spec == "random":
        return RandomPolicy(env.cfg)
    if spec == "pursuit":
        return PursuitPolicy(env.cfg, env.num_uavs)
    if spec.startswith("sb3:"):
        path = Path(spec[4:])
        if not path.exists():
            raise FileNotFoundError(f"SB3 model not found: {path}")
        from .sb3_policy import SB3Policy

        return SB3Policy(path)
    raise ValueError(f"unknown policy {spec!r}; choose one of {POLICY_NAMES}")
