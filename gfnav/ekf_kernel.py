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

__all__ = ["cholesky_update", "propagate_stretch"]

_jit = numba.njit(cache=True, nogil=True)

#: Status codes returned by :func:`propagate_stretch`.
OK, NOT_POSITIVE_DEFINITE = 0, 1


@_jit
def _attitude_step(q: np.ndarray, th: np.ndarray, c_half: np.ndarray) -> None:
    """q ← q ⊗ exp(θ) renormalised, in place; ``c_half`` ← matrix of q ⊗ exp(θ/2) (mid-interval)."""
    angle = math.sqrt(th[0] * th[0] + th[1] * th[1] + th[2] * th[2])
    k = 0.25 - angle * angle / 192.0 if angle < 1e-4 else math.sin(0.25 * angle) / angle
    bw, bx, by, bz = math.cos(0.25 * angle), k * th[0], k * th[1], k * th[2]
    aw, ax, ay, az = q[0], q[1], q[2], q[3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    norm = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * norm, x * norm, y * norm, z * norm
    c_half[0, 0], c_half[0, 1], c_half[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    c_half[1, 0], c_half[1, 1], c_half[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    c_half[2, 0], c_half[2, 1], c_half[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    ew = w * bw - x * bx - y * by - z * bz
    ex = w * bx + x * bw + y * bz - z * by
    ey = w * by - x * bz + y * bw + z * bx
    ez = w * bz + x * by - y * bx + z * bw
    norm = 1.0 / math.sqrt(ew * ew + ex * ex + ey * ey + ez * ez)
    q[0], q[1], q[2], q[3] = ew * norm, ex * norm, ey * norm, ez * norm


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
        for j in range(dim):
            if active[i] or active[j]:
                p[i, j] -= ztz[i, j]
    return nis, OK


@_jit
def propagate_stretch(q: np.ndarray, w: np.ndarray, x: np.ndarray, p: np.ndarray,
                      phib: np.ndarray, ebu: np.ndarray, qdb: np.ndarray, mcross: np.ndarray,
                      sens_map: np.ndarray, hh_bias: np.ndarray, zmeas: np.ndarray, r_w: np.ndarray,
                      t_len: np.ndarray, ll_end: np.ndarray, kk_end: np.ndarray, dj_end: np.ndarray,
                      dj_mean: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray, rw_var: float,
                      active: np.ndarray, threshold: float,
                      q_starts: np.ndarray, w_starts: np.ndarray, w_post: np.ndarray, cov_ends: np.ndarray,
                      x_ends: np.ndarray, nis: np.ndarray, accepted: np.ndarray,
                      phi_store: np.ndarray, x_pred: np.ndarray, p_pred: np.ndarray, p_post: np.ndarray) -> int:
    """Run the J intervals of one stretch, updating q (4,), w (3,), x (dim,) and P (dim, dim) in place.

    Inputs per interval j (body-frame blocks from :mod:`gfnav.ekf`): ``phib`` Φ_nn (J,12,12),
    ``ebu`` (J,12,N) with Φ_ns's bias block = D ebu, ``qdb`` Q_d (J,12,12), ``mcross`` the noise
    cross-covariance (J,12,m), ``sens_map`` (J,7,2N) giving [u1·a, u2·a] from [ωₐω_b (6), 1],
    ``zmeas`` (J,m) measured quadratic terms (ΔJ part removed), ``r_w`` (J,m,m) their noise, the
    moments ``t_len`` (J,), ``ll_end``/``kk_end``/``dj_end``/``dj_mean`` (J,3) and the observed pairs
    (a, b) of the m quadratic terms; ``hh_bias`` (m,N) the bias columns of H.  Outputs per
    interval: nominal q and ω at its start, ω after the update (``w_post``), P[:9,:9] and x at
    its end, the centripetal NIS and whether the gate accepted it; with ``phi_store`` non-empty
    also Φ's top rows, the predicted x and P and the updated P (for the smoother).
    Returns :data:`OK` or :data:`NOT_POSITIVE_DEFINITE`.
    """
    n_int = len(t_len)
    dim = p.shape[0]
    n = hh_bias.shape[1]
    m = len(pair_a)
    store = phi_store.shape[0] > 0
    c_half = np.empty((3, 3))
    th = np.empty(3)
    phi_top = np.zeros((12, dim))
    hh = np.zeros((m, dim))
    sens_in = np.empty(7)
    phi_nn = np.empty((12, 12))
    qd = np.empty((12, 12))
    b_rows = np.empty((12, n))
    cross = np.empty((12, m))
    nu = np.empty(m)
    r_eff = np.empty((m, m))
    x_top = np.empty(12)
    for i in range(m):
        for s in range(n):
            hh[i, 12 + s] = hh_bias[i, s]
    for j in range(n_int):
        q_starts[j, :] = q
        w_starts[j, :] = w
        tl = t_len[j]
        ll, kk, dje = ll_end[j], kk_end[j], dj_end[j]
        # Nominal rotation over the interval: Θ = ω T + L + ½ ω × K.
        th[0] = w[0] * tl + ll[0] + 0.5 * (w[1] * kk[2] - w[2] * kk[1])
        th[1] = w[1] * tl + ll[1] + 0.5 * (w[2] * kk[0] - w[0] * kk[2])
        th[2] = w[2] * tl + ll[2] + 0.5 * (w[0] * kk[1] - w[1] * kk[0])
        _attitude_step(q, th, c_half)
        # Sensor sensitivities at the mid-interval rate.
        wm0, wm1, wm2 = w[0] + 0.5 * dje[0], w[1] + 0.5 * dje[1], w[2] + 0.5 * dje[2]
        sens_in[0], sens_in[1], sens_in[2] = wm0 * wm0, wm1 * wm1, wm2 * wm2
        sens_in[3], sens_in[4], sens_in[5], sens_in[6] = wm0 * wm1, wm0 * wm2, wm1 * wm2, 1.0
        sens = np.dot(sens_in, sens_map[j])  # (2N,) = [u1·a, u2·a]
        # Φ's top rows: [D Φ_nn Dᵀ, D ebu, D ebu·(u1·a), D ebu·(u2·a)].
        _rotate_blocks(c_half, phib[j], phi_nn, True)
        _rotate_blocks(c_half, ebu[j], b_rows, False)
        _rotate_blocks(c_half, qdb[j], qd, True)
        for i in range(12):
            for k in range(12):
                phi_top[i, k] = phi_nn[i, k]
            for s in range(n):
                b = b_rows[i, s]
                phi_top[i, 12 + s] = b
                phi_top[i, 12 + n + s] = b * sens[s]
                phi_top[i, 12 + 2 * n + s] = b * sens[n + s]
        # P ← Φ P Φᵀ + Q_d in blocks (P_ss unchanged but for the bias random walk).
        top = np.dot(phi_top, p)  # [Φ_nn P_nn + Φ_ns P_sn, Φ_nn P_ns + Φ_ns P_ss]
        pnn = np.dot(top, np.ascontiguousarray(phi_top.T))
        for i in range(12):
            for k in range(i, 12):
                v = 0.5 * (pnn[i, k] + pnn[k, i]) + 0.5 * (qd[i, k] + qd[k, i])
                p[i, k] = v
                p[k, i] = v
            for c in range(12, dim):
                p[i, c] = top[i, c]
                p[c, i] = top[i, c]
        if rw_var > 0.0:
            for s in range(n):
                p[12 + s, 12 + s] += rw_var * tl
        for i in range(12):
            v = 0.0
            for k in range(dim):
                v += phi_top[i, k] * x[k]
            x_top[i] = v
        x[:12] = x_top
        if store:
            phi_store[j] = phi_top
            x_pred[j] = x
            p_pred[j] = p
        ws0, ws1, ws2 = w[0], w[1], w[2]
        w[0], w[1], w[2] = ws0 + dje[0], ws1 + dje[1], ws2 + dje[2]
        if m > 0:
            # Centripetal update: measured mean of ωₐω_b against its Gaussian expectation at the interval-mean
            # rate; E[ωₐω_b] gains P_ab and the noise P_ac P_bd + P_ad P_bc (exact moments of a quadratic).
            wmean = np.array([ws0 + dj_mean[j, 0], ws1 + dj_mean[j, 1], ws2 + dj_mean[j, 2]])
            for i in range(m):
                a, b = pair_a[i], pair_b[i]
                for k in range(3):
                    hh[i, 9 + k] = 0.0
                hh[i, 9 + a] -= wmean[b]
                hh[i, 9 + b] -= wmean[a]
                for s in range(n):
                    hh[i, 12 + n + s] = hh_bias[i, s] * sens[s]
                    hh[i, 12 + 2 * n + s] = hh_bias[i, s] * sens[n + s]
                v = zmeas[j, i] - wmean[a] * wmean[b] - p[9 + a, 9 + b]
                for k in range(9, dim):
                    v -= hh[i, k] * x[k]
                nu[i] = v
                for k in range(m):
                    c, d = pair_a[k], pair_b[k]
                    r_eff[i, k] = (r_w[j, i, k] + p[9 + a, 9 + c] * p[9 + b, 9 + d]
                                   + p[9 + a, 9 + d] * p[9 + b, 9 + c])
            _rotate_blocks(c_half, mcross[j], cross, False)
            value, status = cholesky_update(x, p, nu, hh, r_eff, cross, active, threshold)
            if status != OK:
                return status
            nis[j] = value
            accepted[j] = value <= threshold
        for i in range(9):
            for k in range(9):
                cov_ends[j, i, k] = p[i, k]
        x_ends[j] = x
        w_post[j] = w
        if store:
            p_post[j] = p
        if j < n_int - 1:  # fold δω into the nominal rate
            for k in range(3):
                w[k] -= x[9 + k]
                x[9 + k] = 0.0
    return OK
