"""formation_env: multi-UAV formation flight in an elliptical virtual structure
(Kahn, Marzat and Piet-Lahanier, 2013), as a PettingZoo environment."""

from .config import WEIGHT_PRESETS, FormationConfig, StructureWeights, UAVWeights, default_config
from .scenarios import Scenario, load_scenario, make_scenario

__all__ = [
    "WEIGHT_PRESETS",
    "FormationConfig",
    "Scenario",
    "StructureWeights",
    "UAVWeights",
    "default_config",
    "load_scenario",
    "make_scenario",
]

# --- the environment, policies and registration (appended) -------------------
from . import registration
from .formation_v0 import FormationEnv, env, parallel_env, raw_env
from .gym_views import JointControlEnv, OneLearnerEnv
from .observation import decode_observation, encode_observations
from .policy import Policy, as_policy
from .registration import make_parallel

__all__ += [
    "FormationEnv",
    "JointControlEnv",
    "OneLearnerEnv",
    "Policy",
    "as_policy",
    "decode_observation",
    "encode_observations",
    "env",
    "make_parallel",
    "parallel_env",
    "raw_env",
]

registration.register_all()
