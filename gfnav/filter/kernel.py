"""The EKF's per-interval loop, compiled with numba (one call of :func:`propagate_stretch` per stretch).

Every covariance interval j of a stretch between resets, in three steps:

1. :func:`mechanize_interval` — the nominal q, v, p advance sample by sample with the open
   loop's :func:`gfnav.strapdown.mechanize_step`, ω with the measured ω̇; the per-sample
   outputs (nominal minus the error-state mean) and the interval means of the terms;
2. :func:`propagate_covariance` — Φ's top rows and Q_d from the body-frame blocks of
   :func:`interval_blocks`, rotated to the navigation frame, with the sensor columns from the
   per-sensor sensitivities (:func:`sensitivities`); x and P propagated in blocks
   (Φ = [[Φ_nn, Φ_ns], [0, I]]: P_ss gets just the sensor random walks);
3. :func:`centripetal_update` — the centripetal measurement updates x and P through the
   Cholesky factor of S (:func:`gfnav.filter.kalman.cholesky_update`);

then the interval's last output and δω folded into ω.  The model is the readable one of
:mod:`gfnav.filter.model` (the tests compare both); the navigation offsets of
:mod:`gfnav.filter.error_state` are compile-time constants, the per-sensor blocks come as
offsets and affine sensitivity maps (:class:`StretchModel`), so the kernel has no code per
sensor-error kind.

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

__all__ = ["IntervalLog", "Nominal", "Outputs", "SmootherLog", "Stretch", "StretchModel", "centripetal_update",
           "interval_blocks", "mechanize_interval", "propagate_covariance", "propagate_stretch", "sensitivities"]

_jit = numba.njit(cache=True, nogil=True)

#: 4-point Gauss–Legendre nodes and weights on [−1, 1] (numpy.polynomial.legendre.leggauss(4)).
_GL4_NODES = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GL4_WEIGHTS = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])
#: Interval means kept per interval: the 12 terms, the 6 products ΔJ_a ΔJ_b and ΔJ (3).
_N_MEANS = 12 + 6 + 3


class Nominal(NamedTuple):
    """Nominal state, updated in place: attitude q (4,) body→navigation, body rate ω (3,), v, p (3,) navigation."""

    q: np.ndarray
    w: np.ndarray
    v: np.ndarray
    p: np.ndarray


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
    and ``sens_offsets`` (K,) the affine sensitivity maps and state offsets (−1: not estimated) of the
    K blocks of :data:`gfnav.filter.error_state.SENSOR_BLOCKS`; ``h_sensor`` (m, N) = −unmixing rows of
    the observed terms; ``r_w`` (m, m) their per-sample noise; ``pair_a``, ``pair_b`` (m,) the rate
    components of each product and ``pair_term`` (m,) its index in [ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃];
    ``rw_var`` (dim − 12,) random-walk variance rates of the sensor states (per s); ``active`` (dim,)
    False for consider states; ``threshold`` the NIS gate of the centripetal update.
    """

    qc: np.ndarray
    cross_uw: np.ndarray
    umix_f: np.ndarray
    sens_map: np.ndarray
    sens_offsets: np.ndarray
    h_sensor: np.ndarray
    r_w: np.ndarray
    pair_a: np.ndarray
    pair_b: np.ndarray
    pair_term: np.ndarray
    rw_var: np.ndarray
    active: np.ndarray
    threshold: float


class Outputs(NamedTuple):
    """Per-sample outputs, rows 1..S of the stretch: nominal minus the error-state mean, σ (9,) of δp, δv, φ."""

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    w: np.ndarray
    sigma: np.ndarray


class IntervalLog(NamedTuple):
    """Per interval: P[:9, :9] at its end (J, 9, 9), centripetal NIS (J,), gate decision (J,), and the
    nominal [p, v, q, ω] at its end before δω is folded in (J, 13)."""

    cov_end: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    nominal_end: np.ndarray


class SmootherLog(NamedTuple):
    """For the smoother, per interval (or 0 rows when not kept): Φ's top rows (J, 12, dim), the predicted
    x (J, dim), P (J, dim, dim) and the updated x, P."""

    phi: np.ndarray
    x_pred: np.ndarray
    p_pred: np.ndarray
    x_post: np.ndarray
    p_post: np.ndarray


class _Workspace(NamedTuple):
    """Scratch arrays of the interval steps, allocated once per stretch."""

    means: np.ndarray  # (21,) interval means: terms (12), ΔJ_a ΔJ_b (6), ΔJ (3)
    dj: np.ndarray  # (3,) ΔJ, the integral of ω̇ since the interval start
    w0: np.ndarray
    w1: np.ndarray  # (3,) nominal rate at the previous and the current sample
    wmean: np.ndarray  # (3,) interval-mean nominal rate
    acc: np.ndarray  # (3,) navigation-frame acceleration at the current sample
    q_mid: np.ndarray  # (4,) mid-interval attitude
    q_err: np.ndarray  # (4,) exp(−φ̂)
    c_half: np.ndarray  # (3, 3) mid-interval body→navigation matrix
    sens_in: np.ndarray  # (13,) [kinematic vector, 1] the sensitivities are evaluated at
    sens: np.ndarray  # (K, N) sensitivities
    phi_top: np.ndarray  # (12, dim)
    phib: np.ndarray
    emat: np.ndarray
    qdb: np.ndarray  # body-frame blocks of interval_blocks
    mcross: np.ndarray  # (12, m) body-frame noise cross-covariance
    phi_nn: np.ndarray
    qd: np.ndarray
    b_rows: np.ndarray  # rotated Φ_nn, Q_d, D E umix_f
    x_top: np.ndarray
    hh: np.ndarray  # (m, dim) centripetal H
    nu: np.ndarray
    r_eff: np.ndarray
    xi_cross: np.ndarray
    mc_eff: np.ndarray
    cross: np.ndarray
    sig_prev: np.ndarray  # (9,) σ of δp, δv, φ after the last update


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


@_jit
def _error_quaternion(phi: np.ndarray, out: np.ndarray) -> None:
    """out ← exp(−φ): removes the left attitude error φ (rad) from a nominal attitude."""
    out[0], out[1], out[2], out[3] = 1.0, 0.0, 0.0, 0.0
    rotation_step(out, -phi[0], -phi[1], -phi[2])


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


@_jit
def _output(nominal: Nominal, x: np.ndarray, w: np.ndarray, k: int, out: Outputs, ws: _Workspace) -> None:
    """Output row k: the nominal (rate ``w``) corrected by the error-state mean x (``ws.q_err`` = exp(−φ̂))."""
    q, q_err = nominal.q, ws.q_err
    out.q[k] = hamilton(q_err[0], q_err[1], q_err[2], q_err[3], q[0], q[1], q[2], q[3])
    for i in range(3):
        out.p[k, i] = nominal.p[i] - x[POS + i]
        out.v[k, i] = nominal.v[i] - x[VEL + i]
        out.w[k, i] = w[i] - x[RATE + i]
    out.sigma[k] = ws.sig_prev


@_jit
def mechanize_interval(nominal: Nominal, x: np.ndarray, stretch: Stretch, j: int, out: Outputs,
                       ws: _Workspace) -> None:
    """Interval j: the nominal q, v, p over its samples (ω stays at its start, ``ws.w1`` its end), the
    interior outputs, the interval means ``ws.means``, ΔJ ``ws.dj`` and the mid-interval attitude ``ws.q_mid``.

    Within the interval the nominal rate is ω_j + ΔJ(τ), ΔJ the trapezoid integral of the measured ω̇.
    """
    t, terms = stretch.t, stretch.terms
    k0, k1 = stretch.epochs[j], stretch.epochs[j + 1]
    count = k1 - k0
    q, w = nominal.q, nominal.w
    means, dj, w0, w1, q_mid = ws.means, ws.dj, ws.w0, ws.w1, ws.q_mid
    means[:] = 0.0
    dj[:] = 0.0
    q_mid[:] = q
    _error_quaternion(x[ATT:ATT + 3], ws.q_err)
    for i in range(3):
        w1[i] = w[i]
    for k in range(k0 + 1, k1 + 1):
        h = t[k] - t[k - 1]
        for i in range(3):
            dj[i] += h * (terms[k - 1, i] + terms[k, i]) / 2
            w0[i] = w1[i]
            w1[i] = w[i] + dj[i]
        mechanize_step(h, w0, w1, terms[k, 3:6], stretch.gravity, q, nominal.v, nominal.p, ws.acc)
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
        if k < k1:  # interior samples: corrected by the error-state mean at the interval start
            _output(nominal, x, w1, k, out, ws)
    means /= count


@_jit
def sensitivities(sens_map: np.ndarray, w: np.ndarray, ws: _Workspace) -> None:
    """``ws.sens`` (K, N) ← the per-sensor sensitivities at the mean [ω̇, f] and the mid-interval rate ω + ΔJ/2."""
    sens_in, means, dj = ws.sens_in, ws.means, ws.dj
    wm0, wm1, wm2 = w[0] + 0.5 * dj[0], w[1] + 0.5 * dj[1], w[2] + 0.5 * dj[2]
    for i in range(6):
        sens_in[i] = means[i]
    sens_in[6], sens_in[7], sens_in[8] = wm0 * wm0, wm1 * wm1, wm2 * wm2
    sens_in[9], sens_in[10], sens_in[11] = wm0 * wm1, wm0 * wm2, wm1 * wm2
    sens_in[12] = 1.0
    n_kinds, n = sens_map.shape[0], sens_map.shape[1]
    for b in range(n_kinds):
        for s in range(n):
            val = 0.0
            for i in range(13):
                val += sens_map[b, s, i] * sens_in[i]
            ws.sens[b, s] = val


@_jit
def propagate_covariance(model: StretchModel, t_len: float, dt_sample: float, x: np.ndarray, p: np.ndarray,
                         ws: _Workspace) -> None:
    """x ← Φ x, P ← Φ P Φᵀ + Q_d over one interval of length ``t_len`` (P_ss gains only the random walks).

    Φ's top rows ``ws.phi_top`` = [D Φ_nn Dᵀ, (D E umix_f)·diag(g_k) per estimated block k].
    """
    dim = p.shape[0]
    n = model.umix_f.shape[1]
    phi_top, phi_nn, b_rows = ws.phi_top, ws.phi_nn, ws.b_rows
    interval_blocks(t_len, ws.means[3:6], model.qc, model.cross_uw, dt_sample, ws.phib, ws.emat, ws.qdb, ws.mcross)
    _rotate_blocks(ws.c_half, ws.phib, phi_nn, True)
    _rotate_blocks(ws.c_half, np.dot(ws.emat, model.umix_f), b_rows, False)
    _rotate_blocks(ws.c_half, ws.qdb, ws.qd, True)
    for i in range(NAV_DIM):
        for k in range(NAV_DIM):
            phi_top[i, k] = phi_nn[i, k]
        for b in range(len(model.sens_offsets)):
            off = model.sens_offsets[b]
            if off >= 0:
                for s in range(n):
                    phi_top[i, off + s] = b_rows[i, s] * ws.sens[b, s]
    top = np.dot(phi_top, p)  # [Φ_nn P_nn + Φ_ns P_sn, Φ_nn P_ns + Φ_ns P_ss]
    pnn = np.dot(top, np.ascontiguousarray(phi_top.T))
    qd = ws.qd
    for i in range(NAV_DIM):
        for k in range(i, NAV_DIM):
            val = 0.5 * (pnn[i, k] + pnn[k, i]) + 0.5 * (qd[i, k] + qd[k, i])
            p[i, k] = val
            p[k, i] = val
        for c in range(NAV_DIM, dim):
            p[i, c] = top[i, c]
            p[c, i] = top[i, c]
    for s in range(dim - NAV_DIM):
        p[NAV_DIM + s, NAV_DIM + s] += model.rw_var[s] * t_len
    for i in range(NAV_DIM):
        val = 0.0
        for k in range(dim):
            val += phi_top[i, k] * x[k]
        ws.x_top[i] = val
    x[:NAV_DIM] = ws.x_top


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
def centripetal_update(model: StretchModel, w: np.ndarray, count: int, t_len: float, x: np.ndarray,
                       p: np.ndarray, ws: _Workspace) -> tuple[float, int]:
    """The centripetal update of x and P (in place) at the end of an interval of ``count`` samples.

    The measured mean of ωₐω_b against its Gaussian expectation at the interval-mean rate ω + mean ΔJ
    (the ΔJ-only part moved to the data side); E[ωₐω_b] gains P_ab and the noise P_ac P_bd + P_ad P_bc
    (exact moments of a quadratic), so the update stays sound as ω → 0.  Returns (NIS, status).
    """
    dim = p.shape[0]
    n = model.h_sensor.shape[1]
    means, wmean, hh, nu, r_eff = ws.means, ws.wmean, ws.hh, ws.nu, ws.r_eff
    pair_a, pair_b = model.pair_a, model.pair_b
    m = len(pair_a)
    for i in range(3):
        wmean[i] = w[i] + means[18 + i]
    for i in range(m):
        a, b = pair_a[i], pair_b[i]
        term = model.pair_term[i]
        for k in range(3):
            hh[i, RATE + k] = 0.0
        hh[i, RATE + a] -= wmean[b]
        hh[i, RATE + b] -= wmean[a]
        for blk in range(len(model.sens_offsets)):
            off = model.sens_offsets[blk]
            if off >= 0:
                for s in range(n):
                    hh[i, off + s] = model.h_sensor[i, s] * ws.sens[blk, s]
        val = (means[6 + term] - means[12 + term] + means[18 + a] * means[18 + b]
               - wmean[a] * wmean[b] - p[RATE + a, RATE + b])
        for k in range(RATE, dim):
            val -= hh[i, k] * x[k]
        nu[i] = val
        for k in range(m):
            c, d = pair_a[k], pair_b[k]
            r_eff[i, k] = (model.r_w[i, k] / count + p[RATE + a, RATE + c] * p[RATE + b, RATE + d]
                           + p[RATE + a, RATE + d] * p[RATE + b, RATE + c])
    _mean_rate_correction(t_len, means[3:6], model.qc, hh, ws.mcross, r_eff, ws.xi_cross, ws.mc_eff)
    _rotate_blocks(ws.c_half, ws.mc_eff, ws.cross, False)
    return cholesky_update(x, p, nu, hh, r_eff, ws.cross, model.active, model.threshold)


@_jit
def _workspace(dim: int, n: int, n_kinds: int, m: int) -> _Workspace:
    return _Workspace(
        np.empty(_N_MEANS), np.zeros(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(4),
        np.empty(4), np.empty((3, 3)), np.empty(13), np.empty((n_kinds, n)), np.zeros((NAV_DIM, dim)),
        np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, 6)), np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, m)),
        np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, NAV_DIM)), np.empty((NAV_DIM, n)), np.empty(NAV_DIM),
        np.zeros((m, dim)), np.empty(m), np.empty((m, m)), np.empty((NAV_DIM, 3)), np.empty((NAV_DIM, m)),
        np.empty((NAV_DIM, m)), np.empty(PVA_DIM))


@_jit
def propagate_stretch(nominal: Nominal, x: np.ndarray, p: np.ndarray, stretch: Stretch, model: StretchModel,
                      out: Outputs, log: IntervalLog, smoother: SmootherLog) -> int:
    """Run one stretch between resets: ``nominal``, x and P in place, the outputs and the logs.

    Writes rows 1..S of ``out``, every interval of ``log`` and, when it has rows, of ``smoother``.
    Returns :data:`gfnav.filter.kalman.OK` or ``NOT_POSITIVE_DEFINITE`` (innovation covariance).
    """
    t, ep = stretch.t, stretch.epochs
    n_int = len(ep) - 1
    m = len(model.pair_a)
    store = smoother.phi.shape[0] > 0
    ws = _workspace(p.shape[0], model.umix_f.shape[1], model.sens_map.shape[0], m)
    for i in range(PVA_DIM):
        ws.sig_prev[i] = math.sqrt(p[i, i])
    acc = ws.acc
    rotate(nominal.q, stretch.terms[0, 3:6], acc)
    acc += stretch.gravity
    w = nominal.w
    for j in range(n_int):
        k0, k1 = ep[j], ep[j + 1]
        mechanize_interval(nominal, x, stretch, j, out, ws)
        _quat_matrix(ws.q_mid, ws.c_half)
        sensitivities(model.sens_map, w, ws)
        t_len = t[k1] - t[k0]
        propagate_covariance(model, t_len, t[k0 + 1] - t[k0], x, p, ws)
        if store:
            smoother.phi[j] = ws.phi_top
            smoother.x_pred[j] = x
            smoother.p_pred[j] = p
        if m > 0:
            value, status = centripetal_update(model, w, k1 - k0, t_len, x, p, ws)
            if status != OK:
                return status
            log.nis[j] = value
            log.accepted[j] = value <= model.threshold
        for i in range(PVA_DIM):
            ws.sig_prev[i] = math.sqrt(p[i, i])
            for k in range(PVA_DIM):
                log.cov_end[j, i, k] = p[i, k]
        # The interval's last sample, corrected by the updated error-state mean.
        _error_quaternion(x[ATT:ATT + 3], ws.q_err)
        _output(nominal, x, ws.w1, k1, out, ws)
        for i in range(3):
            w[i] = ws.w1[i]
        nm = log.nominal_end
        nm[j, 0:3], nm[j, 3:6], nm[j, 6:10], nm[j, 10:13] = nominal.p, nominal.v, nominal.q, w
        if store:
            smoother.x_post[j] = x
            smoother.p_post[j] = p
        if j < n_int - 1:  # fold δω into the nominal rate
            for k in range(3):
                w[k] -= x[RATE + k]
                x[RATE + k] = 0.0
    return OK
