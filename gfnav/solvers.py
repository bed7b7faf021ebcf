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
reference.  The aided filter (``gfnav.ekf``) carries ω as a state and does not
take square roots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfnav.exceptions import InputError
from gfnav.geometry import KINEMATIC_TERMS, SensorArray, builtin_array, design_matrix, identifiable_terms

__all__ = ["ArraySolver", "KinematicSolution", "integrate_trapezoid", "paper10_terms", "select_solver"]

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

    Unobservable terms (ṗ and q·r) are NaN.
    """
    y = np.asarray(y, dtype=float)
    y1, y2, y3, y4, y5, y6, y7, y8, y9, y10 = y.T
    f1, f2, f3 = (y1 + y2) / 2, (y3 + y4) / 2, (y5 + y6) / 2
    s_qr, s_pr, s_pq = (y2 - y1) / (2 * d), (y4 - y3) / (2 * d), (y6 - y5) / (2 * d)  # q²+r², p²+r², p²+q²
    out = np.full(y.shape[:-1] + (12,), np.nan)
    out[..., 1] = (y8 - y7 - f1 + f3) / (2 * d)  # q̇
    out[..., 2] = (y9 - y10 - f2 + f1) / (2 * d)  # ṙ
    out[..., 3], out[..., 4], out[..., 5] = f1, f2, f3
    out[..., 6] = (s_pr + s_pq - s_qr) / 2
    out[..., 7] = (s_qr + s_pq - s_pr) / 2
    out[..., 8] = (s_qr + s_pr - s_pq) / 2
    out[..., 9] = (y9 + y10 - f1 - f2) / (2 * d)  # p·q
    out[..., 10] = (y7 + y8 - f1 - f3) / (2 * d)  # p·r
    return out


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


def integrate_trapezoid(t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral of ``values`` (T, ...) over times t, starting at 0."""
    dt = np.diff(t).reshape((-1,) + (1,) * (values.ndim - 1))
    steps = dt * (values[1:] + values[:-1]) / 2
    return np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(steps, axis=0)])


class ArraySolver:
    """Solver for one array; refuses (InputError) an array it cannot serve, naming why.

    ``noise_std`` (N,) m/s² per sample weights the least-squares unmixing and the
    sign score (``DEFAULT_NOISE_STD`` for every sensor when None; floored at
    1e-9).  ``reference_sigma`` (rad/s) is the assumed error of the integrated
    reference rate that fixes the global sign; ``block`` the re-anchoring
    interval in samples.
    """

    def __init__(self, array: SensorArray, noise_std: np.ndarray | None = None,
                 reference_sigma: float = 0.1, block: int = 32, method: str | None = None):
        name, reason = select_solver(array)
        if name is None:
            raise InputError(f"array {array.name!r} cannot be solved for the angular rate: {reason}")
        self.array = array
        self.method = method or name
        self.reason = reason
        m = design_matrix(array.positions, array.axes)
        self.observable = identifiable_terms(m)
        sigma = np.full(array.n, DEFAULT_NOISE_STD) if noise_std is None else np.asarray(noise_std, dtype=float)
        sigma = np.maximum(np.broadcast_to(sigma, (array.n,)), 1e-9)
        unmix = np.linalg.pinv(m / sigma[:, None]) / sigma[None, :]
        unmix[~self.observable] = 0.0
        self.unmix = unmix  # (12, N): terms = unmix @ y on the observable rows
        # σ of each product term (rad²/s²), for the sign score.
        self.product_sigma = np.sqrt((unmix[9:12] ** 2) @ sigma**2)
        self.pairs_observed = self.observable[9:12]
        self.reference_sigma = float(reference_sigma)
        self.block = int(block)

    # ------------------------------------------------------------------ step 1
    def terms(self, y: np.ndarray) -> np.ndarray:
        """Identifiable kinematic terms (T, 12) from outputs (T, N); unobservable ones NaN."""
        y = np.asarray(y, dtype=float)
        if self.method == "paper10-closed-form":
            return paper10_terms(y, self.array.scale_length)
        x = y @ self.unmix.T
        x[..., ~self.observable] = np.nan
        return x

    # ------------------------------------------------------------------ step 2
    def _score(self, mag: np.ndarray, prod: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Sign-pattern cost (..., 8) for magnitudes (..., 3), products (..., 3) and reference (..., 3)."""
        cand = _SIGNS * mag[..., None, :]  # (..., 8, 3)
        wref = np.where(self.observable[0:3], 1.0, 0.1) / self.reference_sigma**2
        cost = np.sum(wref * (cand - ref[..., None, :]) ** 2, axis=-1)
        for col, (i, j) in enumerate(_PAIRS):
            if self.pairs_observed[col]:
                cost = cost + ((cand[..., i] * cand[..., j] - prod[..., None, col]) / self.product_sigma[col]) ** 2
        return cost

    def rates(self, t: np.ndarray, terms: np.ndarray, initial_rate: np.ndarray) -> np.ndarray:
        """Angular rate (T, 3) from terms (T, 12), with the sign carried from ``initial_rate`` at t[0]."""
        t = np.asarray(t, dtype=float)
        n = len(t)
        mag = np.sqrt(np.clip(terms[:, 6:9], 0.0, None))
        prod = np.nan_to_num(terms[:, 9:12])
        dw = np.where(self.observable[0:3], np.nan_to_num(terms[:, 0:3]), 0.0)
        integral = integrate_trapezoid(t, dw)  # ∫ω̇ from t[0]
        b = max(1, self.block)
        n_blocks = -(-n // b)
        start = np.arange(n_blocks) * b
        last = np.minimum(start + b, n) - 1
        # The anchor of block k is the recovered rate at sample start[k]−1 (block 0: the initial rate
        # at t[0]); the reference inside a block is the anchor plus ∫ω̇ since the anchor sample.
        anchor_index = np.maximum(start - 1, 0)
        # Transition table: for each block and each of the 8 sign patterns of the previous block's
        # last sample, the pattern chosen for this block's last sample.
        cand_last = _SIGNS * mag[last][:, None, :]  # (n_blocks, 8, 3)
        delta_last = integral[last] - integral[anchor_index]  # (n_blocks, 3)
        prev_cand = np.concatenate([cand_last[:1] * 0, cand_last[:-1]])  # (n_blocks, 8, 3)
        refs = prev_cand + delta_last[:, None, :]
        table = np.argmin(self._score(mag[last][:, None, :], prod[last][:, None, :], refs), axis=-1)
        first_ref = np.asarray(initial_rate, dtype=float) + delta_last[0]
        pattern = int(np.argmin(self._score(mag[last[0]], prod[last[0]], first_ref)))
        chosen = np.empty(n_blocks, dtype=int)
        chosen[0] = pattern
        tab = table.tolist()
        for k in range(1, n_blocks):
            pattern = tab[k][pattern]
            chosen[k] = pattern
        anchors = np.empty((n_blocks, 3))
        anchors[0] = initial_rate
        anchors[1:] = cand_last[np.arange(n_blocks - 1), chosen[:-1]]
        block_of = np.arange(n) // b
        ref = anchors[block_of] + integral - integral[anchor_index][block_of]
        best = np.argmin(self._score(mag, prod, ref), axis=-1)
        return _SIGNS[best] * mag

    def solve(self, t: np.ndarray, y: np.ndarray, initial_rate: np.ndarray) -> KinematicSolution:
        """f, ω̇ and ω for outputs y (T, N) at times t (T,)."""
        x = self.terms(y)
        w = self.rates(t, x, initial_rate)
        dw = np.where(self.observable[0:3], np.nan_to_num(x[:, 0:3]), 0.0)
        return KinematicSolution(x[:, 3:6], dw, self.observable[0:3].copy(), w)
