"""Gyro-free strapdown mechanization (open loop), vectorised over samples.

Attitude: q_k = q_{k−1} ⊗ exp(θ_k) with the two-sample rotation vector
θ_k = h/2 (ω_{k−1} + ω_k) + h²/12 (ω_{k−1} × ω_k) (exact for a constant rate),
chained by :func:`gfnav.rotation.cumulative_quat_product`.  Velocity and
position: trapezoid rule on the navigation-frame acceleration C f + g, and
p_k = p_{k−1} + h v_{k−1} + h² (2 a_{k−1} + a_k) / 6 (exact for a linear a).
"""

from __future__ import annotations

import numpy as np

from gfnav.rotation import cumulative_quat_product, quat_from_rotvec, quat_rotate
from gfnav.state import InitialState, Trajectory

__all__ = ["mechanize", "navigate_open_loop", "rotation_increments"]


def rotation_increments(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Rotation vectors θ_k (T−1, 3) between consecutive samples of the body rate (rad)."""
    h = np.diff(t)[:, None]
    w0, w1 = rate[:-1], rate[1:]
    return h / 2 * (w0 + w1) + h**2 / 12 * np.cross(w0, w1)


def mechanize(t: np.ndarray, specific_force: np.ndarray, rate: np.ndarray, init: InitialState) -> Trajectory:
    """Integrate body specific force (T, 3) and body rate (T, 3) from ``init`` at t[0]."""
    t = np.asarray(t, dtype=float)
    attitude = cumulative_quat_product(init.attitude, quat_from_rotvec(rotation_increments(t, rate)))
    acc = quat_rotate(attitude, specific_force) + init.gravity
    h = np.diff(t)[:, None]
    a0, a1 = acc[:-1], acc[1:]
    velocity = np.empty_like(acc)
    velocity[0] = init.velocity
    np.cumsum(h * (a0 + a1) / 2, axis=0, out=velocity[1:])
    velocity[1:] += init.velocity
    position = np.empty_like(acc)
    position[0] = init.position
    np.cumsum(h * velocity[:-1] + h**2 * (2 * a0 + a1) / 6, axis=0, out=position[1:])
    position[1:] += init.position
    return Trajectory(t, position, velocity, attitude, np.asarray(rate, dtype=float))


def navigate_open_loop(solver, t: np.ndarray, outputs: np.ndarray, init: InitialState) -> Trajectory:
    """Solve the array outputs (T, N) and mechanize: the open-loop gyro-free navigator."""
    solution = solver.solve(t, outputs, init.angular_rate)
    return mechanize(t, solution.specific_force, solution.angular_rate, init)
