"""The data layouts declared once: the observation table and what is generated from it, and the named
parameter vectors and output columns of the kernels."""

from __future__ import annotations

import numpy as np

import formation_env.observation as obs_mod
from baselines import uav_mpc
from formation_env import simulator
from formation_env.config import FormationConfig
from formation_env.dynamics import VC
from formation_env.observation import (
    OBSERVATION_BLOCKS,
    decode_fields,
    decode_observation,
    encode_observations,
    layout_array,
    observation_bounds,
    observation_labels,
    observation_offsets,
    observation_size,
)

CFGS = [FormationConfig(), FormationConfig(HP_uav=3, HC_uav=2, neighbours=2, obstacle_slots=1)]


def test_everything_follows_the_table() -> None:
    for cfg in CFGS:
        off = observation_offsets(cfg)
        assert list(off) == [b.name for b in OBSERVATION_BLOCKS]
        D = observation_size(cfg)
        assert D == sum(b.count(cfg) * b.size for b in OBSERVATION_BLOCKS)
        starts = [s for s, _, _ in off.values()]
        assert starts[0] == 0 and all(s2 == s + n * z for (s, n, z), s2 in zip(off.values(), starts[1:], strict=False))
        labels = observation_labels(cfg)
        assert len(labels) == D == len(set(labels))
        low, high = observation_bounds(cfg)
        assert low.shape == high.shape == (D,) and np.all(low < high)
        for blk in OBSERVATION_BLOCKS:
            s, n, z = off[blk.name]
            if n == 0:  # a block absent from this config (the message ages without communication)
                continue
            for i, f in enumerate(blk.fields):
                j = s + (n - 1) * z + i  # the last repeat of the field
                assert labels[j].endswith(f.name) and (low[j], high[j]) == (np.float32(f.low), np.float32(f.high))
        np.testing.assert_array_equal(layout_array(cfg), [v for t in off.values() for v in t])
    assert observation_size(FormationConfig()) == 136  # the shipped models' length
    assert obs_mod.block_offsets(FormationConfig()) == (89, 124)
    for blk in OBSERVATION_BLOCKS:  # the generated docstring table lists every field
        for f in blk.fields:
            assert f"{blk.name}.{f.name}: {f.doc}" in obs_mod.__doc__


def test_decode_fields_returns_si_units() -> None:
    cfg = CFGS[1]
    rng = np.random.default_rng(3)
    uavs = np.concatenate([rng.uniform(-100, 100, (2, 4, 2)), rng.uniform(2, 6, (2, 4, 1)),
                           rng.uniform(-3, 3, (2, 4, 1))], -1)
    blocks = np.zeros((2, cfg.HP_uav + 1, 7))
    blocks[..., :2] = rng.uniform(-50, 50, (2, cfg.HP_uav + 1, 2))
    blocks[..., VC], blocks[..., 5], blocks[..., 6] = 3.0, 150.0, 80.0
    o = encode_observations(uavs, blocks, cfg)
    f = decode_fields(o, cfg)
    assert set(f) == {f"{b.name}.{x.name}" for b in OBSERVATION_BLOCKS for x in b.fields}
    np.testing.assert_allclose(f["own.v"], uavs[..., 2], rtol=1e-6)
    np.testing.assert_allclose(f["s.a"], 150.0, rtol=1e-6)
    assert f["s.x_c"].shape == (2, 4, cfg.HP_uav + 1) and f["o.present"].shape == (2, 4, cfg.neighbours)
    dec = decode_observation(o, cfg)
    np.testing.assert_allclose(dec["structure"][..., 5], f["s.a"])
    np.testing.assert_array_equal(dec["others_mask"], f["o.present"] > 0.5)


def test_kernel_parameter_vectors_and_columns_by_name() -> None:
    cfg = FormationConfig(d1=7.0, l3=4.0, reward_scale=0.5)
    p = simulator.kernel_params(cfg)
    assert len(p) == len(simulator.KERNEL_PARAMS)
    assert p[simulator._P["d1"]] == 7.0 and p[simulator._P["l3"]] == 4.0 and p[simulator._P_SCALE] == 0.5
    assert p[simulator._P["w_n2/HP"]] == cfg.uav_weights.w_n2 / cfg.HP_uav
    assert [simulator._O_JT, simulator._O_REWARD] == [simulator.OUT_COLUMNS.index("J_t"),
                                                      simulator.OUT_COLUMNS.index("reward")]
    st = uav_mpc.UAVMPCSettings(separation_margin=2.5)
    prm = uav_mpc._pair_params(cfg, st)
    assert prm[uav_mpc._R["d_safe"]] == 9.5 and prm[uav_mpc._R_WHARD] == st.w_hard
    assert len(uav_mpc.DMPC_TERMS) == len(uav_mpc._T)


def test_slot_blocks_end_with_their_presence_flag() -> None:
    """baselines/encoders.py pools the slots with the flag as their last entry: a new slot field goes before it."""
    for name in "ow":
        assert obs_mod.BLOCKS[name].fields[-1].name == "present"
