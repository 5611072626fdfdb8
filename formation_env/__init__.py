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
