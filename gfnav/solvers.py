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

__all__ = ["ArraySolver", "GeometryReport", "KinematicSolution", "geometry_report", "integrate_trapezoid",
           "paper10_terms", "restricted_unmixing", "select_solver"]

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


def integrate_trapezoid(t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral of ``values`` (T, ...) over times t, starting at 0."""
    values = np.asarray(values, dtype=float)
    dt = np.diff(t).reshape((-1,) + (1,) * (values.ndim - 1))
    out = np.empty_like(values)
    out[0] = 0.0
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
        x = self.unmix @ np.moveaxis(y, -1, 0).reshape(self.array.n, -1)  # component-first (12, T)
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
        t = np.asarray(t, dtype=float)
        cols = np.asarray(terms, dtype=float).T  # (12, T): contiguous rows for terms from ``terms``
        n = len(t)
        initial_rate = np.asarray(initial_rate, dtype=float)
        integral = np.zeros((3, n))  # ∫ω̇ from t[0]
        for c in np.flatnonzero(self.observable[0:3]):
            integral[c] = integrate_trapezoid(t, _finite(cols[c]))
        b = max(1, self.block)
        n_blocks = -(-n // b)
        start = np.arange(n_blocks) * b
        last = np.minimum(start + b, n) - 1
        # The anchor of block k is the recovered rate at sample start[k]−1 (block 0: the initial rate
        # at t[0]); the reference inside a block is the anchor plus ∫ω̇ since the anchor sample.
        anchor_index = np.maximum(start - 1, 0)
        mag_last, prod_last = self._magnitudes(cols[:, last])
        offset = integral[:, anchor_index]
        delta_last = integral[:, last] - offset  # (3, n_blocks)
        # Transition table: for each block and each of the 8 sign patterns of the previous block's
        # last sample, the pattern chosen for this block's last sample.
        refs = _SIGNS.T[:, :, None] * mag_last[:, None, :-1] + delta_last[:, None, 1:]  # (3, 8, n_blocks−1)
        neg = self._negative_signs(mag_last[:, None, 1:], [p if p is None else p[1:] for p in prod_last], refs)
        table = (4 * neg[0] + 2 * neg[1] + neg[2]).T.tolist()
        first = self._negative_signs(mag_last[:, :1], [p if p is None else p[:1] for p in prod_last],
                                     (initial_rate + delta_last[:, 0])[:, None])
        pattern = int(4 * first[0][0] + 2 * first[1][0] + first[2][0])
        chosen = [pattern]
        for row in table:
            pattern = row[pattern]
            chosen.append(pattern)
        anchors = np.empty((3, n_blocks))
        anchors[:, 0] = initial_rate
        anchors[:, 1:] = _SIGNS[chosen[:-1]].T * mag_last[:, :-1]
        # Per sample, in chunks of whole blocks so that the temporaries stay in the cache.
        out = np.empty((3, n))
        step = max(1, CHUNK // b) * b
        for s in range(0, n, step):
            e = min(s + step, n)
            k = slice(s // b, -(-e // b))
            ref = np.repeat(anchors[:, k], b, axis=1)[:, : e - s] + integral[:, s:e]
            ref -= np.repeat(offset[:, k], b, axis=1)[:, : e - s]
            mag, prod = self._magnitudes(cols[:, s:e])
            for c, negative in enumerate(self._negative_signs(mag, prod, ref)):
                np.copysign(mag[c], 0.5 - negative, out=out[c, s:e])
        return out.T

    def solve(self, t: np.ndarray, y: np.ndarray, initial_rate: np.ndarray) -> KinematicSolution:
        """f, ω̇ and ω for outputs y (T, N) at times t (T,)."""
        solution = self._solve_once(t, y, initial_rate)
        for _ in range(self.leak_passes):
            w = solution.angular_rate
            x = kinematic_vector(solution.specific_force, np.gradient(w, t, axis=0), w)
            solution = self._solve_once(t, y - x[:, ~self.observable] @ self.leak.T, initial_rate)
        return solution

    def _solve_once(self, t: np.ndarray, y: np.ndarray, initial_rate: np.ndarray) -> KinematicSolution:
        x = self.terms(y)
        w = self.rates(t, x, initial_rate)
        return KinematicSolution(x[:, 3:6], self._accel(x.T).T, self.observable[0:3].copy(), w)
