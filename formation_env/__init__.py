"""formation_env: multi-UAV formation flight in an elliptical virtual structure
(Kahn, Marzat and Piet-Lahanier, 2013), as a PettingZoo environment."""

from . import registration
from .config import WEIGHT_PRESETS, FormationConfig, StructureWeights, UAVWeights, default_config
from .families import FunctionFamily, ScenarioFamily, register_family
from .formation_v0 import FormationEnv, env, parallel_env, raw_env
from .gym_views import JointControlEnv, OneLearnerEnv
from .observation import decode_observation, encode_observations
from .policy import Policy, as_policy
from .registration import make_parallel
from .scenarios import Scenario, load_scenario, make_scenario
from .vector import FormationVectorEnv

__all__ = [
    "WEIGHT_PRESETS",
    "FormationConfig",
    "FormationEnv",
    "FormationVectorEnv",
    "FunctionFamily",
    "JointControlEnv",
    "OneLearnerEnv",
    "Policy",
    "Scenario",
    "ScenarioFamily",
    "StructureWeights",
    "UAVWeights",
    "as_policy",
    "decode_observation",
    "default_config",
    "encode_observations",
    "env",
    "load_scenario",
    "make_parallel",
    "make_scenario",
    "parallel_env",
    "raw_env",
    "register_family",
]

registration.register_all()
