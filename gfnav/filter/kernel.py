"""The EKF's per-interval loop, compiled with numba (one call of :func:`propagate_stretch` per stretch).

Every covariance interval j of a stretch between resets, in three steps:

1. interval mechanization — :func:`mechanize_interval`: the nominal q, v, p advance sample by
   sample with the open loop's :func:`gfnav.strapdown.mechanize_step`, ω with the measured ω̇;
   the interval means of the terms; :func:`correct_outputs` the per-sample outputs (nominal
   minus the error-state mean);
2. covariance propagation — :func:`sensitivities` of the per-sensor errors,
   :func:`transition_rows` (Φ's top rows and Q_d from the body-frame blocks of
   :func:`interval_blocks`, rotated to the navigation frame) and :func:`propagate_covariance`
   (x and P in blocks, Φ = [[Φ_nn, Φ_ns], [0, I]]: P_ss gets just the sensor random walks);
   x's velocity and position gain the second-order mean of the attitude error
   (:func:`attitude_mean_drift`, with P_φφ + x_φx_φᵀ at the interval's start);
3. centripetal update — :func:`centripetal_measurement` (H, ν, R), the noise terms of the
   interval-mean rate and :func:`gfnav.filter.kalman.cholesky_update`;

then the interval's last output, δω folded into ω and δa into â.  With the right-invariant errors
(``numerics.error_definition = "invariant"``, :class:`CompiledPropagator`) the same loop runs with the invariant
couplings in :func:`interval_blocks`, :func:`invariant_mean_drift` instead of :func:`attitude_mean_drift`, and the
outputs and their σ of :func:`correct_outputs` and :func:`reported_covariance`.  The steps take arrays and are inlined
(``inline="always"``): every array passed to a compiled call, or read from a named tuple,
costs a reference count, which measured a few per cent per step at 10 samples an interval.

The model is the readable one of :mod:`gfnav.filter.model` (the tests compare both); the
navigation offsets of :mod:`gfnav.filter.error_state` are compile-time constants, the per-sensor
blocks come as offsets and affine sensitivity maps (:class:`StretchModel`), so the kernel has no
code per sensor-error kind.

Why compiled: each interval is a few dozen small matrix operations whose inputs depend on
the previous interval's update (ω feeds Φ and H), so they cannot be vectorised over time;
in numpy the loop was bound by call overhead (≈ 50 µs per interval against ≈ 10 µs
compiled, see README "EKF speed").  Functions are cached on disk (``cache=True``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from gfnav.filter.error_state import ATT, ERROR_DEFINITIONS, NAV_DIM, POS, PVA_DIM, RATE, VEL
from gfnav.filter.kalman import OK, cholesky_update
from gfnav.strapdown import hamilton, mechanize_step, rotate, rotation_step

__all__ = ["CompiledPropagator", "IntervalLog", "Nominal", "Outputs", "SmootherLog", "Stretch", "StretchModel",
           "attitude_mean_drift", "centripetal_measurement", "correct_outputs", "interval_blocks",
           "invariant_mean_drift", "log_products", "mechanize_interval", "propagate_covariance", "propagate_stretch",
           "reported_covariance", "sensitivities", "transition_rows"]

_jit = numba.njit(cache=True, nogil=True)
#: Time numba takes to compile :func:`propagate_stretch` (s; measured on the 2-core machine, issue 13).
COMPILE_SECONDS = 27.0
_inline = numba.njit(cache=True, nogil=True, inline="always")

#: 4-point Gauss–Legendre nodes and weights on [−1, 1] (numpy.polynomial.legendre.leggauss(4)).
_GL4_NODES = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GL4_WEIGHTS = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])
#: Interval means kept per interval: the 12 terms, the 6 products ΔJ_a ΔJ_b and ΔJ (3).
_N_MEANS = 12 + 6 + 3


class Nominal(NamedTuple):
    """Nominal state, updated in place: attitude q (4,) body→navigation, body rate ω (3,), v, p (3,) navigation,
    and â (3,) rad/s², the angular acceleration the rate integrates on the components the array cannot sense
    (zero on the others, whose ω̇ comes from the outputs)."""

    q: np.ndarray
    w: np.ndarray
    v: np.ndarray
    p: np.ndarray
    a: np.ndarray


class Stretch(NamedTuple):
    """The samples of one stretch (S+1 of them, the first the previous stretch's last).

    ``t`` (S+1,) s; ``terms`` (S+1, 12) = [ω̇, f, ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃] of the compensated
    outputs (ω̇ = 0 where the array cannot sense it); ``epochs`` (J+1,) local sample indices of the
    covariance epochs (epochs[0] = 0, epochs[J] = S); ``gravity`` (3,) m/s², navigation frame; ``origin`` (3,) m
    the origin o of the invariant errors' positions (the nominal position at the stretch's start; unused by the
    standard errors).
    """

    t: np.ndarray
    terms: np.ndarray
    epochs: np.ndarray
    gravity: np.ndarray
    origin: np.ndarray


class StretchModel(NamedTuple):
    """Noise, sensitivities and update settings, constant over a stretch (m observed quadratic terms).

    ``qc`` (6, 6) PSD of the [ω̇, f] noise; ``cross_uw`` (6, m) its per-sample covariance with the
    quadratic-term noise; ``umix_f`` (6, N) the [ω̇, f] rows of the unmixing; ``sens_map`` (K, N, 13)
    and ``sens_offsets`` (K,) the affine sensitivity maps (g = map · [x, 1], see
    :func:`gfnav.filter.model.sensitivity_map`) and state offsets (−1: not estimated) of the K blocks
    of :data:`gfnav.filter.error_state.SENSOR_BLOCKS`; ``h_sensor`` (m, N) = −unmixing rows of the
    observed terms; ``r_w`` (m, m) their per-sample noise; ``pairs`` (m, 3) int: the rate components
    (a, b) of each product ωₐω_b and its index in [ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃]; ``rw_var``
    (dim − 12,) random-walk variance rates of the sensor states (per s); ``active`` (dim,) False for
    consider states; ``threshold`` the NIS gate of the centripetal update; ``accel_axes`` (A,) int the rate
    components with an angular-acceleration state (the last A states); ``leak`` (12, L) the leak into the
    terms of the L unsensed products ωₐω_b, components ``leak_pairs`` (L, 2) int
    (:func:`gfnav.filter.model.unsensed_leakage`), removed sample by sample with the nominal rate.
    """

    qc: np.ndarray
    cross_uw: np.ndarray
    umix_f: np.ndarray
    sens_map: np.ndarray
    sens_offsets: np.ndarray
    h_sensor: np.ndarray
    r_w: np.ndarray
    pairs: np.ndarray
    rw_var: np.ndarray
    active: np.ndarray
    threshold: float
    accel_axes: np.ndarray
    leak: np.ndarray
    leak_pairs: np.ndarray


class Outputs(NamedTuple):
    """Per-sample outputs, rows 1..S of the stretch: nominal minus the error-state mean, σ (9,) of δp, δv, φ."""

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    w: np.ndarray
    sigma: np.ndarray


class IntervalLog(NamedTuple):
    """Per interval: P[:12, :12] of [δp, δv, φ, δω] at its end (J, 12, 12), centripetal NIS (J,), gate decision
    (J,), the nominal [p, v, q, ω] at its end before δω is folded in (J, 13), and the interval means of the
    observed products ωₐω_b (J, m, see :class:`StretchModel` ``pairs``): measured (the terms) and predicted (the
    output rate, after the update at the interval's end)."""

    cov_end: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    nominal_end: np.ndarray
    products_measured: np.ndarray
    products_predicted: np.ndarray


class SmootherLog(NamedTuple):
    """For the smoother, per interval (or 0 rows when not kept): Φ's top rows (J, 12, dim), the predicted
    x (J, dim), P (J, dim, dim) and the updated x, P."""

    phi: np.ndarray
    x_pred: np.ndarray
    p_pred: np.ndarray
    x_post: np.ndarray
    p_post: np.ndarray


@_jit
def _skew(f: np.ndarray) -> tuple:
    """[f]× as nested tuples (rows)."""
    return ((0.0, -f[2], f[1]), (f[2], 0.0, -f[0]), (-f[1], f[0], 0.0))


@_jit
def _noise_input(tau: float, coupling: np.ndarray, mean: bool, a: np.ndarray) -> None:
    """a ← A(τ) (12, 6) with e^{Fτ} L = D A(τ) (columns: ω̇ noise, f noise); with ``mean``, ∫₀^τ A / τ.

    ``coupling`` (3, 3) the body-frame couplings of :func:`interval_blocks`."""
    t1, t2, t3 = (tau / 2, tau * tau / 6, tau**3 / 24) if mean else (tau, tau * tau / 2, tau**3 / 6)
    a[:, :] = 0.0
    for i in range(3):
        a[VEL + i, 3 + i] = a[RATE + i, i] = 1.0
        a[POS + i, 3 + i] = a[ATT + i, i] = t1
    # rows of δv and δp against the ω̇ noise: [b_v]× τ − [a]× τ²/2 and [b_p]× τ + [b_v]× τ²/2 − [a]× τ³/6
    skew_a, skew_v, skew_p = _skew(coupling[0]), _skew(coupling[1]), _skew(coupling[2])
    for i in range(3):
        for k in range(3):
            a[VEL + i, k] = -skew_a[i][k] * t2 + skew_v[i][k] * t1
            a[POS + i, k] = -skew_a[i][k] * t3 + (skew_p[i][k] * t1 + skew_v[i][k] * t2)


@_jit
def interval_blocks(t_len: float, coupling: np.ndarray, qc: np.ndarray, cross_uw: np.ndarray, dt_sample: float,
                    phi: np.ndarray, e: np.ndarray, qd: np.ndarray, mc: np.ndarray) -> None:
    """Body-frame Φ_nn (12,12), E (12,6) with Φ_ns = D E B, Q_d (12,12) and M (12,m) of one interval.

    Rows/columns [δp, δv, φ, δω], rotated later by D = diag(C, C, C, I).  ``coupling`` (3, 3) the body-frame
    vectors (a, b_v, b_p) of F_vφ = −[a]×, F_vω = [b_v]×, F_pω = [b_p]×: (f̄, 0, 0) for the standard errors
    (f̄ the interval-mean specific force), (−Cᵀg, Cᵀv̂, Cᵀ(p̂ − o)) for the invariant ones
    (:func:`gfnav.filter.model.invariant_error_model`).  ``qc`` (6,6) the PSD of the [ω̇, f] noise,
    ``cross_uw`` (6,m) its per-sample covariance with the quadratic-term noise, ``dt_sample`` the sample step.
    The navigation block of F is nilpotent (p ← v ← φ ← ω, p, v ← ω; F⁴ = 0), so Φ and E are exact polynomials
    in T; A(τ) is of degree 3, so 4-point Gauss–Legendre integrates Q_d = ∫ A qc Aᵀ dτ exactly (equal to Van
    Loan's result).
    """
    tt = t_len
    skew_a, skew_v, skew_p = _skew(coupling[0]), _skew(coupling[1]), _skew(coupling[2])
    phi[:, :] = 0.0
    e[:, :] = 0.0
    for i in range(NAV_DIM):
        phi[i, i] = 1.0
    for i in range(3):
        phi[POS + i, VEL + i] = phi[ATT + i, RATE + i] = tt
        e[POS + i, 3 + i] = e[ATT + i, i] = -tt * tt / 2
        e[VEL + i, 3 + i] = e[RATE + i, i] = -tt
        for k in range(3):
            sk, sv, sp = skew_a[i][k], skew_v[i][k], skew_p[i][k]
            phi[POS + i, ATT + k] = -sk * tt**2 / 2
            phi[POS + i, RATE + k] = -sk * tt**3 / 6 + (sp * tt + sv * tt**2 / 2)
            phi[VEL + i, ATT + k] = -sk * tt
            phi[VEL + i, RATE + k] = -sk * tt**2 / 2 + sv * tt
            e[POS + i, k] = sk * tt**4 / 24 - (sp * tt**2 / 2 + sv * tt**3 / 6)
            e[VEL + i, k] = sk * tt**3 / 6 - sv * tt**2 / 2
    a, aq = np.empty((NAV_DIM, 6)), np.empty((NAV_DIM, 6))
    qd[:, :] = 0.0
    for g in range(4):
        _noise_input(0.5 * (1.0 + _GL4_NODES[g]) * tt, coupling, False, a)
        wg = 0.5 * _GL4_WEIGHTS[g] * tt
        for i in range(NAV_DIM):
            for k in range(6):
                v = 0.0
                for c in range(6):
                    v += a[i, c] * qc[c, k]
                aq[i, k] = v * wg
        for i in range(NAV_DIM):
            for k in range(i, NAV_DIM):
                v = 0.0
                for c in range(6):
                    v += aq[i, c] * a[k, c]
                qd[i, k] += v
    for i in range(NAV_DIM):
        for k in range(i):
            qd[i, k] = qd[k, i]
    if mc.shape[1] > 0:
        _noise_input(tt, coupling, True, a)
        mc[:, :] = np.dot(a, cross_uw) * dt_sample


@_jit
def _quat_matrix(q: np.ndarray, c: np.ndarray) -> None:
    """c ← body→navigation matrix of the unit quaternion q."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    c[0, 0], c[0, 1], c[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    c[1, 0], c[1, 1], c[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    c[2, 0], c[2, 1], c[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@_inline
def _error_quaternion(x: np.ndarray) -> tuple[float, float, float, float]:
    """exp(−φ) for the attitude error φ (rad) of the error state x: removes it from a nominal attitude."""
    q_err = np.array([1.0, 0.0, 0.0, 0.0])
    rotation_step(q_err, -x[ATT], -x[ATT + 1], -x[ATT + 2])
    return q_err[0], q_err[1], q_err[2], q_err[3]


@_jit
def _rotate_blocks(c: np.ndarray, a: np.ndarray, out: np.ndarray, right: bool) -> None:
    """out ← D a (and Dᵀ on the right when ``right``), D = diag(C, C, C, I) on 12 rows (and columns)."""
    rows, cols = a.shape
    tmp = np.empty((rows, cols))
    for bi in range(4):
        r0 = 3 * bi
        for i in range(3):
            for col in range(cols):
                if r0 == RATE:
                    tmp[r0 + i, col] = a[r0 + i, col]
                else:
                    tmp[r0 + i, col] = c[i, 0] * a[r0, col] + c[i, 1] * a[r0 + 1, col] + c[i, 2] * a[r0 + 2, col]
    if not right:
        out[:, :] = tmp
        return
    for row in range(rows):
        for bj in range(4):
            c0 = 3 * bj
            for j in range(3):
                if c0 == RATE:
                    out[row, c0 + j] = tmp[row, c0 + j]
                else:
                    out[row, c0 + j] = (tmp[row, c0] * c[j, 0] + tmp[row, c0 + 1] * c[j, 1]
                                        + tmp[row, c0 + 2] * c[j, 2])


@_inline
def _remove_leak(terms: np.ndarray, k: int, w: np.ndarray, leak: np.ndarray, leak_pairs: np.ndarray) -> None:
    """terms[k] −= leak · [w_a w_b for each unsensed product (a, b)] (see :class:`StretchModel`)."""
    for u in range(leak_pairs.shape[0]):
        prod = w[leak_pairs[u, 0]] * w[leak_pairs[u, 1]]
        for i in range(12):
            terms[k, i] -= leak[i, u] * prod


@_inline
def mechanize_interval(t: np.ndarray, terms: np.ndarray, gravity: np.ndarray, k0: int, k1: int, q: np.ndarray,
                       w: np.ndarray, a_hat: np.ndarray, v: np.ndarray, pos: np.ndarray, acc: np.ndarray,
                       w1: np.ndarray, dj: np.ndarray, means: np.ndarray, q_mid: np.ndarray, out_q: np.ndarray,
                       out_p: np.ndarray, out_v: np.ndarray, out_w: np.ndarray, leak: np.ndarray,
                       leak_pairs: np.ndarray) -> None:
    """The nominal over the samples k0+1 … k1 of one interval (see :class:`Stretch` for ``t``, ``terms``).

    Advances q, v, p (in place; ``acc`` carries C f + g from sample to sample); the rate is
    ω + ΔJ(τ), ``w`` (3,) its value at the interval start (unchanged), ΔJ the trapezoid integral of
    the measured ω̇ plus the constant ``a_hat`` (3,) of the unsensed components, and ``w1`` its value
    at the interval end (the mean ω̇ in ``means`` includes ``a_hat``).  Each sample's terms first lose the
    leak of the unsensed products (``leak``, ``leak_pairs``, see :class:`StretchModel`) at the rate of the
    sample before.  Writes the nominal of each sample to
    ``out_*`` (corrected by :func:`correct_outputs`), the interval means (21,) of the terms (12), of
    ΔJ_a ΔJ_b (6, in [ω₁², …, ω₂ω₃] order) and of ΔJ (3) to ``means``, ΔJ at the end to ``dj`` and
    the mid-interval attitude to ``q_mid``.
    """
    count = k1 - k0
    means[:] = 0.0
    dj[:] = 0.0
    q_mid[:] = q
    w0, f1 = np.empty(3), np.empty(3)
    for i in range(3):
        w1[i] = w[i]
    for k in range(k0 + 1, k1 + 1):
        h = t[k] - t[k - 1]
        _remove_leak(terms, k, w1, leak, leak_pairs)
        for i in range(3):
            dj[i] += h * ((terms[k - 1, i] + terms[k, i]) / 2 + a_hat[i])
            w0[i] = w1[i]
            w1[i] = w[i] + dj[i]
            f1[i] = terms[k, 3 + i]  # a copy, cheaper than a view (a reference count) per sample
        mechanize_step(h, w0, w1, f1, gravity, q, v, pos, acc)
        for i in range(12):
            means[i] += terms[k, i]
        means[12] += dj[0] * dj[0]
        means[13] += dj[1] * dj[1]
        means[14] += dj[2] * dj[2]
        means[15] += dj[0] * dj[1]
        means[16] += dj[0] * dj[2]
        means[17] += dj[1] * dj[2]
        for i in range(3):
            means[18 + i] += dj[i]
        if 2 * (k - k0) == count:
            q_mid[:] = q
        elif 2 * (k - k0) == count + 1:  # odd count: between the two middle samples
            q_mid += q
            q_mid /= math.sqrt(q_mid[0] ** 2 + q_mid[1] ** 2 + q_mid[2] ** 2 + q_mid[3] ** 2)
        elif 2 * (k - k0) == count - 1:
            q_mid[:] = q
        for i in range(4):
            out_q[k, i] = q[i]
        for i in range(3):
            out_p[k, i] = pos[i]
            out_v[k, i] = v[i]
            out_w[k, i] = w1[i]
    means /= count
    for i in range(3):
        means[i] += a_hat[i]


@_inline
def _left_jacobian_apply(x: np.ndarray, block: int, out: np.ndarray) -> None:
    """``out`` (3,) ← J(φ) x[block:block+3], J the left Jacobian of SO(3) at the attitude error φ of x
    (:func:`gfnav.filter.model.so3_left_jacobian`: J ξ = ξ + α φ × ξ + β φ × (φ × ξ))."""
    f0, f1, f2 = x[ATT], x[ATT + 1], x[ATT + 2]
    theta = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if theta < 1e-5:  # the series to O(θ²), as the model's
        alpha, beta = 0.5, 1.0 / 6.0
    else:
        alpha, beta = (1 - math.cos(theta)) / theta**2, (theta - math.sin(theta)) / theta**3
    e0, e1, e2 = x[block], x[block + 1], x[block + 2]
    c0, c1, c2 = f1 * e2 - f2 * e1, f2 * e0 - f0 * e2, f0 * e1 - f1 * e0
    out[0] = e0 + alpha * c0 + beta * (f1 * c2 - f2 * c1)
    out[1] = e1 + alpha * c1 + beta * (f2 * c0 - f0 * c2)
    out[2] = e2 + alpha * c2 + beta * (f0 * c1 - f1 * c0)


@_inline
def correct_outputs(r0: int, r1: int, x: np.ndarray, sigma: np.ndarray, invariant: bool, origin: np.ndarray,
                    back: np.ndarray, j_xi: np.ndarray, out_q: np.ndarray, out_p: np.ndarray, out_v: np.ndarray,
                    out_w: np.ndarray, out_sig: np.ndarray) -> None:
    """Rows r0 … r1−1 of the outputs: the nominal there corrected by the error-state mean x, σ ``sigma`` (9,).

    q ← exp(−φ̂) ⊗ q and ω −= δω̂; p −= δp̂, v −= δv̂ for the standard errors, for the ``invariant`` ones
    exp(−ξ̂) X̂ (:func:`gfnav.filter.model.invariant_correction`): v ← exp(−[φ̂]×)(v − J ξ̂_v),
    p ← o + exp(−[φ̂]×)(p − o − J ξ̂_p), o = ``origin``; ``back`` (3, 3) and ``j_xi`` (2, 3) their work space.
    """
    ew, ex, ey, ez = _error_quaternion(x)
    if invariant:
        _quat_matrix(np.array([ew, ex, ey, ez]), back)  # exp(−[φ̂]×)
        _left_jacobian_apply(x, VEL, j_xi[0])
        _left_jacobian_apply(x, POS, j_xi[1])
    for k in range(r0, r1):
        qw, qx, qy, qz = out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3]
        out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3] = hamilton(ew, ex, ey, ez, qw, qx, qy, qz)
        if invariant:
            v0, v1, v2 = out_v[k, 0] - j_xi[0, 0], out_v[k, 1] - j_xi[0, 1], out_v[k, 2] - j_xi[0, 2]
            p0 = out_p[k, 0] - origin[0] - j_xi[1, 0]
            p1 = out_p[k, 1] - origin[1] - j_xi[1, 1]
            p2 = out_p[k, 2] - origin[2] - j_xi[1, 2]
            for i in range(3):
                out_v[k, i] = back[i, 0] * v0 + back[i, 1] * v1 + back[i, 2] * v2
                out_p[k, i] = origin[i] + (back[i, 0] * p0 + back[i, 1] * p1 + back[i, 2] * p2)
        else:
            for i in range(3):
                out_p[k, i] = out_p[k, i] - x[POS + i]
                out_v[k, i] = out_v[k, i] - x[VEL + i]
        for i in range(3):
            out_w[k, i] = out_w[k, i] - x[RATE + i]
        for i in range(PVA_DIM):
            out_sig[k, i] = sigma[i]


@_inline
def reported_covariance(p: np.ndarray, invariant: bool, v: np.ndarray, p_rel: np.ndarray, cov: np.ndarray) -> None:
    """``cov`` (12, 12) ← the covariance of the standard errors [δp, δv, φ, δω] the outputs report: P's navigation
    block, or for the ``invariant`` errors T P Tᵀ (:func:`gfnav.filter.model.standard_covariance`: T = I but
    T_pφ = −[p̂ − o]×, T_vφ = −[v̂]×) at the output's ``v`` (m/s) and ``p_rel`` = p̂ − o (m)."""
    if not invariant:
        for i in range(NAV_DIM):
            for k in range(NAV_DIM):
                cov[i, k] = p[i, k]
        return
    t_map = np.eye(NAV_DIM)
    skew_p, skew_v = _skew(p_rel), _skew(v)
    for i in range(3):
        for k in range(3):
            t_map[POS + i, ATT + k] = -skew_p[i][k]
            t_map[VEL + i, ATT + k] = -skew_v[i][k]
    cov[:, :] = np.dot(np.dot(t_map, np.ascontiguousarray(p[:NAV_DIM, :NAV_DIM])), np.ascontiguousarray(t_map.T))


@_inline
def _nominal_means(k0: int, k1: int, origin: np.ndarray, out_v: np.ndarray, out_p: np.ndarray, v_mid: np.ndarray,
                   rel_mid: np.ndarray) -> None:
    """``v_mid`` (3,) m/s and ``rel_mid`` (3,) m ← the means of the nominal v̂ and p̂ − o over the samples k0+1 … k1
    (the uncorrected outputs of :func:`mechanize_interval`)."""
    v_mid[:] = 0.0
    rel_mid[:] = 0.0
    for k in range(k0 + 1, k1 + 1):
        for i in range(3):
            v_mid[i] += out_v[k, i]
            rel_mid[i] += out_p[k, i] - origin[i]
    v_mid /= k1 - k0
    rel_mid /= k1 - k0


@_inline
def sensitivities(sens_map: np.ndarray, w: np.ndarray, dj: np.ndarray, means: np.ndarray, sens: np.ndarray) -> None:
    """``sens`` (K, N) ← the per-sensor sensitivities (``sens_map``, see :class:`StretchModel`) at the
    interval-mean [ω̇, f] and the mid-interval rate ω + ΔJ/2."""
    x1 = np.empty(13)  # [kinematic vector, 1]
    wm0, wm1, wm2 = w[0] + 0.5 * dj[0], w[1] + 0.5 * dj[1], w[2] + 0.5 * dj[2]
    for i in range(6):
        x1[i] = means[i]
    x1[6], x1[7], x1[8] = wm0 * wm0, wm1 * wm1, wm2 * wm2
    x1[9], x1[10], x1[11] = wm0 * wm1, wm0 * wm2, wm1 * wm2
    x1[12] = 1.0
    for b in range(sens_map.shape[0]):
        for s in range(sens_map.shape[1]):
            val = 0.0
            for i in range(13):
                val += sens_map[b, s, i] * x1[i]
            sens[b, s] = val


@_inline
def transition_rows(t_len: float, dt_sample: float, coupling: np.ndarray, c: np.ndarray, qc: np.ndarray,
                    cross_uw: np.ndarray, umix_f: np.ndarray, sens: np.ndarray, offsets: np.ndarray,
                    accel_axes: np.ndarray, phi_top: np.ndarray, qd: np.ndarray, mcross: np.ndarray) -> None:
    """Φ's top rows ``phi_top`` (12, dim), Q_d ``qd`` (12, 12) and the body-frame noise cross-covariance
    ``mcross`` (12, m) of one interval, C = ``c`` the mid-interval attitude, ``coupling`` (3, 3) as in
    :func:`interval_blocks`.

    Φ_top = [D Φ_nn Dᵀ, (D E umix_f)·diag(g_k) at the offset of each estimated block k, −D E[:, c] for
    each angular-acceleration state (the last ones, components c = ``accel_axes``)] with
    D = diag(C, C, C, I) and the blocks of :func:`interval_blocks`; Q_d = D Q_d,body Dᵀ.  The δa column is
    the response to a constant ω̇ input error (E is the response to −δu).
    """
    phib, emat, qdb = np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, 6)), np.empty((NAV_DIM, NAV_DIM))
    phi_nn, b_rows = np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, umix_f.shape[1]))
    interval_blocks(t_len, coupling, qc, cross_uw, dt_sample, phib, emat, qdb, mcross)
    _rotate_blocks(c, phib, phi_nn, True)
    _rotate_blocks(c, np.dot(emat, umix_f), b_rows, False)
    _rotate_blocks(c, qdb, qd, True)
    a0 = phi_top.shape[1] - len(accel_axes)
    if len(accel_axes) > 0:
        de = np.empty((NAV_DIM, 6))
        _rotate_blocks(c, emat, de, False)
        for i in range(NAV_DIM):
            for ja in range(len(accel_axes)):
                phi_top[i, a0 + ja] = -de[i, accel_axes[ja]]
    for i in range(NAV_DIM):
        for k in range(NAV_DIM):
            phi_top[i, k] = phi_nn[i, k]
        for b in range(len(offsets)):
            off = offsets[b]
            if off >= 0:
                for s in range(sens.shape[1]):
                    phi_top[i, off + s] = b_rows[i, s] * sens[b, s]


@_inline
def attitude_mean_drift(p: np.ndarray, x: np.ndarray, c: np.ndarray, fbar: np.ndarray, drift: np.ndarray) -> None:
    """``drift`` (3,) m/s² ← −½ (S − tr(S) I) C f̄ with S = E[φφᵀ] = P_φφ + x_φ x_φᵀ, the second-order mean of the
    velocity error rate (:func:`gfnav.filter.model.attitude_mean_drift`)."""
    cf = np.dot(c, fbar)
    trace = 0.0
    for i in range(3):
        trace += p[ATT + i, ATT + i] + x[ATT + i] * x[ATT + i]
    for i in range(3):
        val = -trace * cf[i]
        for k in range(3):
            val += (p[ATT + i, ATT + k] + x[ATT + i] * x[ATT + k]) * cf[k]
        drift[i] = -0.5 * val


@_inline
def _rate_moment(p: np.ndarray, x: np.ndarray, c: np.ndarray, block: int, moment: np.ndarray) -> None:
    """``moment`` (3, 3) ← C E[δω bᵀ] = C (P + x xᵀ)_{ω, b} of the rate error against the block b at ``block``."""
    for i in range(3):
        for k in range(3):
            val = 0.0
            for c_i in range(3):
                val += c[i, c_i] * (p[RATE + c_i, block + k] + x[RATE + c_i] * x[block + k])
            moment[i, k] = val


@_inline
def invariant_mean_drift(p: np.ndarray, x: np.ndarray, q: np.ndarray, v: np.ndarray, p_rel: np.ndarray,
                         drift_p: np.ndarray, drift_v: np.ndarray) -> None:
    """``drift_p`` (3,) m/s and ``drift_v`` (3,) m/s² ← the means of the rate error's second-order terms of ξ̇_p and
    ξ̇_v (:func:`gfnav.filter.model.invariant_second_order_mean`) over P + x xᵀ, at the nominal attitude ``q``,
    velocity ``v`` (m/s) and position ``p_rel`` = p̂ − o (m): with M_ab = Ĉ E[δω bᵀ],
    ½ (ε_ijk (M_ab)_jk) + ½ (M_aφ r − tr(M_aφ) r) for (b, r) = (ξ_p, p̂ − o) and (ξ_v, v̂)."""
    c, m_att, m_b = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    _quat_matrix(q, c)
    _rate_moment(p, x, c, ATT, m_att)
    trace = m_att[0, 0] + m_att[1, 1] + m_att[2, 2]
    for block, ref, drift in ((POS, p_rel, drift_p), (VEL, v, drift_v)):
        _rate_moment(p, x, c, block, m_b)
        drift[0] = 0.5 * (m_b[1, 2] - m_b[2, 1])
        drift[1] = 0.5 * (m_b[2, 0] - m_b[0, 2])
        drift[2] = 0.5 * (m_b[0, 1] - m_b[1, 0])
        for i in range(3):
            drift[i] += 0.5 * (m_att[i, 0] * ref[0] + m_att[i, 1] * ref[1] + m_att[i, 2] * ref[2] - trace * ref[i])


@_inline
def propagate_covariance(phi_top: np.ndarray, qd: np.ndarray, rw_var: np.ndarray, t_len: float, x: np.ndarray,
                         p: np.ndarray) -> None:
    """x ← Φ x, P ← Φ P Φᵀ + Q_d in place, in blocks: Φ = [[Φ_top], [0, I]], so P_ss gains only the
    sensor random walks (``rw_var`` (dim − 12,) variance rates per s) over ``t_len``."""
    dim = p.shape[0]
    top = np.dot(phi_top, p)  # [Φ_nn P_nn + Φ_ns P_sn, Φ_nn P_ns + Φ_ns P_ss]
    pnn = np.dot(top, np.ascontiguousarray(phi_top.T))
    for i in range(NAV_DIM):
        for k in range(i, NAV_DIM):
            val = 0.5 * (pnn[i, k] + pnn[k, i]) + 0.5 * (qd[i, k] + qd[k, i])
            p[i, k] = val
            p[k, i] = val
        for c in range(NAV_DIM, dim):
            p[i, c] = top[i, c]
            p[c, i] = top[i, c]
    for s in range(dim - NAV_DIM):
        p[NAV_DIM + s, NAV_DIM + s] += rw_var[s] * t_len
    x_top = np.empty(NAV_DIM)
    for i in range(NAV_DIM):
        val = 0.0
        for k in range(dim):
            val += phi_top[i, k] * x[k]
        x_top[i] = val
    x[:NAV_DIM] = x_top


@_inline
def centripetal_measurement(w: np.ndarray, means: np.ndarray, count: int, x: np.ndarray, p: np.ndarray,
                            pairs: np.ndarray, r_w: np.ndarray, h_sensor: np.ndarray, sens: np.ndarray,
                            offsets: np.ndarray, phi_top: np.ndarray, qc: np.ndarray, t_len: float, hh: np.ndarray,
                            nu: np.ndarray, r_eff: np.ndarray) -> None:
    """H ``hh`` (m, dim), innovation ``nu`` (m,) and noise ``r_eff`` (m, m) of the centripetal measurement.

    The measured interval mean of ωₐω_b (``pairs`` rows (a, b, term index), see :class:`StretchModel`)
    against its Gaussian expectation at the interval-mean rate ω + mean ΔJ (the ΔJ-only part moved to
    the data side); E[ωₐω_b] gains P_ab and the noise P_ac P_bd + P_ad P_bc (exact moments of a
    quadratic), so the update stays sound as ω → 0.  Those moments are of the interval-*mean* rate error
    δω̄ = δω_end − ξ: Cov(δω̄) = P_ωω − (2/3) Q_ω̇ T (``qc`` the [ω̇, f] PSD, T = ``t_len``, see
    :func:`gfnav.filter.model.mean_rate_covariance`).  H as in :func:`gfnav.filter.model.centripetal_jacobian`:
    δω̄ carries half of the interval's drift Φ_ω,c δe_c of the non-navigation states (``phi_top`` the
    interval's Φ rows), so H[:, c] −= ½ H_ω Φ_ω,c there.
    """
    dim = p.shape[0]
    m = pairs.shape[0]
    wmean, pw = np.empty(3), np.empty((3, 3))
    for i in range(3):
        wmean[i] = w[i] + means[18 + i]
        for k in range(3):
            pw[i, k] = p[RATE + i, RATE + k] - 2.0 / 3.0 * qc[i, k] * t_len
    for i in range(m):
        a, b, term = pairs[i, 0], pairs[i, 1], pairs[i, 2]
        for k in range(3):
            hh[i, RATE + k] = 0.0
        hh[i, RATE + a] -= wmean[b]
        hh[i, RATE + b] -= wmean[a]
        for k in range(NAV_DIM, dim):
            hh[i, k] = 0.0
        for blk in range(len(offsets)):
            off = offsets[blk]
            if off >= 0:
                for s in range(h_sensor.shape[1]):
                    hh[i, off + s] = h_sensor[i, s] * sens[blk, s]
        for col in range(NAV_DIM, dim):
            val = 0.0
            for k in range(3):
                val += hh[i, RATE + k] * phi_top[RATE + k, col]
            hh[i, col] -= 0.5 * val
        val = (means[6 + term] - means[12 + term] + means[18 + a] * means[18 + b]
               - wmean[a] * wmean[b] - pw[a, b])
        for k in range(RATE, dim):
            val -= hh[i, k] * x[k]
        nu[i] = val
        for k in range(m):
            c, d = pairs[k, 0], pairs[k, 1]
            r_eff[i, k] = r_w[i, k] / count + pw[a, c] * pw[b, d] + pw[a, d] * pw[b, c]


@_inline
def log_products(k0: int, k1: int, means: np.ndarray, pairs: np.ndarray, out_w: np.ndarray, measured: np.ndarray,
                 predicted: np.ndarray) -> None:
    """The interval means (m,) of the observed products ωₐω_b over the samples k0+1 … k1: ``measured`` from the
    term means (``means``, see :func:`mechanize_interval`), ``predicted`` from the output rates ``out_w``."""
    for i in range(pairs.shape[0]):
        a, b = pairs[i, 0], pairs[i, 1]
        measured[i] = means[6 + pairs[i, 2]]
        val = 0.0
        for k in range(k0 + 1, k1 + 1):
            val += out_w[k, a] * out_w[k, b]
        predicted[i] = val / (k1 - k0)


@_jit
def _mean_rate_correction(t_len: float, coupling: np.ndarray, qc: np.ndarray, hh: np.ndarray, mcross: np.ndarray,
                          r_eff: np.ndarray, xi_cross: np.ndarray, mc_eff: np.ndarray) -> None:
    """Noise terms of the centripetal measurement from seeing the interval-*mean* rate, in place.

    The measurement depends on δω averaged over the interval, δω_end − ξ with ξ = ∫₀ᵀ n(s) s/T ds
    (n the [ω̇, f] noise's ω̇ part, PSD ``qc``), while the state holds δω at the interval end.  So the
    noise v of the measurement becomes v − H_ω ξ: R gains H_ω (Q_ω̇ T/3) H_ωᵀ − H_ω E[ξvᵀ] − E[vξᵀ] H_ωᵀ
    (E[ξvᵀ] ≈ ½ M_ω, the s/T weight averaging ½ over the samples) and the cross-covariance with the
    state, M (body frame, ``mcross``), loses E[e ξᵀ] H_ωᵀ with E[e ξᵀ] = ∫₀ᵀ A(T−s) (s/T) ds qc[:, ω̇]
    (A of :func:`interval_blocks` with its ``coupling``; ∫ (T−s)^k s/T ds = T^(k+1)/((k+1)(k+2))).
    Writes ``mc_eff`` and ``xi_cross`` (12, 3) = E[e ξᵀ].
    """
    m = hh.shape[0]
    tt = t_len
    # E[e ξᵀ] = W qc[:, 0:3] with W = ∫ A(T−s) s/T ds, by rows [δp; δv; φ; δω] and columns [ω̇ noise, f noise]:
    # [−[a]× T⁴/120 + [b_v]× T³/24 + [b_p]× T²/6, I T²/6; −[a]× T³/24 + [b_v]× T²/6, I T/2; I T²/6, 0; I T/2, 0].
    skew_a, skew_v, skew_p = _skew(coupling[0]), _skew(coupling[1]), _skew(coupling[2])
    for i in range(3):
        for k in range(3):
            fq, vq, pq = 0.0, 0.0, 0.0  # (−[a]× qc[ω̇, ω̇])_ik, ([b_v]× qc[ω̇, ω̇])_ik, ([b_p]× qc[ω̇, ω̇])_ik
            for c in range(3):
                fq -= skew_a[i][c] * qc[c, k]
                vq += skew_v[i][c] * qc[c, k]
                pq += skew_p[i][c] * qc[c, k]
            xi_cross[POS + i, k] = fq * tt**4 / 120 + qc[3 + i, k] * tt * tt / 6 + (vq * tt**3 / 24 + pq * tt * tt / 6)
            xi_cross[VEL + i, k] = fq * tt**3 / 24 + qc[3 + i, k] * tt / 2 + vq * tt * tt / 6
            xi_cross[ATT + i, k] = qc[i, k] * tt * tt / 6
            xi_cross[RATE + i, k] = qc[i, k] * tt / 2
    for i in range(m):
        for k in range(m):
            val = 0.0
            for a in range(3):
                for b in range(3):
                    val += hh[i, RATE + a] * qc[a, b] * hh[k, RATE + b]
            val *= tt / 3
            for a in range(3):
                val -= 0.5 * (hh[i, RATE + a] * mcross[RATE + a, k] + hh[k, RATE + a] * mcross[RATE + a, i])
            r_eff[i, k] += val
    for r in range(NAV_DIM):
        for k in range(m):
            val = mcross[r, k]
            for a in range(3):
                val -= xi_cross[r, a] * hh[k, RATE + a]
            mc_eff[r, k] = val


@_jit
def propagate_stretch(nominal: Nominal, x: np.ndarray, p: np.ndarray, stretch: Stretch, model: StretchModel,
                      out: Outputs, log: IntervalLog, smoother: SmootherLog, invariant: bool) -> int:
    """Run one stretch between resets: ``nominal``, x and P in place, the outputs and the logs.

    Writes rows 1..S of ``out``, every interval of ``log`` and, when it has rows, of ``smoother``.  With
    ``invariant`` x and P hold the right-invariant errors (:mod:`gfnav.filter.error_state`): F of
    :func:`gfnav.filter.model.invariant_error_model` at the mid-interval attitude and the interval-mean nominal
    v̂ and p̂ − o (o = ``stretch.origin``), the mean of the rate error's second-order terms
    (:func:`invariant_mean_drift`) instead of the attitude error's, outputs exp(−ξ̂) X̂ with the σ and
    covariances of the standard errors (:func:`reported_covariance`).
    Returns :data:`gfnav.filter.kalman.OK` or ``NOT_POSITIVE_DEFINITE`` (innovation covariance).
    The named tuples are read once here: the per-interval steps take arrays (every field read of a
    named tuple costs two reference-count updates, ≈ 20 % of the run time if done per interval).
    """
    q, w, v, pos, a_hat = nominal
    t, terms, ep, gravity, origin = stretch
    (qc, cross_uw, umix_f, sens_map, offsets, h_sensor, r_w, pairs, rw_var, active, threshold, accel_axes, leak,
     leak_pairs) = model
    out_p, out_v, out_q, out_w, out_sig = out
    cov_end, nis, accepted, nominal_end, products_measured, products_predicted = log
    phi_store, x_pred, p_pred, x_post, p_post = smoother
    n_int = len(ep) - 1
    dim, m = p.shape[0], pairs.shape[0]
    a0 = dim - len(accel_axes)  # first angular-acceleration state
    store = phi_store.shape[0] > 0
    # Per-interval quantities, allocated once per stretch.
    acc, w1, dj, means, q_mid = np.empty(3), np.empty(3), np.empty(3), np.empty(_N_MEANS), np.empty(4)
    c_half, sens = np.empty((3, 3)), np.empty((sens_map.shape[0], sens_map.shape[1]))
    phi_top, qd, mcross = np.zeros((NAV_DIM, dim)), np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, m))
    hh, nu, r_eff = np.zeros((m, dim)), np.empty(m), np.empty((m, m))
    xi_cross, mc_eff, cross = np.empty((NAV_DIM, 3)), np.empty((NAV_DIM, m)), np.empty((NAV_DIM, m))
    sig_prev, drift, drift_p = np.empty(PVA_DIM), np.empty(3), np.zeros(3)
    fbar = means[3:6]  # the interval-mean specific force (a view, updated with ``means``)
    coupling = np.zeros((3, 3))  # the body-frame couplings of interval_blocks
    back, j_xi, cov = np.empty((3, 3)), np.empty((2, 3)), np.empty((NAV_DIM, NAV_DIM))  # invariant outputs
    q0, v0, rel, v_mid, rel_mid = np.empty(4), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    rel[:] = pos - origin
    reported_covariance(p, invariant, v, rel, cov)
    for i in range(PVA_DIM):
        sig_prev[i] = math.sqrt(cov[i, i])
    _remove_leak(terms, 0, w, leak, leak_pairs)
    rotate(q, terms[0, 3:6], acc)
    acc += gravity
    for j in range(n_int):
        k0, k1 = ep[j], ep[j + 1]
        if invariant:  # the nominal at the interval's start, for the second-order mean
            q0[:], v0[:], rel[:] = q, v, pos - origin
        mechanize_interval(t, terms, gravity, k0, k1, q, w, a_hat, v, pos, acc, w1, dj, means, q_mid, out_q, out_p,
                           out_v, out_w, leak, leak_pairs)
        _quat_matrix(q_mid, c_half)
        if invariant:  # F_vφ = [g]×, F_vω = [v̂]× C, F_pω = [p̂ − o]× C at the interval-mean nominal
            _nominal_means(k0, k1, origin, out_v, out_p, v_mid, rel_mid)
            for i in range(3):
                coupling[0, i] = -(c_half[0, i] * gravity[0] + c_half[1, i] * gravity[1] + c_half[2, i] * gravity[2])
                coupling[1, i] = c_half[0, i] * v_mid[0] + c_half[1, i] * v_mid[1] + c_half[2, i] * v_mid[2]
                coupling[2, i] = c_half[0, i] * rel_mid[0] + c_half[1, i] * rel_mid[1] + c_half[2, i] * rel_mid[2]
        else:  # F_vφ = −[C f̄]×
            coupling[0, :] = fbar
        correct_outputs(k0 + 1, k1, x, sig_prev, invariant, origin, back, j_xi, out_q, out_p, out_v, out_w,
                        out_sig)  # by x at the start
        sensitivities(sens_map, w, dj, means, sens)
        t_len = t[k1] - t[k0]
        transition_rows(t_len, t[k0 + 1] - t[k0], coupling, c_half, qc, cross_uw, umix_f, sens, offsets,
                        accel_axes, phi_top, qd, mcross)
        if invariant:  # at the interval's start
            invariant_mean_drift(p, x, q0, v0, rel, drift_p, drift)
        else:
            attitude_mean_drift(p, x, c_half, fbar, drift)
        propagate_covariance(phi_top, qd, rw_var, t_len, x, p)
        for i in range(3):
            x[VEL + i] += drift[i] * t_len
            x[POS + i] += drift_p[i] * t_len + 0.5 * drift[i] * t_len * t_len
        if store:
            phi_store[j] = phi_top
            x_pred[j] = x
            p_pred[j] = p
        if m > 0:
            centripetal_measurement(w, means, k1 - k0, x, p, pairs, r_w, h_sensor, sens, offsets, phi_top, qc,
                                    t_len, hh, nu, r_eff)
            _mean_rate_correction(t_len, coupling, qc, hh, mcross, r_eff, xi_cross, mc_eff)
            _rotate_blocks(c_half, mc_eff, cross, False)
            value, status = cholesky_update(x, p, nu, hh, r_eff, cross, active, threshold)
            if status != OK:
                return status
            nis[j] = value
            accepted[j] = value <= threshold
        correct_outputs(k1, k1 + 1, x, sig_prev, invariant, origin, back, j_xi, out_q, out_p, out_v, out_w,
                        out_sig)  # by the updated x, σ below
        for i in range(3):
            rel[i] = out_p[k1, i] - origin[i]
        reported_covariance(p, invariant, out_v[k1], rel, cov_end[j])
        for i in range(PVA_DIM):
            sig_prev[i] = out_sig[k1, i] = math.sqrt(cov_end[j, i, i])
        log_products(k0, k1, means, pairs, out_w, products_measured[j], products_predicted[j])
        for i in range(3):
            w[i] = w1[i]
        nominal_end[j, 0:3], nominal_end[j, 3:6], nominal_end[j, 6:10], nominal_end[j, 10:13] = pos, v, q, w
        if store:
            x_post[j] = x
            p_post[j] = p
        if j < n_int - 1:  # fold δω and δa into the nominal rate and angular acceleration
            for k in range(3):
                w[k] -= x[RATE + k]
                x[RATE + k] = 0.0
            for ja in range(len(accel_axes)):
                a_hat[accel_axes[ja]] -= x[a0 + ja]
                x[a0 + ja] = 0.0
    return OK


class CompiledPropagator:
    """:func:`propagate_stretch` as the runner's propagator, with the ``error_definition`` it runs (one of
    :data:`gfnav.filter.error_state.ERROR_DEFINITIONS`, ``numerics.error_definition``): the runner's prior, aiding
    Jacobians and reset follow it.  ``"invariant"`` has the modelled second-order mean of the rate error's terms,
    as ``ReferencePropagator(error_definition="invariant", second_order_mean=True)``."""

    def __init__(self, error_definition: str = "standard"):
        if error_definition not in ERROR_DEFINITIONS:
            raise ValueError(f"error_definition must be one of {ERROR_DEFINITIONS}, got {error_definition!r}")
        self.error_definition = error_definition

    def __call__(self, nominal: Nominal, x: np.ndarray, p: np.ndarray, stretch: Stretch, model: StretchModel,
                 out: Outputs, log: IntervalLog, smoother: SmootherLog) -> int:
        return propagate_stretch(nominal, x, p, stretch, model, out, log, smoother,
                                 self.error_definition == "invariant")
