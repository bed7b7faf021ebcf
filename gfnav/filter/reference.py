"""The compiled kernel's specification in plain numpy, and the truth-linearised oracle built on it.

:class:`ReferencePropagator` does what :func:`gfnav.filter.kernel.propagate_stretch` does, with the
same call signature (``run_filter(..., propagator=ReferencePropagator())``), written from the readable
model of :mod:`gfnav.filter.model` and scipy: per covariance interval

* the nominal sample by sample (the open loop's :func:`gfnav.strapdown.mechanize_step`; the rate is the
  interval's start rate plus the trapezoid integral of the measured ω̇ and â; each sample's terms first
  lose the leak of the unsensed products at the rate of the sample before);
* Φ = expm(F T) of :func:`~gfnav.filter.model.continuous_error_model` with F held at the interval's
  linearisation point (mid-interval attitude, interval-mean specific force, the sensitivities at the
  interval-mean [ω̇, f] and the mean of the end rates); Q_d of the navigation block by Van Loan's method,
  the sensor and angular-acceleration random walks added to their diagonal (rate × T); x's velocity and
  position gain the second-order mean of the attitude error over the interval (E[φφᵀ] = P_φφ + x_φx_φᵀ at its
  start);
* the centripetal update of the interval means of the observed products ωₐω_b with
  :func:`~gfnav.filter.model.centripetal_jacobian`, the Gaussian moments of the quadratic at
  Cov(δω̄) (:func:`~gfnav.filter.model.mean_rate_covariance`), the noise cross-covariance of the
  samples both share and the terms of seeing the interval-*mean* rate (both from the integrals
  ∫₀ᵀ e^{Fτ} L dτ and ∫₀ᵀ e^{F(T−s)} L s ds of one augmented matrix exponential), by
  :func:`gfnav.filter.kalman.joseph_update` with the gate.

The kernel evaluates the same closed forms as polynomials in T (the navigation block of F is nilpotent) and
4-point Gauss–Legendre quadrature (exact for those polynomials), so the two agree to rounding: about 1e-12
relative per interval, growing by the filter's sensitivity to rounding over a run (tests: 1e-8).

**The oracle.**  With a :class:`Linearisation` the same filter evaluates every Jacobian at the truth: Φ, Q_d
and the noise integrals at the true mid-interval attitude and interval-mean specific force, the centripetal
H_ω at the true interval-mean rate, the sensitivities at the true kinematics, and the unmixing rows of Φ's
sensor columns and of H at the true sensor errors.  The nominal, the predicted measurements and the noise of
the compensated terms (formed with the estimated unmixing) stay the filter's own; resets as usual.  The
second-order mean of the centripetal measurement then changes sign: with ω̂ = ω + δω,
z − h(ω̂) = H(ω) δω − δωₐ δω_b, so the prediction gains +P_ab where at the estimate it gains −P_ab
(z − h(ω̂) = H(ω̂) δω + δωₐ δω_b).  So does the second-order mean of the velocity error rate
(:func:`~gfnav.filter.model.attitude_mean_drift`): expanded about the truth, exp([φ]×) Cf − Cf has the mean
+½ (P_φφ − tr(P_φφ) I) Cf, about the estimate Ĉf − exp(−[φ]×) Ĉf has −½ (P_φφ − tr(P_φφ) I) Ĉf.

**The second-order term at the actual error** (a diagnostic of issue 9, ``actual_second_order=`` the true
kinematics): the velocity and position gain −½ [φ]×² Ĉf (+½ [φ]×² Cf for the oracle) with φ the nominal's *true*
attitude error at the interval's start, instead of the mean over P_φφ: the filter then knows the term's zero-mean
part, which no Gaussian error state can carry (``gfnav experiment slow-motion``).

**The right-invariant errors** (issue 9, ``error_definition="invariant"``; the kernel's with ``second_order_mean``):
x and P hold ξ = (ξ_p, ξ_v, φ, δω, …), the SE₂(3) log coordinates of X̂ X⁻¹ with positions from the origin
o = ``stretch.origin``, the nominal position at the stretch's start (:mod:`gfnav.filter.error_state`).  F is
:func:`~gfnav.filter.model.invariant_error_model` at the interval-mean nominal v̂ and p̂ − o ([g]× φ instead of
−[Ĉf]× φ, the rate error's couplings [v̂]× Ĉ and [p̂ − o]× Ĉ), without the second-order mean of the attitude error
(the gravity term is linear in ξ); the outputs are exp(−ξ̂) X̂ (:func:`~gfnav.filter.model.invariant_correction`)
and their σ and the logged covariances those of the standard errors
(:func:`~gfnav.filter.model.standard_covariance`).  The runner does the rest: the prior mapped into ξ, the aiding
Jacobians H_std T, the reset X̂ ← exp(−ξ̂) X̂ with G = I − ½ ad_ξ̂ and the origin moved to the new position
(:func:`~gfnav.filter.model.invariant_reset_jacobian`), the smoother's outputs mapped.  With
``actual_second_order`` (the truth) the velocity and position gain the rate error's second-order terms at the actual
error
(:func:`~gfnav.filter.model.invariant_second_order`), a diagnostic like the one above; with ``second_order_mean``
their mean over P + x xᵀ at the interval's start (:func:`~gfnav.filter.model.invariant_second_order_mean`), as the
standard errors have that of the attitude error (``gfnav experiment invariant``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from gfnav.filter.error_state import ERROR_DEFINITIONS, NAV_DIM, PVA_DIM, SENSOR_BLOCKS, ErrorState
from gfnav.filter.kalman import NOT_POSITIVE_DEFINITE, OK, DivergenceError, joseph_update
from gfnav.filter.kernel import IntervalLog, Nominal, Outputs, SmootherLog, Stretch, StretchModel
from gfnav.filter.model import (
    attitude_mean_drift,
    centripetal_jacobian,
    compensation,
    continuous_error_model,
    invariant_correction,
    invariant_error,
    invariant_error_model,
    invariant_second_order,
    invariant_second_order_mean,
    mean_rate_covariance,
    sensitivity_blocks,
    sensor_sensitivity,
    standard_covariance,
    true_sensor_errors,
)
from gfnav.rotation import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    quat_to_rotvec,
)
from gfnav.sensor_model import SensorErrors
from gfnav.solvers import ArraySolver
from gfnav.state import Kinematics
from gfnav.strapdown import mechanize_step

__all__ = ["Linearisation", "ReferencePropagator"]


@dataclass(frozen=True)
class Linearisation:
    """Where the oracle evaluates its Jacobians: ``truth`` the true kinematics on the log's sample times,
    ``unmixing`` (12, N) the unmixing of the array compensated by the true sensor errors."""

    truth: Kinematics
    unmixing: np.ndarray

    @classmethod
    def at_truth(cls, solver: ArraySolver, state: ErrorState, truth: Kinematics, errors: SensorErrors,
                 noise_sigma: np.ndarray) -> Linearisation:
        """The truth of a simulation: its kinematics and the unmixing at its sensor errors ``errors``
        (``noise_sigma`` (N,) the output noise σ the filter weighs the outputs with)."""
        _offset, umix = compensation(solver, state, true_sensor_errors(errors, state), noise_sigma)
        return cls(truth, umix)


@dataclass(frozen=True)
class _Point:
    """The linearisation point of one interval: body→navigation matrix C (3, 3), specific force f (3,) m/s²,
    kinematic vector (12,) of the sensitivities, interval-mean rate (3,) rad/s, the unmixing rows of [ω̇, f]
    (6, N) and of the observed products (m, N)."""

    c: np.ndarray
    f: np.ndarray
    kinematics: np.ndarray
    rate: np.ndarray
    rows_u: np.ndarray
    rows_obs: np.ndarray


def _products(w: np.ndarray) -> np.ndarray:
    """[ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃] of a rate (3,)."""
    return np.array([w[0] ** 2, w[1] ** 2, w[2] ** 2, w[0] * w[1], w[0] * w[2], w[1] * w[2]])


def _mid(attitudes: np.ndarray) -> np.ndarray:
    """The attitude at the middle of an interval of n steps (``attitudes`` (n+1, 4) at its samples 0…n): sample
    n/2, or the normalised mean of the two middle ones when n is odd."""
    n = len(attitudes) - 1
    return attitudes[n // 2] if n % 2 == 0 else quat_normalize(attitudes[n // 2] + attitudes[n // 2 + 1])


def _noise_integrals(f_nav: np.ndarray, ell: np.ndarray, t_len: float) -> tuple[np.ndarray, np.ndarray]:
    """∫₀ᵀ e^{Fτ} L dτ and ∫₀ᵀ e^{F(T−s)} L s ds (both (12, 6)) from expm([[F, L, 0], [0, 0, I], [0, 0, 0]] T)."""
    aug = np.zeros((NAV_DIM + 12, NAV_DIM + 12))
    aug[:NAV_DIM, :NAV_DIM] = f_nav
    aug[:NAV_DIM, NAV_DIM:NAV_DIM + 6] = ell
    aug[NAV_DIM:NAV_DIM + 6, NAV_DIM + 6:] = np.eye(6)
    e = expm(aug * t_len)
    return e[:NAV_DIM, NAV_DIM:NAV_DIM + 6], e[:NAV_DIM, NAV_DIM + 6:]


def _van_loan(f_nav: np.ndarray, qn: np.ndarray, t_len: float) -> np.ndarray:
    """Q_d = ∫₀ᵀ e^{Fτ} Q e^{Fᵀτ} dτ (Van Loan: expm([[−F, Q], [0, Fᵀ]] T) = [[·, Φ⁻¹Q_d], [0, Φᵀ]])."""
    aug = np.zeros((2 * NAV_DIM, 2 * NAV_DIM))
    aug[:NAV_DIM, :NAV_DIM] = -f_nav
    aug[:NAV_DIM, NAV_DIM:] = qn
    aug[NAV_DIM:, NAV_DIM:] = f_nav.T
    e = expm(aug * t_len)
    qd = e[NAV_DIM:, NAV_DIM:].T @ e[:NAV_DIM, NAV_DIM:]
    return 0.5 * (qd + qd.T)


class ReferencePropagator:
    """:func:`gfnav.filter.kernel.propagate_stretch` in plain numpy; with ``linearisation`` the oracle whose
    Jacobians are evaluated at the truth; with ``actual_second_order`` (the true kinematics on the log's times) the
    second-order velocity term at the nominal's true attitude error; with ``error_definition="invariant"`` the
    right-invariant errors (with ``actual_second_order``: their rate-error terms at the actual error); see the
    module docstring."""

    def __init__(self, linearisation: Linearisation | None = None, actual_second_order: Kinematics | None = None,
                 error_definition: str = "standard", second_order_mean: bool = False):
        if error_definition not in ERROR_DEFINITIONS:
            raise ValueError(f"error_definition must be one of {ERROR_DEFINITIONS}, got {error_definition!r}")
        if error_definition == "invariant" and linearisation is not None:
            raise ValueError("the invariant error definition has no oracle")
        if second_order_mean and error_definition != "invariant":
            raise ValueError("second_order_mean is the invariant errors' (the standard ones always have theirs)")
        self.linearisation = linearisation
        self.actual_second_order = actual_second_order
        self.error_definition = error_definition
        self.second_order_mean = second_order_mean

    def __call__(self, nominal: Nominal, x: np.ndarray, p: np.ndarray, stretch: Stretch, model: StretchModel,
                 out: Outputs, log: IntervalLog, smoother: SmootherLog) -> int:
        """Run one stretch between resets, as the kernel: ``nominal``, x and P in place, the outputs, the logs
        (the terms of ``stretch`` lose the leak in place).  Returns OK or NOT_POSITIVE_DEFINITE."""
        state = ErrorState(model.sens_map.shape[1],
                           tuple(b.name for b, off in zip(SENSOR_BLOCKS, model.sens_offsets) if off >= 0),
                           tuple(int(c) for c in model.accel_axes))
        first = 0 if self.linearisation is None else int(np.searchsorted(self.linearisation.truth.t, stretch.t[0]))
        acc = quat_rotate(nominal.q, self._remove_leak(stretch.terms[0], nominal.w, model)[3:6]) + stretch.gravity
        invariant = self.error_definition == "invariant"
        origin = stretch.origin  # the invariant errors' positions are relative to the nominal's after the reset
        sigma = np.sqrt(np.diag(self._reported(p, nominal.v, np.zeros(3)))[:PVA_DIM])
        ep = stretch.epochs
        for j in range(len(ep) - 1):
            k0, k1 = int(ep[j]), int(ep[j + 1])
            start = nominal.q.copy(), nominal.v.copy(), nominal.p.copy()
            rates, q_mid = self._mechanize(nominal, stretch, model, k0, k1, acc, out)
            v_mid, p_mid = out.v[k0 + 1:k1 + 1].mean(axis=0), out.p[k0 + 1:k1 + 1].mean(axis=0) - origin
            self._correct(out, slice(k0 + 1, k1), x, sigma, origin)  # by x at the interval's start
            point = self._point(k0, k1, first, stretch, model, nominal.a, rates, q_mid)
            t_len = stretch.t[k1] - stretch.t[k0]
            sens = sensor_sensitivity(model.sens_map, point.kinematics)
            blocks = sensitivity_blocks(point.rows_u, sens, state)
            if invariant:  # no attitude-error mean: the gravity term is linear in ξ
                f, ell = invariant_error_model(point.c, stretch.gravity, v_mid, p_mid, blocks, state.accel_axes)
                s_p, s_v = (invariant_second_order_mean(p + np.outer(x, x), quat_to_matrix(start[0]), start[1],
                                                        start[2] - origin)
                            if self.second_order_mean else (np.zeros(3), np.zeros(3)))  # at the start
                if self.actual_second_order is not None:  # the rate error's products at the actual error
                    s_p, s_v = self._invariant_second_order(start, rates[0], origin, stretch.t[k0])
                phi, integral, weighted = self._propagate(x, p, f, ell, model, t_len)
                if self.second_order_mean or self.actual_second_order is not None:
                    x[state.velocity] += s_v * t_len
                    x[state.position] += s_p * t_len + 0.5 * s_v * t_len**2
            else:
                drift = attitude_mean_drift(self._attitude_moment(p[state.attitude, state.attitude],
                                                                  x[state.attitude], start[0], stretch.t[k0]),
                                            point.c, point.f)  # at the start
                phi, integral, weighted = self._propagate(
                    x, p, *continuous_error_model(point.c, point.f, blocks, state.accel_axes), model, t_len)
                drift *= 1.0 if self.linearisation is None else -1.0  # the oracle's expansion is about the truth
                x[state.velocity] += drift * t_len
                x[state.position] += 0.5 * drift * t_len**2
            if len(smoother.phi):
                smoother.phi[j], smoother.x_pred[j], smoother.p_pred[j] = phi[:NAV_DIM], x, p
            if len(model.pairs):
                try:
                    x[:], p[:], log.nis[j], log.accepted[j] = self._centripetal(
                        x, p, stretch, model, state, point, phi, sens, integral, weighted, rates, k0, k1)
                except DivergenceError:
                    return NOT_POSITIVE_DEFINITE
            self._correct(out, slice(k1, k1 + 1), x, sigma, origin)  # by the updated x
            log.cov_end[j] = self._reported(p, out.v[k1], out.p[k1] - origin)
            sigma = out.sigma[k1] = np.sqrt(np.diag(log.cov_end[j])[:PVA_DIM])
            a, b, rows = model.pairs[:, 0], model.pairs[:, 1], slice(k0 + 1, k1 + 1)
            log.products_measured[j] = stretch.terms[rows, 6 + model.pairs[:, 2]].mean(axis=0)
            log.products_predicted[j] = (out.w[rows, a] * out.w[rows, b]).mean(axis=0)
            nominal.w[:] = rates[-1]
            log.nominal_end[j] = np.concatenate([nominal.p, nominal.v, nominal.q, nominal.w])
            if len(smoother.phi):
                smoother.x_post[j], smoother.p_post[j] = x, p
            if j < len(ep) - 2:  # fold δω and δa into the nominal rate and angular acceleration
                nominal.w[:] -= x[state.rate]
                nominal.a[list(state.accel_axes)] -= x[state.angular_accel]
                x[state.rate], x[state.angular_accel] = 0.0, 0.0
        return OK

    def _attitude_moment(self, p_att: np.ndarray, x_att: np.ndarray, q: np.ndarray, t: float) -> np.ndarray:
        """E[φφᵀ] (3, 3) rad² of the second-order velocity term at time ``t`` (s): P_φφ + x_φ x_φᵀ (the nominal's
        attitude error has the error-state mean x_φ), or with ``actual_second_order`` φφᵀ of the true attitude error
        of the nominal attitude ``q`` there."""
        if self.actual_second_order is None:
            return p_att + np.outer(x_att, x_att)
        truth = self.actual_second_order
        phi = quat_to_rotvec(quat_multiply(q, quat_conjugate(truth.attitude[int(np.searchsorted(truth.t, t))])))
        return np.outer(phi, phi)

    def _invariant_second_order(self, start: tuple, w_hat: np.ndarray, origin: np.ndarray, t: float
                                ) -> tuple[np.ndarray, np.ndarray]:
        """With ``actual_second_order``: the second-order parts (m/s, m/s²) of ξ̇_p and ξ̇_v
        (:func:`~gfnav.filter.model.invariant_second_order`) at the true error at time ``t`` (s) of the nominal
        ``start`` = (q, v, p) with rate ``w_hat`` (rad/s), positions relative to ``origin``."""
        truth = self.actual_second_order
        i = int(np.searchsorted(truth.t, t))
        xi = invariant_error(start, (truth.attitude[i], truth.velocity[i], truth.position[i]), origin)
        c_dw = quat_rotate(start[0], w_hat - truth.angular_rate[i])
        return (invariant_second_order(xi[6:9], xi[0:3], c_dw, start[2] - origin),
                invariant_second_order(xi[6:9], xi[3:6], c_dw, start[1]))

    @staticmethod
    def _remove_leak(terms: np.ndarray, w: np.ndarray, model: StretchModel) -> np.ndarray:
        """``terms`` (12,) −= L [ωₐω_b of the unsensed products] at the rate ``w``, in place; returns them."""
        terms -= model.leak @ (w[model.leak_pairs[:, 0]] * w[model.leak_pairs[:, 1]])
        return terms

    def _mechanize(self, nom: Nominal, stretch: Stretch, model: StretchModel, k0: int, k1: int, acc: np.ndarray,
                   out: Outputs) -> tuple[np.ndarray, np.ndarray]:
        """The nominal over samples k0+1 … k1 (q, v, p in place, ``acc`` = C f + g carried): the nominal rates
        (k1−k0+1, 3) at samples k0 … k1 and the mid-interval attitude; the uncorrected outputs."""
        t, terms = stretch.t, stretch.terms
        rates = np.empty((k1 - k0 + 1, 3))
        rates[0] = nom.w
        attitudes = np.empty((k1 - k0 + 1, 4))
        attitudes[0] = nom.q
        for i, k in enumerate(range(k0 + 1, k1 + 1)):
            h = t[k] - t[k - 1]
            self._remove_leak(terms[k], rates[i], model)
            rates[i + 1] = rates[i] + h * ((terms[k - 1, 0:3] + terms[k, 0:3]) / 2 + nom.a)
            mechanize_step(h, rates[i], rates[i + 1], terms[k, 3:6].copy(), stretch.gravity, nom.q, nom.v, nom.p,
                           acc)
            attitudes[i + 1] = nom.q
            out.q[k], out.p[k], out.v[k], out.w[k] = nom.q, nom.p, nom.v, rates[i + 1]
        return rates, _mid(attitudes)

    def _point(self, k0: int, k1: int, first: int, stretch: Stretch, model: StretchModel, a_hat: np.ndarray,
               rates: np.ndarray, q_mid: np.ndarray) -> _Point:
        """The interval's linearisation point: the filter's own (``a_hat`` the nominal's â, ``rates`` its rates
        at samples k0 … k1), or the truth's with a :class:`Linearisation` (``first`` the truth's index of the
        stretch's sample 0)."""
        obs = 6 + model.pairs[:, 2]
        if self.linearisation is None:
            means = stretch.terms[k0 + 1:k1 + 1].mean(axis=0)
            kin = np.concatenate([means[0:3] + a_hat, means[3:6], _products((rates[0] + rates[-1]) / 2)])
            return _Point(quat_to_matrix(q_mid), means[3:6], kin, rates[1:].mean(axis=0), model.umix_f,
                          -model.h_sensor)
        tr, ks = self.linearisation.truth, slice(first + k0 + 1, first + k1 + 1)
        f = tr.specific_force[ks].mean(axis=0)
        kin = np.concatenate([tr.angular_accel[ks].mean(axis=0), f,
                              _products((tr.angular_rate[first + k0] + tr.angular_rate[first + k1]) / 2)])
        umix, c = self.linearisation.unmixing, quat_to_matrix(_mid(tr.attitude[first + k0:first + k1 + 1]))
        return _Point(c, f, kin, tr.angular_rate[ks].mean(axis=0), umix[0:6], umix[obs])

    def _reported(self, p: np.ndarray, v: np.ndarray, p_rel: np.ndarray) -> np.ndarray:
        """The covariance (12, 12) of the standard errors [δp, δv, φ, δω] the outputs report: P's navigation block,
        or for the invariant errors :func:`~gfnav.filter.model.standard_covariance` at the output's v (m/s) and
        p − o (m)."""
        return p[:NAV_DIM, :NAV_DIM] if self.error_definition == "standard" else standard_covariance(p, v, p_rel)

    def _correct(self, out: Outputs, rows: slice, x: np.ndarray, sigma: np.ndarray, origin: np.ndarray) -> None:
        """Output rows ``rows``: the nominal there corrected by the error-state mean x (for the invariant errors
        exp(−ξ̂) X̂, positions relative to ``origin``), σ ``sigma`` (9,)."""
        if self.error_definition == "standard":
            _correct(out, rows, x, sigma)
            return
        out.q[rows], out.v[rows], p_rel = invariant_correction(out.q[rows], out.v[rows], out.p[rows] - origin,
                                                               x[:PVA_DIM])
        out.p[rows] = origin + p_rel
        out.w[rows] -= x[ErrorState.rate]
        out.sigma[rows] = sigma

    @staticmethod
    def _propagate(x: np.ndarray, p: np.ndarray, f: np.ndarray, ell: np.ndarray, model: StretchModel,
                   t_len: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x ← Φ x, P ← Φ P Φᵀ + Q_d over one interval of the continuous model F, L, in place.  Returns
        Φ = expm(F T) (dim, dim) and the noise integrals of :func:`_noise_integrals`."""
        phi = expm(f * t_len)
        qd = np.zeros_like(p)
        nav = slice(0, NAV_DIM)
        qd[nav, nav] = _van_loan(f[nav, nav], ell[nav] @ model.qc @ ell[nav].T, t_len)
        qd[NAV_DIM:, NAV_DIM:] = np.diag(model.rw_var * t_len)  # random walks: their rate × T on the diagonal
        x[:] = phi @ x
        p_new = phi @ p @ phi.T + qd
        p[:] = 0.5 * (p_new + p_new.T)
        return phi, *_noise_integrals(f[nav, nav], ell[nav], t_len)

    def _centripetal(self, x: np.ndarray, p: np.ndarray, stretch: Stretch, model: StretchModel, state: ErrorState,
                     point: _Point, phi: np.ndarray, sens: np.ndarray, integral: np.ndarray, weighted: np.ndarray,
                     rates: np.ndarray, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """The centripetal update of the interval k0 … k1: the new x, P, the NIS and whether the gate accepted it.

        z = the interval mean of the observed unmixed products, h(ω̂) = the mean of the nominal's ω̂ₐω̂_b;
        ν = z − h(ω̂) ∓ Cov(δω̄)_ab − H x (− at the filter's own point, + at the truth), R = R_w / n + the
        quadratic's moments + the terms of the interval-mean rate; the noise shares the samples with the
        process noise: E[e vᵀ] = (h/T) ∫ e^{Fτ} L dτ · cov([ω̇, f], w), less E[e ξᵀ] H_ωᵀ.
        """
        pairs, count = model.pairs[:, :2], k1 - k0
        t_len, h = stretch.t[k1] - stretch.t[k0], stretch.t[k0 + 1] - stretch.t[k0]
        hh = centripetal_jacobian(point.rate, pairs, point.rows_obs, sens, state, phi[state.rate])
        h_w = hh[:, state.rate]
        pw = mean_rate_covariance(p[state.rate, state.rate], model.qc[0:3, 0:3], t_len)
        a, b = pairs[:, 0], pairs[:, 1]
        measured = stretch.terms[k0 + 1:k1 + 1, 6 + model.pairs[:, 2]].mean(axis=0)
        predicted = (rates[1:, a] * rates[1:, b]).mean(axis=0)
        second_order = pw[a, b] if self.linearisation is None else -pw[a, b]
        nu = measured - predicted - second_order - hh @ x
        moments = pw[np.ix_(a, a)] * pw[np.ix_(b, b)] + pw[np.ix_(a, b)] * pw[np.ix_(b, a)]
        m_cross = h / t_len * integral @ model.cross_uw  # E[e vᵀ] (12, m), navigation frame
        xi_cross = weighted / t_len @ model.qc[:, 0:3]  # E[e ξᵀ] (12, 3), ξ = ∫ n_ω̇(s) s/T ds
        hm = h_w @ m_cross[state.rate]  # H_ω E[ξ vᵀ] = ½ H_ω M_ω (the weight s/T averages ½)
        r = model.r_w / count + moments + h_w @ (model.qc[0:3, 0:3] * t_len / 3) @ h_w.T - 0.5 * (hm + hm.T)
        cross = np.zeros((state.dim, len(pairs)))
        cross[:NAV_DIM] = m_cross - xi_cross @ h_w.T
        x_new, p_new, nis, _std, _ok = joseph_update(x, p, nu, hh, r, cross=cross, frozen=~model.active)
        if nis > model.threshold:
            return x, p, nis, False
        return x_new, p_new, nis, True


def _correct(out: Outputs, rows: slice, x: np.ndarray, sigma: np.ndarray) -> None:
    """Output rows ``rows``: the nominal there corrected by the error-state mean x, σ ``sigma`` (9,)."""
    out.q[rows] = quat_multiply(quat_from_rotvec(-x[ErrorState.attitude]), out.q[rows])
    out.p[rows] -= x[ErrorState.position]
    out.v[rows] -= x[ErrorState.velocity]
    out.w[rows] -= x[ErrorState.rate]
    out.sigma[rows] = sigma
