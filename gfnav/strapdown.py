"""Gyro-free strapdown mechanization (open loop and the EKF's nominal state), compiled with numba.

One step from sample k−1 to k (step h): attitude q_k = q_{k−1} ⊗ exp(θ_k) with
the two-sample rotation vector θ_k = h/2 (ω_{k−1} + ω_k) + h²/12 (ω_{k−1} × ω_k)
(exact for a constant rate), renormalised; velocity by the trapezoid rule on the
navigation-frame acceleration a = C f + g, and
p_k = p_{k−1} + h v_{k−1} + h² (2 a_{k−1} + a_k) / 6 (exact for a linear a).
:func:`mechanize_step` is that one step; :func:`mechanize` runs it over a log and
:mod:`gfnav.filter.kernel` runs it for the filter's nominal state, so both navigate
with the same rules.  A sequential compiled loop: about 20 ns a sample.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gfnav.compile_cache import announce_compile
from gfnav.state import InitialState, Trajectory

__all__ = ["hamilton", "mechanize", "mechanize_step", "navigate_open_loop", "rotate", "rotation_increments"]

_jit = numba.njit(cache=True, nogil=True)
#: Time numba takes to compile the mechanization :func:`_mechanize` (s; measured on the 2-core machine, issue 13).
COMPILE_SECONDS = 5.0
_inline = numba.njit(cache=True, nogil=True, inline="always")


@_inline
def rotate(q: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """out ← C(q) v for a unit quaternion q (scalar first, body→navigation)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    out[0] = v[0] + w * tx + y * tz - z * ty
    out[1] = v[1] + w * ty + z * tx - x * tz
    out[2] = v[2] + w * tz + x * ty - y * tx


@_jit
def hamilton(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float,
             bz: float) -> tuple[float, float, float, float]:
    """The Hamilton product a ⊗ b of two quaternions given by their components (scalar first)."""
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


@_inline
def rotation_step(q: np.ndarray, th0: float, th1: float, th2: float) -> None:
    """q ← q ⊗ exp(θ), renormalised, in place (θ a rotation vector, rad)."""
    angle = math.sqrt(th0 * th0 + th1 * th1 + th2 * th2)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-4 else math.sin(0.5 * angle) / angle
    bw, bx, by, bz = math.cos(0.5 * angle), k * th0, k * th1, k * th2
    w, x, y, z = hamilton(q[0], q[1], q[2], q[3], bw, bx, by, bz)
    norm = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    q[0], q[1], q[2], q[3] = w * norm, x * norm, y * norm, z * norm


@_inline
def mechanize_step(h: float, w0: np.ndarray, w1: np.ndarray, f1: np.ndarray, gravity: np.ndarray,
                   q: np.ndarray, v: np.ndarray, p: np.ndarray, acc: np.ndarray) -> None:
    """Advance q, v, p in place from one sample to the next.

    ``w0``, ``w1`` body rates (rad/s) at both ends, ``f1`` body specific force (m/s²) at the end,
    ``acc`` the navigation-frame acceleration C f + g at the start, replaced by the one at the end.
    """
    rotation_step(q, h / 2 * (w0[0] + w1[0]) + h * h / 12 * (w0[1] * w1[2] - w0[2] * w1[1]),
                  h / 2 * (w0[1] + w1[1]) + h * h / 12 * (w0[2] * w1[0] - w0[0] * w1[2]),
                  h / 2 * (w0[2] + w1[2]) + h * h / 12 * (w0[0] * w1[1] - w0[1] * w1[0]), )
    a0x, a0y, a0z = acc[0], acc[1], acc[2]
    rotate(q, f1, acc)
    acc[0] += gravity[0]
    acc[1] += gravity[1]
    acc[2] += gravity[2]
    p[0] += h * v[0] + h * h * (2 * a0x + acc[0]) / 6
    p[1] += h * v[1] + h * h * (2 * a0y + acc[1]) / 6
    p[2] += h * v[2] + h * h * (2 * a0z + acc[2]) / 6
    v[0] += h * (a0x + acc[0]) / 2
    v[1] += h * (a0y + acc[1]) / 2
    v[2] += h * (a0z + acc[2]) / 2


@_jit
def _mechanize(t, f, w, gravity, q, v, p, out_q, out_v, out_p) -> None:
    acc = np.empty(3)
    rotate(q, f[0], acc)
    acc += gravity
    out_q[0], out_v[0], out_p[0] = q, v, p
    for k in range(1, len(t)):
        mechanize_step(t[k] - t[k - 1], w[k - 1], w[k], f[k], gravity, q, v, p, acc)
        out_q[k], out_v[k], out_p[k] = q, v, p


def rotation_increments(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Rotation vectors θ_k (T−1, 3) of :func:`mechanize_step` between consecutive samples (rad)."""
    rate = np.asarray(rate, dtype=float)
    h = np.diff(np.asarray(t, dtype=float))[:, None]
    return h / 2 * (rate[:-1] + rate[1:]) + h**2 / 12 * np.cross(rate[:-1], rate[1:])


def mechanize(t: np.ndarray, specific_force: np.ndarray, rate: np.ndarray, init: InitialState) -> Trajectory:
    """Integrate body specific force (T, 3) and body rate (T, 3) from ``init`` at t[0]."""
    t = np.ascontiguousarray(t, dtype=float)
    rate = np.ascontiguousarray(rate, dtype=float)
    n = len(t)
    out_q, out_v, out_p = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3))
    with announce_compile(_mechanize, "the mechanization", COMPILE_SECONDS):
        _mechanize(t, np.ascontiguousarray(specific_force, dtype=float), rate,
                   np.asarray(init.gravity, dtype=float), np.array(init.attitude, dtype=float),
                   np.array(init.velocity, dtype=float), np.array(init.position, dtype=float), out_q, out_v, out_p)
    return Trajectory(t, out_p, out_v, out_q, rate)


def navigate_open_loop(solver, t: np.ndarray, outputs: np.ndarray, init: InitialState) -> Trajectory:
    """Solve the array outputs (T, N) and mechanize: the open-loop gyro-free navigator."""
    solution = solver.solve(t, outputs, init.angular_rate)
    return mechanize(t, solution.specific_force, solution.angular_rate, init)
