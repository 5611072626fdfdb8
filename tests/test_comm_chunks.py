"""The step and the communication step run chunk by chunk (formation_env/simulator.py ``step_comm_kernel``)
against the two kernels over all envs in turn, the reference; and what a stale compiled copy of the
communication step does (nothing, and the simulator compiles afresh)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from formation_env import simulator as smod
from formation_env.comm import SOURCE_STAMP, comm_kernel
from formation_env.vector import FormationVectorEnv

KW: dict[str, Any] = {"comm_range": 150.0, "comm_delay": 2, "comm_loss": 0.3}


def _in_turn(*args: Any) -> None:
    """The reference: :func:`step_kernel` over all envs, then :func:`comm_kernel` over all envs."""
    B = args[0].shape[0]
    smod.step_kernel(*args[:18], 0, B)
    t, key, sent, heard_t, cp, clay, clim, _chunk, stamp = args[18:]
    assert comm_kernel(args[0], args[2], t, key, sent, heard_t, cp, clay, clim, args[13], args[16], 0, B,
                       stamp) == stamp


def _state(env: FormationVectorEnv) -> list[np.ndarray]:
    sim = env._sim
    return [sim.obs, sim.out, sim.flags, sim.states, sim._trig, sim.comm.sent, sim.comm.heard_t]


@pytest.mark.parametrize(("chunk", "kw"), [(1, KW), (3, KW), (128, KW), (4, {"comm_range": 60.0}),
                                           (5, {"comm_delay": 1})])
def test_chunks_equal_the_two_kernels_in_turn(monkeypatch: pytest.MonkeyPatch, chunk: int, kw: dict) -> None:
    B, N = 11, 4  # B not a multiple of the chunk; episodes of 9 steps: autoresets mid-run
    envs = [FormationVectorEnv(B, scenario="paper_gathering", num_uavs=N, max_cycles=9, **kw) for _ in range(2)]
    drive = smod._step_with_comm
    monkeypatch.setattr(smod, "COMM_CHUNK", chunk)
    rng = np.random.default_rng(5)
    for k, env in enumerate(envs):
        monkeypatch.setattr(smod, "_step_with_comm", _in_turn if k else drive)
        env.reset(seed=2)
    for _ in range(25):
        u = rng.uniform(-1.5, 1.5, (B, N, 2)).astype(np.float32)
        outs = []
        for k, env in enumerate(envs):
            monkeypatch.setattr(smod, "_step_with_comm", _in_turn if k else drive)
            outs.append(env.step(u))
        assert all(np.array_equal(a, b) for a, b in zip(_state(envs[0]), _state(envs[1]), strict=True))
        assert all(np.array_equal(a, b) for a, b in zip(outs[0][:4], outs[1][:4], strict=True))


def test_a_stale_communication_step_writes_nothing_and_is_compiled_afresh(monkeypatch: pytest.MonkeyPatch) -> None:
    env = FormationVectorEnv(6, scenario="paper_gathering", num_uavs=3, **KW)
    env.reset(seed=1)
    sim, c = env._sim, env._sim.comm
    tab = sim.table
    args = (sim.states, sim._no_actions, sim.mode, sim.rows, tab.struct, tab.feats, tab.verts, tab.nverts, tab.edges,
            tab.circ, sim.poly_idx, sim.params, sim.layout, sim.obs, sim.out, sim.flags, sim._trig, sim.cull, sim.t,
            c.key, c.sent, c.heard_t, c.params, c.layout, c.limits)
    before = [a.copy() for a in _state(env)]
    stale = SOURCE_STAMP ^ 1  # what a copy compiled from another comm.py holds
    assert comm_kernel(*args[:1], sim.mode, sim.t, *args[19:25], sim.obs, sim._trig, 0, 6, stale) == SOURCE_STAMP
    assert smod.step_comm_kernel(*args, 2, stale) is False
    assert all(np.array_equal(a, b) for a, b in zip(before, _state(env), strict=True))

    class Stale:  # the cached step_comm_kernel as it is after comm.py changed: it runs nothing
        py_func = staticmethod(smod.step_comm_kernel.py_func)

        def __call__(self, *a: Any) -> bool:
            return False

    ref = FormationVectorEnv(6, scenario="paper_gathering", num_uavs=3, **KW)
    ref.reset(seed=1)
    monkeypatch.setattr(smod, "_fresh_step_comm", [])
    u = np.full((6, 3, 2), 0.3, np.float32)
    ref.step(u)
    monkeypatch.setattr(smod, "step_comm_kernel", Stale())
    env.step(u)
    assert len(smod._fresh_step_comm) == 1  # compiled afresh, then used
    assert all(np.array_equal(a, b) for a, b in zip(_state(env), _state(ref), strict=True))
