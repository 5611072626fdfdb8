"""Discrete-time models of the structure (eq. 3, 4) and of the UAVs (eq. 13).

Batch-first: states are ``(..., 7)`` for the structure
``(x_c, y_c, v_c, alpha_c, theta, a, b)`` and ``(..., 4)`` for a UAV
``(x, y, v, alpha)``; inputs ``(..., 5)`` ``(u_v, u_alpha, u_theta, u_a, u_b)``
and ``(..., 2)`` ``(u1, u2)``.  Units: m, m/s, rad, m/s^2, rad/s, m/s.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import FormationConfig

FloatArray = NDArray[np.float64]

# Index names for readability (SA, SB: the semi-axes a, b; B elsewhere is a batch size).
XC, YC, VC, ALPHA_C, THETA, SA, SB = range(7)
X, Y, V, ALPHA = range(4)


def wrap_angle(x: ArrayLike) -> FloatArray:
    """Wrap angles [rad] to (-pi, pi]."""
    x = np.asarray(x, float)
    return np.pi - np.mod(np.pi - x, 2 * np.pi)


def hold_inputs(U: FloatArray, horizon: int) -> FloatArray:
    """Extend ``(..., HC, m)`` inputs to ``(..., horizon, m)`` by holding the last one
    (move blocking, docs/model.md §Structure layer)."""
    hc = U.shape[-2]
    if hc >= horizon:
        return U[..., :horizon, :]
    tail = np.repeat(U[..., -1:, :], horizon - hc, axis=-2)
    return np.concatenate([U, tail], axis=-2)


def clip_structure_input(u: ArrayLike, cfg: FormationConfig) -> FloatArray:
    """Clip structure inputs to the bounds of eq. (4)."""
    m = np.asarray(cfg.structure_u_max)
    return np.clip(np.asarray(u, float), -m, m)


def clip_uav_input(u: ArrayLike, cfg: FormationConfig) -> FloatArray:
    """Clip UAV inputs to ``|u1| <= u1_max``, ``|u2| <= dalpha_max``."""
    m = np.asarray(cfg.uav_u_max)
    return np.clip(np.asarray(u, float), -m, m)


def structure_step(s: FloatArray, u: FloatArray, cfg: FormationConfig) -> FloatArray:
    """One step of eq. (3); ``v_c`` stays in ``[v_c_min, v_c_max]``, ``a, b >= axis_min``."""
    dt = cfg.dt
    out = np.empty(np.broadcast_shapes(s.shape, u.shape[:-1] + (7,)))
    out[..., XC] = s[..., XC] + dt * s[..., VC] * np.cos(s[..., ALPHA_C])
    out[..., YC] = s[..., YC] + dt * s[..., VC] * np.sin(s[..., ALPHA_C])
    out[..., VC] = np.clip(s[..., VC] + dt * u[..., 0], cfg.v_c_min, cfg.v_c_max)
    out[..., ALPHA_C] = s[..., ALPHA_C] + dt * u[..., 1]
    out[..., THETA] = s[..., THETA] + dt * u[..., 2]
    out[..., SA] = np.maximum(s[..., SA] + dt * u[..., 3], cfg.axis_min)
    out[..., SB] = np.maximum(s[..., SB] + dt * u[..., 4], cfg.axis_min)
    return out


def structure_rollout(s0: FloatArray, U: FloatArray, cfg: FormationConfig) -> FloatArray:
    """Predicted states ``(..., H, 7)`` at t+1..t+H for inputs ``(..., H, 5)``."""
    H = U.shape[-2]
    traj = np.empty(np.broadcast_shapes(s0.shape[:-1], U.shape[:-2]) + (H, 7))
    s = s0
    for k in range(H):
        s = structure_step(s, U[..., k, :], cfg)
        traj[..., k, :] = s
    return traj


def uav_step(x: FloatArray, u: FloatArray, cfg: FormationConfig) -> FloatArray:
    """One step of eq. (13); ``v`` stays in ``[v_min, v_max]``, heading wrapped."""
    dt = cfg.dt
    out = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (4,)))
    out[..., X] = x[..., X] + dt * x[..., V] * np.cos(x[..., ALPHA])
    out[..., Y] = x[..., Y] + dt * x[..., V] * np.sin(x[..., ALPHA])
    out[..., V] = np.clip(x[..., V] + dt * u[..., 0], cfg.v_min, cfg.v_max)
    out[..., ALPHA] = wrap_angle(x[..., ALPHA] + dt * u[..., 1])
    return out


def uav_rollout(x0: FloatArray, U: FloatArray, cfg: FormationConfig) -> FloatArray:
    """Predicted UAV states ``(..., H, 4)`` at t+1..t+H for inputs ``(..., H, 2)``."""
    H = U.shape[-2]
    traj = np.empty(np.broadcast_shapes(x0.shape[:-1], U.shape[:-2]) + (H, 4))
    x = x0
    for k in range(H):
        x = uav_step(x, U[..., k, :], cfg)
        traj[..., k, :] = x
    return traj


def structure_rollout_blocked(s0: FloatArray, U: FloatArray, horizon: int, cfg: FormationConfig) -> FloatArray:
    """Same as ``structure_rollout(s0, hold_inputs(U, horizon))`` for blocked inputs
    ``(..., HC, 5)``, but the held tail is computed in closed form (vectorized over
    time): with a constant input, clipping the linear extrapolation of v_c and the
    floor on a, b equal the step-by-step clipping, so the result is identical."""
    hc = min(U.shape[-2], horizon)
    head = structure_rollout(s0, U[..., :hc, :], cfg)
    if hc == horizon:
        return head
    last, u = head[..., -1, :], U[..., hc - 1, :]
    j = np.arange(1, horizon - hc + 1) * cfg.dt  # time since the end of the control horizon
    tail = np.empty(head.shape[:-2] + (horizon - hc, 7))
    v = np.clip(last[..., VC, None] + j * u[..., 0, None], cfg.v_c_min, cfg.v_c_max)
    alpha = last[..., ALPHA_C, None] + j * u[..., 1, None]
    v_prev = np.concatenate([last[..., VC, None], v[..., :-1]], -1)
    alpha_prev = np.concatenate([last[..., ALPHA_C, None], alpha[..., :-1]], -1)
    tail[..., XC] = last[..., XC, None] + cfg.dt * np.cumsum(v_prev * np.cos(alpha_prev), -1)
    tail[..., YC] = last[..., YC, None] + cfg.dt * np.cumsum(v_prev * np.sin(alpha_prev), -1)
    tail[..., VC] = v
    tail[..., ALPHA_C] = alpha
    tail[..., THETA] = last[..., THETA, None] + j * u[..., 2, None]
    tail[..., SA] = np.maximum(last[..., SA, None] + j * u[..., 3, None], cfg.axis_min)
    tail[..., SB] = np.maximum(last[..., SB, None] + j * u[..., 4, None], cfg.axis_min)
    return np.concatenate([head, tail], -2)


def uav_rollout_blocked(x0: FloatArray, U: FloatArray, horizon: int, cfg: FormationConfig) -> FloatArray:
    """Same as ``uav_rollout(x0, hold_inputs(U, horizon))`` for blocked inputs
    ``(..., HC, 2)``, with the held tail in closed form (see
    :func:`structure_rollout_blocked`; the heading is wrapped at the end, which
    changes nothing since it only enters through cos and sin)."""
    hc = min(U.shape[-2], horizon)
    head = uav_rollout(x0, U[..., :hc, :], cfg)
    if hc == horizon:
        return head
    last, u = head[..., -1, :], U[..., hc - 1, :]
    j = np.arange(1, horizon - hc + 1) * cfg.dt
    v = np.clip(last[..., V, None] + j * u[..., 0, None], cfg.v_min, cfg.v_max)
    alpha = last[..., ALPHA, None] + j * u[..., 1, None]
    v_prev = np.concatenate([last[..., V, None], v[..., :-1]], -1)
    alpha_prev = np.concatenate([last[..., ALPHA, None], alpha[..., :-1]], -1)
    tail = np.empty(head.shape[:-2] + (horizon - hc, 4))
    tail[..., X] = last[..., X, None] + cfg.dt * np.cumsum(v_prev * np.cos(alpha_prev), -1)
    tail[..., Y] = last[..., Y, None] + cfg.dt * np.cumsum(v_prev * np.sin(alpha_prev), -1)
    tail[..., V] = v
    tail[..., ALPHA] = wrap_angle(alpha)
    return np.concatenate([head, tail], -2)
