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

__all__ = ["Mechanization", "OpenLoop", "hamilton", "mechanize", "mechanize_step",
           "navigate_open_loop", "rotate", "rotation_increments"]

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
def _mechanize(t, f, w, gravity, q, v, p, acc, t_prev, w_prev, started, out_q, out_v, out_p) -> None:
    """Samples t (n,) with forces f and rates w (n, 3) from the state q, v, p, acc (in place) after the sample at
    ``t_prev`` with rate ``w_prev`` (``started``), else from the state at t[0]; the states into out_* (n, ...)."""
    if started:
        mechanize_step(t[0] - t_prev, w_prev, w[0], f[0], gravity, q, v, p, acc)
    else:
        rotate(q, f[0], acc)
        acc += gravity
    for k in range(len(t)):
        if k > 0:
            mechanize_step(t[k] - t[k - 1], w[k - 1], w[k], f[k], gravity, q, v, p, acc)
        for i in range(4):
            out_q[k, i] = q[i]
        for i in range(3):
            out_v[k, i] = v[i]
            out_p[k, i] = p[i]


def rotation_increments(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Rotation vectors θ_k (T−1, 3) of :func:`mechanize_step` between consecutive samples (rad)."""
    rate = np.asarray(rate, dtype=float)
    h = np.diff(np.asarray(t, dtype=float))[:, None]
    return h / 2 * (rate[:-1] + rate[1:]) + h**2 / 12 * np.cross(rate[:-1], rate[1:])


class Mechanization:
    """The strapdown integration of a log given in chunks: :meth:`advance` integrates the next samples from the
    state after the previous ones (attitude, velocity, position, the navigation-frame acceleration and the last
    sample's time and rate), bit for bit the same whatever the chunks."""

    def __init__(self, init: InitialState):
        self.gravity = np.asarray(init.gravity, dtype=float)
        self.q, self.v = np.array(init.attitude, dtype=float), np.array(init.velocity, dtype=float)
        self.p, self.acc = np.array(init.position, dtype=float), np.zeros(3)
        self.t_prev, self.w_prev, self.started = 0.0, np.zeros(3), False

    def advance(self, t: np.ndarray, specific_force: np.ndarray, rate: np.ndarray) -> Trajectory:
        """The trajectory at the next samples t (n,) from body specific force (n, 3) and body rate (n, 3)."""
        t = np.ascontiguousarray(t, dtype=float)
        rate = np.ascontiguousarray(rate, dtype=float)
        n = len(t)
        out_q, out_v, out_p = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3))
        if n:
            with announce_compile(_mechanize, "the mechanization", COMPILE_SECONDS):
                _mechanize(t, np.ascontiguousarray(specific_force, dtype=float), rate, self.gravity, self.q, self.v,
                           self.p, self.acc, self.t_prev, self.w_prev, self.started, out_q, out_v, out_p)
            self.t_prev, self.w_prev, self.started = float(t[-1]), rate[-1].copy(), True
        return Trajectory(t, out_p, out_v, out_q, rate)


def mechanize(t: np.ndarray, specific_force: np.ndarray, rate: np.ndarray, init: InitialState) -> Trajectory:
    """Integrate body specific force (T, 3) and body rate (T, 3) from ``init`` at t[0]."""
    return Mechanization(init).advance(t, specific_force, rate)


class OpenLoop:
    """The open-loop gyro-free navigator over a log given in chunks: solve the array outputs
    (:meth:`gfnav.solvers.ArraySolver.stream`) and mechanize (:class:`Mechanization`), the state carried from
    chunk to chunk; bit for bit the trajectory of :func:`navigate_open_loop` whatever the chunks.

    :meth:`advance` returns the samples it completes: all of the chunk, but with a calibrated solver's leak passes
    the last ``lag`` samples of the log so far wait for the next chunk (their ω̇ needs it) or :meth:`finish`.
    """

    def __init__(self, solver, init: InitialState):
        self.solver = solver.stream(init.angular_rate)
        self.lag = self.solver.lag
        self.mechanization = Mechanization(init)

    def advance(self, t: np.ndarray, outputs: np.ndarray) -> Trajectory:
        """The trajectory of the samples completed by the next chunk: times t (n,), s, outputs (n, N), m/s²."""
        return self._step(t, outputs, final=False)

    def finish(self) -> Trajectory:
        """The trajectory of the samples still held (none without leak passes), at the end of the log."""
        return self._step(np.empty(0), np.empty((0, self.solver.solver.array.n)), final=True)

    def _step(self, t: np.ndarray, outputs: np.ndarray, final: bool) -> Trajectory:
        t_done, solution = self.solver.solve(t, outputs, final)
        return self.mechanization.advance(t_done, solution.specific_force, solution.angular_rate)


def navigate_open_loop(solver, t: np.ndarray, outputs: np.ndarray, init: InitialState) -> Trajectory:
    """Solve the array outputs (T, N) and mechanize: the open-loop gyro-free navigator (:class:`OpenLoop` over the
    whole log)."""
    navigator = OpenLoop(solver, init)
    if navigator.lag == 0:
        return navigator.advance(t, outputs)
    return Trajectory.concatenate([navigator.advance(t, outputs), navigator.finish()])
