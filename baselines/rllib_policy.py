"""A trained RLlib (new API stack) PPO checkpoint as a :class:`formation_env.policy.Policy`.

``scripts/train_rllib.py`` writes ``DIR/checkpoint_NNNNNN/`` (``Algorithm.save_to_path``)
and ``DIR/formation_rllib.json`` (:data:`SETTINGS_FILE`: the env keywords and the
module id).  :class:`RLlibPolicy` loads only the shared RLModule from a checkpoint
(no Ray cluster, no env runners), runs ``forward_inference`` for all agents at once
and maps the module's actions to the env box the way RLlib's own module-to-env
connector does (``normalize_actions``: unsquash from [-1, 1]; ``clip_actions``: clip).

Ray and torch are imported only when a policy is built.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .learned import SharedPolicy

#: Name of the JSON file, in the training folder, that says how the checkpoint was trained.
SETTINGS_FILE = "formation_rllib.json"
SETTINGS_FORMAT = "formation_rllib/v1"
#: The one RLModule that all UAVs share.
MODULE_ID = "shared"
CHECKPOINT_PREFIX = "checkpoint_"


def write_settings(out: str | Path, env_kwargs: dict[str, Any], normalize_actions: bool, clip_actions: bool) -> Path:
    """Write :data:`SETTINGS_FILE` into the training folder ``out`` (read back by :class:`RLlibPolicy`)."""
    path = Path(out) / SETTINGS_FILE
    path.write_text(json.dumps({
        "format": SETTINGS_FORMAT, "module_id": MODULE_ID, "env": env_kwargs,
        "normalize_actions": bool(normalize_actions), "clip_actions": bool(clip_actions),
    }, indent=2))
    return path


def resolve_checkpoint(path: str | Path) -> Path:
    """An algorithm checkpoint folder: ``path`` itself, or the newest ``checkpoint_*`` inside it."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"RLlib checkpoint directory not found: {path}")
    if (path / "learner_group").is_dir():
        return path
    found = sorted(p for p in path.glob(f"{CHECKPOINT_PREFIX}*") if (p / "learner_group").is_dir())
    if not found:
        raise FileNotFoundError(f"{path} is neither an RLlib algorithm checkpoint (no learner_group/) "
                                f"nor a training folder with {CHECKPOINT_PREFIX}* checkpoints")
    return found[-1]


def load_settings(checkpoint: Path) -> dict[str, Any]:
    """The settings file in the checkpoint folder or its parent (the training folder)."""
    for folder in (checkpoint, checkpoint.parent):
        cand = folder / SETTINGS_FILE
        if cand.is_file():
            settings = json.loads(cand.read_text())
            if settings.get("format") != SETTINGS_FORMAT:
                raise ValueError(f"{cand}: unknown settings format {settings.get('format')!r} "
                                 f"(expected {SETTINGS_FORMAT})")
            return settings
    raise FileNotFoundError(f"no {SETTINGS_FILE} in {checkpoint} or {checkpoint.parent} "
                            "(write checkpoints with scripts/train_rllib.py)")


class RLlibPolicy(SharedPolicy):
    """The shared PPO RLModule of an RLlib checkpoint, acting for every UAV of ``env``.

    ``checkpoint_dir`` is an algorithm checkpoint or a training folder (its newest
    checkpoint is taken).  ``env`` is anything with per-agent ``action_space(agent)``
    and ``observation_space(agent)`` (a :class:`formation_env.FormationEnv`); it only
    fixes the spaces.  ``deterministic=True`` (default) takes the distribution's mode.
    """

    def __init__(self, checkpoint_dir: str | Path, env: Any, deterministic: bool = True) -> None:
        from ray.rllib.core.rl_module.rl_module import RLModule

        self.checkpoint = resolve_checkpoint(checkpoint_dir)
        self.settings = load_settings(self.checkpoint)
        module_path = self.checkpoint / "learner_group" / "learner" / "rl_module" / self.settings["module_id"]
        if not module_path.is_dir():
            raise FileNotFoundError(f"no RLModule {self.settings['module_id']!r} in {self.checkpoint}")
        self.module = RLModule.from_checkpoint(module_path)
        self.module.eval()
        self.deterministic = deterministic
        agent = env.possible_agents[0]
        self.action_space = env.action_space(agent)
        self.obs_dim = int(np.prod(env.observation_space(agent).shape))
        trained_dim = int(np.prod(self.module.observation_space.shape))
        if trained_dim != self.obs_dim:
            raise ValueError(f"observation size {self.obs_dim} does not match the checkpoint's {trained_dim} "
                             "(trained for another HP_uav, neighbours or obstacle_slots?)")

    def actions(self, obs: np.ndarray) -> np.ndarray:
        import torch
        from ray.rllib.core import Columns
        from ray.rllib.utils.spaces.space_utils import clip_action, unsquash_action

        with torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: torch.from_numpy(obs)})
            dist = self.module.get_inference_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
            a = (dist.to_deterministic() if self.deterministic else dist).sample().numpy()
        # The same map from module output to env action as RLlib's module-to-env connector.
        if self.settings["normalize_actions"]:
            return np.stack([unsquash_action(x, self.action_space) for x in a])
        if self.settings["clip_actions"]:
            return np.stack([clip_action(x, self.action_space) for x in a])
        return a
