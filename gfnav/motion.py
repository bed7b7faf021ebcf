"""Truth motion profiles and their accurate integration.

Each profile turns sample times into :class:`gfnav.state.Kinematics`: the
navigation-frame position, velocity and attitude and the body-frame angular
rate, angular acceleration and specific force at the body reference point.

* :class:`ConstantMotion` (the paper's case): constant body specific force and
  body rate; closed-form attitude, velocity and position (exact).
* :class:`HarmonicMotion`: every component of the body rate a constant plus a
  sinusoid; translation given either as a body-frame specific force or as a
  navigation-frame acceleration (both constant plus sinusoid).  The attitude is
  integrated with the 4th-order Magnus method on a fine sub-grid; a body-frame
  translation is integrated with the 4th-order Hermite rule.  Navigation-frame
  translation is analytic.
* :class:`TableSchedule`: a rotation-table schedule of static poses, smooth
  moves and constant-rate spins about body axes; piecewise exact, with the
  array origin on the table axes.

Each also gives its kinematics in consecutive pieces (``kinematics_pieces``), the same numbers to the last bit
in memory bounded by the piece size; ``kinematics`` is the one-piece case.  The times are any sequence that
slices into arrays (a numpy array, or :class:`gfnav.simulation.SampleTimes`, which never holds them all).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from gfnav.rotation import QuaternionChain, chain_block, quat_from_rotvec, quat_multiply, quat_rotate, quat_to_matrix
from gfnav.state import Kinematics

__all__ = [
    "ConstantMotion",
    "Harmonic",
    "HarmonicMotion",
    "Motion",
    "Segment",
    "TableSchedule",
    "magnus4_increments",
    "rotation_integrals",
]


def _conj_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate navigation-frame vectors into the body frame: C(q)ᵀ v."""
    return quat_rotate(q * np.array([1.0, -1.0, -1.0, -1.0]), v)


@dataclass(frozen=True)
class Harmonic:
    """Per-component ``c + A sin(2π F t + φ)`` (each a 3-vector; F in Hz, φ in rad)."""

    constant: np.ndarray = field(default_factory=lambda: np.zeros(3))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frequency: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phase: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def _arg(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = 2.0 * np.pi * np.asarray(self.frequency, dtype=float)
        return w, np.asarray(t, dtype=float)[:, None] * w + np.asarray(self.phase, dtype=float)

    def value(self, t: np.ndarray) -> np.ndarray:
        _, arg = self._arg(t)
        return np.asarray(self.constant, dtype=float) + np.asarray(self.amplitude, dtype=float) * np.sin(arg)

    def derivative(self, t: np.ndarray) -> np.ndarray:
        w, arg = self._arg(t)
        return np.asarray(self.amplitude, dtype=float) * w * np.cos(arg)

    def integrals(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """∫₀ᵗ and ∫₀ᵗ∫₀ˢ of the harmonic (exact; a zero frequency is a constant)."""
        t = np.asarray(t, dtype=float)[:, None]
        w, arg = self._arg(t[:, 0])
        c = np.asarray(self.constant, dtype=float)
        a = np.asarray(self.amplitude, dtype=float)
        phi = np.asarray(self.phase, dtype=float)
        moving = w > 0
        ws = np.where(moving, w, 1.0)
        first = np.where(moving, -a / ws * (np.cos(arg) - np.cos(phi)), a * np.sin(phi) * t)
        second = np.where(moving, -a / ws * ((np.sin(arg) - np.sin(phi)) / ws - t * np.cos(phi)),
                          a * np.sin(phi) * t**2 / 2)
        return c * t + first, c * t**2 / 2 + second


def rotation_integrals(rate: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For constant body rate ω: exp([ω]× t), ∫₀ᵗ exp([ω]× τ) dτ and ∫₀ᵗ(t−τ) exp([ω]× τ) dτ.

    Closed forms (Rodrigues), shape (T, 3, 3); exact to round-off.
    """
    w = np.asarray(rate, dtype=float)
    t = np.asarray(t, dtype=float)[:, None, None]
    speed = float(np.linalg.norm(w))
    eye = np.eye(3)
    if speed == 0.0:
        return np.broadcast_to(eye, t.shape[:1] + (3, 3)).copy(), eye * t, eye * t**2 / 2
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / speed
    k2 = k @ k
    x = speed * t
    rot = eye + np.sin(x) * k + (1 - np.cos(x)) * k2
    first = eye * t + (1 - np.cos(x)) / speed * k + (t - np.sin(x) / speed) * k2
    second = eye * t**2 / 2 + (t / speed - np.sin(x) / speed**2) * k + (t**2 / 2 - (1 - np.cos(x)) / speed**2) * k2
    return rot, first, second


class Motion:
    """A truth motion: :meth:`kinematics_pieces`, and :meth:`kinematics` its one-piece case."""

    def kinematics(self, t: Sequence[float], position0, velocity0, attitude0, gravity) -> Kinematics:
        """The motion from the state (position, velocity, attitude) at t[0], sampled at the times t (T,) s."""
        return next(self.kinematics_pieces(t, position0, velocity0, attitude0, gravity, max(1, len(t))))

    def kinematics_pieces(self, t: Sequence[float], position0, velocity0, attitude0, gravity,
                          size: int) -> Iterator[Kinematics]:
        """:meth:`kinematics` at consecutive pieces of about ``size`` of the times t (of exactly ``size`` here)."""
        for start in range(0, len(t), size):
            yield self._piece(np.asarray(t[start:start + size], dtype=float), float(t[0]), position0, velocity0,
                              attitude0, gravity)

    def _piece(self, t: np.ndarray, t_start: float, position0, velocity0, attitude0, gravity) -> Kinematics:
        """The kinematics at times t (T,) s of the motion that starts from the given state at ``t_start``."""
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantMotion(Motion):
    """Constant body specific force f (m/s²) and body rate ω (rad/s): the paper's section 6 case."""

    specific_force: np.ndarray
    angular_rate: np.ndarray

    def _piece(self, t: np.ndarray, t_start: float, position0, velocity0, attitude0, gravity) -> Kinematics:
        tau = t - t_start
        _rot, first, second = rotation_integrals(self.angular_rate, tau)
        c0 = quat_to_matrix(attitude0)
        f = np.asarray(self.specific_force, dtype=float)
        g = np.asarray(gravity, dtype=float)
        velocity = velocity0 + (c0 @ (first @ f)[..., None])[..., 0] + g * tau[:, None]
        position = (position0 + np.asarray(velocity0) * tau[:, None]
                    + (c0 @ (second @ f)[..., None])[..., 0] + g * tau[:, None] ** 2 / 2)
        attitude = quat_multiply(attitude0, quat_from_rotvec(np.asarray(self.angular_rate) * tau[:, None]))
        n = len(t)
        return Kinematics(t, position, velocity, attitude, np.tile(self.angular_rate, (n, 1)).astype(float),
                          angular_accel=np.zeros((n, 3)), specific_force=np.tile(f, (n, 1)))


def magnus4_increments(rate, t0: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Attitude increments Δq over [t0, t0+h] of q̇ = ½ q ⊗ ω(t), 4th-order Magnus.

    ``rate`` is a vectorised callable t (T,) → ω (T, 3), body frame.  With the
    Gauss nodes ω₁, ω₂: θ = h/2 (ω₁ + ω₂) + √3 h²/12 (ω₁ × ω₂), Δq = exp(θ).
    """
    c = np.sqrt(3.0) / 6.0
    w1 = rate(t0 + (0.5 - c) * h)
    w2 = rate(t0 + (0.5 + c) * h)
    hh = h[:, None]
    theta = hh / 2 * (w1 + w2) + np.sqrt(3.0) * hh**2 / 12 * np.cross(w1, w2)
    return quat_from_rotvec(theta)


@dataclass(frozen=True)
class HarmonicMotion(Motion):
    """Harmonic body rate with a harmonic translation in the body or the navigation frame.

    Exactly one of ``specific_force`` (body frame, m/s²) and ``nav_acceleration``
    (navigation frame, m/s², kinematic acceleration including gravity's effect
    removed, i.e. d²p/dt²) is given.  ``substeps`` sets the fine integration grid
    (sub-steps per output interval).
    """

    rate: Harmonic
    specific_force: Harmonic | None = None
    nav_acceleration: Harmonic | None = None
    substeps: int = 8

    def __post_init__(self) -> None:
        if (self.specific_force is None) == (self.nav_acceleration is None):
            raise ValueError("give exactly one of specific_force and nav_acceleration")

    def kinematics_pieces(self, t: Sequence[float], position0, velocity0, attitude0, gravity,
                          size: int) -> Iterator[Kinematics]:
        """:meth:`kinematics` in pieces of at least ``size`` samples: each piece but the last ends where the
        attitude chain of the whole grid ends a block, and the integration goes on from the previous piece's last
        sample, so the numbers are those of one piece."""
        n, k = len(t), int(self.substeps)
        block = chain_block((n - 1) * k)
        whole = block // math.gcd(block, k)  # samples whose sub-steps fill whole blocks
        step = -(-size // whole) * whole
        chain = QuaternionChain(attitude0, block)
        g = np.asarray(gravity, dtype=float)
        t_start = float(t[0])
        # At the previous piece's last sample: attitude, velocity, position, and the running sums of the velocity
        # and position increments (a body-frame translation is integrated).
        q_last, v_last, p_last = (np.asarray(x, dtype=float) for x in (attitude0, velocity0, position0))
        dv_sum = dp_sum = None
        for a in (0, *range(step + 1, n, step)):  # piece [a, b): the first has one sample more, the start
            b = min(n, max(a, 1) + step)
            times = np.asarray(t[max(a - 1, 0):b], dtype=float)  # from the previous piece's last sample
            fine = np.append((times[:-1, None] + np.arange(k) * (np.diff(times) / k)[:, None]).ravel(), times[-1])
            attitude = np.vstack([q_last, chain.extend(magnus4_increments(self.rate.value, fine[:-1],
                                                                          np.diff(fine)).T).T])
            later = int(a > 0)  # a later piece's first fine point is the previous piece's last sample
            pick, samples = slice(later * k, None, k), times[later:]
            if self.nav_acceleration is not None:  # analytic: only at the samples
                # ∫ from the first sample time t0 (not from 0) of the absolute-time acceleration a(t)
                tau = (samples - t_start)[:, None]
                first, second = self.nav_acceleration.integrals(samples)
                first0, second0 = self.nav_acceleration.integrals(np.array([t_start]))
                velocity = velocity0 + first - first0
                position = position0 + (np.asarray(velocity0) - first0) * tau + second - second0
                f_body = _conj_rotate(attitude[pick], self.nav_acceleration.value(samples) - g)
                rate = self.rate.value(samples)
            else:
                rate = self.rate.value(fine)
                f_body = self.specific_force.value(fine)
                nav_acc = quat_rotate(attitude, f_body) + g
                nav_jerk = quat_rotate(attitude, np.cross(rate, f_body) + self.specific_force.derivative(fine))
                h = np.diff(fine)[:, None]
                a0, a1, j0, j1 = nav_acc[:-1], nav_acc[1:], nav_jerk[:-1], nav_jerk[1:]
                dv = _running_sum(h * (a0 + a1) / 2 + h**2 * (j0 - j1) / 12, dv_sum)
                velocity = np.vstack([v_last, velocity0 + dv])
                dp = _running_sum(h * velocity[:-1] + h**2 * (7 * a0 + 3 * a1) / 20 + h**3 * (j0 / 20 - j1 / 30),
                                  dp_sum)
                position = np.vstack([p_last, position0 + dp])
                v_last, p_last = velocity[-1], position[-1]
                dv_sum, dp_sum = (dv[-1], dp[-1]) if len(dv) else (None, None)
                velocity, position, f_body, rate = velocity[pick], position[pick], f_body[pick], rate[pick]
            q_last = attitude[-1]
            yield Kinematics(samples, position, velocity, attitude[pick], rate,
                             angular_accel=self.rate.derivative(samples), specific_force=f_body)


def _running_sum(steps: np.ndarray, before: np.ndarray | None) -> np.ndarray:
    """The cumulative sums (along axis 0) of ``steps`` after the sum ``before`` of the earlier steps: the sums of
    one np.cumsum over all steps, bit for bit (it adds one step at a time)."""
    if before is not None and len(steps):
        steps[0] += before
    return np.cumsum(steps, axis=0)


# --------------------------------------------------------------------------- rotation table

@dataclass(frozen=True)
class Segment:
    """One table segment: a rotation about a fixed body axis with a smooth angle profile.

    kind ``static`` (no motion), ``move`` (turn by ``angle`` rad with a
    1−cos rate profile over ``duration``), or ``spin`` (``rate`` rad/s reached
    by a smooth ramp of ``ramp`` s, held, and ramped down within ``duration``).
    """

    kind: str
    duration: float
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    angle: float = 0.0
    rate: float = 0.0
    ramp: float = 1.0
    label: str = ""

    def profile(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angle (rad), rate (rad/s) and angular acceleration (rad/s²) at segment times τ."""
        tau = np.asarray(tau, dtype=float)
        T = self.duration
        if self.kind == "static":
            z = np.zeros_like(tau)
            return z, z, z
        if self.kind == "move":
            w = 2 * np.pi / T
            return (self.angle * (tau / T - np.sin(w * tau) / (2 * np.pi)),
                    self.angle / T * (1 - np.cos(w * tau)),
                    self.angle / T * w * np.sin(w * tau))
        # spin: ramp up on [0, R], hold, ramp down on [T−R, T]; the ramp rate is
        # rate·(1 − cos(π s/R))/2, so the acceleration is continuous.
        R, W = self.ramp, self.rate
        wr = np.pi / R

        def ramp_angle(s):  # ∫ rate over an up-ramp of length s ≤ R
            return W / 2 * (s - np.sin(wr * s) / wr), W / 2 * (1 - np.cos(wr * s)), W / 2 * wr * np.sin(wr * s)

        a_up, r_up, d_up = ramp_angle(np.minimum(tau, R))
        full_ramp = W * R / 2
        mid = np.clip(tau - R, 0.0, T - 2 * R)
        s_down = np.clip(tau - (T - R), 0.0, R)
        a_dn, r_dn, d_dn = ramp_angle(s_down)
        in_up = tau < R
        in_down = tau > T - R
        angle = np.where(in_up, a_up, full_ramp + W * mid + W * s_down - a_dn)
        rate = np.where(in_up, r_up, np.where(in_down, W - r_dn, W))
        accel = np.where(in_up, d_up, np.where(in_down, -d_dn, 0.0))
        return angle, rate, accel


@dataclass(frozen=True)
class TableSchedule(Motion):
    """Consecutive table segments; the array origin lies on the table axes (no translation)."""

    segments: tuple[Segment, ...]

    @property
    def duration(self) -> float:
        return float(sum(s.duration for s in self.segments))

    def boundaries(self) -> np.ndarray:
        """Segment start times (relative to the schedule start) and the end time."""
        return np.concatenate([[0.0], np.cumsum([s.duration for s in self.segments])])

    def segment_index(self, tau: np.ndarray) -> np.ndarray:
        """Segment of each schedule time τ."""
        edges = self.boundaries()
        return np.clip(np.searchsorted(edges, tau, side="right") - 1, 0, len(self.segments) - 1)

    def _piece(self, t: np.ndarray, t_start: float, position0, velocity0, attitude0, gravity) -> Kinematics:
        tau = t - t_start
        edges = self.boundaries()
        idx = self.segment_index(tau)
        n = len(t)
        attitude = np.empty((n, 4))
        rate = np.zeros((n, 3))
        accel = np.zeros((n, 3))
        q_start = np.asarray(attitude0, dtype=float)
        for k, seg in enumerate(self.segments):
            axis = np.asarray(seg.axis, dtype=float)
            axis = axis / np.linalg.norm(axis)
            mask = idx == k
            angle, w, dw = seg.profile(tau[mask] - edges[k])
            attitude[mask] = quat_multiply(q_start, quat_from_rotvec(angle[:, None] * axis))
            rate[mask] = w[:, None] * axis
            accel[mask] = dw[:, None] * axis
            end_angle = seg.profile(np.array([seg.duration]))[0][0]
            q_start = quat_multiply(q_start, quat_from_rotvec(end_angle * axis))
        g = np.asarray(gravity, dtype=float)
        f_body = _conj_rotate(attitude, -g)
        return Kinematics(t, np.tile(position0, (n, 1)).astype(float), np.zeros((n, 3)), attitude, rate,
                          angular_accel=accel, specific_force=f_body)
