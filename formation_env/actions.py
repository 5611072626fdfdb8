"""Action checks of the PettingZoo env and of the vector env.

Every action is checked before anything changes: NaN/inf, a wrong shape, a dtype that is
neither integer nor float (bool included), a missing or an unknown agent raise with a message
naming what was wrong.  Finite out-of-bounds values pass (the simulator clips them).
"""

from __future__ import annotations

import operator
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Dtypes of stacked actions that take the fast path (anything else is checked one by one).
_FAST_DTYPES = frozenset((np.dtype(np.float32), np.dtype(np.float64)))
_NO_DTYPES = frozenset((None,))
_dtype_of = operator.attrgetter("dtype")


def check_action(agent: str, action: Any) -> FloatArray:
    """One agent's action as a finite float64 ``(2,)``, or an error naming the agent."""
    try:
        arr = np.asarray(action)
    except Exception as e:  # ragged lists and other unconvertible objects
        raise TypeError(f"action for {agent!r} is not a numeric array: {action!r}") from e
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"action for {agent!r} must be numeric (integer or float), got dtype {arr.dtype} "
                        f"({action!r})")
    if arr.shape != (2,):
        raise ValueError(f"action for {agent!r} must have shape (2,) = (u1, u2), got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action for {agent!r} must be finite, got {arr.tolist()}")
    return arr


def check_actions(actions: Mapping[str, Any], agents: Sequence[str], index: Mapping[str, int]) -> FloatArray:
    """The actions ``{agent: (u1, u2)}`` of every live agent as ``(N, 2)`` float64, rows in agent
    order (``index`` maps every possible agent to its row)."""
    if not isinstance(actions, Mapping):
        raise TypeError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
    u = _fast_actions(actions, agents)
    if u is not None:
        return u
    unknown = [a for a in actions if a not in index]
    if unknown:
        raise ValueError(f"unknown agent(s) {unknown}; agents are {list(agents)}")
    missing = [a for a in agents if a not in actions]
    if missing:
        raise ValueError(f"missing action(s) for agent(s) {missing}")
    u = np.empty((len(agents), 2))
    for a in agents:
        u[index[a]] = check_action(a, actions[a])
    return u


def _fast_actions(actions: Mapping[str, Any], agents: Sequence[str]) -> FloatArray | None:
    """float32/float64 arrays of exactly the live agents that stack into a finite (N, 2) array;
    None for anything else (lists, other dtypes, a failed check), which the per-agent checks
    then accept with the same values or reject with the precise error (stacking alone would
    silently turn a bool array among floats into floats)."""
    if actions.keys() != set(agents):
        return None
    vals = [actions[a] for a in agents]
    try:
        dtypes = set(map(_dtype_of, vals))
    except AttributeError:  # not all arrays
        dtypes = _NO_DTYPES
    if not dtypes <= _FAST_DTYPES:
        return None
    try:
        u = np.array(vals, dtype=np.float64)
    except ValueError:  # different shapes: the per-agent checks name the agent
        return None
    if u.shape == (len(vals), 2) and np.logical_and.reduce(np.isfinite(u), axis=None):
        return u
    return None


def check_batch_actions(actions: Any, shape: tuple[int, ...]) -> FloatArray:
    """Vector-env actions ``(num_envs, num_uavs, 2)`` as a contiguous float64 array."""
    try:
        a = np.asarray(actions)
    except Exception as e:  # ragged
        raise TypeError(f"actions must be a numeric array of shape {shape}") from e
    if a.dtype.kind not in "iuf":
        raise TypeError(f"actions must be numeric (integer or float), got dtype {a.dtype}")
    if a.shape != shape:
        raise ValueError(f"actions must have shape {shape} = (num_envs, num_uavs, 2), got {a.shape}")
    u = np.ascontiguousarray(a, dtype=np.float64)
    finite = np.isfinite(u)
    if not finite.all():
        b, i, _ = np.argwhere(~finite)[0]
        raise ValueError(f"actions must be finite: sub-env {b}, agent uav_{i} has {u[b, i].tolist()}")
    return u
