"""A trained Stable-Baselines3 model as a :class:`formation_env.policy.Policy`.

``SB3Policy(path)`` loads ``path`` (a model zip written by
:func:`baselines.training.train`) on the CPU together with the settings file
written next to it (:data:`SETTINGS_FILE`, looked up in the zip's folder, then
in its parent, so that checkpoints in ``DIR/checkpoints/`` find ``DIR``'s
file).  The settings say how the model's actions, in ``[-1, 1]``, map to the
env's action box in SI units (``u1`` [m/s^2], ``u2`` [rad/s]).  One batched
``predict`` acts for all agents at once (the policy is shared by all UAVs).

Without a settings file the model's actions are taken to be in env units
already (with a warning).  Given the ``env`` it will act in, the policy checks
that the env's observation layout is the one the model was trained on (recorded
in the settings file as ``observation_layout``); a settings file without that
record is checked by size only.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .learned import SharedPolicy, check_observation_layout, observation_layout

#: Name of the JSON file, next to the model zip, that holds the wrapper settings.
SETTINGS_FILE = "formation_sb3.json"
SETTINGS_FORMAT = "formation_sb3/v1"


class ActionScaling:
    """Linear map of actions from ``[-1, 1]`` to ``[low, high]`` (per component), clipped first."""

    def __init__(self, low: ArrayLike, high: ArrayLike) -> None:
        self.low = np.asarray(low, np.float64)
        self.high = np.asarray(high, np.float64)
        if self.low.shape != self.high.shape or np.any(self.high <= self.low):
            raise ValueError(f"invalid action bounds low={self.low.tolist()} high={self.high.tolist()}")

    def to_env(self, a: ArrayLike) -> NDArray[np.float32]:
        """Normalised actions ``(..., 2)`` in [-1, 1] -> env actions in ``[low, high]``."""
        a = np.clip(np.asarray(a, np.float64), -1.0, 1.0)
        return (self.low + 0.5 * (a + 1.0) * (self.high - self.low)).astype(np.float32)

    def to_normalized(self, u: ArrayLike) -> NDArray[np.float32]:
        """Inverse of :meth:`to_env` (env actions -> [-1, 1])."""
        u = np.asarray(u, np.float64)
        return np.clip(2.0 * (u - self.low) / (self.high - self.low) - 1.0, -1.0, 1.0).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "linear", "from": [-1.0, 1.0], "low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ActionScaling:
        if d.get("type", "linear") != "linear":
            raise ValueError(f"unsupported action scaling {d.get('type')!r}")
        return cls(d["low"], d["high"])


def find_settings(model_path: str | Path) -> Path | None:
    """The settings file for a model zip: in its folder, else in the parent folder (checkpoints)."""
    p = Path(model_path)
    for folder in (p.parent, p.parent.parent):
        cand = folder / SETTINGS_FILE
        if cand.is_file():
            return cand
    return None


def load_settings(model_path: str | Path) -> dict[str, Any] | None:
    path = find_settings(model_path)
    if path is None:
        return None
    settings = json.loads(path.read_text())
    if settings.get("format") != SETTINGS_FORMAT:
        raise ValueError(f"{path}: unknown settings format {settings.get('format')!r} (expected {SETTINGS_FORMAT})")
    return settings


def _algo_class(name: str) -> Any:
    import stable_baselines3

    try:
        return getattr(stable_baselines3, name.upper())
    except AttributeError as e:
        raise ValueError(f"unknown SB3 algorithm {name!r}") from e


class SB3Policy(SharedPolicy):
    """A shared SB3 policy acting for every agent (Policy interface: ``reset(seed)``, ``act(obs) -> actions``).

    ``deterministic=True`` (default) uses the mean action.  With
    ``deterministic=False``, ``reset(seed)`` seeds torch's global generator.
    ``env`` (anything with ``cfg``, e.g. the :class:`formation_env.FormationEnv` it will
    act in): its observation layout is checked against the model's at load (ValueError naming
    the difference) rather than fail, or be silently misread, at the first ``act``.
    """

    def __init__(self, path: str | Path, deterministic: bool = True, device: str = "cpu", env: Any = None) -> None:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"SB3 model not found: {path}")
        settings = load_settings(path)
        algo = _algo_class((settings or {}).get("algo", "PPO"))
        model = algo.load(str(path), device=device)
        if settings is None:
            warnings.warn(f"no {SETTINGS_FILE} next to {path}: taking the model's actions as env actions (SI units)",
                          stacklevel=2)
            space = model.action_space
            scaling = ActionScaling(space.low, space.high)
            settings = {"action_scaling": None}
            self._identity = True
        else:
            scaling = ActionScaling.from_dict(settings["action_scaling"])
            self._identity = False
        self._init(model, scaling, settings, deterministic)
        self.path = path
        if env is not None:
            self.check_env(env)

    @classmethod
    def from_model(cls, model: Any, scaling: ActionScaling, deterministic: bool = True,
                   settings: dict[str, Any] | None = None) -> SB3Policy:
        """Wrap an in-memory model (used by the training's evaluation callback)."""
        self = cls.__new__(cls)
        self._identity = False
        self._init(model, scaling, settings or {}, deterministic)
        self.path = None
        return self

    def _init(self, model: Any, scaling: ActionScaling, settings: dict[str, Any], deterministic: bool) -> None:
        self.model, self.scaling, self.settings = model, scaling, settings
        self.deterministic = deterministic
        self.obs_dim = int(np.prod(model.observation_space.shape))

    def check_env(self, env: Any) -> None:
        """Raise ValueError unless ``env.cfg`` gives the observation layout (or, for a model
        without a recorded layout, the observation size) the model was trained on."""
        where = str(self.path or "the model")
        check_observation_layout(self.settings.get("observation_layout"), env.cfg, where)
        size = len(observation_layout(env.cfg))
        if size != self.obs_dim:
            raise ValueError(f"observation size {size} of this env does not match the {self.obs_dim} that {where} "
                             "was trained on (trained with other HP_uav, neighbours or obstacle_slots settings?)")

    def actions(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        a, _ = self.model.predict(obs, deterministic=self.deterministic)
        a = np.asarray(a, np.float64).reshape(len(obs), -1)
        if self._identity:
            return np.clip(a, self.scaling.low, self.scaling.high).astype(np.float32)
        return self.scaling.to_env(a)
