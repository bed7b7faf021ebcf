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

then the interval's last output, δω folded into ω and δa into â.  The steps take arrays and are inlined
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

from gfnav.filter.error_state import ATT, NAV_DIM, POS, PVA_DIM, RATE, VEL
from gfnav.filter.kalman import OK, cholesky_update
from gfnav.strapdown import hamilton, mechanize_step, rotate, rotation_step

__all__ = ["IntervalLog", "Nominal", "Outputs", "SmootherLog", "Stretch", "StretchModel", "attitude_mean_drift",
           "centripetal_measurement", "correct_outputs", "interval_blocks", "log_products", "mechanize_interval",
           "propagate_covariance", "propagate_stretch", "sensitivities", "transition_rows"]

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
    covariance epochs (epochs[0] = 0, epochs[J] = S); ``gravity`` (3,) m/s², navigation frame.
    """

    t: np.ndarray
    terms: np.ndarray
    epochs: np.ndarray
    gravity: np.ndarray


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
def _noise_input(tau: float, fbar: np.ndarray, mean: bool, a: np.ndarray) -> None:
    """a ← A(τ) (12, 6) with e^{Fτ} L = D A(τ) (columns: ω̇ noise, f noise); with ``mean``, ∫₀^τ A / τ."""
    t1, t2, t3 = (tau / 2, tau * tau / 6, tau**3 / 24) if mean else (tau, tau * tau / 2, tau**3 / 6)
    a[:, :] = 0.0
    for i in range(3):
        a[VEL + i, 3 + i] = a[RATE + i, i] = 1.0
        a[POS + i, 3 + i] = a[ATT + i, i] = t1
    # −[f̄]× blocks: rows of δv (τ²/2) and δp (τ³/6) against the ω̇ noise.
    skew_f = _skew(fbar)
    for i in range(3):
        for k in range(3):
            a[VEL + i, k] = -skew_f[i][k] * t2
            a[POS + i, k] = -skew_f[i][k] * t3


@_jit
def interval_blocks(t_len: float, fbar: np.ndarray, qc: np.ndarray, cross_uw: np.ndarray, dt_sample: float,
                    phi: np.ndarray, e: np.ndarray, qd: np.ndarray, mc: np.ndarray) -> None:
    """Body-frame Φ_nn (12,12), E (12,6) with Φ_ns = D E B, Q_d (12,12) and M (12,m) of one interval.

    Rows/columns [δp, δv, φ, δω], rotated later by D = diag(C, C, C, I); ``fbar`` the interval-mean
    specific force (3,), ``qc`` (6,6) the PSD of the [ω̇, f] noise, ``cross_uw`` (6,m) its per-sample
    covariance with the quadratic-term noise, ``dt_sample`` the sample step.  The navigation block
    of F is nilpotent, so Φ and E are exact polynomials in T; A(τ) is of degree 3, so 4-point
    Gauss–Legendre integrates Q_d = ∫ A qc Aᵀ dτ exactly (equal to Van Loan's result).
    """
    tt = t_len
    skew_f = _skew(fbar)
    phi[:, :] = 0.0
    e[:, :] = 0.0
    for i in range(NAV_DIM):
        phi[i, i] = 1.0
    for i in range(3):
        phi[POS + i, VEL + i] = phi[ATT + i, RATE + i] = tt
        e[POS + i, 3 + i] = e[ATT + i, i] = -tt * tt / 2
        e[VEL + i, 3 + i] = e[RATE + i, i] = -tt
        for k in range(3):
            sk = skew_f[i][k]
            phi[POS + i, ATT + k] = -sk * tt**2 / 2
            phi[POS + i, RATE + k] = -sk * tt**3 / 6
            phi[VEL + i, ATT + k] = -sk * tt
            phi[VEL + i, RATE + k] = -sk * tt**2 / 2
            e[POS + i, k] = sk * tt**4 / 24
            e[VEL + i, k] = sk * tt**3 / 6
    a, aq = np.empty((NAV_DIM, 6)), np.empty((NAV_DIM, 6))
    qd[:, :] = 0.0
    for g in range(4):
        _noise_input(0.5 * (1.0 + _GL4_NODES[g]) * tt, fbar, False, a)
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
        _noise_input(tt, fbar, True, a)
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
def correct_outputs(r0: int, r1: int, x: np.ndarray, sigma: np.ndarray, out_q: np.ndarray, out_p: np.ndarray,
                    out_v: np.ndarray, out_w: np.ndarray, out_sig: np.ndarray) -> None:
    """Rows r0 … r1−1 of the outputs: the nominal there corrected by the error-state mean x, σ ``sigma`` (9,)."""
    ew, ex, ey, ez = _error_quaternion(x)
    for k in range(r0, r1):
        qw, qx, qy, qz = out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3]
        out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3] = hamilton(ew, ex, ey, ez, qw, qx, qy, qz)
        for i in range(3):
            out_p[k, i] = out_p[k, i] - x[POS + i]
            out_v[k, i] = out_v[k, i] - x[VEL + i]
            out_w[k, i] = out_w[k, i] - x[RATE + i]
        for i in range(PVA_DIM):
            out_sig[k, i] = sigma[i]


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
def transition_rows(t_len: float, dt_sample: float, fbar: np.ndarray, c: np.ndarray, qc: np.ndarray,
                    cross_uw: np.ndarray, umix_f: np.ndarray, sens: np.ndarray, offsets: np.ndarray,
                    accel_axes: np.ndarray, phi_top: np.ndarray, qd: np.ndarray, mcross: np.ndarray) -> None:
    """Φ's top rows ``phi_top`` (12, dim), Q_d ``qd`` (12, 12) and the body-frame noise cross-covariance
    ``mcross`` (12, m) of one interval, C = ``c`` the mid-interval attitude.

    Φ_top = [D Φ_nn Dᵀ, (D E umix_f)·diag(g_k) at the offset of each estimated block k, −D E[:, c] for
    each angular-acceleration state (the last ones, components c = ``accel_axes``)] with
    D = diag(C, C, C, I) and the blocks of :func:`interval_blocks`; Q_d = D Q_d,body Dᵀ.  The δa column is
    the response to a constant ω̇ input error (E is the response to −δu).
    """
    phib, emat, qdb = np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, 6)), np.empty((NAV_DIM, NAV_DIM))
    phi_nn, b_rows = np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, umix_f.shape[1]))
    interval_blocks(t_len, fbar, qc, cross_uw, dt_sample, phib, emat, qdb, mcross)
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
def _mean_rate_correction(t_len: float, fbar: np.ndarray, qc: np.ndarray, hh: np.ndarray, mcross: np.ndarray,
                          r_eff: np.ndarray, xi_cross: np.ndarray, mc_eff: np.ndarray) -> None:
    """Noise terms of the centripetal measurement from seeing the interval-*mean* rate, in place.

    The measurement depends on δω averaged over the interval, δω_end − ξ with ξ = ∫₀ᵀ n(s) s/T ds
    (n the [ω̇, f] noise's ω̇ part, PSD ``qc``), while the state holds δω at the interval end.  So the
    noise v of the measurement becomes v − H_ω ξ: R gains H_ω (Q_ω̇ T/3) H_ωᵀ − H_ω E[ξvᵀ] − E[vξᵀ] H_ωᵀ
    (E[ξvᵀ] ≈ ½ M_ω, the s/T weight averaging ½ over the samples) and the cross-covariance with the
    state, M (body frame, ``mcross``), loses E[e ξᵀ] H_ωᵀ with E[e ξᵀ] = ∫₀ᵀ A(T−s) (s/T) ds qc[:, ω̇]
    (A of :func:`interval_blocks`, ``fbar`` the mean specific force; ∫ (T−s)^k s/T ds = T^(k+1)/((k+1)(k+2))).
    Writes ``mc_eff`` and ``xi_cross`` (12, 3) = E[e ξᵀ].
    """
    m = hh.shape[0]
    tt = t_len
    # E[e ξᵀ] = W qc[:, 0:3] with W = ∫ A(T−s) s/T ds, by rows [δp; δv; φ; δω] and columns [ω̇ noise, f noise]:
    # [−[f̄]× T⁴/120, I T²/6; −[f̄]× T³/24, I T/2; I T²/6, 0; I T/2, 0].
    skew_f = _skew(fbar)
    for i in range(3):
        for k in range(3):
            fq = 0.0  # (−[f̄]× qc[ω̇, ω̇])_ik
            for c in range(3):
                fq -= skew_f[i][c] * qc[c, k]
            xi_cross[POS + i, k] = fq * tt**4 / 120 + qc[3 + i, k] * tt * tt / 6
            xi_cross[VEL + i, k] = fq * tt**3 / 24 + qc[3 + i, k] * tt / 2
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
                      out: Outputs, log: IntervalLog, smoother: SmootherLog) -> int:
    """Run one stretch between resets: ``nominal``, x and P in place, the outputs and the logs.

    Writes rows 1..S of ``out``, every interval of ``log`` and, when it has rows, of ``smoother``.
    Returns :data:`gfnav.filter.kalman.OK` or ``NOT_POSITIVE_DEFINITE`` (innovation covariance).
    The named tuples are read once here: the per-interval steps take arrays (every field read of a
    named tuple costs two reference-count updates, ≈ 20 % of the run time if done per interval).
    """
    q, w, v, pos, a_hat = nominal
    t, terms, ep, gravity = stretch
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
    sig_prev, drift = np.empty(PVA_DIM), np.empty(3)
    fbar = means[3:6]  # the interval-mean specific force (a view, updated with ``means``)
    for i in range(PVA_DIM):
        sig_prev[i] = math.sqrt(p[i, i])
    _remove_leak(terms, 0, w, leak, leak_pairs)
    rotate(q, terms[0, 3:6], acc)
    acc += gravity
    for j in range(n_int):
        k0, k1 = ep[j], ep[j + 1]
        mechanize_interval(t, terms, gravity, k0, k1, q, w, a_hat, v, pos, acc, w1, dj, means, q_mid, out_q, out_p,
                           out_v, out_w, leak, leak_pairs)
        correct_outputs(k0 + 1, k1, x, sig_prev, out_q, out_p, out_v, out_w, out_sig)  # by x at the start
        _quat_matrix(q_mid, c_half)
        sensitivities(sens_map, w, dj, means, sens)
        t_len = t[k1] - t[k0]
        transition_rows(t_len, t[k0 + 1] - t[k0], fbar, c_half, qc, cross_uw, umix_f, sens, offsets, accel_axes,
                        phi_top, qd, mcross)
        attitude_mean_drift(p, x, c_half, fbar, drift)  # at the interval's start
        propagate_covariance(phi_top, qd, rw_var, t_len, x, p)
        for i in range(3):
            x[VEL + i] += drift[i] * t_len
            x[POS + i] += 0.5 * drift[i] * t_len * t_len
        if store:
            phi_store[j] = phi_top
            x_pred[j] = x
            p_pred[j] = p
        if m > 0:
            centripetal_measurement(w, means, k1 - k0, x, p, pairs, r_w, h_sensor, sens, offsets, phi_top, qc,
                                    t_len, hh, nu, r_eff)
            _mean_rate_correction(t_len, fbar, qc, hh, mcross, r_eff, xi_cross, mc_eff)
            _rotate_blocks(c_half, mc_eff, cross, False)
            value, status = cholesky_update(x, p, nu, hh, r_eff, cross, active, threshold)
            if status != OK:
                return status
            nis[j] = value
            accepted[j] = value <= threshold
        for i in range(PVA_DIM):
            sig_prev[i] = math.sqrt(p[i, i])
        for i in range(NAV_DIM):
            for k in range(NAV_DIM):
                cov_end[j, i, k] = p[i, k]
        correct_outputs(k1, k1 + 1, x, sig_prev, out_q, out_p, out_v, out_w, out_sig)  # by the updated x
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
