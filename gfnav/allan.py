"""Overlapping Allan deviation of sensor outputs, pooled over static intervals, with equivalent degrees of freedom.

For outputs y sampled every τ₀ (white noise of density N: per-sample σ = N/√τ₀) and x_k = τ₀ Σ_{i<k} y_i, the
overlapping Allan variance at τ = m τ₀ over one interval of T samples (T + 1 values of x) is

    σ²(τ) = Σ_k (x_{k+2m} − 2 x_{k+m} + x_k)² / (2 τ² (T + 1 − 2m)),   k = 0 … T − 2m

(NIST SP 1065, eq. 13).  Over several static intervals (the poses of a calibration log, ~20 s each) the sums
of squares and the counts of second differences are **pooled**: σ²(τ) = Σ_j S_j / (2 τ² Σ_j n_j), the estimator
of one long record without the differences that would straddle two intervals (the moves between poses).  An
interval adds to the τ it is long enough for (T_j ≥ 2m); τ stops at a quarter of the longest interval.

The equivalent degrees of freedom (edf) of one interval's estimate are NIST SP 1065's simple forms (Table 5) for
the noise type α (S_y ∝ f^α: 0 white, −1 flicker, −2 random walk); the pooled estimate is a weighted sum of
independent χ² variables (weights n_j / Σ n_j), whose edf follows from Satterthwaite's rule,
edf = (Σ n_j)² / Σ (n_j² / edf_j).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["AllanDeviation", "allan_deviation", "averaging_factors", "chi2_interval", "edf_simple"]

#: Averaging factors m per decade of τ (rounded to integers, duplicates removed).
FACTORS_PER_DECADE = 10


def averaging_factors(longest: int, per_decade: int = FACTORS_PER_DECADE) -> np.ndarray:
    """Averaging factors m (K,), log-spaced from 1 to a quarter of the ``longest`` interval (samples)."""
    top = max(longest // 4, 1)
    return np.unique(np.round(np.logspace(0.0, np.log10(top), max(int(per_decade * np.log10(top)), 1) + 1)
                              ).astype(np.int64))


def edf_simple(n_phase: np.ndarray, m: np.ndarray, alpha: int) -> np.ndarray:
    """Equivalent degrees of freedom of the overlapping Allan variance of one record of ``n_phase`` phase points
    (samples + 1) at averaging factors ``m`` for the noise type ``alpha`` (0, −1 or −2; NIST SP 1065, Table 5)."""
    big_n, m = np.asarray(n_phase, float), np.asarray(m, float)
    if alpha == 0:
        return (3.0 * (big_n - 1) / (2 * m) - 2.0 * (big_n - 2) / big_n) * (4 * m**2 / (4 * m**2 + 5))
    if alpha == -1:
        return np.where(m == 1, 2.0 * (big_n - 2) / (2.3 * big_n - 4.9), 5.0 * big_n**2 / (4 * m * (big_n + 3 * m)))
    if alpha == -2:
        return (big_n - 2) / (m * (big_n - 3) ** 2) * ((big_n - 1) ** 2 - 3 * m * (big_n - 1) + 4 * m**2)
    raise ValueError(f"no edf form for alpha = {alpha}")


def chi2_interval(value: np.ndarray, edf: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided ``level`` confidence interval (low, high) of a deviation estimated as ``value`` with ``edf``
    degrees of freedom: σ̂² edf/σ² is χ²(edf)."""
    from scipy.special import chdtri  # χ² quantile from the upper tail: chdtri(k, p) = χ²_{1−p}(k)

    edf = np.asarray(edf, float)
    tail = 0.5 * (1.0 - level)
    return value * np.sqrt(edf / chdtri(edf, tail)), value * np.sqrt(edf / chdtri(edf, 1.0 - tail))


@dataclass(frozen=True)
class AllanDeviation:
    """Pooled overlapping Allan deviation of N sensors at K averaging times.

    ``tau`` (K,) s; ``adev`` (K, N) in the outputs' unit (m/s²); ``m`` (K,) averaging factors;
    ``lengths`` (J,) samples of each interval; ``tau0`` the sample period, s.
    """

    tau: np.ndarray
    adev: np.ndarray
    m: np.ndarray
    lengths: np.ndarray
    tau0: float

    def edf(self, alpha: int) -> np.ndarray:
        """Equivalent degrees of freedom (K,) of the pooled estimates for noise type ``alpha`` (Satterthwaite)."""
        lengths, m = self.lengths[None, :], self.m[:, None]
        counts = np.maximum(lengths + 1 - 2 * m, 0).astype(float)  # second differences per interval (K, J)
        used = counts > 0
        each = np.where(used, edf_simple(np.where(used, lengths + 1, 4), m, alpha), 1.0)
        return counts.sum(axis=1) ** 2 / np.sum(np.where(used, counts**2 / each, 0.0), axis=1)


def allan_deviation(intervals: Sequence[np.ndarray], tau0: float,
                    factors: np.ndarray | None = None) -> AllanDeviation:
    """Pooled overlapping Allan deviation of outputs over static ``intervals``, each (T_j, N), sampled every
    ``tau0`` s; ``factors`` the averaging factors m (default :func:`averaging_factors` of the longest)."""
    intervals = [np.asarray(y, float) for y in intervals]
    lengths = np.array([len(y) for y in intervals], dtype=np.int64)
    m = averaging_factors(int(lengths.max())) if factors is None else np.asarray(factors, np.int64)
    n = intervals[0].shape[1]
    squares, counts = np.zeros((len(m), n)), np.zeros(len(m))
    for y in intervals:
        x = np.zeros((len(y) + 1, n))
        np.cumsum((y - y.mean(axis=0)) * tau0, axis=0, out=x[1:])  # the mean removed: smaller round-off
        for k, mk in enumerate(m):
            if len(y) >= 2 * mk:
                d = x[2 * mk:] - 2.0 * x[mk:-mk] + x[:-2 * mk]
                squares[k] += np.einsum("ij,ij->j", d, d)
                counts[k] += len(d)
    keep = counts > 0
    tau = m[keep] * tau0
    adev = np.sqrt(squares[keep] / (2.0 * tau[:, None] ** 2 * counts[keep, None]))
    return AllanDeviation(tau, adev, m[keep], lengths, float(tau0))
