"""Communication between UAVs: range, delay and loss (docs/model.md §Communication).

Each step ``t`` every UAV broadcasts a message: its state ``(x, y, v, alpha)`` after the step
(and, for the distributed MPC, its plan).  The message from ``j`` reaches ``i`` at step
``t + comm_delay`` if ``|p_i(t) - p_j(t)| <= comm_range`` at send time and it is not lost
(probability ``comm_loss``, independent per sender, receiver and step).  Each UAV keeps the last
message received from each other UAV (its *inbox*: the state and the send step); the age of a
message is ``now - send step``.  At reset the starting states reach every UAV in range at once,
without loss (the pre-flight exchange), so that nobody starts blind while the first messages are due.
A neighbour slot of the observation shows the last message
(position and velocity relative to the receiver's true state now) and its age (the ``a`` block,
present only with communication, in units of :func:`max_age`); messages older than
:func:`max_age` steps (:data:`AGE_HORIZON` steps after they arrived) and UAVs never heard from
are empty slots; slots are filled nearest first by the last known position.

Nothing here runs with the defaults (``comm_range = inf``, ``comm_delay = 0``,
``comm_loss = 0``): :func:`comm_enabled` is False, the simulator holds no :class:`CommState`, the
observation keeps its size and every number stays bit-identical.

Randomness: each episode draws a 63-bit key from a child stream of the env's generator
(``rng.spawn(1)``, which does not advance the generator itself); a message's loss draw is a
counter-based hash of (key, send step, sender, receiver) (:func:`loss_uniform`), so the vector
env's sub-env k equals the ParallelEnv seeded alike, and a step draws nothing from a generator.

:func:`comm_kernel` is the compiled step (B envs x N senders x N receivers);
:func:`comm_reference` is its numpy reference (tests/test_comm.py).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic
from numpy.typing import NDArray

from .config import FormationConfig
from .primitives import clip, rank_first_padded

FloatArray = NDArray[np.float64]

#: [steps] A message older than this is forgotten (its slot is empty); also the age's unit in the observation.
AGE_HORIZON = 10
#: Named settings (README §Communication): each at the edge of the range the distributed MPC is
#: meant to stay safe in (comm_delay <= 2, comm_loss <= 0.2, comm_range >= 150 m).
COMM_PRESETS: dict[str, dict[str, Any]] = {
    "short_range": {"comm_range": 150.0},
    "delayed": {"comm_delay": 2},
    "lossy": {"comm_loss": 0.2},
}
_MIX_ROWS = 64  # comm_kernel's cache of the loss hash's counter mixes by send step (a power of 2)
_AHEAD = 4  # comm_kernel prefetches the lines of the env this many ahead
_NEVER = -1  # inbox send step of a UAV never heard from
#: This file's checksum, a constant compiled into :func:`comm_kernel`.  A kernel that calls it from another
#: file (:func:`formation_env.simulator.step_comm_kernel`) keeps its cached copy of it while that file is
#: unchanged (numba's cache keys on a function's own file only), so it passes the checksum of the source
#: now: a stale copy writes nothing and says so (the caller then compiles afresh).
SOURCE_STAMP = zlib.crc32(Path(__file__).read_bytes())
#: The config keys of this module.
COMM_KEYS = frozenset({"comm_range", "comm_delay", "comm_loss"})


def comm_enabled(cfg: FormationConfig) -> bool:
    """Whether any of the three communication limits is active."""
    return cfg.comm_range < math.inf or cfg.comm_delay > 0 or cfg.comm_loss > 0.0


def comm_preset(name: str) -> dict[str, Any]:
    """The config keywords of a named setting of :data:`COMM_PRESETS` (a copy)."""
    if name not in COMM_PRESETS:
        raise ValueError(f"unknown communication preset {name!r}; choose one of {sorted(COMM_PRESETS)}")
    return dict(COMM_PRESETS[name])


def preset_parallel_env(preset: str, **kwargs: Any) -> Any:
    """The ParallelEnv with a named communication setting (explicit keywords win)."""
    from .formation_v0 import parallel_env

    return parallel_env(**{**comm_preset(preset), **kwargs})


def short_range_env(**kwargs: Any) -> Any:
    """Entry point of ``formation_env/FormationShortRange-v0`` (comm_range = 150 m)."""
    return preset_parallel_env("short_range", **kwargs)


def delayed_env(**kwargs: Any) -> Any:
    """Entry point of ``formation_env/FormationDelayed-v0`` (comm_delay = 2 steps)."""
    return preset_parallel_env("delayed", **kwargs)


def lossy_env(**kwargs: Any) -> Any:
    """Entry point of ``formation_env/FormationLossy-v0`` (comm_loss = 0.2)."""
    return preset_parallel_env("lossy", **kwargs)


# --------------------------------------------------------------------------
# Loss draws: a counter-based hash (splitmix64's finalizer)
# --------------------------------------------------------------------------

_C_T, _C_S, _C_R = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xD1B54A32D192ED03), np.uint64(0x8CB92BA72F3D8DD7)
_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TO_UNIT = 2.0 ** -53


@nb.njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@nb.njit(cache=True, inline="always")
def loss_uniform(key, t, sender, receiver):
    """A uniform in [0, 1) for the message ``sender -> receiver`` sent at step ``t`` of the episode ``key``."""
    c = np.uint64(t) * _C_T + np.uint64(sender) * _C_S + np.uint64(receiver) * _C_R
    return float(_mix(key ^ _mix(c)) >> _S11) * _TO_UNIT


def loss_uniform_reference(key: np.uint64, t: int, sender: NDArray, receiver: NDArray) -> FloatArray:
    """:func:`loss_uniform` in numpy (uint64 arithmetic wraps in arrays)."""
    def mix(z: NDArray) -> NDArray:
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        return z ^ (z >> _S31)
    s, r = np.asarray(sender, np.uint64), np.asarray(receiver, np.uint64)
    c = np.full(np.broadcast(s, r).shape, t, np.uint64) * _C_T + s * _C_S + r * _C_R
    return (mix(np.uint64(key) ^ mix(c)) >> _S11).astype(float) * _TO_UNIT


# --------------------------------------------------------------------------
# The compiled step: buffers, deliveries, the neighbour slots and their ages
# --------------------------------------------------------------------------
#
# ``sent`` (R, B, N, 4) is a ring of the messages ``(x, y, v cos alpha, v sin alpha)`` sent at the
# last R >= max_age + 1 steps (R a power of 2: a slot is ``step & (R - 1)``, no division; the
# velocity vector, so that no receiver slot needs a trig call), slot-major: the envs' messages of one
# step are contiguous, so that a step's writes and the deliveries' reads (envs mostly at the same step)
# run through memory in order, a stream the hardware prefetcher follows (env-major, each env's ring
# 4 kB apart, every env's access was a new page).  ``heard_t`` (B, N, N) is the inbox: the send
# step of the last message i received from j (-1: never); the message itself is read from the ring.
# Whether a message arrives is decided when it is due (``comm_delay`` steps after it was sent), from
# the ring: the range from both positions at send time, the loss from its counter-based draw, so
# nothing is stored in between.  ``p``: :data:`COMM_PARAMS`; ``lay``: (start, count, size) of the
# neighbour block, then (start, count) of the age block of the observation layout.

def _ring_length(n: int) -> int:
    """The smallest power of 2 >= n."""
    return 1 << max(n - 1, 0).bit_length()


def max_age(cfg: FormationConfig) -> int:
    """[steps] The oldest message a UAV still uses: :data:`AGE_HORIZON` steps after it arrived."""
    return AGE_HORIZON + cfg.comm_delay


#: The float parameters of :func:`comm_kernel` by name, each with its value for a config.
COMM_PARAMS: dict[str, Callable[[FormationConfig], float]] = {
    "range": lambda c: c.comm_range,  # [m]
    "loss": lambda c: c.comm_loss,
    "delay": lambda c: c.comm_delay,  # [steps]
    "max_age": lambda c: max_age(c),  # [steps]
    "L": lambda c: c.a0,  # [m] the observation's length unit
    "v_max": lambda c: c.v_max,  # [m/s]
}
_P = {k: i for i, k in enumerate(COMM_PARAMS)}
_P_RANGE, _P_LOSS, _P_DELAY, _P_H, _P_L, _P_V = (_P[k] for k in COMM_PARAMS)


@nb.njit(cache=True, inline="always")
def _in_range(sent, b, r, i, j, rng2):
    """Whether UAVs i and j were within range when they sent the messages ``sent[r, b]`` (the full ring
    indexed: a slice would be a view with reference counting, per env and step)."""
    dx, dy = sent[r, b, j, 0] - sent[r, b, i, 0], sent[r, b, j, 1] - sent[r, b, i, 1]
    return rng2 == np.inf or dx ** 2 + dy ** 2 <= rng2


@nb.njit(cache=True)
def _loss_threshold(loss):
    """The integer ``thr`` with ``loss_uniform(...) >= loss`` iff its 53-bit draw ``>= thr``: the uniform is
    that integer times 2^-53 exactly, so the test is ``draw >= ceil(loss 2^53)`` (a product that is exact)."""
    return np.uint64(min(math.ceil(loss * 2.0 ** 53), 2 ** 53))


@nb.njit(cache=True, inline="always")
def _counter_mix(s, pair_c, row):
    """``row[j * N + i]``: the inner half of :func:`loss_uniform`'s hash, ``_mix(counter)``, of the
    message ``j -> i`` sent at ``s`` (no key in it: shared by every env at that step).  ``pair_c``:
    the counter's sender and receiver part, ``j C_S + i C_R``."""
    ct = np.uint64(s) * _C_T
    for q in range(pair_c.shape[0]):
        row[q] = _mix(ct + pair_c[q])


@nb.njit(cache=True, inline="always")
def _loss_pass(key, row, thr, ok):
    """``ok[j * N + i]``: whether the message ``j -> i`` survives the loss, for every ordered pair at
    once, from its :func:`_counter_mix` ``row`` (:func:`loss_uniform` ``>= loss`` as ``draw >> 11 >= thr``:
    the uniform is that 53-bit integer times 2^-53, exactly; a branch-free loop LLVM vectorizes)."""
    for q in range(row.shape[0]):
        ok[q] = (_mix(key ^ row[q]) >> _S11) >= thr


@intrinsic
def _prefetch(typingctx, arr, idx):
    """A hint: fetch the cache line of ``arr[idx]`` (a C array, ``idx`` a tuple of its rank's indices,
    none negative) for writing (no effect on results)."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ind = cgutils.unpack_tuple(builder, args[1], sig.args[0].ndim)
        ptr = cgutils.get_item_pointer(context, builder, sig.args[0], ary, ind, wraparound=False)
        i8p = builder.bitcast(ptr, ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p.type, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        builder.call(fn, [i8p, ir.Constant(i32, 1), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()
    if not (isinstance(idx, types.UniTuple) and isinstance(idx.dtype, types.Integer) and idx.count == arr.ndim):
        return None
    return types.void(arr, idx), codegen


@nb.njit(cache=True, error_model="numpy")
def comm_kernel(states, mode, t, key, sent, heard_t, p, lay, lim, obs, trig, lo, hi, stamp):
    """One communication step of the envs ``lo <= b < hi`` whose mode is not 0 (2: a new episode, inboxes emptied,
    then the pre-flight exchange): send at step ``t[b]``, deliver what was sent ``comm_delay`` steps
    ago, and rewrite the neighbour slots and the age block of ``obs`` (B, N, D) from the inboxes.
    ``lim``: the position and the velocity bounds of the observation.  ``trig`` (B, N, 3): headings with
    their cosine and sine (the simulator's step computed them; used where the heading matches, the same
    values without the trig calls; NaN: none).  The arrays are indexed whole (a slice per env or message
    would be a view with reference counting) and indices read from arrays are clamped at 0 once (they
    are not negative; numba would otherwise select a wrapped index on every access).  ``stamp``:
    :data:`SOURCE_STAMP` now; returns the one compiled in (another: this copy is stale and wrote nothing)."""
    if stamp != SOURCE_STAMP:
        return SOURCE_STAMP
    R1, N = sent.shape[0] - 1, states.shape[1]  # the ring length is a power of 2
    rng2 = p[_P_RANGE] * p[_P_RANGE]
    loss, delay, H = p[_P_LOSS], int(p[_P_DELAY]), int(p[_P_H])
    inv_L, inv_v, inv_H, plim, vlim = 1.0 / p[_P_L], 1.0 / p[_P_V], 1.0 / H, lim[0], lim[1]
    o_nb, n_nb, z_nb, o_a, n_a = max(lay[0], 0), max(lay[1], 0), max(lay[2], 0), max(lay[3], 0), max(lay[4], 0)
    n1 = max(N, 1)
    w = (N + 3) // 4 * 4  # the candidates' distances padded with +inf to whole vectors (rank_first_padded)
    order = np.empty(max(n_nb, 1), np.int64)
    dist = np.full(max(w, 1), np.inf)
    ddx, ddy, dvx, dvy, age = np.empty(n1), np.empty(n1), np.empty(n1), np.empty(n1), np.empty(n1)
    cs, sns = np.empty(n1), np.empty(n1)
    # The loss: the draws' threshold (u >= loss iff its 53-bit integer >= ceil(loss 2^53), exactly) and
    # the counter's constant part per (receiver i, sender j), at i * N + j (the inbox's order); ``ok`` stays
    # all True without loss.
    thr = _loss_threshold(loss)
    pair_c = np.empty(N * N, np.uint64)
    for i in range(N):
        for j in range(N):
            pair_c[i * N + j] = np.uint64(j) * _C_S + np.uint64(i) * _C_R
    ok = np.ones(N * N, np.bool_)
    qx, qy = np.empty(n1), np.empty(n1)  # the positions sent at the step due
    # The counters' mixes by send step, computed once per step met in this call (most envs share a few).
    mixed = np.empty((_MIX_ROWS if loss > 0.0 else 1, N * N), np.uint64)
    mixed_s = np.full(mixed.shape[0], -1, np.int64)
    for b in range(max(lo, 0), min(hi, states.shape[0])):
        if mode[b] == 0:
            continue
        bp = b + _AHEAD  # the lines a later env will touch: its ring's slots now and one and two steps ago
        if bp < states.shape[0]:  # and its obs slots
            tp = t[bp]
            for q in range(3):
                rq = (tp - q) & R1
                for j in range(0, N, 2):
                    _prefetch(sent, (rq, bp, j, 0))
            for i in range(N):
                for o in range(o_nb, o_a + n_a, 16):
                    _prefetch(obs, (bp, i, o))
                _prefetch(obs, (bp, i, o_a + n_a - 1))
            if rng2 < np.inf:  # out of range, a message keeps up to max_age steps: the line of each one in use
                for i in range(N):
                    for j in range(N):
                        hs = heard_t[bp, i, j]
                        _prefetch(sent, ((hs if (hs >= 0) & (tp - hs <= H) else tp) & R1, bp, j, 0))
        b2 = b + 3 * _AHEAD  # the inbox lines that block reads, further ahead (else each read there waits)
        if rng2 < np.inf and b2 < states.shape[0]:
            for i in range(N):
                for j in range(0, N, 8):
                    _prefetch(heard_t, (b2, i, j))
                _prefetch(heard_t, (b2, i, N - 1))
        tb = t[b]
        rn = tb & R1
        for j in range(N):
            alpha = states[b, j, 3]
            if trig[b, j, 0] == alpha:
                c, sn = trig[b, j, 1], trig[b, j, 2]
            else:
                c, sn = np.cos(alpha), np.sin(alpha)
            cs[j], sns[j] = c, sn
            v = states[b, j, 2]
            sent[rn, b, j, 0], sent[rn, b, j, 1] = states[b, j, 0], states[b, j, 1]
            sent[rn, b, j, 2], sent[rn, b, j, 3] = v * c, v * sn
        if mode[b] == 2:  # the pre-flight exchange: the starting states, known to all in range, lossless
            for i in range(N):
                for j in range(N):
                    heard_t[b, i, j] = tb if i != j and _in_range(sent, b, rn, i, j, rng2) else -1
        s = tb - delay
        if s >= 0:  # deliver the messages sent at s, due now: in range then and not lost
            rs = s & R1
            if loss > 0.0:
                ws = s & (_MIX_ROWS - 1)
                if mixed_s[ws] != s:
                    _counter_mix(s, pair_c, mixed[ws])
                    mixed_s[ws] = s
                _loss_pass(key[b], mixed[ws], thr, ok)
            for j in range(N):
                qx[j], qy[j] = sent[rs, b, j, 0], sent[rs, b, j, 1]
            for i in range(N):  # selects over a row of the inbox, no branch (in range and lost are random)
                xi, yi = qx[i], qy[i]
                for j in range(N):
                    d2 = (qx[j] - xi) ** 2 + (qy[j] - yi) ** 2  # as _in_range: symmetric, exactly
                    arrive = (i != j) & ((rng2 == np.inf) | (d2 <= rng2)) & ok[i * N + j]
                    heard_t[b, i, j] = s if arrive else heard_t[b, i, j]
        for i in range(N):
            px, py, vx, vy = states[b, i, 0], states[b, i, 1], sent[rn, b, i, 2], sent[rn, b, i, 3]
            m = 0
            for j in range(N):  # the candidates: each last message not yet forgotten, relative to i now
                hs = heard_t[b, i, j]
                use = (hs >= 0) & (tb - hs <= H)
                r = (hs if use else tb) & R1  # unused: written at m all the same, then overwritten (no branch)
                dx, dy = sent[r, b, j, 0] - px, sent[r, b, j, 1] - py  # locals: the stores below may alias
                ddx[m], ddy[m] = dx, dy
                dvx[m], dvy[m] = sent[r, b, j, 2] - vx, sent[r, b, j, 3] - vy
                age[m] = (tb - hs) * inv_H
                dist[m] = dx ** 2 + dy ** 2
                m += use
            for e in range(m, w):  # the padding rank_first_padded counts over (+inf: adds to no rank)
                dist[e] = np.inf
            c, sn = cs[i], sns[i]
            kept = rank_first_padded(dist, m, w, n_nb, order)
            for k in range(kept):
                a = max(order[k], 0)
                dx, dy, wx, wy = ddx[a], ddy[a], dvx[a], dvy[a]  # loaded once: obs's stores may alias for LLVM
                o = o_nb + z_nb * k
                obs[b, i, o] = clip((c * dx + sn * dy) * inv_L, -plim, plim)
                obs[b, i, o + 1] = clip((c * dy - sn * dx) * inv_L, -plim, plim)
                obs[b, i, o + 2] = clip((c * wx + sn * wy) * inv_v, -vlim, vlim)
                obs[b, i, o + 3] = clip((c * wy - sn * wx) * inv_v, -vlim, vlim)
                obs[b, i, o + 4] = 1.0
                if k < n_a:
                    obs[b, i, o_a + k] = age[a]
            for o in range(o_nb + z_nb * kept, o_nb + z_nb * n_nb):  # the empty slots
                obs[b, i, o] = 0.0
            for o in range(o_a + min(kept, n_a), o_a + n_a):
                obs[b, i, o] = 0.0

    return SOURCE_STAMP

def layout_indices(cfg: FormationConfig) -> NDArray[np.int64]:
    """``(start, count, size)`` of the neighbour block, then ``(start, count)`` of the age block."""
    from .observation import observation_offsets

    off = observation_offsets(cfg)
    return np.array([*off["o"], *off["a"][:2]], np.int64)


class CommState:
    """The message buffers and inboxes of ``num_envs`` envs of ``num_uavs`` UAVs (see the module doc)."""

    def __init__(self, cfg: FormationConfig, num_uavs: int, num_envs: int) -> None:
        from .observation import POSITION_LIMIT, VELOCITY_LIMIT

        B, N = num_envs, num_uavs
        self.cfg = cfg
        self.key = np.zeros(B, np.uint64)
        self.sent = np.zeros((_ring_length(max_age(cfg) + 1), B, N, 4))  #: the ring, slot-major (see above)
        #: inbox send steps (receiver, sender); -1 never.  int32: half the lines per env of int64 (steps stay
        #: far below 2^31: each is a row of the plan tables held in memory)
        self.heard_t = np.full((B, N, N), _NEVER, np.int32)
        self.params = np.array([f(cfg) for f in COMM_PARAMS.values()], np.float64)
        self.layout = layout_indices(cfg)
        self.limits = np.array([POSITION_LIMIT, VELOCITY_LIMIT])
        self._no_trig = np.full((B, N, 3), np.nan)

    def load(self, b: int, rng: np.random.Generator | None) -> None:
        """A new episode in env ``b``: its loss key from a child stream of ``rng`` (0 without one)."""
        self.key[b] = 0 if rng is None else rng.spawn(1)[0].integers(2**63, dtype=np.uint64)

    def run(self, states: NDArray, mode: NDArray, t: NDArray, obs: NDArray, trig: NDArray | None = None) -> None:
        """:func:`comm_kernel` over all envs, after their step (``trig``: the step's heading cache; the
        simulator runs the two kernels together, :func:`formation_env.simulator.step_comm_kernel`)."""
        comm_kernel(states, mode, t, self.key, self.sent, self.heard_t, self.params, self.layout, self.limits, obs,
                    self._no_trig if trig is None else trig, 0, states.shape[0], SOURCE_STAMP)

    def step_layout(self, layout: NDArray[np.int64]) -> NDArray[np.int64]:
        """The simulator kernel's layout with no neighbour slots: :func:`comm_kernel` writes them."""
        from .observation import OBSERVATION_BLOCKS

        out = layout.copy()
        out[3 * [blk.name for blk in OBSERVATION_BLOCKS].index("o") + 1] = 0
        return out

    def heard(self, b: int, t: int) -> FloatArray:
        """Env ``b``'s last messages heard ``(N, N, 4)`` (x, y, vx, vy) at step ``t`` (NaN: none in use)."""
        ht = self.heard_t[b].astype(np.int64)
        use = (ht >= 0) & (t - ht <= max_age(self.cfg))
        N = ht.shape[0]
        msg = self.sent[ht & (self.sent.shape[0] - 1), b, np.arange(N)[None, :]]
        return np.where(use[..., None], msg, np.nan)

    def ages(self, b: int, t: int) -> NDArray[np.int64]:
        """Env ``b``'s inbox ages ``(N, N)`` [steps] at step ``t`` (-1: never heard or forgotten)."""
        ht = self.heard_t[b].astype(np.int64)
        age = t - ht
        return np.where((ht >= 0) & (age <= max_age(self.cfg)), age, _NEVER)


def comm_reference(states: FloatArray, t: int, key: int, cfg: FormationConfig,
                   history: list[FloatArray]) -> tuple[NDArray[np.int64], FloatArray]:
    """The inbox of one env at step ``t`` from scratch (the oracle of :func:`comm_kernel`):
    ``history[s]`` (N, 4) the states at steps 0..t (the starting states reach every UAV in range at
    once, without loss: the pre-flight exchange).  Returns the send steps ``(N, N)`` (-1 never)
    and the last messages heard ``(N, N, 4)`` (x, y, vx, vy)."""
    N = states.shape[0]
    heard_t = np.full((N, N), _NEVER, np.int64)
    heard = np.zeros((N, N, 4))
    recv, send = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")

    def message(s: int) -> tuple[FloatArray, NDArray[np.bool_]]:
        """The messages sent at step s and which pairs were in range then."""
        x = np.asarray(history[s], float)
        x = np.stack([x[:, 0], x[:, 1], x[:, 2] * np.cos(x[:, 3]), x[:, 2] * np.sin(x[:, 3])], -1)
        d = np.hypot(x[None, :, 0] - x[:, None, 0], x[None, :, 1] - x[:, None, 1])
        return x, (recv != send) & (d <= cfg.comm_range)

    for s in [-1, *range(t - cfg.comm_delay + 1)]:
        x, arrive = message(max(s, 0))
        if s >= 0 and cfg.comm_loss > 0:  # s = -1: the pre-flight exchange of the starting states, lossless
            arrive &= loss_uniform_reference(np.uint64(key), s, send, recv) >= cfg.comm_loss
        heard_t = np.where(arrive, max(s, 0), heard_t)
        heard = np.where(arrive[..., None], x[None, :, :], heard)
    return heard_t, heard


def inbox_reader(env: Any) -> Callable[[], NDArray[np.int64]] | None:
    """For a :class:`~formation_env.formation_v0.FormationEnv` with communication: a callable giving
    its inbox ages ``(N, N)`` now (receiver, sender; -1 none), the radio's record of which message
    each UAV last received; None otherwise (the distributed MPC reads its plans by it)."""
    sim = getattr(env, "_sim", None)
    if getattr(sim, "comm", None) is None or sim.num_envs != 1:
        return None
    return lambda: sim.comm.ages(0, int(sim.t[0]))


# --------------------------------------------------------------------------
# What a policy makes of the messages: extrapolated positions, the plans of the distributed MPC
# --------------------------------------------------------------------------

def extrapolated_others(dec: dict[str, FloatArray], cfg: FormationConfig) -> FloatArray:
    """The neighbours' positions now ``(..., J, 2)`` [m, agent frame] from a decoded observation
    (:func:`formation_env.observation.decode_observation`): each last message flown on at its
    velocity for its age; without communication, the decoded positions themselves."""
    if not comm_enabled(cfg):
        return dec["others"]
    vel = dec["others_vel"] + np.stack([dec["v"], np.zeros_like(dec["v"])], -1)[..., None, :]
    return dec["others"] + (cfg.dt * dec["others_age"])[..., None] * vel


def own_features(obs: NDArray, cfg: FormationConfig) -> NDArray:
    """The observation without the communication age block (what a policy trained without
    communication reads; the neighbour slots still hold the messages heard)."""
    from .observation import observation_offsets

    start = observation_offsets(cfg)["a"][0]
    return obs[..., :start]


def _compose(pose: FloatArray, rel: FloatArray) -> FloatArray:
    """Poses ``(x, y, phi)``: ``rel`` given in the frame of ``pose``, returned in pose's parent frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * rel[0] - s * rel[1], pose[1] + s * rel[0] + c * rel[1], pose[2] + rel[2]])


def _to_parent(pose: FloatArray, q: FloatArray) -> FloatArray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * q[..., 0] - s * q[..., 1], pose[1] + s * q[..., 0] + c * q[..., 1]], -1)


def _from_parent(pose: FloatArray, q: FloatArray) -> FloatArray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = q[..., 0] - pose[0], q[..., 1] - pose[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], -1)


def _structure_pose(block: FloatArray) -> FloatArray:
    """Pose ``(N, 3)`` of the structure frame (origin at the centre, x along the first axis) in each
    agent's own frame, from observed structure states ``(N, 7)`` (x_c, y_c at 0, 1; theta at 4)."""
    return np.stack([block[:, 0], block[:, 1], block[:, 4]], -1)


class PlanMessages:
    """The team's messages as the distributed MPC reads them through the env's inboxes.

    A message sent at step s carries the sender's state at s and the plan it made at s - 1 (its
    positions at s..s+HP).  Both are kept, for the steps a message can still be read at, in an
    *anchor frame* (the structure frame at the episode's first step), chained from one structure
    frame to the next: every agent sees the structure now and its prediction for the next step,
    which the structure realizes (it replays its plan).  :meth:`receive` returns, for each
    receiver, the selected senders' positions at t+1..t+HP from the message its inbox holds: the
    plan shifted by the message's age and, past its end, extrapolated at its last velocity (a
    message sent at step 0 carries no plan: its state is flown straight on).
    """

    def __init__(self, cfg: FormationConfig, num_uavs: int) -> None:
        self.cfg, self.N = cfg, num_uavs
        self.R = max_age(cfg) + 2
        self.reset()

    def reset(self) -> None:
        HP, N, R = self.cfg.HP_uav, self.N, self.R
        self.t = 0
        self.pose = np.zeros(3)  #: the structure frame now, in the anchor frame
        self.states = np.zeros((R, N, 4))  #: (x, y, vx, vy) in the anchor frame, by send step mod R
        self.state_t = np.full(R, -1, np.int64)
        self.plans = np.zeros((R, N, HP + 1, 2))  #: positions in the anchor frame, by send step mod R
        self.plan_t = np.full(R, -1, np.int64)

    def publish(self, dec: dict[str, FloatArray], traj_xy: FloatArray) -> None:
        """After the solve at step t: the agents' states now and their plans ``traj_xy``
        ``(N, HP + 1, 2)`` (own frame, t+1..t+HP+1; sent with the state at t + 1)."""
        t, R = self.t, self.R
        S = _structure_pose(dec["structure"][:, 0])  # (N, 3) structure frame in own frames
        own_s = np.stack([_from_parent(S[i], np.zeros(2)) for i in range(self.N)])  # own position, S frame
        head = -S[:, 2]  # own heading in the S frame
        pos = _to_parent(self.pose, own_s)
        phi = head + self.pose[2]
        v = dec["v"]
        self.states[t % R] = np.stack([pos[:, 0], pos[:, 1], v * np.cos(phi), v * np.sin(phi)], -1)
        self.state_t[t % R] = t
        plan_s = np.stack([_from_parent(S[i], traj_xy[i]) for i in range(self.N)])
        self.plans[(t + 1) % R] = _to_parent(self.pose, plan_s)
        self.plan_t[(t + 1) % R] = t + 1
        # The next structure frame, seen from this one (agent 0's view of blocks 0 and 1).
        nxt = _structure_pose(dec["structure"][:1, 1])[0]
        rel = np.array([*_from_parent(S[0], nxt[:2]), nxt[2] - S[0, 2]])
        self.pose = _compose(self.pose, rel)
        self.t = t + 1

    def predictions(self, ages: NDArray[np.int64]) -> tuple[FloatArray, NDArray[np.int64]]:
        """Every sender's positions ``(N_recv, N_send, HP, 2)`` at t+1..t+HP in the structure frame
        now, from the message each receiver holds (``ages`` (N, N), -1: none, then NaN), and the ages."""
        t, R, HP, dt = self.t, self.R, self.cfg.HP_uav, self.cfg.dt
        N = self.N
        out = np.full((N, N, HP, 2), np.nan)
        k = np.arange(1, HP + 1)
        for i in range(N):
            for j in range(N):
                a = int(ages[i, j])
                if a < 0 or i == j:
                    continue
                s = t - a
                if s >= 1 and self.plan_t[s % R] == s:
                    P = self.plans[s % R, j]  # positions at s..s+HP
                    idx = a + k
                    last, step = P[HP], P[HP] - P[HP - 1]
                    out[i, j] = np.where((idx <= HP)[:, None], P[np.minimum(idx, HP)],
                                         last + (idx - HP)[:, None] * step)
                elif self.state_t[s % R] == s:
                    x = self.states[s % R, j]
                    out[i, j] = x[:2] + ((a + k) * dt)[:, None] * x[2:]
        return _from_parent(self.pose, out), ages

    def receive(self, dec: dict[str, FloatArray], ages: NDArray[np.int64], own_plan: FloatArray | None,
                radius: float, cap: int, age_margin: float) -> tuple[FloatArray, FloatArray]:
        """Each receiver's selected senders' positions ``(N, HP, M, 2)`` at t+1..t+HP in its own frame
        (``inf``: none) and their extra separation margins ``(N, M)`` [m] (``age_margin`` per step of
        age): the (at most ``cap``) senders whose predicted track comes nearest to the receiver's own
        (its last plan, else its position now), within ``radius`` plus the margin."""
        return self.receive_with_senders(dec, ages, own_plan, radius, cap, age_margin)[:2]

    def receive_with_senders(self, dec: dict[str, FloatArray], ages: NDArray[np.int64], own_plan: FloatArray | None,
                             radius: float, cap: int,
                             age_margin: float) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        """:meth:`receive`, plus the selected senders' indices ``(N, M)`` (the dmpc's right of way needs them)."""
        S = _structure_pose(dec["structure"][:, 0])
        pred, ages = self.predictions(ages)  # structure frame now
        N, HP = self.N, self.cfg.HP_uav
        own = np.zeros((N, HP, 2)) if own_plan is None else own_plan
        own_s = np.stack([_from_parent(S[i], own[i]) for i in range(N)])  # (N, HP, 2)
        d = np.hypot(pred[..., 0] - own_s[:, None, :, 0], pred[..., 1] - own_s[:, None, :, 1]).min(-1)
        d = np.where(np.isnan(d), np.inf, d)
        margin = age_margin * np.maximum(ages, 0)
        near = d < radius + margin
        m = int(min(max(near.sum(1).max(initial=0), 1), cap, max(N - 1, 1)))
        idx = np.argsort(np.where(near, d, np.inf), axis=1, kind="stable")[:, :m]
        keep = np.take_along_axis(near, idx, 1)
        sel = np.take_along_axis(pred, idx[:, :, None, None], 1)  # (N, M, HP, 2), S frame
        sel = np.stack([_to_parent(S[i], sel[i]) for i in range(N)])
        others = np.where(keep[:, :, None, None], sel, np.inf).transpose(0, 2, 1, 3)
        return others, np.where(keep, np.take_along_axis(margin, idx, 1), 0.0).astype(float), idx
