"""Kinematic solvers: array outputs → specific force f, angular acceleration ω̇, angular rate ω.

Two steps, both vectorised over samples:

1. **Unmixing** (linear): the outputs are ``y = M x`` (see
   :mod:`gfnav.geometry`), so the identifiable terms of
   ``x = [ω̇, f, ωωᵀ]`` follow from a (weighted) pseudo-inverse — or, for the
   paper's ``paper10`` layout, from the paper's closed form (half-sums of the
   radial pairs for f, half-differences for the sums of squared rates, m7..m10
   for p·r, q̇, p·q, ṙ).  Both give the same numbers to round-off.
2. **Rate recovery**: |ωᵢ| from the squares, relative signs from the products
   ωᵢωⱼ, and the global sign — which no single sample can tell, since the
   outputs depend on ωωᵀ only — from continuity: a reference rate carried from
   the initial rate and integrated with the measured ω̇ components.  The
   reference is re-anchored every ``block`` samples on the recovered rate, so
   the sign stays right when a component crosses zero and when the whole
   vector reverses through zero while ω̇ ≠ 0.

**Rates near zero.**  Squares carry the noise linearly, so |ωᵢ| = √(ωᵢ² + n)
errs like √(σ/d) near zero instead of σ/(2 d |ω|) at speed; below the noise
the recovered component sits at or near zero and its sign follows the
reference.  For ``paper10`` (σ per output, d the sensor distance) each squared
rate carries noise σ_sq = √6 σ/(4d): the RMS error of a component is
(σ_sq/√(2π))^½ ≈ 0.49 √(σ/d) at ω = 0 and σ_sq/(2|ωᵢ|) ≈ 0.31 σ/(d |ωᵢ|) at
speed (checked in ``tests/test_solvers.py``).  A component whose ω̇ is not
observed (ṗ for ``paper10``) takes its sign from the products, which vanish
like |ω|²: through a reversal of the whole vector it can lag by a few samples
while |ω| is below about σ_product^½.  The aided filter (``gfnav.filter``) carries ω as a state and does not
take square roots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfnav.exceptions import InputError
from gfnav.geometry import (
    KINEMATIC_TERMS,
    SensorArray,
    builtin_array,
    design_matrix,
    identifiable_terms,
    kinematic_vector,
)
from gfnav.rotation import CHUNK

__all__ = ["ArraySolver", "GeometryReport", "KinematicSolution", "RateTrack", "SolverStream", "geometry_report",
           "integrate_trapezoid", "paper10_terms", "rate_derivative", "restricted_unmixing", "select_solver"]

#: Output noise σ (m/s² per sample) assumed when none is given.
DEFAULT_NOISE_STD = 1e-3
_PAIRS = ((0, 1), (0, 2), (1, 2))
_SIGNS = np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], dtype=float)  # (8, 3)


@dataclass(frozen=True)
class KinematicSolution:
    """Solver output per sample, body frame: f (m/s²), ω̇ (rad/s²), ω (rad/s).

    ``angular_accel`` holds zeros for components the array cannot observe
    (``angular_accel_observed`` is False there).
    """

    specific_force: np.ndarray
    angular_accel: np.ndarray
    angular_accel_observed: np.ndarray
    angular_rate: np.ndarray


def paper10_terms(y: np.ndarray, d: float) -> np.ndarray:
    """The paper's closed form for ``paper10``: outputs (T, 10) in m1..m10 order → terms (T, 12).

    Unobservable terms (ṗ and q·r) are NaN.  The result is a view of a component-first
    (12, T) array, so each term's column is contiguous.
    """
    y = np.asarray(y, dtype=float)
    flat = y.reshape(-1, 10)
    out = np.empty((12, len(flat)))
    for s in range(0, len(flat), CHUNK):
        _paper10_chunk(np.ascontiguousarray(flat[s:s + CHUNK].T), d, out[:, s:s + CHUNK])
    return out.T.reshape(y.shape[:-1] + (12,))


def _paper10_chunk(y: np.ndarray, d: float, out: np.ndarray) -> None:
    """:func:`paper10_terms` on component-first outputs (10, n) into ``out`` (12, n)."""
    y1, y2, y3, y4, y5, y6, y7, y8, y9, y10 = y
    f1, f2, f3 = (y1 + y2) / 2, (y3 + y4) / 2, (y5 + y6) / 2
    s_qr, s_pr, s_pq = (y2 - y1) / (2 * d), (y4 - y3) / (2 * d), (y6 - y5) / (2 * d)  # q²+r², p²+r², p²+q²
    out[0] = out[11] = np.nan
    out[1] = (y8 - y7 - f1 + f3) / (2 * d)  # q̇
    out[2] = (y9 - y10 - f2 + f1) / (2 * d)  # ṙ
    out[3], out[4], out[5] = f1, f2, f3
    out[6] = (s_pr + s_pq - s_qr) / 2
    out[7] = (s_qr + s_pq - s_pr) / 2
    out[8] = (s_qr + s_pr - s_pq) / 2
    out[9] = (y9 + y10 - f1 - f2) / (2 * d)  # p·q
    out[10] = (y7 + y8 - f1 - f3) / (2 * d)  # p·r


def _is_paper10(array: SensorArray) -> bool:
    if array.n != 10 or array.ids != tuple(f"m{k}" for k in range(1, 11)):
        return False
    ref = builtin_array("paper10", array.scale_length)
    return bool(np.allclose(ref.positions, array.positions, atol=1e-12)
                and np.allclose(ref.axes, array.axes, atol=1e-12))


def select_solver(array: SensorArray) -> tuple[str | None, str]:
    """Which solver serves an array: ``paper10-closed-form``, ``least-squares`` or None, and why."""
    mask = identifiable_terms(design_matrix(array.positions, array.axes))
    missing = [name for name, ok in zip(KINEMATIC_TERMS, mask) if not ok]
    if not mask[6:9].all():
        return None, ("the squared rates are not all observable (unobservable: " + ", ".join(missing)
                      + "); the angular rate would have to come from integrating ω̇ alone")
    if not mask[3:6].all():
        return None, "the specific force is not observable (unobservable: " + ", ".join(missing) + ")"
    if mask[9:12].sum() < 2:
        return None, ("fewer than two rate products are observable (unobservable: " + ", ".join(missing)
                      + "), so the relative signs of the rate components cannot be fixed")
    if _is_paper10(array):
        return "paper10-closed-form", "the paper's closed form; unobservable: " + ", ".join(missing)
    if not missing:
        return "least-squares", "all 12 terms observable"
    return "least-squares", "linear least squares on the observable terms; unobservable: " + ", ".join(missing)


@dataclass(frozen=True)
class GeometryReport:
    """What an array observes from one sample of noise-free outputs, and which solver serves it."""

    name: str
    n_sensors: int
    rank: int
    condition: float
    identifiable: tuple[str, ...]
    solver: str | None
    reason: str

    def text(self) -> str:
        """Human-readable report."""
        lines = [
            f"array {self.name}: {self.n_sensors} sensors, design matrix {self.n_sensors}x12 of rank {self.rank}",
            f"condition number of the identifiable part: {self.condition:.3g}",
            "identifiable terms: " + (", ".join(self.identifiable) or "none"),
            f"solver: {self.solver or 'none'} ({self.reason})",
        ]
        return "\n".join(lines)


def geometry_report(array: SensorArray) -> GeometryReport:
    """Rank, identifiable terms and applicable solver for an array (``gfnav geometry``)."""
    m = design_matrix(array.positions, array.axes)
    sv = np.linalg.svd(m, compute_uv=False)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    mask = identifiable_terms(m)
    cond = float(sv[0] / sv[rank - 1]) if rank else float("inf")
    solver, reason = select_solver(array)
    return GeometryReport(array.name, array.n, rank, cond,
                          tuple(t for t, ok in zip(KINEMATIC_TERMS, mask) if ok), solver, reason)


def integrate_trapezoid(t: np.ndarray, values: np.ndarray, initial: float | np.ndarray = 0.0) -> np.ndarray:
    """Cumulative trapezoid integral of ``values`` (T, ...) over times t, starting at ``initial`` (the running sum
    out[k] = out[k−1] + h_k (v_k + v_{k−1}) / 2, so a log integrated in pieces, each from the last value of the
    previous one, gives the same numbers)."""
    values = np.asarray(values, dtype=float)
    dt = np.diff(t).reshape((-1,) + (1,) * (values.ndim - 1))
    out = np.empty_like(values)
    out[0] = initial
    for s in range(0, len(dt), CHUNK):  # a running sum, chunk by chunk (cache-sized temporaries)
        e = min(s + CHUNK, len(dt))
        steps = out[s + 1:e + 1]
        np.multiply(dt[s:e], values[s + 1:e + 1] + values[s:e], out=steps)
        steps /= 2
        steps[0] += out[s]
        np.cumsum(steps, axis=0, out=steps)
    return out


def _finite(x: np.ndarray) -> np.ndarray:
    """``x`` with NaN replaced by 0 and infinities by the largest floats (copied only if needed)."""
    return x if np.isfinite(x).all() else np.nan_to_num(x)


def restricted_unmixing(design: np.ndarray, sigma: np.ndarray, observable: np.ndarray) -> np.ndarray:
    """Weighted least-squares unmixing (12, N) of the ``observable`` terms only (the others taken as zero).

    ``design`` (N, 12) must have full column rank on the observable columns (then the
    normal equations are exact and ~10× cheaper than an SVD pseudo-inverse); ``sigma``
    (N,) is the output noise σ.  Zero rows for the unobservable terms.
    """
    a = design[:, observable] / sigma[:, None]
    unmix = np.zeros((12, design.shape[0]))
    unmix[observable] = np.linalg.solve(a.T @ a, a.T) / sigma[None, :]
    return unmix


class ArraySolver:
    """Solver for one array; refuses (InputError) an array it cannot serve, naming why.

    ``noise_std`` (N,) m/s² per sample weights the least-squares unmixing and the
    sign score (``DEFAULT_NOISE_STD`` for every sensor when None; floored at
    1e-9).  ``reference_sigma`` (rad/s) is the assumed error of the integrated
    reference rate that fixes the global sign; ``block`` the re-anchoring
    interval in samples.

    **Calibrated geometry.**  A calibrated array is a slightly perturbed layout:
    terms its nominal layout cannot observe at all (for ``paper10`` ṗ and q·r)
    become barely observable, and refusing or inverting them would be wrong.
    With ``nominal`` (the layout, same ids), the solver estimates the terms the
    nominal layout observes by least squares on ``array``'s own (calibrated)
    design matrix, and removes the leak of the others (q·r is not zero in
    general) by predicting them from the recovered rate (ωᵢωⱼ, and ω̇ from
    differentiating ω) and solving again, ``leak_passes`` times.
    """

    def __init__(self, array: SensorArray, noise_std: np.ndarray | None = None,
                 reference_sigma: float = 0.1, block: int = 32, method: str | None = None,
                 nominal: SensorArray | None = None, leak_passes: int = 1):
        layout = array if nominal is None else nominal
        name, reason = select_solver(layout)
        if name is None:
            raise InputError(f"array {layout.name!r} cannot be solved for the angular rate: {reason}")
        self.array = array
        self.method = method or (name if nominal is None else "least-squares")
        self.reason = reason
        m = design_matrix(array.positions, array.axes)
        self.observable = identifiable_terms(design_matrix(layout.positions, layout.axes))
        sigma = np.full(array.n, DEFAULT_NOISE_STD) if noise_std is None else np.asarray(noise_std, dtype=float)
        sigma = np.maximum(np.broadcast_to(sigma, (array.n,)), 1e-9)
        if nominal is None:
            unmix = np.linalg.pinv(m / sigma[:, None]) / sigma[None, :]
            unmix[~self.observable] = 0.0
            self.leak = np.zeros((array.n, 0))
        else:
            unmix = self.unmixing(array.axes, sigma)
            self.leak = m[:, ~self.observable]  # (N, n_unobservable): outputs per unobservable term
        self.leak_passes = int(leak_passes) if np.any(self.leak) else 0
        self.unmix = unmix  # (12, N): terms = unmix @ y on the observable rows
        # σ of each product term (rad²/s²), for the sign score.
        self.product_sigma = np.sqrt((unmix[9:12] ** 2) @ sigma**2)
        self.pairs_observed = self.observable[9:12]
        self.reference_sigma = float(reference_sigma)
        # Weights of the sign score (see ``_negative_signs``): reference components, observed products.
        self._ref_weight = np.where(self.observable[0:3], 1.0, 0.1) / self.reference_sigma**2
        self._pair_weight = np.divide(1.0, self.product_sigma**2, out=np.zeros(3), where=self.pairs_observed)
        self.block = int(block)

    def unmixing(self, axes: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Weighted least-squares unmixing (12, N) of the observable terms for sensitive ``axes`` (N, 3).

        The array's positions with the given axes (e.g. tilted by estimated misalignments) and
        output noise σ (N,) in m/s² per sample; zero rows for the terms the layout does not observe.
        """
        return restricted_unmixing(design_matrix(self.array.positions, axes), sigma, self.observable)

    # ------------------------------------------------------------------ step 1
    def terms(self, y: np.ndarray) -> np.ndarray:
        """Identifiable kinematic terms (T, 12) from outputs (T, N); unobservable ones NaN."""
        y = np.asarray(y, dtype=float)
        if self.method == "paper10-closed-form":
            return paper10_terms(y, self.array.scale_length)
        outputs = np.ascontiguousarray(np.moveaxis(y, -1, 0).reshape(self.array.n, -1))  # (N, T)
        x = self.unmix[:, :1] * outputs[0]  # component-first (12, T), summed sensor by sensor: the same numbers
        for k in range(1, self.array.n):  # for any T (a matrix product's rounding depends on the shapes)
            x += self.unmix[:, k:k + 1] * outputs[k]
        x[~self.observable] = np.nan
        return x.T.reshape(y.shape[:-1] + (12,))

    # ------------------------------------------------------------------ step 2
    def _accel(self, cols: np.ndarray) -> np.ndarray:
        """Observed ω̇ (3, T) from component-first terms (12, T); zeros where unobservable."""
        dw = np.zeros((3, cols.shape[1]))
        for c in np.flatnonzero(self.observable[0:3]):
            dw[c] = _finite(cols[c])
        return dw

    def _negative_signs(self, mag: np.ndarray, prod: list[np.ndarray | None],
                        ref: np.ndarray) -> tuple[np.ndarray, ...]:
        """Signs of the best of the 8 patterns s ⊙ |ω|: three boolean arrays, True where negative.

        The cost of pattern s is Σ_c w_c (s_c |ω_c| − ref_c)² + Σ_ij ((s_i s_j |ω_i ω_j| − P_ij)/σ_ij)²
        over the observed products P.  Up to terms that do not depend on s it is −2 G(s) with
        G(s) = Σ_c s_c a_c + Σ_ij s_i s_j b_ij, a_c = w_c |ω_c| ref_c, b_ij = |ω_i ω_j| P_ij / σ_ij².
        G(−s) differs from G(s) only in the sign of the linear part, so the best of the four
        relative patterns r = (1, ±1, ±1) scores |r·a| + Σ r_i r_j b_ij and takes the global
        sign of r·a (positive on a tie, as the first pattern in ``_SIGNS`` order does).
        ``mag`` and ``ref`` are component-first (3, ...) arrays and ``prod`` the three products
        (None where unobserved), all broadcast against each other.
        """
        a1, a2, a3 = self._ref_weight.reshape((3,) + (1,) * (ref.ndim - 1)) * mag * ref
        b12, b13, b23 = (mag[i] * mag[j] * (prod[col] * self._pair_weight[col]) if self.pairs_observed[col] else 0.0
                         for col, (i, j) in enumerate(_PAIRS))
        plus, minus = a1 + a2, a1 - a2
        lin = (plus + a3, plus - a3, minus + a3, minus - a3)  # r·a for r = +++, ++−, +−+, +−−
        pairs = (b12 + b13 + b23, b12 - b13 - b23, b13 - b12 - b23, b23 - b12 - b13)
        score = [np.abs(x) + y for x, y in zip(lin, pairs)]
        odd_low = score[1] > score[0]  # the first maximum wins a tie, as in argmin over _SIGNS
        odd_high = score[3] > score[2]
        high = np.maximum(score[2], score[3]) > np.maximum(score[0], score[1])
        odd = (high & odd_high) | (~high & odd_low)
        n0, n1, n2, n3 = (x < 0 for x in lin)
        flip = (high & ((odd_high & n3) | (~odd_high & n2))) | (~high & ((odd_low & n1) | (~odd_low & n0)))
        return flip, flip ^ high, flip ^ odd

    def _magnitudes(self, cols: np.ndarray) -> tuple[np.ndarray, list[np.ndarray | None]]:
        """|ω| (3, n) and the observed products (None where unobserved) from terms (12, n)."""
        mag = np.sqrt(np.maximum(cols[6:9], 0.0))
        return mag, [_finite(cols[9 + c]) if ok else None for c, ok in enumerate(self.pairs_observed)]

    def rates(self, t: np.ndarray, terms: np.ndarray, initial_rate: np.ndarray) -> np.ndarray:
        """Angular rate (T, 3) from terms (T, 12), with the sign carried from ``initial_rate`` at t[0]."""
        return self.track_rates(t, np.asarray(terms, dtype=float).T, RateTrack(initial_rate)).T

    def track_rates(self, t: np.ndarray, cols: np.ndarray, track: RateTrack) -> np.ndarray:
        """Angular rate (3, n) of the next chunk of a log: times t (n,), component-first terms ``cols`` (12, n)
        (contiguous rows), ``track`` the state after the previous chunks (updated).

        The reference for the sign is the anchor of the sample's block plus ∫ω̇ since the anchor sample; blocks
        are ``block`` samples from the log's first one, the anchor of block k the rate recovered at its last
        sample (block 0: the initial rate), found for every block end in the chunk at once through a transition
        table of the 8 sign patterns.  The same numbers whatever the chunks.
        """
        t = np.asarray(t, dtype=float)
        n, g0, b = len(t), track.index, max(1, self.block)
        if n == 0:
            return np.empty((3, 0))
        integral = np.zeros((3, n))  # ∫ω̇ from the log's first sample
        accel = self._accel(cols)
        for c in np.flatnonzero(self.observable[0:3]):
            if g0 == 0:
                integral[c] = integrate_trapezoid(t, accel[c])
            else:
                integral[c] = integrate_trapezoid(np.r_[track.t, t], np.r_[track.accel[c], accel[c]],
                                                  track.integral[c])[1:]
        lasts = np.arange((g0 // b + 1) * b - 1, g0 + n, b) - g0  # the block ends in the chunk (local indices)
        anchors = np.empty((3, len(lasts) + 1))  # the anchor and its ∫ω̇ of each block the chunk reaches
        offsets = np.empty((3, len(lasts) + 1))
        anchors[:, 0], offsets[:, 0] = track.anchor, track.offset
        if len(lasts):
            mag_last, prod_last = self._magnitudes(cols[:, lasts])
            integral_last = integral[:, lasts]
            first = self._negative_signs(mag_last[:, :1], [p if p is None else p[:1] for p in prod_last],
                                         (track.anchor + (integral_last[:, 0] - track.offset))[:, None])
            pattern = int(4 * first[0][0] + 2 * first[1][0] + first[2][0])
            chosen = [pattern]
            # Transition table: for each further block end and each of the 8 sign patterns of the previous
            # block's end, the pattern chosen at this one.
            delta = integral_last[:, 1:] - integral_last[:, :-1]
            refs = _SIGNS.T[:, :, None] * mag_last[:, None, :-1] + delta[:, None, :]  # (3, 8, ends − 1)
            neg = self._negative_signs(mag_last[:, None, 1:], [p if p is None else p[1:] for p in prod_last], refs)
            for row in (4 * neg[0] + 2 * neg[1] + neg[2]).T.tolist():
                pattern = row[pattern]
                chosen.append(pattern)
            anchors[:, 1:] = _SIGNS[chosen].T * mag_last
            offsets[:, 1:] = integral_last
        block_of = (g0 + np.arange(n)) // b - g0 // b  # per sample, its column of anchors and offsets
        out = np.empty((3, n))
        for s in range(0, n, CHUNK):  # cache-sized pieces
            e = min(s + CHUNK, n)
            k = block_of[s:e]
            ref = anchors[:, k] + integral[:, s:e]
            ref -= offsets[:, k]
            mag, prod = self._magnitudes(cols[:, s:e])
            for c, negative in enumerate(self._negative_signs(mag, prod, ref)):
                np.copysign(mag[c], 0.5 - negative, out=out[c, s:e])
        track.index, track.t, track.accel, track.integral = g0 + n, float(t[-1]), accel[:, -1], integral[:, -1]
        track.anchor, track.offset = anchors[:, -1], offsets[:, -1]
        return out

    def solve(self, t: np.ndarray, y: np.ndarray, initial_rate: np.ndarray) -> KinematicSolution:
        """f, ω̇ and ω for outputs y (T, N) at times t (T,): :class:`SolverStream` over the whole log."""
        return self.stream(initial_rate).solve(t, y, final=True)[1]

    def stream(self, initial_rate: np.ndarray) -> SolverStream:
        """:meth:`solve` over a log given in chunks (:class:`SolverStream`), the rate's sign from ``initial_rate``."""
        return SolverStream(self, initial_rate)

    def solve_chunk(self, t: np.ndarray, y: np.ndarray, track: RateTrack) -> KinematicSolution:
        """One solve without the leak passes: terms, then the rate of the next chunk (``track`` updated)."""
        x = self.terms(y)
        cols = np.ascontiguousarray(x.T)
        w = self.track_rates(t, cols, track)
        return KinematicSolution(x[:, 3:6], self._accel(cols).T, self.observable[0:3].copy(), w.T)

    def leak_outputs(self, solution: KinematicSolution, angular_accel: np.ndarray) -> np.ndarray:
        """The outputs (n, N) the unobservable terms of the nominal layout put in: from ``solution``'s f and ω and
        the ω̇ ``angular_accel`` (n, 3) (its rate differentiated), summed term by term (the same numbers for any n)."""
        x = kinematic_vector(solution.specific_force, angular_accel, solution.angular_rate)[:, ~self.observable]
        out = x[:, :1] * self.leak[:, 0]
        for j in range(1, x.shape[1]):
            out += x[:, j:j + 1] * self.leak[:, j]
        return out


@dataclass
class RateTrack:
    """The rate recovery's state between chunks of a log (:meth:`ArraySolver.track_rates`): the index of the next
    sample, the last sample's time (s), observed ω̇ (3,) and ∫ω̇ (3,), and the anchor (rad/s) and its ∫ω̇ of the
    block the next sample belongs to."""

    index: int
    t: float
    accel: np.ndarray
    integral: np.ndarray
    anchor: np.ndarray
    offset: np.ndarray

    def __init__(self, initial_rate: np.ndarray):
        self.index, self.t = 0, 0.0
        self.accel, self.integral, self.offset = np.zeros(3), np.zeros(3), np.zeros(3)
        self.anchor = np.asarray(initial_rate, dtype=float).reshape(3)


def rate_derivative(t: np.ndarray, w: np.ndarray, first: bool, last: bool) -> np.ndarray:
    """dω/dt at the samples of ``t`` (n,) that have neighbours, from rates ``w`` (n, 3): the three-point derivative
    on unequal steps at samples 1..n−2, with ``first`` also sample 0 (the log's first: forward difference), with
    ``last`` also sample n−1 (the log's last: backward difference); one formula whatever the steps, so a log in
    chunks gives the same numbers."""
    dt = np.diff(t)[:, None]
    h1, h2 = dt[:-1], dt[1:]
    inner = (-h2 / (h1 * (h1 + h2)) * w[:-2] + (h2 - h1) / (h1 * h2) * w[1:-1]
             + h1 / (h2 * (h1 + h2)) * w[2:])
    if len(t) < 2:  # a log of one sample: no change seen
        return np.zeros((len(t) if first and last else 0, 3))
    parts = [(w[1:2] - w[:1]) / dt[:1]] if first else []
    parts.append(inner)
    if last:
        parts.append((w[-1:] - w[-2:-1]) / dt[-1:])
    return np.concatenate(parts)


class SolverStream:
    """:meth:`ArraySolver.solve` over a log given in chunks, bit for bit the same whatever the chunks.

    Each leak pass (:class:`ArraySolver`, ``nominal``) differentiates the previous pass's rate, which needs the next
    sample: :meth:`solve` completes all the samples given so far but the last ``lag`` (= leak passes), held until
    the next chunk or the call with ``final``.
    """

    def __init__(self, solver: ArraySolver, initial_rate: np.ndarray):
        self.solver = solver
        self.lag = solver.leak_passes
        self.tracks = [RateTrack(initial_rate) for _ in range(1 + self.lag)]
        # Per leak pass: its input not yet solved (the last sample) and the one before it, and whether the next
        # sample it solves is the log's first.
        self.tails: list[tuple | None] = [None] * self.lag

    def solve(self, t: np.ndarray, y: np.ndarray, final: bool = False) -> tuple[np.ndarray, KinematicSolution]:
        """Times (m,) and the solution of the samples completed by the next chunk: times t (n,), outputs y (n, N);
        ``final`` for the log's last chunk (then every sample given is completed)."""
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float).reshape(len(t), self.solver.array.n)
        solution = self.solver.solve_chunk(t, y, self.tracks[0])
        for p in range(self.lag):
            t, y, solution = self._leak_pass(p, t, y, solution, final)
        return t, solution

    def _leak_pass(self, p: int, t: np.ndarray, y: np.ndarray, solution: KinematicSolution, final: bool):
        """Leak pass ``p`` on the next samples of the previous pass: (t, y, solution) of the samples it completes
        (a sample is completed once the next one is there for its ω̇, or with ``final``)."""
        fields = (t, y, solution.specific_force, solution.angular_rate)
        tail = self.tails[p]
        if tail is not None:
            fields = tuple(np.concatenate([a, b]) for a, b in zip(tail, fields))
        t_all, y_all, f_all, w_all = fields
        if len(t_all):
            self.tails[p] = tuple(a[-2:] for a in fields)
        first = tail is None or len(tail[0]) == 1  # the window starts at the log's first sample, not yet solved
        done = slice(0 if first else 1, len(t_all) if final else len(t_all) - 1)
        if done.stop <= done.start:
            return t_all[:0], y_all[:0], self.solver.solve_chunk(t_all[:0], y_all[:0], self.tracks[p + 1])
        dw = rate_derivative(t_all, w_all, first, final)
        previous = KinematicSolution(f_all[done], dw, self.solver.observable[0:3], w_all[done])
        y_clean = y_all[done] - self.solver.leak_outputs(previous, dw)
        return t_all[done], y_all[done], self.solver.solve_chunk(t_all[done], y_clean, self.tracks[p + 1])
