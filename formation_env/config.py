"""Configuration: Table I of the paper, input bounds, and the weight presets.

Every field carries its unit in ``metadata["unit"]`` (HighwayEnv-style keys with
units); :func:`default_config` returns the whole configuration as a flat dict
and :func:`describe_config` prints it as a table.  Unknown keys are an error.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


def _f(default: Any, unit: str, doc: str) -> Any:
    return field(default=default, metadata={"unit": unit, "doc": doc})


# --------------------------------------------------------------------------
# Validation helpers (docs/model.md §Validation): every value that enters the
# package goes through one of these, which raise ValueError/TypeError naming the
# key, the value and the allowed range.
# --------------------------------------------------------------------------

#: Largest magnitude of a world coordinate [m] (start, target, obstacle vertices, UAV starts):
#: keeps squared distances and areas (~1e13 m^2) far from float64 overflow and precision loss.
COORD_LIMIT = 1e6
#: Largest speed [m/s] anywhere in the input (config speeds, v_c0, explicit UAV starts).
SPEED_LIMIT = 1e3
#: Smallest v_max and v_c_max [m/s]: speeds (up to SPEED_LIMIT) are divided by them.
SPEED_MIN = 1e-3
#: Largest positive length scale [m] of the config (a0, b0, d2, l1, l2, lookahead, ...).
LENGTH_LIMIT = 1e5
#: Smallest positive length [m] and sample time [s]: quotients by them stay finite
#: (d_M = distance / a with a0 = 1e-300 gave inf observations; so would dv / dt at dt = 1e-310).
LENGTH_MIN = 1e-3
#: Largest magnitude of an angle given in rad (heading, theta0, explicit UAV headings).
ANGLE_LIMIT = 1e3
#: Largest cost weight and reward scale: J_d and J_z terms stay far from float overflow.
WEIGHT_LIMIT = 1e9
#: Largest horizon (HP_uav, HP_ell): the observation holds HP_uav + 1 blocks and each structure
#: solve rolls HP_ell steps out for every candidate.
HORIZON_LIMIT = 200
#: Largest observation slot count (neighbours, obstacle_slots).
SLOT_LIMIT = 1024
#: Largest communication delay [steps] (the message buffers hold comm_delay + 1 steps).
COMM_DELAY_LIMIT = 1000
#: Shortest communication range [m] (below it no two UAVs flying apart could hear each other).
COMM_RANGE_MIN = 10.0


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _unit(unit: str) -> str:
    return "" if unit in ("", "-", "1", "count") else f" {unit}"


def _interval(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def check_real(key: str, value: Any, lo: float = -math.inf, hi: float = math.inf, *,
               lo_open: bool = False, hi_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float in the interval, or an error naming ``key``."""
    rng = _interval(lo, hi, lo_open, hi_open) + _unit(unit)
    if not _is_real(value):
        raise TypeError(f"{key} must be a finite number in {rng}, got {value!r} ({type(value).__name__})")
    v = float(value)
    ok = math.isfinite(v) and (lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ValueError(f"{key} must be a finite number in {rng}, got {value!r}")
    return v


def check_int(key: str, value: Any, lo: int, hi: int, unit: str = "") -> int:
    """``value`` as an int in ``[lo, hi]`` (bool and floats such as 10.0 are rejected)."""
    rng = f"[{lo}, {hi}]" + _unit(unit)
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise TypeError(f"{key} must be an integer in {rng}, got {value!r} ({type(value).__name__})")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{key} must be an integer in {rng}, got {value!r}")
    return int(value)


def check_choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    """``value`` as one of the string ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{key} must be one of {list(choices)}, got {value!r}")
    return value


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


@dataclass(frozen=True)
class StructureWeights:
    """Weights of the structure cost J_z (eq. 6 to 11)."""

    w_target: float = _f(1e-2, "1/m", "J_target (7): distance of the centre to the target")
    w_v: float = _f(1e-4, "1/m^2", "J_v (8): |area - pi*a0*b0|")
    w_ab: float = _f(10.0, "1", "J_ab (9): |a - a0|/a0 + |b - b0|/b0")
    w_abmin: float = _f(1e-3, "1", "J_abmin (10): f(a,l1,l2) + f(b,l1,l2)")
    w_c: float = _f(100.0, "1/m^2", "J_c (11): ellipse/obstacle intersection area")

    def __post_init__(self) -> None:
        _check_weights(self)


@dataclass(frozen=True)
class UAVWeights:
    """Weights of the UAV cost J_d (eq. 15 to 24)."""

    w_t: float = _f(100.0, "1", "J_t (17): g(Mahalanobis distance)")
    w_col: float = _f(100.0, "1", "J_col (20): f(d_ij, d1, d2)")
    w_n1: float = _f(1.0, "s^2/m^2", "J_n1 (22): (v - v0)^2")
    w_n2: float = _f(10.0, "1/rad^2", "J_n2 (23): w_n2^0, heading error to alpha_c")

    def __post_init__(self) -> None:
        _check_weights(self)


def _check_weights(w: Any) -> None:
    """Every weight a finite float in [0, WEIGHT_LIMIT] (normalized to float)."""
    for f in dataclasses.fields(w):
        v = check_real(f.name, getattr(w, f.name), 0.0, WEIGHT_LIMIT, unit=f.metadata["unit"])
        object.__setattr__(w, f.name, v)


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
    u_theta_fallback: float = _f(0.03, "rad/s", "guidance='path': bound on u_theta of the rotation fallback, "
                                 "the second plan of a layout the first (u_theta_max) does not fly "
                                 "(our choice, docs/model.md §Guidance); 0 = no fallback")
    u_a_max: float = _f(3.0, "m/s", "bound on u_a (our choice)")
    u_b_max: float = _f(3.0, "m/s", "bound on u_b (our choice)")
    guidance: str = _f("path", "-", "J_target towards: 'path' (look-ahead point on a free-space reference path, "
                       "our choice) or 'literal' (the target itself, eq. 7 as written)")
    lookahead: float = _f(200.0, "m", "guidance='path': distance of the look-ahead point along the path")
    # --- observation and reward (env only) -----------------------------------
    neighbours: int = _f(7, "count", "nearest other UAVs in each observation (padded with a mask)")
    obstacle_slots: int = _f(4, "count", "nearest obstacles in each observation (closest points, padded with a mask)")
    reward_scale: float = _f(1.0, "1", "reward = -reward_scale * J_d per step (infos keep the unscaled terms)")
    # --- communication between UAVs (docs/model.md §Communication; the defaults: none of it) ---
    comm_range: float = _f(math.inf, "m", "broadcast range: a message reaches the UAVs this close at send time "
                           "(>= 10 m; inf: unlimited)")
    comm_delay: int = _f(0, "steps", "a message arrives this many steps after it was sent")
    comm_loss: float = _f(0.0, "1", "probability that a message to one receiver is lost (independent draws; 1: none "
                          "arrives)")
    # --- weights -------------------------------------------------------------
    structure_weights: StructureWeights = field(
        default_factory=lambda: WEIGHT_PRESETS["default"][0], metadata={"unit": "-", "doc": "J_z weights"}
    )
    uav_weights: UAVWeights = field(
        default_factory=lambda: WEIGHT_PRESETS["default"][1], metadata={"unit": "-", "doc": "J_d weights"}
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in ("structure_weights", "uav_weights"):
                continue
            object.__setattr__(self, f.name, _check_field(f, getattr(self, f.name)))
        for key, cls in (("structure_weights", StructureWeights), ("uav_weights", UAVWeights)):
            if not isinstance(getattr(self, key), cls):
                raise TypeError(f"{key} must be a {cls.__name__}, got {getattr(self, key)!r}")
        self._check_consistency()

    def _check_consistency(self) -> None:
        """Relations between fields (each error names both keys and their values)."""
        for hc, hp in (("HC_uav", "HP_uav"), ("HC_ell", "HP_ell")):
            _require(getattr(self, hc) <= getattr(self, hp),
                     f"{hc} must be <= {hp} (control horizon within the prediction horizon), "
                     f"got {hc}={getattr(self, hc)}, {hp}={getattr(self, hp)}")
        _require(self.v_min <= self.v0 <= self.v_max,
                 f"v0 must be in [v_min, v_max] (v_min <= v0 <= v_max), got v_min={self.v_min}, v0={self.v0}, "
                 f"v_max={self.v_max}")
        _require(self.v_c_min <= self.v_c_max,
                 f"v_c_min must be <= v_c_max, got v_c_min={self.v_c_min}, v_c_max={self.v_c_max}")
        for key in ("a0", "b0"):
            _require(getattr(self, key) >= self.axis_min,
                     f"{key} must be >= axis_min={self.axis_min} m, got {key}={getattr(self, key)}")
        _require(any(u > 0 for u in self.structure_u_max),
                 "at least one structure input bound (u_v_max, u_alpha_max, u_theta_max, u_a_max, u_b_max) "
                 f"must be > 0, got {self.structure_u_max}")

    # --- derived -------------------------------------------------------------
    @property
    def area0(self) -> float:
        """Nominal ellipse area pi*a0*b0 [m^2]."""
        return math.pi * self.a0 * self.b0

    @property
    def max_uavs(self) -> int:
        """Largest team the nominal ellipse holds at the spacing where J_col vanishes
        (hexagonal packing of discs of diameter d1 + d2 in area0; docs/model.md §Distributed UAV MPC)."""
        return int(self.area0 / (math.sqrt(3) / 2 * (self.d1 + self.d2) ** 2))

    def check_team_size(self, num_uavs: int) -> None:
        """Reject a team that cannot fit inside the nominal ellipse without crowding (ValueError with the numbers)."""
        if num_uavs > self.max_uavs:
            raise ValueError(
                f"num_uavs={num_uavs} does not fit the ellipse: at most pi*a0*b0 / ((sqrt(3)/2) (d1 + d2)^2) = "
                f"{self.max_uavs} UAVs for a0={self.a0} m, b0={self.b0} m, d1 + d2={self.d1 + self.d2} m; "
                "grow a0/b0 or shrink d1/d2"
            )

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
        if not isinstance(preset, str) or preset not in WEIGHT_PRESETS:
            raise ValueError(f"unknown weights preset {preset!r}; choose one of {sorted(WEIGHT_PRESETS)}")
        sw, uw = WEIGHT_PRESETS[preset]
        for key, want in (("structure_weights", StructureWeights), ("uav_weights", UAVWeights)):
            if key in kwargs and not isinstance(kwargs[key], want):
                raise TypeError(f"{key} must be a {want.__name__}, got {kwargs[key]!r}")
        sw_over = {k: kwargs.pop(k) for k in list(kwargs) if k in _names(StructureWeights)}
        uw_over = {k: kwargs.pop(k) for k in list(kwargs) if k in _names(UAVWeights)}
        check_known_keys(kwargs, CONFIG_KEYS, "FormationConfig")
        sw = dataclasses.replace(kwargs.pop("structure_weights", sw), **sw_over)
        uw = dataclasses.replace(kwargs.pop("uav_weights", uw), **uw_over)
        return cls(structure_weights=sw, uav_weights=uw, **kwargs)


#: Allowed values per field (docs/model.md §Validation): ("real", lo, hi, lo_open),
#: ("int", lo, hi) or ("choice", options).  A field without a rule gets a generic one
#: from its default's type (tests/test_config.py asserts every field has a rule).
FIELD_RULES: dict[str, tuple] = {
    "dt": ("real", LENGTH_MIN, 60.0, False),
    **{k: ("int", 1, HORIZON_LIMIT) for k in ("HP_uav", "HC_uav", "HP_ell", "HC_ell")},
    **{k: ("real", 0.0, SPEED_LIMIT, False) for k in ("v0", "v_min", "v_c_min")},
    **{k: ("real", SPEED_MIN, SPEED_LIMIT, False) for k in ("v_max", "v_c_max")},
    "dalpha_max": ("real", 0.0, 10.0, False),
    "u1_max": ("real", 0.0, SPEED_LIMIT, False),
    "d1": ("real", 0.0, LENGTH_LIMIT, False),
    "d2": ("real", LENGTH_MIN, LENGTH_LIMIT, False),
    "l3": ("real", 0.0, 1e3, False),
    "l4": ("real", 0.0, 1e3, True),
    **{k: ("real", LENGTH_MIN, LENGTH_LIMIT, False) for k in ("a0", "b0", "l2", "axis_min", "lookahead")},
    "l1": ("real", 0.0, LENGTH_LIMIT, False),
    "u_v_max": ("real", 0.0, SPEED_LIMIT, False),
    "u_alpha_max": ("real", 0.0, 10.0, False),
    "u_theta_max": ("real", 0.0, 10.0, False),
    "u_theta_fallback": ("real", 0.0, 10.0, False),
    "u_a_max": ("real", 0.0, SPEED_LIMIT, False),
    "u_b_max": ("real", 0.0, SPEED_LIMIT, False),
    "guidance": ("choice", ("path", "literal")),
    "neighbours": ("int", 0, SLOT_LIMIT),
    "obstacle_slots": ("int", 0, SLOT_LIMIT),
    "reward_scale": ("real", 0.0, WEIGHT_LIMIT, True),
    # (kind, sample valid values, lower bound): a length in [COMM_RANGE_MIN, inf], inf for unlimited.
    "comm_range": ("real_or_inf", (math.inf, 1e4, 150.0, COMM_RANGE_MIN), COMM_RANGE_MIN),
    "comm_delay": ("int", 0, COMM_DELAY_LIMIT),
    "comm_loss": ("real", 0.0, 1.0, False),
}


def _generic_rule(default: Any) -> tuple:
    if isinstance(default, bool):
        return ("choice_bool",)
    if isinstance(default, numbers.Integral):
        return ("int", 0, 10**6)
    if isinstance(default, numbers.Real):
        return ("real", -LENGTH_LIMIT, LENGTH_LIMIT, False)
    return ("any",)


def _check_field(f: dataclasses.Field, value: Any) -> Any:
    rule = FIELD_RULES.get(f.name) or _generic_rule(f.default)
    unit = f.metadata.get("unit", "")
    if rule[0] == "real":
        return check_real(f.name, value, rule[1], rule[2], lo_open=rule[3], unit=unit)
    if rule[0] == "int":
        return check_int(f.name, value, rule[1], rule[2], unit=unit)
    if rule[0] == "choice":
        return check_choice(f.name, value, rule[1])
    if rule[0] == "real_or_inf":  # a length that may be unlimited (math.inf)
        inf = _is_real(value) and float(value) == math.inf
        return math.inf if inf else check_real(f.name, value, rule[2], math.inf, unit=unit)
    if rule[0] == "choice_bool" and not isinstance(value, bool):
        raise TypeError(f"{f.name} must be True or False, got {value!r}")
    return value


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
