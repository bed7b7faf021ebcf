"""Noise terms of every sensor read from its Allan deviation: white-noise density, bias instability, random walk.

Each term is a line of known slope on the log-log Allan deviation (IEEE Std 952, annex C), fitted where the
curve has that slope:

* **white noise** (slope −½): σ(τ) = N/√τ, so N = σ(1 s), in (m/s²)/√Hz (= per-sample σ/√rate);
* **bias instability** (slope 0, the flat minimum): σ_min = √(2 ln 2/π) B ≈ 0.664 B;
* **bias random walk** (slope +½): σ(τ) = K √(τ/3), so K = σ(3 s), in (m/s²)/√s.

The local slope at each τ is the least-squares slope of log σ on log τ over ±:data:`SLOPE_HALF_WIDTH` decades.
A term's region is the longest run of consecutive τ whose local slope is within :data:`SLOPE_TOLERANCE` of the
term's slope (white noise before the minimum, random walk after it), of at least :data:`MIN_REGION` τ.  The
fixed-slope line is the edf-weighted mean of log(σ τ^{−slope}) over the region.  Its confidence interval is the
χ² interval of the region's single best point (the most degrees of freedom): the estimates at neighbouring τ are
strongly correlated, so the region adds little information to that point (measured: 95.8 % coverage of a 95 %
interval over 1000 simulated logs, ``gfnav experiment noise-coverage``).
A curve with no flat minimum (the lowest point at the longest τ, or where the local slope is not flat: still
falling, as on ~20 s static poses) gives only an upper bound of the bias instability: σ there / 0.664
(``bias_instability_kind`` ``"upper bound"``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from gfnav.allan import AllanDeviation, chi2_interval

__all__ = ["BIAS_INSTABILITY_FACTOR", "NoiseTerms", "identify_noise", "local_slopes"]

#: σ_min / B of a flicker (bias-instability) floor: √(2 ln 2 / π).
BIAS_INSTABILITY_FACTOR = float(np.sqrt(2.0 * np.log(2.0) / np.pi))
#: Half width (decades of τ) of the window of a local slope.
SLOPE_HALF_WIDTH = 0.3
#: How far a local slope may be from a term's slope inside the term's region.
SLOPE_TOLERANCE = 0.1
#: Fewest averaging times of a region (0.2 decade at 10 per decade): a lone point of the right slope inside a
#: disturbance is no noise term.
MIN_REGION = 3
#: Confidence level of the intervals.
LEVEL = 0.95
#: Noise type α (S_y ∝ f^α) of each term's edf, by slope.
_ALPHA = {-0.5: 0, 0.0: -1, 0.5: -2}


@dataclass(frozen=True)
class NoiseTerms:
    """One sensor's noise terms (SI units) with their 95 % confidence intervals ``[low, high]``.

    ``white_density`` (m/s²)/√Hz over ``white_tau`` ``[first, last]`` s, ``white_slope`` the free slope fitted
    there (−½ for white noise); None when no τ has slope −½.  ``bias_instability`` m/s² over ``bias_instability_tau``
    (the flat minimum), ``bias_instability_kind`` ``"minimum"`` or ``"upper bound"``.  ``random_walk`` (m/s²)/√s over
    ``random_walk_tau``; None when no τ has slope +½.  ``sample_sigma`` m/s², the per-sample σ at rest.
    """

    white_density: float | None
    white_interval: list[float] | None
    white_tau: list[float] | None
    white_slope: float | None
    bias_instability: float
    bias_instability_interval: list[float]
    bias_instability_tau: list[float]
    bias_instability_kind: str
    random_walk: float | None
    random_walk_interval: list[float] | None
    random_walk_tau: list[float] | None
    sample_sigma: float

    def as_dict(self) -> dict:
        """The terms as a JSON-ready dict (the keys of ``noise.json → sensors → <id>``)."""
        return asdict(self)


def local_slopes(tau: np.ndarray, adev: np.ndarray) -> np.ndarray:
    """Local log-log slopes (K, N) of Allan deviations ``adev`` (K, N) at ``tau`` (K,) s (module doc)."""
    lt, la = np.log10(tau), np.log10(adev)
    out = np.empty_like(la)
    for k in range(len(tau)):
        near = np.abs(lt - lt[k]) <= SLOPE_HALF_WIDTH
        if near.sum() < 2:  # a lone point: its nearest neighbours
            near = np.zeros(len(tau), bool)
            near[max(k - 1, 0):k + 2] = True
        x = lt[near] - lt[near].mean()
        out[k] = x @ (la[near] - la[near].mean(axis=0)) / (x @ x)
    return out


def _runs(mask: np.ndarray) -> list[slice]:
    """The runs of consecutive True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _fixed_slope_line(tau: np.ndarray, adev: np.ndarray, edf: np.ndarray, slope: float, at: float
                      ) -> tuple[float, list[float]]:
    """Value at τ = ``at`` s of the line of ``slope`` through (tau, adev) weighted by ``edf``, and its interval."""
    level = np.exp(np.sum(edf * np.log(adev * (at / tau) ** slope)) / edf.sum())
    low, high = chi2_interval(level, edf.max(), LEVEL)
    return float(level), [float(low), float(high)]


def _line(ad: AllanDeviation, sigma: np.ndarray, edf: np.ndarray, sel: slice, slope: float, at: float
          ) -> tuple[float, list[float], list[float], float]:
    """The ``slope`` line over ``sel``: its value at τ = ``at``, interval, τ range and the free slope there."""
    tau = ad.tau[sel]
    value, interval = _fixed_slope_line(tau, sigma[sel], edf[sel], slope, at)
    free = float(np.polyfit(np.log(tau), np.log(sigma[sel]), 1)[0]) if len(tau) > 1 else float("nan")
    return value, interval, [float(tau[0]), float(tau[-1])], free


def _sensor_terms(ad: AllanDeviation, j: int, slopes: np.ndarray, edf: dict[int, np.ndarray],
                  sample_sigma: float) -> NoiseTerms:
    """The terms of sensor ``j`` (module doc)."""
    sigma, s, last = ad.adev[:, j], slopes[:, j], len(ad.tau) - 1
    k_min = int(np.argmin(sigma))
    near = {slope: np.abs(s - slope) <= SLOPE_TOLERANCE for slope in _ALPHA}
    white = [r for r in _runs(near[-0.5][:k_min + 1]) if r.stop - r.start >= MIN_REGION]
    walk = [slice(r.start + k_min, r.stop + k_min) for r in _runs(near[0.5][k_min:]) if r.stop - r.start >= MIN_REGION]
    flat = [r for r in _runs(near[0.0]) if r.start <= k_min < r.stop] or [slice(k_min, k_min + 1)]
    longest = {-0.5: max(white, key=lambda r: r.stop - r.start, default=None),
               0.5: max(walk, key=lambda r: r.stop - r.start, default=None)}
    line = {slope: None if sel is None else _line(ad, sigma, edf[_ALPHA[slope]], sel, slope, at)
            for (slope, sel), at in zip(longest.items(), (1.0, 3.0))}
    flat_alpha = -1 if near[0.0][k_min] else 0 if k_min == last else -2  # still falling, or rising already
    b_value, b_interval, b_tau, _ = _line(ad, sigma, edf[flat_alpha], flat[0], 0.0, 1.0)
    w, rw = line[-0.5] or (None,) * 4, line[0.5] or (None,) * 4
    return NoiseTerms(
        white_density=w[0], white_interval=w[1], white_tau=w[2], white_slope=w[3],
        bias_instability=b_value / BIAS_INSTABILITY_FACTOR,
        bias_instability_interval=[v / BIAS_INSTABILITY_FACTOR for v in b_interval],
        bias_instability_tau=b_tau,
        bias_instability_kind="minimum" if near[0.0][k_min] and k_min < last else "upper bound",
        random_walk=rw[0], random_walk_interval=rw[1], random_walk_tau=rw[2], sample_sigma=float(sample_sigma))


def identify_noise(ad: AllanDeviation, sample_sigma: np.ndarray) -> list[NoiseTerms]:
    """The noise terms of every sensor (N) of the pooled Allan deviation ``ad``; ``sample_sigma`` (N,) m/s² the
    per-sample σ at rest (reported beside them)."""
    slopes = local_slopes(ad.tau, ad.adev)
    edf = {alpha: ad.edf(alpha) for alpha in (0, -1, -2)}
    return [_sensor_terms(ad, j, slopes, edf, sample_sigma[j]) for j in range(ad.adev.shape[1])]
