"""The distributed UAV MPC (mode="dmpc") and the literal eq. (19) mode."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from baselines.uav_mpc import (
    REFINE_SETTINGS,
    UAVMPC,
    MPCPolicy,
    PlanChannel,
    UAVMPCSettings,
    UAVProblem,
    consistency_term,
    constraint_weights,
    from_structure_frame,
    pair_obstacle_terms,
    rollout,
    to_structure_frame,
)
from formation_env import FormationConfig, parallel_env
from formation_env.costs import J_col, predicted_pair_distances, total, uav_cost_terms
from formation_env.dynamics import SA, SB, THETA, VC, XC, V, uav_rollout_blocked
from formation_env.observation import decode_observation

# A short passage: a 300 m gate 400 m ahead, 16 UAVs in a line.
SHORT_PASSAGE = {
    "name": "short_passage",
    "start": [0.0, 0.0],
    "target": [650.0, 0.0],
    "obstacles": [
        [[350, 150], [450, 150], [450, 450], [350, 450]],
        [[350, -450], [450, -450], [450, -150], [350, -150]],
    ],
    "num_uavs": 16,
    "uav_start": "line",
    "max_cycles": 220,
}


def _stack(obs: dict) -> np.ndarray:
    return np.stack(list(obs.values()))


def _flown_problem(num_uavs: int, steps: int, mode: str = "dmpc"):
    """Env, policy and the policy's problem after flying ``steps`` steps of SHORT_PASSAGE (seed 0)."""
    env = parallel_env(SHORT_PASSAGE, num_uavs=num_uavs)
    pol = MPCPolicy(env.cfg, env.num_uavs, mode=mode)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    for _ in range(steps):
        obs, *_ = env.step(pol.act(obs))
    return env, pol, pol.problem(decode_observation(_stack(obs), env.cfg))


def _assert_fused_kernel_equals_numpy(pol: MPCPolicy, p, U: np.ndarray) -> dict:
    """The fused kernel's J terms equal the numpy path's (1e-9); returns the numpy terms."""
    pol.mpc.use_kernel = True
    fast = pol.mpc.terms(p, U)
    pol.mpc.use_kernel = False
    ref = pol.mpc.terms(p, U)
    assert set(fast) == set(ref)
    for k in ref:
        np.testing.assert_allclose(fast[k], ref[k], rtol=1e-9, atol=1e-9)
    return ref


def test_kernel_equals_numpy_reference() -> None:
    cfg, st = FormationConfig(), UAVMPCSettings()
    rng = np.random.default_rng(0)
    traj = rng.uniform(-60, 60, (5, 7, cfg.HP_uav, 4))
    others = rng.uniform(-60, 60, (5, cfg.HP_uav, 6, 2))
    others[:, :, 4:] = np.inf  # out-of-range neighbours
    points = rng.uniform(-30, 30, (5, 4, 2))
    points[:, 3] = np.inf  # empty obstacle slot
    points[0, 2] = 0.0  # inside an obstacle: no half-plane
    fast = pair_obstacle_terms(traj, others, points, cfg, st)
    ref = pair_obstacle_terms(traj, others, points, cfg, st, use_kernel=False)
    assert all(ref[k].max() > 0 for k in ref)  # every term is exercised
    for k in ref:
        np.testing.assert_allclose(fast[k], ref[k], rtol=1e-12, atol=1e-9)


def test_structure_frame_round_trip() -> None:
    rng = np.random.default_rng(1)
    block = rng.normal(size=(3, 7)) * 50
    p = rng.normal(size=(3, 5, 2)) * 100
    np.testing.assert_allclose(from_structure_frame(to_structure_frame(p, block), block), p, atol=1e-9)


def test_messages_arrive_in_each_receivers_frame() -> None:
    """A plan published at t, read at t+1, gives the sender's true position at t+2
    in the receiver's own frame (that position depends only on inputs applied by then)."""
    env = parallel_env(SHORT_PASSAGE, num_uavs=5)
    pol = MPCPolicy(env.cfg, env.num_uavs)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    obs, *_ = env.step(pol.act(obs))  # t = 1: the channel holds the plans made at t = 0
    _, x1 = env.world_state()
    dec = decode_observation(_stack(obs), env.cfg)
    received = pol.channel.receive(dec["structure"][:, 0], radius=1e9, cap=10)  # (N, HP, N-1, 2)
    env.step(pol.act(obs))
    _, x2 = env.world_state()
    assert received is not None and received.shape[:3] == (5, env.cfg.HP_uav, 4)
    for i in range(5):
        c, s = np.cos(x1[i, 3]), np.sin(x1[i, 3])
        rel = np.delete(x2[:, :2], i, 0) - x1[i, :2]
        expected = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
        d = np.hypot(*(received[i, 0][:, None] - expected[None]).transpose(2, 0, 1))
        assert np.all(d.min(1) < 1e-3)  # up to float32 observations and actions


def test_neighbour_cutoff_equals_full_sum() -> None:
    """With every plan within range, the cutoff's J_col is the full sum over all others;
    with some out of range, the own plan's J_col still equals the full sum."""
    cfg, st = FormationConfig(), UAVMPCSettings(max_neighbours=20)
    rng = np.random.default_rng(2)
    n, HP = 9, cfg.HP_uav
    for spread in (15.0, 200.0):  # all within d1 + d2 + margin, then spread out
        start = rng.uniform(-spread, spread, (n, 1, 2))
        world = start + np.cumsum(rng.uniform(-3, 3, (n, HP + 1, 2)), 1)  # plans, t+1..t+HP+1
        block0 = np.zeros((n, 7))  # every frame equal to the structure frame
        ch = PlanChannel()
        ch.publish(world, block0)
        got = ch.receive(block0, cfg.d1 + cfg.d2 + st.neighbour_margin, st.max_neighbours)
        own = np.concatenate([world[:, 1:], np.zeros((n, HP, 2))], -1)[:, None]  # (N, 1, HP, 4)
        full = np.stack([np.delete(world[:, 1:], i, 0).transpose(1, 0, 2) for i in range(n)])
        j_cut = J_col(predicted_pair_distances(own, got[:, None]), 1.0, cfg.d1, cfg.d2)
        j_full = J_col(predicted_pair_distances(own, full[:, None]), 1.0, cfg.d1, cfg.d2)
        np.testing.assert_allclose(j_cut, j_full, rtol=1e-12)
        if spread < 100:
            assert got.shape[2] == n - 1 and np.isfinite(got).all()
        else:
            assert j_full.max() > 0 and not np.isfinite(got).all()


def _old_eq19_solve(mpc_rng: np.random.Generator, U_prev: np.ndarray, x0: np.ndarray, structure: np.ndarray,
                    others: np.ndarray, cfg: FormationConfig) -> np.ndarray:
    """The pre-port eq. (19) solver (commit 2001975), written out as the reference."""
    u_max, hc = np.asarray(cfg.uav_u_max, float), cfg.HC_uav
    levels = list(itertools.product((-1.0, 0.0, 1.0), (-1.0, -0.4, 0.0, 0.4, 1.0)))
    prims = np.repeat((np.array(levels) * u_max)[:, None, :], hc, 1)

    def cost(U: np.ndarray) -> np.ndarray:
        traj = uav_rollout_blocked(x0[:, None], U, cfg.HP_uav, cfg)
        return total(uav_cost_terms(traj, structure[:, None], others[:, None], U, cfg))

    def merge(S, J, bU, bJ):
        r, i = np.arange(len(J)), np.argmin(J, 1)
        if bU is None:
            return S[r, i].copy(), J[r, i]
        better = J[r, i] < bJ
        return np.where(better[:, None, None], S[r, i], bU), np.where(better, J[r, i], bJ)

    B = len(x0)
    warm = np.concatenate([U_prev[:, 1:], U_prev[:, -1:]], 1)
    cands = np.concatenate([warm[:, None], np.zeros((B, 1, hc, 2)), np.broadcast_to(prims, (B,) + prims.shape)], 1)
    bU, bJ = merge(cands, cost(cands), None, None)
    mean, std = bU.copy(), np.broadcast_to(0.4 * u_max, bU.shape).copy()
    for _ in range(2):
        S = np.clip(mean[:, None] + mpc_rng.standard_normal((B, 24, hc, 2)) * std[:, None], -u_max, u_max)
        J = cost(S)
        elite = np.take_along_axis(S, np.argsort(J, 1)[:, :6, None, None], 1)
        bU, bJ = merge(S, J, bU, bJ)
        mean, std = 0.5 * (elite.mean(1) + bU), 0.5 * (elite.std(1) + std) * 0.6
    n = 2 * hc
    step, (k, j) = np.full(B, 0.2), np.divmod(np.arange(n), 2)
    moves = np.zeros((B, 2 * n, hc, 2))
    moves[:, np.arange(n), k, j] = step[:, None] * u_max[j]
    moves[:, n:] = -moves[:, :n]
    cands = np.clip(bU[:, None] + moves, -u_max, u_max)
    bU, _ = merge(cands, cost(cands), bU, bJ)
    return bU


def test_eq19_mode_equals_the_old_solver() -> None:
    env = parallel_env(SHORT_PASSAGE, num_uavs=8)
    cfg = env.cfg
    pol = MPCPolicy(cfg, env.num_uavs, mode="eq19")
    obs, _ = env.reset(seed=3)
    pol.reset(3)
    rng, U_prev = np.random.default_rng(3), np.zeros((8, cfg.HC_uav, 2))
    for _ in range(12):
        dec = decode_observation(_stack(obs), cfg)
        U_prev = _old_eq19_solve(rng, U_prev, dec["own"], dec["structure"][:, 1:], dec["others"], cfg)
        act = pol.act(obs)
        np.testing.assert_array_equal(np.stack(list(act.values())), U_prev[:, 0].astype(np.float32))
        obs, *_ = env.step(act)


@pytest.mark.parametrize("mode", ["dmpc", "eq19"])
def test_never_worse_than_zero_or_warm_start(mode: str) -> None:
    env, _, problem = _flown_problem(6, 3, mode)
    mpc = UAVMPC(env.cfg)
    warm = np.random.default_rng(5).uniform(-1, 1, (6, env.cfg.HC_uav, 2)) * mpc.u_max
    mpc.U_prev = warm.copy()
    U = mpc.solve(problem)
    shifted = np.concatenate([warm[:, 1:], warm[:, -1:]], 1)
    J = mpc.cost(problem, np.stack([U, np.zeros_like(U), shifted], 1))
    assert np.all(J[:, 0] <= J[:, 1:].min(1) + 1e-9)
    assert np.all(np.abs(U) <= mpc.u_max + 1e-12)


def test_reference_rollout_16_uavs_is_collision_free() -> None:
    env = parallel_env(SHORT_PASSAGE)
    pol = MPCPolicy(env.cfg, env.num_uavs)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    n, viol, hits, inside, reached = env.num_uavs, 0, 0, [], False
    iu = np.triu_indices(n, 1)
    while env.agents:
        obs, _, term, _, info = env.step(pol.act(obs))
        _, x = env.world_state()
        viol += int((np.hypot(*(x[:, None, :2] - x[None, :, :2]).transpose(2, 0, 1))[iu] < env.cfg.d1).sum())
        hits += sum(bool(info[a]["in_obstacle"]) for a in info)
        inside.append([info[a]["inside"] for a in info])
        reached = reached or any(term.values())
    assert reached and viol == 0 and hits == 0
    ins = np.array(inside)
    first = int(np.argmax(ins.all(1)))
    assert ins.all(1).any() and ins[first:].mean() >= 0.97


def test_clear_errors() -> None:
    cfg = FormationConfig()
    with pytest.raises(ValueError, match="unknown MPC mode 'nope'"):
        MPCPolicy(cfg, 4, mode="nope")
    with pytest.raises(ValueError, match="max_neighbours"):
        UAVMPCSettings(max_neighbours=0)
    with pytest.raises(ValueError, match="separation_margin"):
        UAVMPCSettings(separation_margin=-1.0)


def test_problem_shapes_dmpc_first_step_uses_observed_neighbours() -> None:
    env, _, p = _flown_problem(4, 0)
    assert isinstance(p, UAVProblem) and p.predicted
    assert p.others.shape == (4, env.cfg.HP_uav, env.cfg.neighbours, 2)
    assert p.obstacle_points is not None and p.obstacle_points.shape == (4, env.cfg.obstacle_slots, 2)


def test_consistency_constraint_charges_only_deviations_beyond_delta() -> None:
    cfg, st = FormationConfig(), UAVMPCSettings()
    rng = np.random.default_rng(4)
    plan = rng.uniform(-50, 50, (3, cfg.HP_uav, 2))
    traj = np.concatenate([np.repeat(plan[:, None], 3, 1), np.zeros((3, 3, cfg.HP_uav, 2))], -1)
    traj[:, 1, 0, 0] += 0.9 * st.consistency  # within delta
    traj[:, 2, 1, 1] += 1.5 * st.consistency  # beyond delta, at step 2
    traj[:, :, st.consistency_steps:, :2] += 100.0  # later steps are free
    J = consistency_term(traj, plan, st)
    assert np.all(J[:, :2] == 0) and np.all(J[:, 2] > st.w_hard * constraint_weights(cfg.HP_uav)[1])


def test_problem_take_keeps_every_field() -> None:
    _, _, p = _flown_problem(4, 1)
    sub = p.take(np.array([2]))
    assert sub.predicted and sub.own_plan is not None and sub.obstacle_points is not None
    np.testing.assert_array_equal(sub.others[0], p.others[2])
    np.testing.assert_array_equal(sub.own_plan[0], p.own_plan[2])


def test_rollout_kernel_equals_dynamics() -> None:
    cfg = FormationConfig()
    rng = np.random.default_rng(6)
    x0 = np.column_stack([rng.uniform(-50, 50, (4, 2)), rng.uniform(2, 6, 4), rng.uniform(-3.1, 3.1, 4)])
    U = rng.uniform(-1.2, 1.2, (4, 9, cfg.HC_uav, 2)) * np.asarray(cfg.uav_u_max)
    ref = uav_rollout_blocked(x0[:, None], U, cfg.HP_uav + 1, cfg)
    got = rollout(x0, U, cfg.HP_uav + 1, cfg)
    np.testing.assert_allclose(got[..., :3], ref[..., :3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.cos(got[..., 3] - ref[..., 3]), 1.0, atol=1e-12)  # headings mod 2 pi


def test_dmpc_kernels_equal_numpy_references_in_the_solver() -> None:
    env, pol, p = _flown_problem(6, 3)
    U = np.random.default_rng(7).uniform(-1, 1, (6, 20, env.cfg.HC_uav, 2)) * pol.mpc.u_max
    _assert_fused_kernel_equals_numpy(pol, p, U)


def test_fused_kernel_equals_numpy_for_blocked_agents_and_no_plan() -> None:
    env, pol, p = _flown_problem(6, 3)
    p.blocked = np.arange(6) % 2 == 0
    p.x0 = p.x0.copy()
    p.x0[:, 1] += np.linspace(-150.0, 150.0, 6)  # some agents outside the ellipse
    U = np.random.default_rng(8).uniform(-1, 1, (6, 20, env.cfg.HC_uav, 2)) * pol.mpc.u_max
    for own_plan in (p.own_plan, None):
        p.own_plan = own_plan
        ref = _assert_fused_kernel_equals_numpy(pol, p, U)
        assert ("J_cons" in ref) == (own_plan is not None)


def test_blocked_agents_pay_no_alignment_outside_the_ellipse() -> None:
    env, pol, p = _flown_problem(4, 0)
    p.x0 = p.x0.copy()
    p.x0[:, 1] = 400.0  # far outside, heading along x
    U = np.zeros((4, 1, env.cfg.HC_uav, 2))
    U[..., 1] = pol.mpc.u_max[1]  # turning: a heading error
    p.blocked = np.zeros(4, bool)
    free = pol.mpc.terms(p, U)["J_n2"]
    p.blocked = np.ones(4, bool)
    assert np.all(free > 0) and np.all(pol.mpc.terms(p, U)["J_n2"] == 0)


def test_refinement_touches_only_agents_near_others_and_never_worsens() -> None:
    env, pol, p = _flown_problem(8, 3)
    p.others = p.others.copy()
    p.others[:4] = np.inf  # agents 0-3: nobody near
    warm = pol.mpc.U_prev.copy()
    Us = {}
    for name, st in (("plain", UAVMPCSettings()), ("refined", UAVMPCSettings(refine=REFINE_SETTINGS))):
        mpc = UAVMPC(env.cfg, st)
        mpc.reset(0)
        mpc.U_prev = warm.copy()
        Us[name] = mpc.solve(p)
    ref = UAVMPC(env.cfg)
    J = {k: ref.cost(p, U[:, None])[:, 0] for k, U in Us.items()}
    col = ref.terms(p, Us["plain"][:, None])["J_col"][:, 0]
    assert np.all(col[:4] == 0) and np.any(col[4:] > 0)
    np.testing.assert_array_equal(Us["refined"][:4], Us["plain"][:4])
    assert np.all(J["refined"] <= J["plain"] + 1e-9) and np.any(J["refined"] < J["plain"])


def test_dmpc_speed_term_tracks_the_structure_speed() -> None:
    env, pol, p = _flown_problem(4, 3)
    cfg, H = env.cfg, env.cfg.HP_uav
    p.structure = p.structure.copy()
    p.structure[..., VC] = np.linspace(1.0, 7.0, H)  # below v_min and above v_max at the ends: clipped
    U = np.random.default_rng(9).uniform(-1, 1, (4, 6, cfg.HC_uav, 2)) * pol.mpc.u_max
    v = uav_rollout_blocked(p.x0[:, None], U, H, cfg)[..., V]
    vref = np.clip(np.linspace(1.0, 7.0, H), cfg.v_min, cfg.v_max)
    w = cfg.uav_weights.w_n1
    for use_kernel in (True, False):
        pol.mpc.use_kernel = use_kernel
        np.testing.assert_allclose(pol.mpc.terms(p, U)["J_n1"], w * ((v - vref) ** 2).sum(-1), rtol=1e-9)
    eq22 = UAVMPC(cfg, UAVMPCSettings(track_structure_speed=False)).terms(p, U)["J_n1"]
    np.testing.assert_allclose(eq22, w * ((v - cfg.v0) ** 2).sum(-1), rtol=1e-9)


def test_agent_ahead_of_a_slow_long_ellipse_does_not_run_ahead() -> None:
    """The pile-up that the structure-speed J_n1 removes: ahead of the centre of a long ellipse
    (b = 250 m) moving at 2.5 m/s, eq. (22)'s v0 = 4 m/s draws the agent ahead, J_t's slope w_t / b
    being the weaker pull; against the structure's speed it falls back towards the centre."""
    cfg, H = FormationConfig(), FormationConfig().HP_uav
    st = np.zeros((1, H, 7))
    st[0, :, XC] = -0.8 * 250.0 + 2.5 * np.arange(1, H + 1)  # the agent sits at d_M = 0.8 ahead of the centre
    st[0, :, VC], st[0, :, THETA], st[0, :, SA], st[0, :, SB] = 2.5, np.pi / 2, 80.0, 250.0
    p = UAVProblem(np.array([[0.0, 0.0, 2.5, 0.0]]), st, np.full((1, H, 1, 2), np.inf), predicted=True)
    speed = {}
    for track in (True, False):
        mpc = UAVMPC(cfg, UAVMPCSettings(track_structure_speed=track))
        mpc.reset(0)
        speed[track] = rollout(p.x0, mpc.solve(p)[:, None], H, cfg)[0, 0, :, 2].mean()
    assert speed[True] < 2.5 < 3.0 < speed[False]


def test_communication_settings_change_nothing_without_communication() -> None:
    """The right of way and the age margin's weight act only on stale messages: without communication
    (the default config) the dmpc's actions are bit-identical with them off and at other values."""
    runs = []
    for st in (UAVMPCSettings(), UAVMPCSettings(age_margin_priority=False, age_margin_weight=0.02,
                                                age_margin_lead=0.0)):
        env = parallel_env(num_uavs=6, max_cycles=12)
        pol = MPCPolicy(env.cfg, 6, settings=st)
        assert pol.messages is None
        obs, _ = env.reset(seed=2)
        pol.reset(2)
        acts = []
        while env.agents:
            act = pol.act(obs)
            acts.append(_stack(act))
            obs, *_ = env.step(act)
        runs.append(np.stack(acts))
    assert np.array_equal(runs[0], runs[1])
