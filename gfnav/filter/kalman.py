"""The generic Kalman algebra of the filter: Joseph and Cholesky updates, the gate, NIS bands.

* :func:`joseph_update` — the aiding updates (numpy, any gain structure, optional noise cross-covariance);
* :func:`cholesky_update` — the compiled optimal-gain update of the per-interval centripetal measurement;
* :class:`Gate` — the Mahalanobis (χ²) gate; :func:`nis_band` — the χ² band of a mean NIS.

Both updates keep *consider* states (zero gain, their covariance exact for that gain).  The χ²
quantiles come from ``scipy.special.chdtri`` (``scipy.stats`` takes about 1 s to import).
This module imports numba (for :func:`cholesky_update`); ``import gfnav`` does not import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

__all__ = ["NOT_POSITIVE_DEFINITE", "OK", "DivergenceError", "Gate", "cholesky_update", "joseph_update", "nis_band"]

#: Status codes of :func:`cholesky_update` (and of the compiled kernel).
OK, NOT_POSITIVE_DEFINITE = 0, 1


@dataclass
class Gate:
    """Mahalanobis gate: reject an innovation when NIS = νᵀS⁻¹ν exceeds the χ²(dim) quantile.

    ``probability`` ≥ 1 disables the gate.  ``counts`` holds accepted and
    rejected updates by kind.
    """

    probability: float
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
        raise DivergenceError("innovation covariance not positive definite") from None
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


class DivergenceError(RuntimeError):
    """The filter left the domain where its equations hold (S not positive definite, non-finite state)."""


@numba.njit(cache=True, nogil=True)
def cholesky_update(x: np.ndarray, p: np.ndarray, nu: np.ndarray, h: np.ndarray, r: np.ndarray,
                    cross_nav: np.ndarray, active: np.ndarray, threshold: float) -> tuple[float, int]:
    """Optimal-gain Kalman update through the Cholesky factor of S, in place.

    With G = P Hᵀ + M (M = E[e vᵀ], non-zero in the first rows only: ``cross_nav``),
    S = H G + (H M)ᵀ + R = L Lᵀ and Z = L⁻¹ Gᵀ: P⁺ = P − ZᵀZ, x⁺ = x + Zᵀ L⁻¹ν.
    States with ``active`` False get zero gain (consider states): their rows of Z
    are dropped from the update of x and of their own block of P, exact for that
    gain.  Skips the update when the NIS exceeds ``threshold``.  Returns (NIS,
    status): status 1 when S is not positive definite (x, P unchanged).
    """
    dim, m = p.shape[0], len(nu)
    k_nav = cross_nav.shape[0]
    g = np.dot(p, np.ascontiguousarray(h.T))  # P Hᵀ (dim, m)
    hm = np.dot(np.ascontiguousarray(h[:, :k_nav]), cross_nav)
    s = np.dot(h, g)
    for i in range(m):
        for j in range(m):
            s[i, j] += hm[i, j] + hm[j, i] + r[i, j]
    for i in range(k_nav):
        for j in range(m):
            g[i, j] += cross_nav[i, j]
    low = np.zeros((m, m))  # Cholesky factor of S
    for j in range(m):
        d = s[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return math.nan, NOT_POSITIVE_DEFINITE
        low[j, j] = math.sqrt(d)
        for i in range(j + 1, m):
            v = s[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / low[j, j]
    std = np.empty(m)  # L⁻¹ ν
    for i in range(m):
        v = nu[i]
        for k in range(i):
            v -= low[i, k] * std[k]
        std[i] = v / low[i, i]
    nis = 0.0
    for i in range(m):
        nis += std[i] * std[i]
    if nis > threshold:
        return nis, OK
    zt = np.empty((dim, m))  # Zᵀ = G L⁻ᵀ, row by row
    for row in range(dim):
        for i in range(m):
            v = g[row, i]
            for k in range(i):
                v -= low[i, k] * zt[row, k]
            zt[row, i] = v / low[i, i]
    ztz = np.dot(zt, np.ascontiguousarray(zt.T))
    for i in range(dim):
        if active[i]:
            for k in range(m):
                x[i] += zt[i, k] * std[k]
        for j in range(i, dim):
            if active[i] or active[j]:
                v = p[i, j] - 0.5 * (ztz[i, j] + ztz[j, i])
                p[i, j] = v
                p[j, i] = v
    return nis, OK


def nis_band(n: int, dim: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² band of the mean of n NIS values with ``dim`` degrees of freedom each."""
    from scipy.special import chdtri

    tail = (1.0 - probability) / 2
    dof = n * dim
    return float(chdtri(dof, 1.0 - tail) / n), float(chdtri(dof, tail) / n)
