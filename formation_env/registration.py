"""Registration with Gymnasium and PettingZoo (docs/model.md §Environment).

Gymnasium (single-agent views, :mod:`formation_env.gym_views`)::

    import formation_env, gymnasium
    env = gymnasium.make("formation_env/FormationJoint-v0", scenario="paper_gathering")
    env = gymnasium.make("formation_env/FormationOneLearner-v0", learner=0, others="mpc")  # a baselines name
    # The native vector env (formation_env.vector.FormationVectorEnv), B envs in one compiled step:
    vec = gymnasium.make_vec("formation_env/FormationJoint-v0", num_envs=1024,
                             vectorization_mode="vector_entry_point", scenario="random")

PettingZoo (the ParallelEnv).  PettingZoo >= 1.27 has a registry::

    import formation_env, pettingzoo
    par = pettingzoo.make("parallel", "formation_env/Formation-v0", num_uavs=4)
    aec = pettingzoo.make("aec", "formation_env/Formation-v0")

Older PettingZoo releases have no ``register``; :func:`make_parallel` works with
every version (it resolves the id in this module's own small registry).  :func:`register_all` runs on
``import formation_env`` and is idempotent: registering again neither warns
nor fails.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium

GYM_ENTRY_POINTS: dict[str, str] = {
    "formation_env/FormationJoint-v0": "formation_env.gym_views:JointControlEnv",
    # The others fly a baselines policy (keyword ``others``, default "mpc"); a string, so no import here.
    "formation_env/FormationOneLearner-v0": "baselines.policies:one_learner_env",
}
#: Native vector envs (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``).
GYM_VECTOR_ENTRY_POINTS: dict[str, str] = {"formation_env/FormationJoint-v0": "formation_env.vector:FormationVectorEnv"}
PARALLEL_ENTRY_POINTS: dict[str, str] = {"formation_env/Formation-v0": "formation_env.formation_v0:parallel_env"}
# Named communication settings (formation_env.comm.COMM_PRESETS; README §Communication).
PARALLEL_ENTRY_POINTS.update({f"formation_env/Formation{name}-v0": f"formation_env.comm:{fn}" for name, fn in (
    ("ShortRange", "short_range_env"), ("Delayed", "delayed_env"), ("Lossy", "lossy_env"))})
AEC_ENTRY_POINTS: dict[str, str] = {"formation_env/Formation-v0": "formation_env.formation_v0:env"}
#: The id of the ParallelEnv.
PARALLEL_ID = "formation_env/Formation-v0"


def register_gymnasium() -> None:
    """Register the single-agent views with Gymnasium (skipping ids already there)."""
    for env_id, entry in GYM_ENTRY_POINTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry, vector_entry_point=GYM_VECTOR_ENTRY_POINTS.get(env_id))


def register_pettingzoo() -> bool:
    """Register the env with PettingZoo's registry; False when this PettingZoo has none."""
    try:
        import pettingzoo
    except ImportError:  # pragma: no cover - pettingzoo is a dependency
        return False
    register = getattr(pettingzoo, "register", None)
    if register is None:
        return False
    for env_type, table in (("parallel", PARALLEL_ENTRY_POINTS), ("aec", AEC_ENTRY_POINTS)):
        registry = getattr(pettingzoo, f"{env_type}_registry", {})
        for env_id, entry in table.items():
            if env_id not in registry:
                register(env_type, env_id, entry_point=entry)
    return True


def register_all() -> None:
    """Register everything (idempotent)."""
    register_gymnasium()
    register_pettingzoo()


def make_parallel(env_id: str = PARALLEL_ID, **kwargs: Any) -> Any:
    """Make the ParallelEnv registered as ``env_id`` with keyword overrides, on any PettingZoo version."""
    if env_id not in PARALLEL_ENTRY_POINTS:
        raise ValueError(f"unknown env id {env_id!r}; registered: {sorted(PARALLEL_ENTRY_POINTS)}")
    module, attr = PARALLEL_ENTRY_POINTS[env_id].split(":")
    return getattr(importlib.import_module(module), attr)(**kwargs)
