"""Aiding measurements for the error-state EKF: models, readers, gate and the Kalman update.

Every model returns ``(r, H, R)`` at an arbitrary time: the residual
r = z ⊖ h(x̂) of the measurement z against the nominal state x̂, the
Jacobian H with r ≈ H e + v (e the error state, *estimate minus truth*,
navigation columns ``[δp, δv, φ, δω]``), and the noise covariance R.  The
nominal state is taken at a sample time and extrapolated over ``dt`` =
measurement time − sample time (|dt| ≤ half a sample period in the filter).

Kinds (code in ``innovations.csv``): 1 position (navigation frame, m),
2 velocity (m/s), 3 attitude (quaternion body→navigation; residual the
navigation-frame rotation vector log(z ⊗ q̂*), rad), 4 zero velocity,
5 zero rate (body frame, rad/s), 6 centripetal (the filter's own rate
measurement from the quadratic terms; summarised, not listed per update).

Files (see README): position ``t,px,py,pz[,sigma]``, velocity
``t,vx,vy,vz[,sigma]``, attitude ``t,qw,qx,qy,qz[,sigma]``, zero-velocity
intervals ``t_start,t_end``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from gfnav.exceptions import InputError
from gfnav.io import read_numeric_csv
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_matrix, quat_to_rotvec, skew

__all__ = [
    "AIDING_COLUMNS",
    "KIND_CODES",
    "AidingSeries",
    "Gate",
    "NavPoint",
    "joseph_update",
    "measurement_model",
    "read_aiding_csv",
    "read_zupt_csv",
]

KIND_CODES = {"position": 1, "velocity": 2, "attitude": 3, "zero_velocity": 4, "zero_rate": 5, "centripetal": 6}
AIDING_COLUMNS = {
    "position": ("t", "px", "py", "pz"),
    "velocity": ("t", "vx", "vy", "vz"),
    "attitude": ("t", "qw", "qx", "qy", "qz"),
}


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
    h = np.zeros((3, 12))
    if kind == "position":
        r = value - (nav.p + nav.v * dt + 0.5 * nav.acc * dt**2)
        h[:, 0:3], h[:, 3:6], h[:, 6:9] = -eye, -eye * dt, ax * (dt**2 / 2)
    elif kind in ("velocity", "zero_velocity"):
        r = value - (nav.v + nav.acc * dt)
        h[:, 3:6], h[:, 6:9] = -eye, ax * dt
    elif kind == "attitude":
        predicted = quat_multiply(nav.q, quat_from_rotvec(nav.w * dt))
        r = quat_to_rotvec(quat_multiply(value, quat_conjugate(predicted)))
        h[:, 6:9], h[:, 9:12] = -eye, -quat_to_matrix(nav.q) * dt
    elif kind == "zero_rate":
        r = value - nav.w
        h[:, 9:12] = -eye
    else:
        raise ValueError(f"unknown measurement kind {kind!r}")
    return r, h, np.eye(3) * sigma**2


@dataclass
class Gate:
    """Mahalanobis gate: reject an innovation when NIS = νᵀS⁻¹ν exceeds the χ²(dim) quantile.

    ``probability`` ≥ 1 disables the gate.  ``counts`` holds accepted and
    rejected updates by kind.
    """

    probability: float = 0.9999
    counts: dict = field(default_factory=dict)
    _thresholds: dict = field(default_factory=dict)

    def threshold(self, dim: int) -> float:
        """NIS threshold for ``dim`` degrees of freedom."""
        if self.probability >= 1.0:
            return np.inf
        if dim not in self._thresholds:
            from scipy.special import chdtri  # inverse χ² survival function (lighter than scipy.stats)

            self._thresholds[dim] = float(chdtri(dim, 1.0 - self.probability))
        return self._thresholds[dim]

    def accept(self, kind: str, nis: float, dim: int) -> bool:
        """Decide on one innovation and count it."""
        ok = bool(nis <= self.threshold(dim))
        entry = self.counts.setdefault(kind, {"accepted": 0, "rejected": 0})
        entry["accepted" if ok else "rejected"] += 1
        return ok


def joseph_update(x: np.ndarray, p: np.ndarray, nu: np.ndarray, h: np.ndarray, r: np.ndarray,
                  cross: np.ndarray | None = None, frozen: np.ndarray | None = None,
                  gate: tuple[Gate, str] | None = None) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, bool]:
    """Kalman update of the error state in Joseph form.

    ``nu`` is the innovation (residual minus H x).  ``cross`` = E[e vᵀ] (n, k)
    is the correlation of the prior error with the measurement noise (zero when
    None).  ``frozen`` (n,) bool marks states kept at their prior (zero gain,
    Schmidt-style consider states: the Joseph form keeps P exact for that
    gain).  Returns the new x, P, the NIS, the standardised innovation L⁻¹ν
    (S = L Lᵀ) and whether the gate accepted the update (x, P unchanged if not).
    """
    pht = p @ h.T
    s = h @ pht + r
    if cross is not None:
        hm = h @ cross
        s = s + hm + hm.T
        pht = pht + cross
    try:
        low = np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        raise InputError("the filter diverged: innovation covariance not positive definite; check the initial "
                         "state and the filter configuration") from None
    std = np.linalg.solve(low, nu)
    nis = float(std @ std)
    if gate is not None and not gate[0].accept(gate[1], nis, len(nu)):
        return x, p, nis, std, False
    k = np.linalg.solve(s, pht.T).T
    if frozen is not None:
        k[frozen] = 0.0
    ikh = -k @ h
    ikh.flat[::len(ikh) + 1] += 1.0  # I − K H
    new_p = ikh @ p @ ikh.T + k @ r @ k.T
    if cross is not None:
        term = ikh @ cross @ k.T
        new_p -= term + term.T
    return x + k @ nu, (new_p + new_p.T) * 0.5, nis, std, True


# --------------------------------------------------------------------------- files

def read_aiding_csv(path: str | os.PathLike, kind: str, default_sigma: float) -> AidingSeries:
    """Read a position, velocity or attitude file (see module doc); σ column optional.

    Rejects (InputError, naming the line) NaN, time not increasing, missing or
    unknown columns, text in numbers, σ ≤ 0 and zero or non-unit quaternions.
    """
    columns = AIDING_COLUMNS[kind]
    header, data = read_numeric_csv(path, required=columns, optional=("sigma",))
    path = str(path)
    values = data[:, [header.index(c) for c in columns[1:]]]
    if "sigma" in header:
        sigma = data[:, header.index("sigma")]
        bad = sigma <= 0
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(f"sigma must be positive, found {sigma[row]!r}", source=path, where=f"line {row + 2}")
    else:
        sigma = np.full(len(data), float(default_sigma))
    if kind == "attitude":
        norms = np.linalg.norm(values, axis=1)
        bad = np.abs(norms - 1.0) > 1e-3
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(f"quaternion is not unit length (norm {norms[row]:.6g})", source=path,
                             where=f"line {row + 2}")
        values = values / norms[:, None]
    return AidingSeries(kind, data[:, 0], values, sigma)


def read_zupt_csv(path: str | os.PathLike) -> np.ndarray:
    """Zero-velocity intervals (K, 2) ``t_start,t_end`` in s: each t_end > t_start, no overlaps."""
    header, data = read_numeric_csv(path, required=("t_start", "t_end"))
    path = str(path)
    iv = data[:, [header.index("t_start"), header.index("t_end")]]
    bad = iv[:, 1] <= iv[:, 0]
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError("t_end must be after t_start", source=path, where=f"line {row + 2}")
    overlap = iv[1:, 0] < iv[:-1, 1]
    if overlap.any():
        row = int(np.argmax(overlap)) + 1
        raise InputError("interval overlaps the previous one", source=path, where=f"line {row + 2}")
    return iv
