"""Communication between UAVs (formation_env/comm.py): config rules, the loss draws, the compiled step
against its numpy reference, range/delay/loss/horizon semantics on hand-made cases, the default path,
determinism, the vector env against the ParallelEnv, and the distributed MPC's message reading."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _compare import step_alongside

import formation_env
from baselines.uav_mpc import UAVMPC, MPCPolicy, UAVMPCSettings, UAVProblem, dmpc_terms
from formation_env import comm
from formation_env.comm import AGE_HORIZON, CommState, comm_enabled, comm_reference, loss_uniform, max_age
from formation_env.config import FormationConfig
from formation_env.observation import decode_observation, observation_offsets, observation_size
from formation_env.scenarios import make_scenario

# --------------------------------------------------------------------------- config


def test_defaults_disable_communication_and_bad_values_name_the_key() -> None:
    cfg = FormationConfig()
    assert (cfg.comm_range, cfg.comm_delay, cfg.comm_loss) == (math.inf, 0, 0.0) and not comm_enabled(cfg)
    assert FormationConfig(comm_range=float("inf")).comm_range == math.inf
    assert comm_enabled(FormationConfig(comm_range=150)) and FormationConfig(comm_range=150).comm_range == 150.0
    assert FormationConfig(comm_loss=1.0).comm_loss == 1.0  # nothing arrives
    for key, bad, err in (("comm_range", 0.0, ValueError), ("comm_range", 5.0, ValueError),
                          ("comm_range", float("nan"), ValueError), ("comm_range", "far", TypeError),
                          ("comm_delay", -1, ValueError), ("comm_delay", 1.0, TypeError),
                          ("comm_delay", True, TypeError), ("comm_loss", 1.01, ValueError),
                          ("comm_loss", -0.1, ValueError), ("comm_loss", math.inf, ValueError)):
        with pytest.raises(err, match=key):
            FormationConfig(**{key: bad})


def test_presets_are_config_keywords_and_registered_ids_make_them() -> None:
    assert comm.comm_preset("delayed") == {"comm_delay": 2}
    with pytest.raises(ValueError, match="short_range"):
        comm.comm_preset("nope")
    env = formation_env.registration.make_parallel("formation_env/FormationLossy-v0", num_uavs=3)
    assert env.cfg.comm_loss == 0.2 and comm_enabled(env.cfg)
    env = comm.short_range_env(num_uavs=3, comm_range=120.0)  # explicit keywords win
    assert env.cfg.comm_range == 120.0


# --------------------------------------------------------------------------- loss draws


def test_loss_draws_equal_their_numpy_reference_and_look_uniform() -> None:
    key = np.uint64(0x1234_5678_9ABC_DEF0)
    s, r = np.meshgrid(np.arange(40), np.arange(40), indexing="ij")
    for t in (0, 1, 77, 10**6):
        ref = comm.loss_uniform_reference(key, t, s, r)
        got = np.array([[loss_uniform(key, t, int(a), int(b)) for b in range(40)] for a in range(40)])
        assert np.array_equal(got, ref)
    u = np.concatenate([comm.loss_uniform_reference(key, t, s, r).ravel() for t in range(50)])
    assert 0.0 <= u.min() and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01 and abs(np.mean(u < 0.3) - 0.3) < 0.01
    assert not np.array_equal(comm.loss_uniform_reference(key, 3, s, r), comm.loss_uniform_reference(key, 3, r, s))


def test_loss_pass_decides_as_loss_uniform() -> None:
    """The kernel's loss decisions (integer threshold on the 53-bit draw, the counter's mix shared)
    are ``loss_uniform(key, t, sender, receiver) >= loss``, also at losses equal to a draw."""
    N, key = 8, np.uint64(0xDEAD_BEEF_0BAD_F00D)
    pair_c = np.array([np.uint64(j) * comm._C_S + np.uint64(i) * comm._C_R for j in range(N) for i in range(N)])
    for t in (0, 5, 12345):
        u = np.array([loss_uniform(key, t, j, i) for j in range(N) for i in range(N)])
        row, ok = np.empty(N * N, np.uint64), np.empty(N * N, bool)
        comm._counter_mix(t, pair_c, row)
        for loss in (0.2, 0.5, 1.0, float(u[3]), float(np.nextafter(u[3], 1.0)), float(u.min()), float(u.max())):
            comm._loss_pass(key, row, comm._loss_threshold(loss), ok)
            assert np.array_equal(ok, u >= loss), (t, loss)


# --------------------------------------------------------------------------- the compiled step


def _run(cfg: FormationConfig, traj: np.ndarray, keys: list[int]) -> tuple[list, list]:
    """Drive a CommState over states ``traj`` (T, B, N, 4) from step 0; the inboxes and observations per step."""
    T, B, N, _ = traj.shape
    st = CommState(cfg, N, B)
    st.key[:] = np.array(keys, np.uint64)
    obs = np.zeros((B, N, observation_size(cfg)), np.float32)
    inboxes, observations = [], []
    for t in range(T):
        mode = np.full(B, 2 if t == 0 else 1, np.int8)
        st.run(traj[t], mode, np.full(B, t, np.int64), obs)
        inboxes.append((st.heard_t.copy(), np.stack([st.heard(b, t) for b in range(B)])))
        observations.append(obs.copy())
    return inboxes, observations


def _expected_slots(x: np.ndarray, heard_t: np.ndarray, heard: np.ndarray, t: int, cfg: FormationConfig
                    ) -> np.ndarray:
    """Neighbour slots and ages (J, 6) of one receiver state ``x`` (4,) from its inbox, in numpy."""
    J = cfg.neighbours
    H = max_age(cfg)
    ok = (heard_t >= 0) & (t - heard_t <= H)
    idx = np.flatnonzero(ok)
    d = np.hypot(heard[idx, 0] - x[0], heard[idx, 1] - x[1])
    out = np.zeros((J, 6))
    c, s = math.cos(x[3]), math.sin(x[3])
    for k, j in enumerate(idx[np.argsort(d, kind="stable")][:J]):
        dx, dy = heard[j, 0] - x[0], heard[j, 1] - x[1]
        dvx, dvy = heard[j, 2] - x[2] * c, heard[j, 3] - x[2] * s
        out[k] = [np.clip((c * dx + s * dy) / cfg.a0, -5, 5), np.clip((c * dy - s * dx) / cfg.a0, -5, 5),
                  np.clip((c * dvx + s * dvy) / cfg.v_max, -2, 2), np.clip((c * dvy - s * dvx) / cfg.v_max, -2, 2),
                  1.0, (t - heard_t[j]) / H]
    return out


@pytest.mark.parametrize("kw", [{"comm_delay": 2, "comm_loss": 0.3, "comm_range": 60.0},
                                {"comm_delay": 0, "comm_loss": 0.5}, {"comm_range": 45.0, "neighbours": 2}])
def test_kernel_equals_the_numpy_reference(kw: dict) -> None:
    cfg = FormationConfig(**kw)
    rng = np.random.default_rng(0)
    T, B, N = 30, 3, 5
    x0 = np.concatenate([rng.uniform(-50, 50, (B, N, 2)), rng.uniform(2, 6, (B, N, 1)),
                         rng.uniform(-3, 3, (B, N, 1))], -1)
    traj = x0 + np.cumsum(rng.normal(0, 3.0, (T, B, N, 4)) * [1, 1, 0.1, 0.1], 0)
    keys = [11, 12, 13]
    inboxes, observations = _run(cfg, traj, keys)
    o_nb, o_a = observation_offsets(cfg)["o"][0], observation_offsets(cfg)["a"][0]
    J = cfg.neighbours
    for t in range(T):
        for b in range(B):
            heard_t, heard = comm_reference(traj[t, b], t, keys[b], cfg, [traj[s, b] for s in range(t + 1)])
            got_t = inboxes[t][0][b]
            assert np.array_equal(got_t, heard_t), (t, b)
            use = (got_t >= 0) & (t - got_t <= max_age(cfg))  # older messages are forgotten (NaN)
            assert np.array_equal(inboxes[t][1][b][use], heard[use]), (t, b)
            assert np.all(np.isnan(inboxes[t][1][b][~use])), (t, b)
            for i in range(N):
                want = _expected_slots(traj[t, b, i], heard_t[i], heard[i], t, cfg)
                ob = observations[t][b, i]
                got = np.concatenate([ob[o_nb:o_nb + 5 * J].reshape(J, 5), ob[o_a:o_a + J, None]], 1)
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=f"{t} {b} {i}")
    assert any(inboxes[-1][0][b][0, 1] < T - 1 - cfg.comm_delay for b in range(B))  # something was lost or far


def _line(t_steps: int, gap: float, n: int = 2) -> np.ndarray:
    """UAVs ``gap`` m apart on a line, standing still: (T, 1, N, 4)."""
    x = np.zeros((t_steps, 1, n, 4))
    x[..., 0] = gap * np.arange(n)
    x[..., 2] = 3.0
    return x


def test_delay_a_message_arrives_delay_steps_later_with_its_age() -> None:
    cfg = FormationConfig(comm_delay=2)
    traj = _line(5, 30.0)
    traj[:, 0, 1, 1] = np.arange(5) * 10.0  # UAV 1 moves, so its messages differ by step
    inboxes, observations = _run(cfg, traj, [0])
    o_nb, o_a = observation_offsets(cfg)["o"][0], observation_offsets(cfg)["a"][0]
    for t in range(5):
        heard_t, heard = inboxes[t][0][0], inboxes[t][1][0]
        ob = observations[t][0, 0]
        if t < 2:  # only the pre-flight exchange's starting state so far, aged t
            assert heard_t[0, 1] == 0 and heard[0, 1, 1] == 0.0
            assert ob[o_nb + 4] == 1.0 and ob[o_a] == np.float32(t / max_age(cfg)) and ob[o_nb + 1] == 0.0
        else:
            assert heard_t[0, 1] == t - 2 and heard[0, 1, 1] == 10.0 * (t - 2)
            assert ob[o_nb + 4] == 1.0 and ob[o_a] == np.float32(2 / max_age(cfg))
            np.testing.assert_allclose(ob[o_nb + 1], 10.0 * (t - 2) / cfg.a0, rtol=1e-6)


def test_range_is_checked_at_send_time_and_old_messages_are_forgotten() -> None:
    cfg = FormationConfig(comm_range=100.0)
    T = 16
    traj = _line(T, 50.0, 3)  # 0-1 and 1-2 within range, 0-2 at exactly 100 m (in range)
    traj[3:, 0, 2, 0] = 100.5  # UAV 2 leaves UAV 0's range after step 2
    inboxes, observations = _run(cfg, traj, [0])
    o_nb, o_a = observation_offsets(cfg)["o"][0], observation_offsets(cfg)["a"][0]
    for t in range(T):
        heard_t = inboxes[t][0][0]
        assert heard_t[0, 1] == t and heard_t[1, 2] == t
        assert heard_t[0, 2] == min(t, 2) and heard_t[2, 0] == min(t, 2)
        slots = observations[t][0, 0, o_nb:o_nb + 10].reshape(2, 5)
        if t - 2 <= AGE_HORIZON:
            assert slots[1, 4] == 1.0 and observations[t][0, 0, o_a + 1] == np.float32(max(t - 2, 0) / AGE_HORIZON)
            assert slots[1, 0] == np.float32(100.0 / cfg.a0)  # the last known position, not the true one
        else:
            assert np.all(slots[1] == 0.0)  # older than the horizon: empty


def test_loss_drops_exactly_the_messages_whose_draw_is_below_the_loss() -> None:
    cfg = FormationConfig(comm_loss=0.6)
    traj = _line(40, 20.0)
    inboxes, _ = _run(cfg, traj, [99])
    arrived = [t for t in range(40) if inboxes[t][0][0][0, 1] == t]
    want = [t for t in range(1, 40) if loss_uniform(np.uint64(99), t, 1, 0) >= 0.6]
    assert arrived == [0, *want] and 5 < len(want) < 30  # the pre-flight exchange (step 0) is never lost


# --------------------------------------------------------------------------- env


def test_default_path_has_no_comm_state_and_keeps_the_observation_size() -> None:
    env = formation_env.parallel_env(num_uavs=4)
    assert env._sim.comm is None and observation_size(env.cfg) == 136
    cfg = FormationConfig(comm_delay=1)
    assert observation_size(cfg) == 136 + cfg.neighbours
    env = formation_env.parallel_env(num_uavs=4, comm_delay=1)
    obs, _ = env.reset(seed=0)
    assert obs["uav_0"].shape == (136 + 7,) and env.observation_space("uav_0").contains(obs["uav_0"])
    o_nb, o_a = observation_offsets(env.cfg)["o"][0], observation_offsets(env.cfg)["a"][0]
    assert np.all(obs["uav_0"][o_nb + 4:o_nb + 5 * 3:5] == 1)  # the pre-flight exchange: all 3 heard at step 0
    assert np.all(obs["uav_0"][o_a:o_a + 7] == 0)  # aged 0


def test_communication_changes_no_layout_and_is_deterministic_under_seed() -> None:
    scen = make_scenario("random").with_(num_uavs=4, max_cycles=12)

    def roll(seed: int, **kw: object) -> tuple[list, np.ndarray]:
        env = formation_env.parallel_env(scen, **kw)
        obs, _ = env.reset(seed=seed)
        out = [np.stack(list(obs.values()))]
        while env.agents:
            obs, *_ = env.step({a: np.array([0.2, 0.1], np.float32) for a in env.agents})
            out.append(np.stack(list(obs.values())))
        obs, _ = env.reset()  # a second episode from the same generator
        return out, env.world_state()[1]

    a, xa = roll(3, comm_loss=0.5, comm_delay=1)
    b, _ = roll(3, comm_loss=0.5, comm_delay=1)
    c, _ = roll(4, comm_loss=0.5, comm_delay=1)
    _, x_off = roll(3)
    assert all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))
    assert not all(np.array_equal(p, q) for p, q in zip(a, c, strict=True))
    assert np.array_equal(xa, x_off)  # the child stream leaves the episode draws as they were


def test_vector_env_equals_parallel_env_with_communication() -> None:
    scen = make_scenario("paper_gathering").with_(max_cycles=8, num_uavs=4)
    ends = step_alongside(scen, 3, seed=7, steps=20, comm_delay=1, comm_loss=0.3, comm_range=150.0)
    assert {e.env for e in ends} == {0, 1, 2} and all(e.kind == "truncated" for e in ends)  # two episodes each

def test_safety_cost_and_reward_keep_the_true_positions() -> None:
    base = formation_env.parallel_env(num_uavs=4, max_cycles=10)
    lossy = formation_env.parallel_env(num_uavs=4, max_cycles=10, comm_loss=0.9, comm_delay=3)
    for e in (base, lossy):
        e.reset(seed=2)
    for _ in range(10):
        act = {a: np.array([0.3, -0.1], np.float32) for a in base.agents}
        _, r0, *_, i0 = base.step(act)
        _, r1, *_, i1 = lossy.step(act)
        assert r0 == r1 and i0 == i1


# --------------------------------------------------------------------------- policies


def test_extrapolated_others_fly_the_last_message_on_for_its_age() -> None:
    cfg = FormationConfig(comm_delay=2)
    env = formation_env.parallel_env(num_uavs=3, comm_delay=2)
    obs, _ = env.reset(seed=0)
    for _ in range(4):
        obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    dec = decode_observation(np.stack(list(obs.values())), cfg)
    assert np.all(dec["others_age"][dec["others_mask"]] == 2)
    ext = comm.extrapolated_others(dec, cfg)
    vel = dec["others_vel"] + np.stack([dec["v"], np.zeros(3)], -1)[:, None]
    np.testing.assert_allclose(ext[:, :2], dec["others"][:, :2] + 2 * cfg.dt * vel[:, :2])
    off = decode_observation(np.zeros((1, 136), np.float32), FormationConfig())
    assert comm.extrapolated_others(off, FormationConfig()) is off["others"]


def test_dmpc_kernel_with_age_margins_equals_its_numpy_reference() -> None:
    cfg = FormationConfig()
    rng = np.random.default_rng(4)
    B, M, HP = 5, 3, cfg.HP_uav
    x0 = np.tile([0.0, 0.0, 4.0, 0.0], (B, 1))
    structure = np.tile([60.0, 0.0, 4.0, 0.0, 0.0, 200.0, 100.0], (B, HP, 1))
    structure[..., 0] += 4.0 * np.arange(1, HP + 1)
    others = rng.uniform(-20, 40, (B, HP, M, 2))
    others[0, :, 2] = np.inf
    margin = rng.uniform(0, 10, (B, M))
    p = UAVProblem(x0, structure, others, predicted=True, obstacle_points=np.full((B, 1, 2), np.inf),
                   own_plan=rng.uniform(0, 40, (B, HP, 2)), others_margin=margin)
    U = rng.uniform(-1, 1, (B, 16, cfg.HC_uav, 2)) * np.asarray(cfg.uav_u_max)
    mpc = UAVMPC(cfg)
    mpc.use_kernel = False
    ref = mpc.terms(p, U)
    got = dmpc_terms(p, U, cfg, UAVMPCSettings())
    for k in ref:
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-9, atol=1e-9, err_msg=k)
    no_margin = dmpc_terms(UAVProblem(x0, structure, others, True, p.obstacle_points, p.own_plan), U, cfg,
                           UAVMPCSettings())
    assert np.all(got["J_sep"] >= no_margin["J_sep"]) and np.any(got["J_sep"] > no_margin["J_sep"])


def test_dmpc_reads_the_same_plans_through_the_inbox_when_messages_are_fresh() -> None:
    """With a range that never binds (communication on, every message fresh), the plans the MPC reads
    from the messages are the ones its one-step-late channel holds, in the same frame."""
    env = formation_env.parallel_env(num_uavs=5, comm_range=1e9, max_cycles=8)
    pol = MPCPolicy(env.cfg, 5, inbox=comm.inbox_reader(env))
    assert pol.messages is not None
    obs, _ = env.reset(seed=1)
    pol.reset(1)
    for _ in range(5):
        obs, *_ = env.step(pol.act(obs))
    ages = pol.inbox()
    assert np.all(ages[~np.eye(5, dtype=bool)] == 0)
    pred, _ = pol.messages.predictions(ages)
    # The channel's plans are in the structure frame of the current step, shifted by one step.
    want = pol.channel.plans[:, 1:]
    for i in range(5):
        for j in range(5):
            if i != j:
                np.testing.assert_allclose(pred[i, j], want[j], atol=1e-3)


def test_perfect_links_reproduce_the_true_neighbour_slots_bit_for_bit() -> None:
    """Communication on but never limiting (a range no pair reaches, no delay, no loss): the slots the
    comm kernel rewrites from the inboxes equal the simulator's true ones, and rewards and infos are equal."""
    base = formation_env.parallel_env(num_uavs=6, max_cycles=15)
    on = formation_env.parallel_env(num_uavs=6, max_cycles=15, comm_range=1e12)
    D = observation_size(base.cfg)
    o0, _ = base.reset(seed=5)
    o1, _ = on.reset(seed=5)
    rng = np.random.default_rng(0)
    while base.agents:
        for a in base.possible_agents:
            assert np.array_equal(o0[a], o1[a][:D]) and np.all(o1[a][D:] == 0)
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in base.agents}
        o0, r0, *_, i0 = base.step(act)
        o1, r1, *_, i1 = on.step(act)
        assert r0 == r1 and i0 == i1


def test_the_one_learner_view_flies_the_others_on_the_slots() -> None:
    """A subset of the team (the one-learner view) cannot be matched to the inbox's rows: the MPC
    flies it on the messages in its slots, and steps without error."""
    from baselines.policies import policy_factory

    env = formation_env.OneLearnerEnv(others_policy=policy_factory("mpc"), num_uavs=4, comm_delay=1, max_cycles=5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (136 + 7,)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(2, np.float32))
    assert env.others_policy.messages is not None and not env.others_policy._reads_messages(3)


@pytest.mark.parametrize("N, J", [(6, 7), (12, 7), (12, 3), (9, 8)])
def test_kernel_slot_order_breaks_distance_ties_by_index(N: int, J: int) -> None:
    """UAVs on a 10 m lattice (many exactly equal distances, some UAVs on one point), with fewer, as many
    or more candidates than slots (range, loss and delay vary the count): each receiver's slots are the stable
    argsort of the distances (nearest first, ties by the lower sender index), the numpy reference."""
    cfg = FormationConfig(comm_delay=1, comm_loss=0.3, comm_range=25.0, neighbours=J)
    rng = np.random.default_rng(N * 10 + J)
    T, B = 8, 3
    traj = np.zeros((T, B, N, 4))
    traj[..., :2] = 10.0 * rng.integers(-2, 3, (T, B, N, 2))
    traj[..., 2] = rng.uniform(2, 6, (T, B, N))
    traj[..., 3] = rng.uniform(-3, 3, (T, B, N))
    keys = [21, 22, 23]
    inboxes, observations = _run(cfg, traj, keys)
    o_nb, o_a = observation_offsets(cfg)["o"][0], observation_offsets(cfg)["a"][0]
    counts = set()
    for t in range(T):
        for b in range(B):
            heard_t, heard = comm_reference(traj[t, b], t, keys[b], cfg, [traj[s, b] for s in range(t + 1)])
            assert np.array_equal(inboxes[t][0][b], heard_t), (t, b)
            for i in range(N):
                counts.add(int(np.sum((heard_t[i] >= 0) & (t - heard_t[i] <= max_age(cfg)))))
                want = _expected_slots(traj[t, b, i], heard_t[i], heard[i], t, cfg)
                ob = observations[t][b, i]
                got = np.concatenate([ob[o_nb:o_nb + 5 * J].reshape(J, 5), ob[o_a:o_a + J, None]], 1)
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=f"{t} {b} {i}")
    assert min(counts) < J and (max(counts) > J or N - 1 <= J)  # the slots were both short and (if N allows) full


def test_age_margin_is_a_softer_tier_than_the_separation() -> None:
    """Against one plan of margin om: inside d_safe + om only, a step costs age_margin_weight of a
    hard violation; inside d_safe it costs the full hard penalty as well (docs/model.md §Communication)."""
    from baselines.uav_mpc import constraint_weights, pair_obstacle_terms

    cfg, st = FormationConfig(), UAVMPCSettings()
    HP, d_safe = cfg.HP_uav, cfg.d1 + st.separation_margin
    traj = np.zeros((1, 1, HP, 4))
    tw = constraint_weights(HP)
    for d, base in ((d_safe + 4.0, False), (d_safe - 2.0, True)):
        others = np.zeros((1, HP, 1, 2))
        others[0, 0, 0] = (d, 0.0)  # near at the first predicted step only
        others[0, 1:, 0] = (1e3, 0.0)
        for kernel in (True, False):
            got = pair_obstacle_terms(traj, others, None, cfg, st, use_kernel=kernel, margins=np.array([[10.0]]))
            soft = st.age_margin_weight * st.w_hard * tw[0] * (1 + (d_safe + 10.0 - d) / d_safe)
            hard = st.w_hard * tw[0] * (1 + (d_safe - d) / d_safe) if base else 0.0
            np.testing.assert_allclose(got["J_sep"][0, 0], soft + hard, rtol=1e-12)


def _delayed_policy_after(steps: int, **settings: object) -> tuple[MPCPolicy, dict, dict]:
    """A dmpc on 6 UAVs with delay 2, flown ``steps`` steps: (policy, decoded observation now, observations)."""
    env = formation_env.parallel_env(num_uavs=6, comm_delay=2, max_cycles=steps + 2)
    pol = MPCPolicy(env.cfg, 6, settings=UAVMPCSettings(**settings), inbox=comm.inbox_reader(env))
    obs, _ = env.reset(seed=3)
    pol.reset(3)
    for _ in range(steps):
        obs, *_ = env.step(pol.act(obs))
    dec = decode_observation(np.stack([obs[a] for a in env.possible_agents]), env.cfg, 6)
    return pol, dec, obs


def test_receive_with_senders_equals_the_messages_receive() -> None:
    """PlanMessages.receive_with_senders is PlanMessages.receive plus indices, and the
    indices name the senders whose predictions it returns."""
    pol, dec, _ = _delayed_policy_after(6)
    st, cfg = pol.settings, pol.cfg
    own_plan = pol.channel.own_plans(dec["structure"][:, 0])
    args = (dec, pol.inbox(), own_plan, cfg.d1 + cfg.d2 + st.neighbour_margin, 2, st.age_margin)
    want, want_margin = pol.messages.receive(*args)
    got, got_margin, senders = pol.messages.receive_with_senders(*args)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_margin, want_margin)
    assert senders.shape == got_margin.shape == (6, 2)
    ages = pol.inbox()
    kept = np.isfinite(got[:, 0, :, 0])  # (N, M): a sender within range (the others: inf, margin 0)
    assert kept.any()
    np.testing.assert_array_equal(got_margin, np.where(kept, st.age_margin * ages[np.arange(6)[:, None], senders], 0))
    assert not np.any(kept & (senders == np.arange(6)[:, None]))  # nobody reads itself


def test_right_of_way_keeps_the_age_margin_only_against_lower_indices() -> None:
    """With age_margin_priority a receiver keeps a stale plan's full age margin only when the sender's index
    is lower (it gives way), against a higher index age_margin_lead of it; without it, the full margin against
    every stale plan (docs/model.md §Communication)."""
    for priority in (True, False):
        pol, dec, _ = _delayed_policy_after(6, age_margin_priority=priority)
        st, cfg = pol.settings, pol.cfg
        own_plan = pol.channel.own_plans(dec["structure"][:, 0])
        _, margin, senders = pol.messages.receive_with_senders(dec, pol.inbox(), own_plan,
                                                               cfg.d1 + cfg.d2 + st.neighbour_margin,
                                                               st.max_neighbours, st.age_margin)
        got = pol.problem(dec).others_margin
        assert np.any(margin > 0)  # delay 2: the messages are stale
        lower = senders < np.arange(6)[:, None]
        np.testing.assert_array_equal(got, np.where(lower, margin, st.age_margin_lead * margin) if priority else margin)
        assert 0 < st.age_margin_lead < 1
        assert not priority or (lower.any() and (~lower).any())
