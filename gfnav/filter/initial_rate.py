"""The filter's start when the init TOML gives no ``angular_rate``: the initial body rate from the log.

**Why a window.**  The outputs see ω only through W = ωωᵀ (and ω̇ linearly): one sample
gives |ωᵢ| and the relative signs, never the global sign (ω → −ω leaves W unchanged).  Over
a window where the rate *changes* the sign shows: the history ω(τ) must fit both W(τ) and
the sensed ω̇(τ), and −ω(τ) fits W but has the opposite derivative.

**Model** over τ = t − t0 ∈ [0, T], on the means of the outputs over blocks of
:data:`BLOCK` s (centres τ_j, n_b samples each), for the observed quadratic rows and ω̇
rows of the filter's unmixing U (:func:`gfnav.filter.model.compensation` at zero estimates)::

    ω(τ) = Σ_{k≤p} c_k P_k(2τ/T − 1)            Legendre polynomials, p = round(3 + 2 T/s)
    z_j  = [W(ω(τ_j)); ω̇(τ_j)]_rows + U_rows G_j δs + n_j,   n_j ~ N(0, U_rows Σ_y U_rowsᵀ / n_b)

G_j the filter's per-sensor sensitivities (:func:`gfnav.filter.model.sensitivity_map`: bias 1,
misalignment u·a) at the block's kinematics, δs ~ N(0, diag σ_s²) the filter's sensor-error
prior, Σ_y = (noise_density²/h) I.  θ = (c, δs) minimises
J(θ) = Σ_j ‖n_j‖²_{R⁻¹} + ‖δs/σ_s‖² (the MAP), by Levenberg–Marquardt from 10 starts: ± the
solver's continuous rate history (:meth:`gfnav.solvers.ArraySolver.rates`) and the 8 sign
patterns of the first block's |ω| carried by the integral of the sensed ω̇.

**Decision** (``status``), windows T = 0.5, 1, 2, 4, 8 s (clipped to the log) in turn:

* ``decided``: the sign's log-likelihood ratio LLR = −log Σ_i exp(−(J_i − J₊)/2) (J₊ the
  lowest minimum, J_i the other distinct minima: the log odds of the best branch against all
  others) reaches :data:`LLR_THRESHOLD` = 25.  Under the model a wrong sign then has
  probability ≤ e⁻²⁵ ≈ 10⁻¹¹; on constant-rate logs (no sign information: the null) the
  measured LLRs stayed ≤ 9.4 (the issue-9 study's 1–8 s logs; 7.0 over 12 seeds of 8 s at
  ω = [1, 2, 3] rad/s, ``python -m gfnav.experiments.initial_rate``), and the 48 changing-rate
  logs of that command decide with LLR > 10⁴.
  The rate is ω̂(0) of the :data:`REFINE_WINDOW` fit (8 s or the log) when that decides the
  same sign, else of the deciding window; its covariance (3, 3) is the Gauss–Newton
  posterior (JᵀJ)⁻¹ mapped to ω(0), i.e. marginalised over the sensor errors.
* otherwise, on the longest window: ``rest`` when ω ≡ 0 fits, J(c = 0) − J₊ ≤ χ²_{3(p+1)}(0.999)
  (rate 0, σ of :func:`_rest_sigma`); ``zero`` when ω(0) = 0 fits, J(ω(0) = 0) − J₊ ≤
  χ²₃(0.999) = 16.27 (rate 0, variance ω̂(0)² + its own): neither needs a sign;
* ``undecided`` — **the criterion**: over the longest window the sign's LLR stays below 25 and
  the rate is not zero (a constant non-zero rate); the rate is NaN and ``gfnav navigate`` refuses.

Units: s, rad/s, m/s²; the rate is in the body frame at t[0].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.polynomial import legendre

from gfnav.exceptions import InputError
from gfnav.filter.config import FilterConfig
from gfnav.filter.error_state import NAV_DIM
from gfnav.filter.model import QUADRATIC_PAIRS, compensation, sensitivity_blocks, sensitivity_map, sensor_sensitivity
from gfnav.geometry import kinematic_vector
from gfnav.progress import step
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState
from gfnav.validation import sample_interval

__all__ = ["BLOCK", "LLR_THRESHOLD", "REFINE_WINDOW", "WINDOWS", "InitialRate", "initial_rate_from_data",
           "with_initial_rate"]

#: Windows tried in turn (s), each clipped to the log.
WINDOWS = (0.5, 1.0, 2.0, 4.0, 8.0)
#: Window (s) the decided rate and its covariance come from (longer windows separate ω from δs better).
REFINE_WINDOW = 8.0
#: Averaging block of the outputs (s).
BLOCK = 0.01
#: Sign log-likelihood ratio needed for ``decided`` (null maximum measured 9.4).
LLR_THRESHOLD = 25.0
#: Probability of the χ² tests of ``rest`` and ``zero``.
TEST_PROBABILITY = 0.999
_SIGNS = np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], dtype=float)


def _chi2_quantile(dof: int) -> float:
    """χ²_dof quantile at :data:`TEST_PROBABILITY` (scipy's inverse survival function, as the gate's)."""
    from scipy.special import chdtri

    return float(chdtri(dof, 1.0 - TEST_PROBABILITY))


#: χ²₃(TEST_PROBABILITY) = 16.27: the ``zero`` test's threshold.
ZERO_THRESHOLD = _chi2_quantile(3)


@dataclass(frozen=True)
class InitialRate:
    """The initial rate from the data, and what the log showed (see the module doc for the statuses)."""

    rate: np.ndarray  # (3,) rad/s, body frame, at t[0]; NaN when undecided
    cov: np.ndarray  # (3, 3) rad²/s²
    status: str  # decided / rest / zero / undecided
    window: float  # s of data the rate comes from
    sign_window: float  # s: the window that decided the sign (NaN unless decided)
    llr: float  # sign log-likelihood ratio of ``window``'s fit
    degree: int  # Legendre degree p of that fit

    def as_dict(self) -> dict:
        """The summary.json entry: status, rate and σ (rad/s), the windows (s) and the sign's LLR."""
        return {"source": "data", "status": self.status, "rate": self.rate.tolist(),
                "sigma": np.sqrt(np.diag(self.cov)).tolist(), "window_s": self.window,
                "sign_window_s": None if math.isnan(self.sign_window) else self.sign_window, "llr": self.llr}

    def line(self) -> str:
        """One line for the user."""
        sigma = np.sqrt(np.diag(self.cov))
        value = f"initial rate {np.round(self.rate, 4).tolist()} rad/s (σ {np.round(sigma, 4).tolist()})"
        if self.status == "decided":
            return (f"{value} from the first {self.window:g} s: sign decided after {self.sign_window:g} s "
                    f"(log-likelihood ratio {self.llr:.3g} ≥ {LLR_THRESHOLD:g})")
        if self.status == "rest":
            return f"{value}: the first {self.window:g} s are consistent with a body at rest (no sign needed)"
        if self.status == "zero":
            return f"{value}: the first {self.window:g} s are consistent with a zero rate at the start (no sign needed)"
        return (f"not given, and the log cannot reveal the rate's sign: over the first {self.window:g} s the rate "
                f"does not change enough (sign log-likelihood ratio {self.llr:.3g} < {LLR_THRESHOLD:g}) and is "
                "not zero; give angular_rate")


@dataclass(frozen=True)
class _Window:
    """The MAP problem of one window (module doc); residuals whitened."""

    z: np.ndarray  # (B, m) whitened terms of the used rows: quadratic rows, then ω̇ rows
    white: np.ndarray  # (m, m) L with ‖L r‖² = rᵀ R⁻¹ r
    sens: np.ndarray  # (B, m, M) whitened ∂z/∂δs
    prior_sd: np.ndarray  # (M,) σ_s
    pairs: np.ndarray  # (m_w, 2) rate components of the quadratic rows
    accel: np.ndarray  # (m_d,) rate components of the ω̇ rows
    phi: np.ndarray  # (B, p+1) Legendre basis at the block centres
    dphi: np.ndarray  # (B, p+1) its τ-derivative (1/s)
    span: float  # T, s
    raw: np.ndarray  # (B, 3) the solver's rate history (either global sign)
    accel_integral: np.ndarray  # (B, 3) ∫ sensed ω̇ from the first block (0 where unsensed)

    @property
    def n_c(self) -> int:
        return 3 * self.phi.shape[1]

    def rate(self, theta: np.ndarray) -> np.ndarray:
        """ω(τ_j) (B, 3) of the parameters θ."""
        return self.phi @ theta[:self.n_c].reshape(3, -1).T

    def at_start(self) -> np.ndarray:
        """The linear map (3, dim θ) θ → ω(0) (P_k(−1) = (−1)^k)."""
        q = self.phi.shape[1]
        out = np.zeros((3, self.n_c + len(self.prior_sd)))
        for c in range(3):
            out[c, c * q:(c + 1) * q] = (-1.0) ** np.arange(q)
        return out

    def residual(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whitened residual (B·m + M,) with the prior rows, and its Jacobian ∂/∂θ."""
        q, n_c = self.phi.shape[1], self.n_c
        c, ds = theta[:n_c].reshape(3, q), theta[n_c:]
        w, dw = self.phi @ c.T, self.dphi @ c.T
        m_w = len(self.pairs)
        model = np.empty((len(w), m_w + len(self.accel)))
        jac = np.zeros(model.shape + (n_c,))
        for i, (a, b) in enumerate(self.pairs):
            model[:, i] = w[:, a] * w[:, b]
            jac[:, i, a * q:(a + 1) * q] += self.phi * w[:, b:b + 1]
            jac[:, i, b * q:(b + 1) * q] += self.phi * w[:, a:a + 1]
        for i, comp in enumerate(self.accel):
            model[:, m_w + i] = dw[:, comp]
            jac[:, m_w + i, comp * q:(comp + 1) * q] = self.dphi
        res = self.z - model @ self.white.T - self.sens @ ds
        wjac = -np.einsum("ij,bjk->bik", self.white, jac)
        full = np.concatenate([wjac, -self.sens], axis=2).reshape(-1, len(theta))
        prior = np.zeros((len(ds), len(theta)))
        prior[:, n_c:] = np.diag(1.0 / self.prior_sd)
        return np.concatenate([res.ravel(), ds / self.prior_sd]), np.concatenate([full, prior])


def _least_squares(fun, theta: np.ndarray, iterations: int = 60) -> tuple[np.ndarray, float, np.ndarray]:
    """Levenberg–Marquardt on ‖r(θ)‖² (``fun(θ) → (r, ∂r/∂θ)``): θ̂, the cost, (JᵀJ)⁻¹ at θ̂."""
    res, jac = fun(theta)
    cost, lam = float(res @ res), 1e-6
    for _ in range(iterations):
        hess, grad = jac.T @ jac, jac.T @ res
        new = theta + np.linalg.solve(hess + lam * np.diag(np.diag(hess) + 1e-12), -grad)
        res2, jac2 = fun(new)
        cost2 = float(res2 @ res2)
        if cost2 <= cost:
            converged = cost - cost2 < 1e-9 * max(cost, 1.0)
            theta, res, jac, cost, lam = new, res2, jac2, cost2, max(lam / 10, 1e-12)
            if converged:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    return theta, cost, np.linalg.inv(jac.T @ jac)


class _Log:
    """What every window of one log shares: the outputs, the unmixing, the sensitivities, the prior."""

    def __init__(self, solver: ArraySolver, t: np.ndarray, y: np.ndarray, cfg: FilterConfig,
                 bias_sigma: np.ndarray | None, misalignment_sigma: np.ndarray | None):
        self.solver, self.t, self.y = solver, t, y
        self.h = sample_interval(t)
        state = cfg.error_state(solver.array.n)
        self.state = state
        sigma_y = cfg.noise_density(solver.array.ids) / math.sqrt(self.h)
        self.sigma_y = sigma_y
        self.umix = compensation(solver, state, np.zeros(state.dim - NAV_DIM), sigma_y)[1]  # (12, N)
        obs = solver.observable
        self.quadratic = np.flatnonzero(obs[6:12]) + 6
        self.accel = np.flatnonzero(obs[0:3])
        self.rows = np.concatenate([self.quadratic, self.accel])
        self.smap = sensitivity_map(solver.array)
        prior = cfg.prior_sigma(state, {"bias": bias_sigma, "misalignment": misalignment_sigma})
        self.prior_sd = prior[state.sensors]

    def window(self, span: float) -> _Window:
        """The MAP problem of the first ``span`` s (whole blocks)."""
        t, n_b = self.t, max(1, int(round(BLOCK / self.h)))
        k_end = int(np.searchsorted(t, t[0] + span + 0.5 * self.h))
        k_end -= k_end % n_b
        if k_end < 8 * n_b:
            raise InputError(f"the log is too short to estimate the initial rate ({len(t)} samples)")
        yb = self.y[:k_end].reshape(-1, n_b, self.y.shape[1]).mean(axis=1)
        tau = t[:k_end].reshape(-1, n_b).mean(axis=1) - t[0]
        span = float(t[k_end - 1] - t[0] + self.h)
        terms = yb @ self.umix.T  # (B, 12); zero rows for the unobserved terms
        raw = self.solver.rates(tau, terms, np.zeros(3))
        raw = self.solver.rates(tau, terms, raw[0])  # continuous from the first block's own pattern
        rows_u = self.umix[self.rows]
        r_cov = (rows_u * self.sigma_y**2) @ rows_u.T / n_b
        white = np.linalg.cholesky(np.linalg.inv(r_cov)).T
        dw = np.zeros_like(raw)
        dw[:, self.accel] = terms[:, self.accel]
        x = kinematic_vector(terms[:, 3:6], dw, raw)  # the kinematics the sensitivities are evaluated at
        sens = np.stack([white @ sensitivity_blocks(rows_u, sensor_sensitivity(self.smap, xj), self.state)
                         for xj in x])
        integral = np.zeros_like(raw)
        integral[1:] = np.cumsum(dw[1:] * n_b * self.h, axis=0)
        p = int(round(3 + 2 * span))  # about two Legendre terms per second per component
        x_leg = 2.0 * tau / span - 1.0
        eye = np.eye(p + 1)
        phi = np.stack([legendre.legval(x_leg, eye[k]) for k in range(p + 1)], axis=1)
        dphi = np.stack([legendre.legval(x_leg, legendre.legder(eye[k])) for k in range(p + 1)], axis=1) * 2 / span
        pairs = np.array([QUADRATIC_PAIRS[i - 6] for i in self.quadratic], dtype=int).reshape(-1, 2)
        return _Window(terms[:, self.rows] @ white.T, white, sens, self.prior_sd, pairs, self.accel, phi, dphi,
                       span, raw, integral)


@dataclass(frozen=True)
class _Fit:
    """The best minimum of a window and the sign's log-likelihood ratio."""

    window: _Window
    theta: np.ndarray
    cost: float
    cov: np.ndarray
    llr: float

    def start_rate(self) -> tuple[np.ndarray, np.ndarray]:
        """ω̂(0) (3,) and its covariance (3, 3)."""
        jw = self.window.at_start()
        return jw @ self.theta, jw @ self.cov @ jw.T


def _starts(win: _Window) -> list[np.ndarray]:
    """Starting θ: ± the solver's history and the 8 sign patterns of |ω(τ₀)| plus ∫ω̇ (δs = 0)."""
    histories = [win.raw, -win.raw] + [s * np.abs(win.raw[0]) + win.accel_integral for s in _SIGNS]
    zeros = np.zeros(len(win.prior_sd))
    return [np.concatenate([np.linalg.lstsq(win.phi, h, rcond=None)[0].T.ravel(), zeros]) for h in histories]


def _fit(win: _Window) -> _Fit:
    """LM from every start; distinct minima (ω(0) apart by ≥ 3 σ in some component); the sign's LLR.

    σ here is per component √(Σ_k var c_k), a generous scale of the σ of ω(τ), so that one minimum
    reached from several starts counts once (a duplicate would halve the odds).
    """
    minima = []
    for theta in _starts(win):
        sol = _least_squares(win.residual, theta)
        w0 = win.rate(sol[0])[0]
        sd = np.sqrt(np.diag(sol[2])[:win.n_c].reshape(3, -1).sum(axis=1)) + 1e-9
        if not any(np.all(np.abs(w0 - win.rate(m[0])[0]) < 3 * sd) for m in minima):
            minima.append(sol)
    minima.sort(key=lambda m: m[1])
    (theta, cost, cov), others = minima[0], np.array([m[1] for m in minima[1:]])
    llr = float(-np.logaddexp.reduce(-0.5 * (others - cost))) if len(others) else 0.0
    return _Fit(win, theta, cost, cov, llr)


def _rest_cost(win: _Window) -> tuple[float, np.ndarray]:
    """J(c = 0) (linear in δs) and the whitened Jacobian of the residual in δs."""
    res, jac = win.residual(np.zeros(win.n_c + len(win.prior_sd)))
    js = jac[:, win.n_c:]
    r = res + js @ np.linalg.lstsq(js, -res, rcond=None)[0]
    return float(r @ r), js


def _rest_sigma(win: _Window, js: np.ndarray, threshold: float) -> np.ndarray:
    """σ (3,) of each rate component at rest: half the largest |ωᵢ| the rest test would accept.

    A constant ωᵢ alone offsets Wᵢᵢ by ωᵢ²; with δs profiled out that offset has the σ sᵢᵢ of a
    constant in that row, so the test accepts ωᵢ² ≲ √threshold · sᵢᵢ: σᵢ = ½ (√threshold · sᵢᵢ)^½.
    """
    out = np.zeros(3)
    for i, (a, b) in enumerate(win.pairs):
        if a != b:
            continue
        unit = np.zeros(win.z.shape[1])
        unit[i] = 1.0
        col = np.concatenate([np.tile(win.white @ unit, len(win.z)), np.zeros(len(win.prior_sd))])
        s_ii = math.sqrt(np.linalg.inv(np.column_stack([js, col]).T @ np.column_stack([js, col]))[-1, -1])
        out[a] = 0.5 * math.sqrt(math.sqrt(threshold) * s_ii)
    return out


def _zero_cost(fit: _Fit) -> float:
    """J with ω(0) = 0 imposed (each component's coefficients on the null space of (P_k(−1))_k)."""
    jw = fit.window.at_start()
    basis = np.linalg.svd(jw)[2][3:].T  # (dim θ, dim θ − 3): θ with ω(0) = 0

    def constrained(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        res, jac = fit.window.residual(basis @ u)
        return res, jac @ basis

    return _least_squares(constrained, basis.T @ fit.theta)[1]  # from the best minimum projected


def _without_sign(fit: _Fit) -> InitialRate:
    """``rest``, ``zero`` or ``undecided`` from the longest window's fit (module doc)."""
    win, p = fit.window, fit.window.phi.shape[1] - 1
    threshold = _chi2_quantile(win.n_c)
    rest, js = _rest_cost(win)
    nan = float("nan")
    if rest - fit.cost <= threshold:
        return InitialRate(np.zeros(3), np.diag(_rest_sigma(win, js, threshold) ** 2), "rest", win.span, nan,
                           fit.llr, p)
    if _zero_cost(fit) - fit.cost <= ZERO_THRESHOLD:
        rate, cov = fit.start_rate()
        return InitialRate(np.zeros(3), np.diag(rate**2 + np.diag(cov)), "zero", win.span, nan, fit.llr, p)
    return InitialRate(np.full(3, nan), np.full((3, 3), nan), "undecided", win.span, nan, fit.llr, p)


def initial_rate_from_data(solver: ArraySolver, t: np.ndarray, y: np.ndarray, cfg: FilterConfig,
                           bias_sigma: np.ndarray | None = None, misalignment_sigma: np.ndarray | None = None,
                           windows: tuple[float, ...] = WINDOWS, refine: float = REFINE_WINDOW) -> InitialRate:
    """The body rate at t[0] from outputs y (T, N) at times t (T,) s (module doc).

    ``solver`` and ``cfg`` as for :func:`gfnav.filter.runner.run_filter` (the unmixing, the noise
    and the sensor-error prior; ``bias_sigma``/``misalignment_sigma`` (N,) override the prior).
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    log = _Log(solver, t, y, cfg, bias_sigma, misalignment_sigma)
    total = float(t[-1] - t[0])
    for span in windows:
        fit = _fit(log.window(min(span, total)))
        if fit.llr >= LLR_THRESHOLD:
            sign_window = fit.window.span
            if refine > sign_window and total > sign_window:
                longer = _fit(log.window(min(refine, total)))
                if longer.llr >= LLR_THRESHOLD and longer.start_rate()[0] @ fit.start_rate()[0] > 0:
                    fit = longer
            rate, cov = fit.start_rate()
            return InitialRate(rate, cov, "decided", fit.window.span, sign_window, fit.llr,
                               fit.window.phi.shape[1] - 1)
        if total <= span:
            break
    return _without_sign(fit)


def with_initial_rate(solver: ArraySolver, t: np.ndarray, y: np.ndarray, init: InitialState, cfg: FilterConfig,
                      bias_sigma: np.ndarray | None = None, misalignment_sigma: np.ndarray | None = None,
                      source: str | None = None) -> tuple[InitialState, np.ndarray | None, InitialRate | None]:
    """``init`` with a known rate, the rate's prior covariance for the filter (None: ``initial.rate_sigma``) and
    the estimate (None when ``init`` gave the rate).

    A given rate is kept; a missing one (None) is estimated (:func:`initial_rate_from_data`, one
    progress line and one result line on stderr); ``undecided`` is an InputError at ``source``
    (the init file), key ``angular_rate``.
    """
    if init.angular_rate is not None:
        return init, None, None
    step(f"estimating the initial rate from the first {min(max(WINDOWS + (REFINE_WINDOW,)), t[-1] - t[0]):g} s")
    found = initial_rate_from_data(solver, t, y, cfg, bias_sigma, misalignment_sigma)
    if found.status == "undecided":
        raise InputError(found.line(), source=source, where="angular_rate")
    step(found.line())
    return replace(init, angular_rate=found.rate), found.cov, found
