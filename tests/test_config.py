"""FormationConfig and weight validation (docs/model.md §Validation): rules, messages,
consistency and normalization."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from formation_env.config import (
    FIELD_RULES,
    FormationConfig,
    StructureWeights,
    UAVWeights,
    check_int,
    check_real,
)

CONFIG_FIELDS = [f.name for f in dataclasses.fields(FormationConfig) if not f.name.endswith("_weights")]


def test_every_config_field_has_an_explicit_rule():
    assert set(CONFIG_FIELDS) == set(FIELD_RULES), "add a FIELD_RULES entry for each new config field"


def test_defaults_satisfy_every_rule():
    cfg = FormationConfig()
    for key in CONFIG_FIELDS:
        assert dataclasses.replace(cfg, **{key: getattr(cfg, key)}) == cfg


@pytest.mark.parametrize("key", [k for k in CONFIG_FIELDS if FIELD_RULES[k][0] == "real"])
def test_real_bounds_are_enforced_and_named(key):
    _, lo, hi, lo_open = FIELD_RULES[key]
    above = hi * 2 + 1
    with pytest.raises(ValueError, match=rf"^{key} must be a finite number in .*{re.escape(f'{hi:g}')}.*got {above!r}"):
        FormationConfig(**{key: above})
    below = lo if lo_open else lo - 1.0
    with pytest.raises(ValueError, match=rf"^{key} must"):
        FormationConfig(**{key: below})
    for wrong in ("1", None, True, [1.0]):
        with pytest.raises(TypeError, match=rf"^{key} must be a finite number"):
            FormationConfig(**{key: wrong})


@pytest.mark.parametrize("key", [k for k in CONFIG_FIELDS if FIELD_RULES[k][0] == "int"])
def test_int_fields_take_integers_only(key):
    cfg = FormationConfig()
    for wrong in (float(getattr(cfg, key)), True, "3", None):
        with pytest.raises(TypeError, match=rf"^{key} must be an integer in \["):
            FormationConfig(**{key: wrong})
    with pytest.raises(ValueError, match=rf"^{key} must be an integer"):
        FormationConfig(**{key: FIELD_RULES[key][2] + 1})


@pytest.mark.parametrize(("kwargs", "names"), [
    ({"HC_uav": 6, "HP_uav": 5}, ("HC_uav", "HP_uav")),
    ({"HC_ell": 8, "HP_ell": 7}, ("HC_ell", "HP_ell")),
    ({"v0": 1.0}, ("v0", "v_min")),
    ({"v0": 7.0}, ("v0", "v_max")),
    ({"v_c_min": 6.0}, ("v_c_min", "v_c_max")),
    ({"a0": 5.0}, ("a0", "axis_min")),
    ({"b0": 50.0, "axis_min": 60.0}, ("b0", "axis_min")),
    ({"u_v_max": 0.0, "u_alpha_max": 0.0, "u_a_max": 0.0, "u_b_max": 0.0}, ("u_v_max", "u_b_max")),
])
def test_consistency_errors_name_both_keys(kwargs, names):
    with pytest.raises(ValueError) as err:
        FormationConfig(**kwargs)
    assert all(n in str(err.value) for n in names), str(err.value)


def test_d1_above_d2_is_a_valid_j_col_blend():
    """f(d, d1, d2) is 1 below d1 and 0 above d1 + d2 for any d2 > 0: d1 >= d2 is allowed."""
    from formation_env.geometry import f_blend

    cfg = FormationConfig(d1=30.0, d2=5.0)
    d = np.array([0.0, 29.9, 30.0, 32.5, 35.0, 50.0])
    np.testing.assert_allclose(f_blend(d, cfg.d1, cfg.d2), [1.0, 1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match=r"^d2 must be a finite number in \[0.001"):
        FormationConfig(d2=0.0)  # d2 divides in f


def test_speeds_may_reach_zero_but_the_ceilings_divide():
    cfg = FormationConfig(v_min=0.0, v0=0.0, v_c_min=0.0)
    assert (cfg.v_min, cfg.v0, cfg.v_c_min) == (0.0, 0.0, 0.0)
    for key in ("v_max", "v_c_max"):
        with pytest.raises(ValueError, match=rf"^{key} must be a finite number in \[0.001, "):
            FormationConfig(v_min=0.0, v0=0.0, v_c_min=0.0, **{key: 0.0})


def test_one_free_structure_input_is_enough():
    cfg = FormationConfig(u_v_max=0.0, u_alpha_max=0.0, u_a_max=0.0, u_b_max=0.0, u_theta_max=0.01)
    assert cfg.structure_u_max == (0.0, 0.0, 0.01, 0.0, 0.0)


def test_new_fields_are_validated():
    with pytest.raises(ValueError, match="guidance must be one of \\['path', 'literal'\\], got 'astar'"):
        FormationConfig(guidance="astar")
    with pytest.raises(ValueError, match="lookahead"):
        FormationConfig(lookahead=0.0)
    with pytest.raises(ValueError, match="neighbours"):
        FormationConfig(neighbours=-1)
    with pytest.raises(TypeError, match="obstacle_slots"):
        FormationConfig(obstacle_slots=2.0)
    with pytest.raises(ValueError, match="reward_scale"):
        FormationConfig(reward_scale=-1.0)
    assert FormationConfig(neighbours=0, obstacle_slots=0).neighbours == 0


@pytest.mark.parametrize("cls", [StructureWeights, UAVWeights])
def test_weights_are_checked_and_normalized(cls):
    for f in dataclasses.fields(cls):
        for bad in (math.nan, -1.0, 1e10):
            with pytest.raises(ValueError, match=rf"^{f.name} must be a finite number in \[0, 1e\+09\]"):
                cls(**{f.name: bad})
        with pytest.raises(TypeError, match=f.name):
            cls(**{f.name: "1"})
        assert type(getattr(cls(**{f.name: np.float32(2)}), f.name)) is float


def test_weight_objects_must_have_the_right_type():
    with pytest.raises(TypeError, match="structure_weights must be a StructureWeights"):
        FormationConfig.from_kwargs(structure_weights={"w_c": 1.0})
    with pytest.raises(TypeError, match="uav_weights must be a UAVWeights"):
        FormationConfig(uav_weights=StructureWeights())
    with pytest.raises(ValueError, match="weights preset"):
        FormationConfig.from_kwargs(weights=3)


def test_values_are_normalized():
    cfg = FormationConfig(HP_uav=np.int64(8), dt=np.float32(0.5), v0=4)
    assert type(cfg.HP_uav) is int and type(cfg.dt) is float and type(cfg.v0) is float
    assert cfg == FormationConfig(HP_uav=8, dt=0.5) and hash(cfg.dt) == hash(0.5)


def test_check_helpers():
    assert check_real("x", 3, 0, 5) == 3.0 and check_int("n", np.int8(4), 0, 5) == 4
    with pytest.raises(ValueError, match=r"x must be a finite number in \(0, 5\] m, got 0"):
        check_real("x", 0, 0, 5, lo_open=True, unit="m")
    with pytest.raises(TypeError, match=r"n must be an integer in \[0, 5\], got True \(bool\)"):
        check_int("n", True, 0, 5)
