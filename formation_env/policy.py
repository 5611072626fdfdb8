"""The policy interface the env-side code (views, evaluation) is typed against.

A :class:`Policy` maps the observation dict of the live agents to an action
dict.  The policies themselves (MPC, random, pursuit, SB3, RLlib) live in
``baselines/``, which builds on this package; ``formation_env`` never imports
``baselines`` (docs/model.md §Environment).  Code here takes either a policy
or a :data:`PolicyFactory`, a callable that builds one for a given env.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, TypeAlias, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike


@runtime_checkable
class Policy(Protocol):
    """Acts for any subset of the agents from their observations."""

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (seed any internal randomness)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One action per agent key of ``observations``."""


#: Builds a policy for an env (anything with ``cfg`` and ``num_uavs``), e.g.
#: ``functools.partial(baselines.policies.make_policy, "mpc")``.
PolicyFactory: TypeAlias = Callable[[Any], Policy]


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


def resolve_policy(policy: Policy | PolicyFactory, env: Any, what: str = "policy") -> Policy:
    """``policy`` itself if it is a :class:`Policy`, else ``policy(env)``, which must return one.

    A per-agent function ``obs -> action`` is not a factory: wrap it in :class:`CallablePolicy`.
    """
    if isinstance(policy, Policy):
        return policy
    if not callable(policy):
        raise TypeError(f"{what} must be a Policy (reset/act) or a factory env -> Policy, "
                        f"got {type(policy).__name__}")
    built = policy(env)
    if not isinstance(built, Policy):
        raise TypeError(f"{what} factory returned {type(built).__name__}, not a Policy (reset/act); "
                        "wrap a per-agent function obs -> action in formation_env.policy.CallablePolicy")
    return built
