"""Gyro-free strapdown mechanization (open loop), vectorised over samples.

Attitude: q_k = q_{k−1} ⊗ exp(θ_k) with the two-sample rotation vector
θ_k = h/2 (ω_{k−1} + ω_k) + h²/12 (ω_{k−1} × ω_k) (exact for a constant rate),
chained by :func:`gfnav.rotation.cumulative_quat_product`.  Velocity and
position: trapezoid rule on the navigation-frame acceleration C f + g, and
p_k = p_{k−1} + h v_{k−1} + h² (2 a_{k−1} + a_k) / 6 (exact for a linear a).

The work is done on component-first arrays (3, T), in chunks of samples that
stay in the processor cache; results are returned as (T, 3) views.
"""

from __future__ import annotations

import numpy as np

from gfnav.rotation import CHUNK, cumulative_quat_product_components, rotate_components, rotvec_to_quat_components
from gfnav.state import InitialState, Trajectory

__all__ = ["mechanize", "navigate_open_loop", "rotation_increments"]


def rotation_increments(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Rotation vectors θ_k (T−1, 3) between consecutive samples of the body rate (rad)."""
    rate = np.asarray(rate, dtype=float)
    return _increments(np.diff(np.asarray(t, dtype=float)), rate.T).T


def _increments(h: np.ndarray, w: np.ndarray) -> np.ndarray:
    """θ (3, T−1) from steps h (T−1,) and component-first rates w (3, T)."""
    w0, w1 = w[:, :-1], w[:, 1:]
    cross = np.stack((w0[1] * w1[2] - w0[2] * w1[1],
                      w0[2] * w1[0] - w0[0] * w1[2],
                      w0[0] * w1[1] - w0[1] * w1[0]))
    return h / 2 * (w0 + w1) + h**2 / 12 * cross


def mechanize(t: np.ndarray, specific_force: np.ndarray, rate: np.ndarray, init: InitialState) -> Trajectory:
    """Integrate body specific force (T, 3) and body rate (T, 3) from ``init`` at t[0]."""
    t = np.asarray(t, dtype=float)
    rate = np.asarray(rate, dtype=float)
    w = np.ascontiguousarray(rate.T)
    f = np.ascontiguousarray(np.asarray(specific_force, dtype=float).T)
    n = len(t)
    h = np.diff(t)
    dq = np.empty((4, n - 1))
    for s in range(0, n - 1, CHUNK):
        e = min(s + CHUNK, n - 1)
        dq[:, s:e] = rotvec_to_quat_components(_increments(h[s:e], w[:, s:e + 1]))
    attitude = cumulative_quat_product_components(init.attitude, dq)
    gravity = np.asarray(init.gravity, dtype=float)[:, None]
    acc = np.empty((3, n))
    velocity = np.empty((3, n))
    position = np.empty((3, n))
    velocity[:, 0] = init.velocity
    position[:, 0] = init.position
    for s in range(0, n, CHUNK):
        e = min(s + CHUNK, n)
        acc[:, s:e] = rotate_components(attitude[:, s:e], f[:, s:e]) + gravity
        lo = max(s, 1)  # samples lo..e−1 are integrated from their predecessors
        if lo == e:
            continue
        hk = h[lo - 1:e - 1]
        a0, a1 = acc[:, lo - 1:e - 1], acc[:, lo:e]
        v, p = velocity[:, lo:e], position[:, lo:e]
        v[...] = hk * (a0 + a1) / 2
        v[:, 0] += velocity[:, lo - 1]
        np.cumsum(v, axis=1, out=v)
        p[...] = hk * velocity[:, lo - 1:e - 1] + hk**2 * (2 * a0 + a1) / 6
        p[:, 0] += position[:, lo - 1]
        np.cumsum(p, axis=1, out=p)
    return Trajectory(t, position.T, velocity.T, attitude.T, rate)


def navigate_open_loop(solver, t: np.ndarray, outputs: np.ndarray, init: InitialState) -> Trajectory:
    """Solve the array outputs (T, N) and mechanize: the open-loop gyro-free navigator."""
    solution = solver.solve(t, outputs, init.angular_rate)
    return mechanize(t, solution.specific_force, solution.angular_rate, init)
