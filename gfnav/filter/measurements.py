"""Aiding measurement models of the error-state EKF.

Every model returns ``(r, H, R)`` at an arbitrary time: the residual
r = z ⊖ h(x̂) of the measurement z against the nominal state x̂, the
Jacobian H with r ≈ H e + v (e the error state, *estimate minus truth*,
navigation columns ``[δp, δv, φ, δω]``, see :mod:`gfnav.filter.error_state`),
and the noise covariance R.  The nominal state is taken at a sample time and
extrapolated over ``dt`` = measurement time − sample time (|dt| ≤ half a
sample period in the filter).

Kinds (code in ``innovations.csv``): 1 position (navigation frame, m),
2 velocity (m/s), 3 attitude (quaternion body→navigation; residual the
navigation-frame rotation vector log(z ⊗ q̂*), rad), 4 zero velocity,
5 zero rate (body frame, rad/s), 6 centripetal (the filter's own rate
measurement from the quadratic terms; summarised, not listed per update).
The aiding files are read by :func:`gfnav.io.read_aiding_csv` and
:func:`gfnav.io.read_zupt_csv`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfnav.filter.error_state import NAV_DIM, ErrorState
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_matrix, quat_to_rotvec, skew

__all__ = ["INNOVATION_COLUMNS", "KIND_CODES", "AidingSeries", "InnovationLog", "NavPoint", "measurement_model"]

KIND_CODES = {"position": 1, "velocity": 2, "attitude": 3, "zero_velocity": 4, "zero_rate": 5, "centripetal": 6}
#: One aiding update, a row of ``innovations.csv`` and of :class:`InnovationLog`: time (s), kind (KIND_CODES),
#: dimension m, NIS, accepted (1) or rejected by the gate (0), the innovation ν and the standardised innovation
#: L⁻¹ν (S = LLᵀ), each m values zero-padded to 3.
INNOVATION_COLUMNS = ("t", "kind", "dim", "nis", "accepted", "nu1", "nu2", "nu3", "std1", "std2", "std3")


class InnovationLog:
    """The aiding updates of a run as rows of :data:`INNOVATION_COLUMNS` (:attr:`rows`), appended one at a time
    into a buffer that doubles when full (88 bytes an update)."""

    def __init__(self):
        self._rows = np.zeros((64, len(INNOVATION_COLUMNS)))
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def append(self, t: float, kind: str, nis: float, accepted: bool, nu: np.ndarray, std: np.ndarray) -> None:
        """Add the update of ``kind`` at t (s): its NIS, gate decision, innovation ν (m,) and L⁻¹ν (m,)."""
        if self.count == len(self._rows):
            self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        m, row = len(nu), self._rows[self.count]
        row[:5] = t, KIND_CODES[kind], m, nis, float(accepted)
        row[5:5 + m], row[8:8 + m] = nu, std
        self.count += 1

    @property
    def rows(self) -> np.ndarray:
        """The updates so far, (K, 11), in the order they were made."""
        return self._rows[:self.count].copy()


@dataclass(frozen=True)
class AidingSeries:
    """Measurements of one kind: times (M,) s, values (M, 3 or 4), σ (M,) in m, m/s or rad."""

    kind: str
    t: np.ndarray
    values: np.ndarray
    sigma: np.ndarray


@dataclass(frozen=True)
class NavPoint:
    """Nominal state at a sample: p, v (navigation frame), q (body→navigation), ω (body),
    the navigation-frame specific force ``f_nav`` = C f, gravity g, and dt = t_measurement − t_sample (s)."""

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    w: np.ndarray
    f_nav: np.ndarray
    gravity: np.ndarray
    dt: float = 0.0

    @property
    def acc(self) -> np.ndarray:
        """Navigation-frame acceleration C f + g (m/s²)."""
        return self.f_nav + self.gravity


def measurement_model(kind: str, value: np.ndarray, sigma: float, nav: NavPoint
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual r, Jacobian H (k, 12) over ``[δp, δv, φ, δω]`` and R (k, k) of one measurement."""
    dt = nav.dt
    ax = skew(nav.f_nav)  # δ(C f) = φ × C f
    eye = np.eye(3)
    h = np.zeros((3, NAV_DIM))
    p, v, att, rate = ErrorState.position, ErrorState.velocity, ErrorState.attitude, ErrorState.rate
    if kind == "position":
        r = value - (nav.p + nav.v * dt + 0.5 * nav.acc * dt**2)
        h[:, p], h[:, v], h[:, att] = -eye, -eye * dt, ax * (dt**2 / 2)
    elif kind in ("velocity", "zero_velocity"):
        r = value - (nav.v + nav.acc * dt)
        h[:, v], h[:, att] = -eye, ax * dt
    elif kind == "attitude":
        predicted = quat_multiply(nav.q, quat_from_rotvec(nav.w * dt))
        r = quat_to_rotvec(quat_multiply(value, quat_conjugate(predicted)))
        h[:, att], h[:, rate] = -eye, -quat_to_matrix(nav.q) * dt
    elif kind == "zero_rate":
        r = value - nav.w
        h[:, rate] = -eye
    else:
        raise ValueError(f"unknown measurement kind {kind!r}")
    return r, h, np.eye(3) * sigma**2
