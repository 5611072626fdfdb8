"""Configuration: Table I of the paper, input bounds, and the weight presets.

Every field carries its unit in ``metadata["unit"]`` (HighwayEnv-style keys with
units); :func:`default_config` returns the whole configuration as a flat dict
and :func:`describe_config` prints it as a table.  Unknown keys are an error.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


def _f(default: Any, unit: str, doc: str) -> Any:
    return field(default=default, metadata={"unit": unit, "doc": doc})


@dataclass(frozen=True)
class StructureWeights:
    """Weights of the structure cost J_z (eq. 6 to 11)."""

    w_target: float = _f(1e-2, "1/m", "J_target (7): distance of the centre to the target")
    w_v: float = _f(1e-4, "1/m^2", "J_v (8): |area - pi*a0*b0|")
    w_ab: float = _f(10.0, "1", "J_ab (9): |a - a0|/a0 + |b - b0|/b0")
    w_abmin: float = _f(1e-3, "1", "J_abmin (10): f(a,l1,l2) + f(b,l1,l2)")
    w_c: float = _f(100.0, "1/m^2", "J_c (11): ellipse/obstacle intersection area")


@dataclass(frozen=True)
class UAVWeights:
    """Weights of the UAV cost J_d (eq. 15 to 24)."""

    w_t: float = _f(100.0, "1", "J_t (17): g(Mahalanobis distance)")
    w_col: float = _f(100.0, "1", "J_col (20): f(d_ij, d1, d2)")
    w_n1: float = _f(1.0, "s^2/m^2", "J_n1 (22): (v - v0)^2")
    w_n2: float = _f(10.0, "1/rad^2", "J_n2 (23): w_n2^0, heading error to alpha_c")


#: Weight presets.  ``"paper"`` is Section IV.B verbatim; ``"default"`` is
#: calibrated so that ``paper_passage`` behaves as Section IV.D describes
#: (see the README's calibration table).
WEIGHT_PRESETS: dict[str, tuple[StructureWeights, UAVWeights]] = {
    "paper": (StructureWeights(), UAVWeights()),
    "default": (
        StructureWeights(w_target=3e-2, w_v=2e-4, w_ab=1.0, w_abmin=1.0, w_c=300.0),
        UAVWeights(w_t=100.0, w_col=50.0, w_n1=0.3, w_n2=10.0),
    ),
}


@dataclass(frozen=True)
class FormationConfig:
    """All model parameters.  Table I values unless marked as our choice."""

    # --- time and horizons -------------------------------------------------
    dt: float = _f(1.0, "s", "sample time")
    HP_uav: int = _f(10, "steps", "UAV prediction horizon")
    HC_uav: int = _f(5, "steps", "UAV control horizon (inputs held after it)")
    HP_ell: int = _f(30, "steps", "structure prediction horizon")
    HC_ell: int = _f(5, "steps", "structure control horizon (inputs held after it)")
    # --- UAVs (eq. 13) -----------------------------------------------------
    v0: float = _f(4.0, "m/s", "nominal UAV speed (J_n1) and initial speed")
    v_min: float = _f(2.0, "m/s", "UAV minimum speed")
    v_max: float = _f(6.0, "m/s", "UAV maximum speed")
    dalpha_max: float = _f(0.3, "rad/s", "bound on u2")
    u1_max: float = _f(1.0, "m/s^2", "bound on u1 (our choice; not in the paper)")
    d1: float = _f(6.0, "m", "safety distance (J_col)")
    d2: float = _f(40.0, "m", "influence distance (J_col)")
    l3: float = _f(5.0, "1", "J_n2 weight f(d_M, l3, l4): start of the blend")
    l4: float = _f(10.0, "1", "J_n2 weight f(d_M, l3, l4): width of the blend")
    # --- structure (eq. 3, 4) ---------------------------------------------
    a0: float = _f(200.0, "m", "initial/nominal first semi-axis")
    b0: float = _f(100.0, "m", "initial/nominal second semi-axis")
    l1: float = _f(70.0, "m", "J_abmin: f = 1 below l1")
    l2: float = _f(90.0, "m", "J_abmin: f = 0 above l1 + l2")
    v_c_min: float = _f(2.0, "m/s", "structure speed floor (our choice: v_min)")
    v_c_max: float = _f(5.0, "m/s", "structure speed ceiling (our choice: v_max - 1)")
    axis_min: float = _f(10.0, "m", "floor on a and b (our choice)")
    u_v_max: float = _f(0.2, "m/s^2", "bound on u_v (our choice)")
    u_alpha_max: float = _f(0.02, "rad/s", "bound on u_alpha (our choice)")
    u_theta_max: float = _f(0.0, "rad/s", "bound on u_theta; 0 = deformation only, as in the paper")
    u_a_max: float = _f(3.0, "m/s", "bound on u_a (our choice)")
    u_b_max: float = _f(3.0, "m/s", "bound on u_b (our choice)")
    guidance: str = _f("path", "-", "J_target towards: 'path' (look-ahead point on a free-space reference path, "
                       "our choice) or 'literal' (the target itself, eq. 7 as written)")
    lookahead: float = _f(200.0, "m", "guidance='path': distance of the look-ahead point along the path")
    # --- observation and reward (env only) -----------------------------------
    neighbours: int = _f(7, "count", "nearest other UAVs in each observation (padded with a mask)")
    obstacle_slots: int = _f(4, "count", "nearest obstacles in each observation (closest points, padded with a mask)")
    reward_scale: float = _f(1.0, "1", "reward = -reward_scale * J_d per step (infos keep the unscaled terms)")
    # --- weights -------------------------------------------------------------
    structure_weights: StructureWeights = field(
        default_factory=lambda: WEIGHT_PRESETS["default"][0], metadata={"unit": "-", "doc": "J_z weights"}
    )
    uav_weights: UAVWeights = field(
        default_factory=lambda: WEIGHT_PRESETS["default"][1], metadata={"unit": "-", "doc": "J_d weights"}
    )

    def __post_init__(self) -> None:
        checks = {
            "dt": self.dt > 0,
            "HP_uav": self.HP_uav >= 1,
            "HC_uav": 1 <= self.HC_uav <= self.HP_uav,
            "HP_ell": self.HP_ell >= 1,
            "HC_ell": 1 <= self.HC_ell <= self.HP_ell,
            "v_min": 0 < self.v_min <= self.v_max,
            "v_c_min": 0 < self.v_c_min <= self.v_c_max,
            "axis_min": self.axis_min > 0,
            "a0": self.a0 >= self.axis_min,
            "b0": self.b0 >= self.axis_min,
            "d1": self.d1 >= 0 and self.d2 > 0,
            "l2": self.l2 > 0,
            "l4": self.l4 > 0,
        }
        for key in ("dalpha_max", "u1_max", "u_v_max", "u_alpha_max", "u_theta_max", "u_a_max", "u_b_max"):
            checks[key] = getattr(self, key) >= 0
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid FormationConfig value(s) for: {', '.join(bad)}")

    # --- derived -------------------------------------------------------------
    @property
    def A0(self) -> float:
        """Nominal ellipse area pi*a0*b0 [m^2]."""
        import math

        return math.pi * self.a0 * self.b0

    @property
    def structure_u_max(self) -> tuple[float, float, float, float, float]:
        """Bounds of (u_v, u_alpha, u_theta, u_a, u_b)."""
        return (self.u_v_max, self.u_alpha_max, self.u_theta_max, self.u_a_max, self.u_b_max)

    @property
    def uav_u_max(self) -> tuple[float, float]:
        """Bounds of (u1, u2)."""
        return (self.u1_max, self.dalpha_max)

    # --- construction ------------------------------------------------------
    @classmethod
    def from_kwargs(cls, weights: str | None = None, **kwargs: Any) -> FormationConfig:
        """Build a config from keyword overrides; unknown keys raise TypeError.

        ``weights`` names a preset of :data:`WEIGHT_PRESETS`.  Individual weights
        (``w_c=...``, ``w_t=...``) may be overridden by name too.
        """
        preset = weights or "default"
        if preset not in WEIGHT_PRESETS:
            raise ValueError(f"unknown weights preset {preset!r}; choose one of {sorted(WEIGHT_PRESETS)}")
        sw, uw = WEIGHT_PRESETS[preset]
        sw_over = {k: kwargs.pop(k) for k in list(kwargs) if k in _names(StructureWeights)}
        uw_over = {k: kwargs.pop(k) for k in list(kwargs) if k in _names(UAVWeights)}
        check_known_keys(kwargs, CONFIG_KEYS, "FormationConfig")
        sw = dataclasses.replace(kwargs.pop("structure_weights", sw), **sw_over)
        uw = dataclasses.replace(kwargs.pop("uav_weights", uw), **uw_over)
        return cls(structure_weights=sw, uav_weights=uw, **kwargs)


def _names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


CONFIG_KEYS: frozenset[str] = frozenset(
    _names(FormationConfig) + _names(StructureWeights) + _names(UAVWeights)
)


def check_known_keys(given: Mapping[str, Any], known: tuple[str, ...] | frozenset[str], where: str) -> None:
    """Raise TypeError naming every unknown key (with a close match if any)."""
    unknown = [k for k in given if k not in known]
    if not unknown:
        return
    hints = []
    for k in unknown:
        close = difflib.get_close_matches(k, list(known), n=1)
        hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    raise TypeError(f"{where} got unexpected keyword argument(s): {', '.join(hints)}")


def default_config() -> dict[str, Any]:
    """The default configuration as a flat ``{key: value}`` dict (weights included)."""
    cfg = FormationConfig()
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out.update(dataclasses.asdict(value))
        else:
            out[f.name] = value
    return out


def describe_config(cfg: FormationConfig | None = None) -> str:
    """A markdown table of every key, value, unit and meaning."""
    cfg = cfg or FormationConfig()
    rows = ["| key | value | unit | meaning |", "|---|---|---|---|"]
    for obj in (cfg, cfg.structure_weights, cfg.uav_weights):
        for f in dataclasses.fields(obj):
            if f.name.endswith("_weights"):
                continue
            rows.append(f"| `{f.name}` | {getattr(obj, f.name)} | {f.metadata['unit']} | {f.metadata['doc']} |")
    return "\n".join(rows)
