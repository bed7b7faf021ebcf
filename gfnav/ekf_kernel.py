"""The EKF's per-interval loop, compiled with numba (one call per stretch between resets).

Every covariance interval j of a stretch: the nominal attitude q and rate ω are
advanced, Φ's top 12 rows and Q_d are rotated from the body-frame blocks that
:mod:`gfnav.ekf` computed vectorised over the stretch, P and x are propagated
in blocks (Φ = [[Φ_nn, Φ_ns], [0, I]]), the centripetal measurement updates x
and P through the Cholesky factor of S, and δω is folded into ω.  The state
definitions and the meaning of every input are those of :mod:`gfnav.ekf`.

Why compiled: each interval is a few dozen small matrix operations whose
inputs depend on the previous interval's update (ω feeds Φ and H), so they
cannot be vectorised over time; in numpy the loop was bound by call overhead
(≈ 50 µs per interval against ≈ 10 µs compiled, see README "EKF speed").
Functions are cached on disk (``cache=True``): the first run compiles once.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gfnav.strapdown import hamilton, mechanize_step, rotate, rotation_step

__all__ = ["cholesky_update", "interval_blocks", "propagate_stretch"]

_jit = numba.njit(cache=True, nogil=True)

#: Status codes returned by :func:`propagate_stretch`.
OK, NOT_POSITIVE_DEFINITE = 0, 1


#: 4-point Gauss–Legendre nodes and weights on [−1, 1] (numpy.polynomial.legendre.leggauss(4)).
_GL4_NODES = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GL4_WEIGHTS = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])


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
        a[3 + i, 3 + i] = a[9 + i, i] = 1.0
        a[i, 3 + i] = a[6 + i, i] = t1
    # −[f̄]× blocks: rows of δv (τ²/2) and δp (τ³/6) against the ω̇ noise.
    skew_f = _skew(fbar)
    for i in range(3):
        for k in range(3):
            a[3 + i, k] = -skew_f[i][k] * t2
            a[i, k] = -skew_f[i][k] * t3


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
    for i in range(12):
        phi[i, i] = 1.0
    for i in range(3):
        phi[i, 3 + i] = phi[6 + i, 9 + i] = tt
        e[i, 3 + i] = e[6 + i, i] = -tt * tt / 2
        e[3 + i, 3 + i] = e[9 + i, i] = -tt
        for k in range(3):
            sk = skew_f[i][k]
            phi[i, 6 + k] = -sk * tt**2 / 2
            phi[i, 9 + k] = -sk * tt**3 / 6
            phi[3 + i, 6 + k] = -sk * tt
            phi[3 + i, 9 + k] = -sk * tt**2 / 2
            e[i, k] = sk * tt**4 / 24
            e[3 + i, k] = sk * tt**3 / 6
    a, aq = np.empty((12, 6)), np.empty((12, 6))
    qd[:, :] = 0.0
    for g in range(4):
        _noise_input(0.5 * (1.0 + _GL4_NODES[g]) * tt, fbar, False, a)
        wg = 0.5 * _GL4_WEIGHTS[g] * tt
        for i in range(12):
            for k in range(6):
                v = 0.0
                for c in range(6):
                    v += a[i, c] * qc[c, k]
                aq[i, k] = v * wg
        for i in range(12):
            for k in range(i, 12):
                v = 0.0
                for c in range(6):
                    v += aq[i, c] * a[k, c]
                qd[i, k] += v
    for i in range(12):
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
                if bi == 3:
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
                if bj == 3:
                    out[row, c0 + j] = tmp[row, c0 + j]
                else:
                    out[row, c0 + j] = (tmp[row, c0] * c[j, 0] + tmp[row, c0 + 1] * c[j, 1]
                                        + tmp[row, c0 + 2] * c[j, 2])


@_jit
def cholesky_update(x: np.ndarray, p: np.ndarray, nu: np.ndarray, h: np.ndarray, r: np.ndarray,
                    cross_nav: np.ndarray, active: np.ndarray, threshold: float) -> tuple[float, int]:
    """Optimal-gain Kalman update through the Cholesky factor of S, in place.

    With G = P Hᵀ + M (M = E[e vᵀ], non-zero in the first rows only: ``cross_nav``),
    S = H G + (H M)ᵀ + R = L Lᵀ and Z = L⁻¹ Gᵀ: P⁺ = P − ZᵀZ, x⁺ = x + Zᵀ L⁻¹ν.
    States with ``active`` False get zero gain (consider states): their rows of Z
    are dropped from the update of x and of their own block of P, exact for that
    gain.  Skips the update when the NIS exceeds ``threshold``.  Returns (NIS,
    status): status 1 when S is not positive definite (x, P unchanged).
    """
    dim, m = p.shape[0], len(nu)
    k_nav = cross_nav.shape[0]
    g = np.dot(p, np.ascontiguousarray(h.T))  # P Hᵀ (dim, m)
    hm = np.dot(np.ascontiguousarray(h[:, :k_nav]), cross_nav)
    s = np.dot(h, g)
    for i in range(m):
        for j in range(m):
            s[i, j] += hm[i, j] + hm[j, i] + r[i, j]
    for i in range(k_nav):
        for j in range(m):
            g[i, j] += cross_nav[i, j]
    low = np.zeros((m, m))  # Cholesky factor of S
    for j in range(m):
        d = s[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return math.nan, NOT_POSITIVE_DEFINITE
        low[j, j] = math.sqrt(d)
        for i in range(j + 1, m):
            v = s[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / low[j, j]
    std = np.empty(m)  # L⁻¹ ν
    for i in range(m):
        v = nu[i]
        for k in range(i):
            v -= low[i, k] * std[k]
        std[i] = v / low[i, i]
    nis = 0.0
    for i in range(m):
        nis += std[i] * std[i]
    if nis > threshold:
        return nis, OK
    zt = np.empty((dim, m))  # Zᵀ = G L⁻ᵀ, row by row
    for row in range(dim):
        for i in range(m):
            v = g[row, i]
            for k in range(i):
                v -= low[i, k] * zt[row, k]
            zt[row, i] = v / low[i, i]
    ztz = np.dot(zt, np.ascontiguousarray(zt.T))
    for i in range(dim):
        if active[i]:
            for k in range(m):
                x[i] += zt[i, k] * std[k]
        for j in range(i, dim):
            if active[i] or active[j]:
                v = p[i, j] - 0.5 * (ztz[i, j] + ztz[j, i])
                p[i, j] = v
                p[j, i] = v
    return nis, OK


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
            xi_cross[i, k] = fq * tt**4 / 120 + qc[3 + i, k] * tt * tt / 6
            xi_cross[3 + i, k] = fq * tt**3 / 24 + qc[3 + i, k] * tt / 2
            xi_cross[6 + i, k] = qc[i, k] * tt * tt / 6
            xi_cross[9 + i, k] = qc[i, k] * tt / 2
    for i in range(m):
        for k in range(m):
            val = 0.0
            for a in range(3):
                for b in range(3):
                    val += hh[i, 9 + a] * qc[a, b] * hh[k, 9 + b]
            val *= tt / 3
            for a in range(3):
                val -= 0.5 * (hh[i, 9 + a] * mcross[9 + a, k] + hh[k, 9 + a] * mcross[9 + a, i])
            r_eff[i, k] += val
    for r in range(12):
        for k in range(m):
            val = mcross[r, k]
            for a in range(3):
                val -= xi_cross[r, a] * hh[k, 9 + a]
            mc_eff[r, k] = val


@_jit
def propagate_stretch(q: np.ndarray, w: np.ndarray, v: np.ndarray, pos: np.ndarray, x: np.ndarray,
                      p: np.ndarray, t: np.ndarray, terms: np.ndarray, ep: np.ndarray, gravity: np.ndarray,
                      qc: np.ndarray, cross_uw: np.ndarray, umix_f: np.ndarray, m12: np.ndarray,
                      hh_bias: np.ndarray, r_w: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray,
                      pair_term: np.ndarray,
                      rw_var: np.ndarray, active: np.ndarray, threshold: float,
                      out_p: np.ndarray, out_v: np.ndarray, out_q: np.ndarray, out_w: np.ndarray,
                      out_sig: np.ndarray, cov_ends: np.ndarray, nis: np.ndarray, accepted: np.ndarray,
                      nominal_ends: np.ndarray, phi_store: np.ndarray, x_pred: np.ndarray, p_pred: np.ndarray,
                      x_post: np.ndarray, p_post: np.ndarray) -> int:
    """Run one stretch between resets: nominal q, ω, v, p (in place), x and P (in place), per-sample outputs.

    ``t`` (S+1,) and ``terms`` (S+1, 12) = [ω̇, f, ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃] of the compensated
    outputs; ``ep`` (J+1,) the local sample indices of the covariance epochs (ep[0] = 0, ep[J] = S).
    Within interval j the nominal rate is ω_j + ΔJ(τ), ΔJ the trapezoid integral of the measured ω̇
    since the interval start (components the array cannot sense have ω̇ = 0 in ``terms``).
    ``qc``, ``cross_uw``: see :func:`interval_blocks`; ``umix_f`` (6,N) the [ω̇, f] rows of the unmixing
    matrix; ``m12`` (2N,12) the design matrices of the tangent axes u1, u2 (sensitivities u·a);
    ``hh_bias`` (m,N) the bias columns of the centripetal H; ``r_w`` (m,m) the per-sample noise of
    the m observed quadratic terms ωₐω_b, (a, b) = (``pair_a``, ``pair_b``), at ``pair_term`` in
    [ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃]; ``rw_var`` (3N,) the random-walk
    variance rates of the sensor states (per second).
    Outputs: rows 1..S of ``out_*`` (nominal minus the error-state mean, σ of δp, δv, φ), and per
    interval P[:9,:9] at its end, the centripetal NIS, whether the gate accepted it and the nominal
    [p, v, q, ω] at its end before δω is folded in; with ``phi_store`` non-empty also Φ's top rows,
    the predicted and updated x and P (for the smoother).
    Returns :data:`OK` or :data:`NOT_POSITIVE_DEFINITE`.
    """
    n_int = len(ep) - 1
    dim = p.shape[0]
    n = hh_bias.shape[1]
    m = len(pair_a)
    store = phi_store.shape[0] > 0
    c_half = np.empty((3, 3))
    q_mid = np.empty(4)
    q_err = np.empty(4)
    acc = np.empty(3)
    w0, w1, dj, wmean = np.empty(3), np.empty(3), np.zeros(3), np.empty(3)
    phi_top = np.zeros((12, dim))
    hh = np.zeros((m, dim))
    phib, emat, qdb = np.empty((12, 12)), np.empty((12, 6)), np.empty((12, 12))
    mcross, cross, mc_eff = np.empty((12, m)), np.empty((12, m)), np.empty((12, m))
    xi_cross = np.empty((12, 3))
    phi_nn, qd, b_rows = np.empty((12, 12)), np.empty((12, 12)), np.empty((12, n))
    nu, r_eff = np.empty(m), np.empty((m, m))
    means = np.empty(12 + 6 + 3)  # interval means of terms (12), of ΔJ_a ΔJ_b (6) and of ΔJ (3)
    x_top = np.empty(12)
    sens_in = np.empty(12)
    sens = np.empty(2 * n)
    sig_prev = np.empty(9)
    for i in range(9):
        sig_prev[i] = math.sqrt(p[i, i])
    for i in range(m):
        for s in range(n):
            hh[i, 12 + s] = hh_bias[i, s]
    rotate(q, terms[0, 3:6], acc)
    acc += gravity
    for j in range(n_int):
        k0, k1 = ep[j], ep[j + 1]
        count = k1 - k0
        means[:] = 0.0
        dj[:] = 0.0
        q_mid[:] = q
        _error_quaternion(x[6:9], q_err)
        for i in range(3):
            w1[i] = w[i]
        # Nominal mechanization over the interval's samples, with the per-sample outputs.
        for k in range(k0 + 1, k1 + 1):
            h = t[k] - t[k - 1]
            for i in range(3):
                dj[i] += h * (terms[k - 1, i] + terms[k, i]) / 2
                w0[i] = w1[i]
                w1[i] = w[i] + dj[i]
            mechanize_step(h, w0, w1, terms[k, 3:6], gravity, q, v, pos, acc)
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
                out_q[k] = hamilton(q_err[0], q_err[1], q_err[2], q_err[3], q[0], q[1], q[2], q[3])
                for i in range(3):
                    out_p[k, i] = pos[i] - x[i]
                    out_v[k, i] = v[i] - x[3 + i]
                    out_w[k, i] = w1[i] - x[9 + i]
                out_sig[k] = sig_prev
        means /= count
        tl = t[k1] - t[k0]
        _quat_matrix(q_mid, c_half)
        # Sensor sensitivities [u1·a, u2·a] at the mid-interval rate and the mean [ω̇, f].
        wm0, wm1, wm2 = w[0] + 0.5 * dj[0], w[1] + 0.5 * dj[1], w[2] + 0.5 * dj[2]
        for i in range(6):
            sens_in[i] = means[i]
        sens_in[6], sens_in[7], sens_in[8] = wm0 * wm0, wm1 * wm1, wm2 * wm2
        sens_in[9], sens_in[10], sens_in[11] = wm0 * wm1, wm0 * wm2, wm1 * wm2
        for r in range(2 * n):
            val = 0.0
            for i in range(12):
                val += m12[r, i] * sens_in[i]
            sens[r] = val
        # Φ's top rows: [D Φ_nn Dᵀ, D E umix_f, (D E umix_f)·(u1·a), (D E umix_f)·(u2·a)].
        interval_blocks(tl, means[3:6], qc, cross_uw, t[k0 + 1] - t[k0], phib, emat, qdb, mcross)
        _rotate_blocks(c_half, phib, phi_nn, True)
        _rotate_blocks(c_half, np.dot(emat, umix_f), b_rows, False)
        _rotate_blocks(c_half, qdb, qd, True)
        for i in range(12):
            for k in range(12):
                phi_top[i, k] = phi_nn[i, k]
            for s in range(n):
                b = b_rows[i, s]
                phi_top[i, 12 + s] = b
                phi_top[i, 12 + n + s] = b * sens[s]
                phi_top[i, 12 + 2 * n + s] = b * sens[n + s]
        # P ← Φ P Φᵀ + Q_d in blocks (P_ss unchanged but for the sensor-error random walks).
        top = np.dot(phi_top, p)  # [Φ_nn P_nn + Φ_ns P_sn, Φ_nn P_ns + Φ_ns P_ss]
        pnn = np.dot(top, np.ascontiguousarray(phi_top.T))
        for i in range(12):
            for k in range(i, 12):
                val = 0.5 * (pnn[i, k] + pnn[k, i]) + 0.5 * (qd[i, k] + qd[k, i])
                p[i, k] = val
                p[k, i] = val
            for c in range(12, dim):
                p[i, c] = top[i, c]
                p[c, i] = top[i, c]
        for s in range(3 * n):
            p[12 + s, 12 + s] += rw_var[s] * tl
        for i in range(12):
            val = 0.0
            for k in range(dim):
                val += phi_top[i, k] * x[k]
            x_top[i] = val
        x[:12] = x_top
        if store:
            phi_store[j] = phi_top
            x_pred[j] = x
            p_pred[j] = p
        if m > 0:
            # Centripetal update: measured mean of ωₐω_b against its Gaussian expectation at the interval-mean
            # rate ω_j + mean ΔJ (the ΔJ-only part moved to the data side); E[ωₐω_b] gains P_ab and the
            # noise P_ac P_bd + P_ad P_bc (exact moments of a quadratic), so the update stays sound as ω → 0.
            for i in range(3):
                wmean[i] = w[i] + means[18 + i]
            for i in range(m):
                a, b = pair_a[i], pair_b[i]
                term = pair_term[i]
                for k in range(3):
                    hh[i, 9 + k] = 0.0
                hh[i, 9 + a] -= wmean[b]
                hh[i, 9 + b] -= wmean[a]
                for s in range(n):
                    hh[i, 12 + n + s] = hh_bias[i, s] * sens[s]
                    hh[i, 12 + 2 * n + s] = hh_bias[i, s] * sens[n + s]
                val = (means[6 + term] - means[12 + term] + means[18 + a] * means[18 + b]
                       - wmean[a] * wmean[b] - p[9 + a, 9 + b])
                for k in range(9, dim):
                    val -= hh[i, k] * x[k]
                nu[i] = val
                for k in range(m):
                    c, d = pair_a[k], pair_b[k]
                    r_eff[i, k] = (r_w[i, k] / count + p[9 + a, 9 + c] * p[9 + b, 9 + d]
                                   + p[9 + a, 9 + d] * p[9 + b, 9 + c])
            _mean_rate_correction(tl, means[3:6], qc, hh, mcross, r_eff, xi_cross, mc_eff)
            _rotate_blocks(c_half, mc_eff, cross, False)
            value, status = cholesky_update(x, p, nu, hh, r_eff, cross, active, threshold)
            if status != OK:
                return status
            nis[j] = value
            accepted[j] = value <= threshold
        for i in range(9):
            sig_prev[i] = math.sqrt(p[i, i])
            for k in range(9):
                cov_ends[j, i, k] = p[i, k]
        # The interval's last sample, corrected by the updated error-state mean.
        _error_quaternion(x[6:9], q_err)
        out_q[k1] = hamilton(q_err[0], q_err[1], q_err[2], q_err[3], q[0], q[1], q[2], q[3])
        for i in range(3):
            out_p[k1, i] = pos[i] - x[i]
            out_v[k1, i] = v[i] - x[3 + i]
            out_w[k1, i] = w1[i] - x[9 + i]
            w[i] = w1[i]
        out_sig[k1] = sig_prev
        nominal_ends[j, 0:3], nominal_ends[j, 3:6], nominal_ends[j, 6:10], nominal_ends[j, 10:13] = pos, v, q, w
        if store:
            x_post[j] = x
            p_post[j] = p
        if j < n_int - 1:  # fold δω into the nominal rate
            for k in range(3):
                w[k] -= x[9 + k]
                x[9 + k] = 0.0
    return OK
