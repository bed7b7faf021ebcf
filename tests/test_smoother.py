"""RTS smoother: against the batch (information-form) solution, with and without filter resets, and on the EKF."""

from __future__ import annotations

import numpy as np
from ekf_data import fixes, simulated

from gfnav.filter.config import load_filter_config
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.filter.smoother import rts_smooth, smooth_result
from gfnav.solvers import ArraySolver


def linear_problem(rng, steps: int = 8, n: int = 3, k: int = 1):
    a = [np.eye(n) + 0.2 * rng.normal(size=(n, n)) for _ in range(steps - 1)]
    q = np.diag(rng.uniform(0.01, 0.1, n))
    h = rng.normal(size=(k, n))
    r = np.eye(k) * 0.3
    p0 = np.eye(n)
    x = [rng.multivariate_normal(np.zeros(n), p0)]
    for ak in a:
        x.append(ak @ x[-1] + rng.multivariate_normal(np.zeros(n), q))
    z = [h @ xk + rng.normal(0, np.sqrt(0.3), k) for xk in x]
    return a, q, h, r, p0, np.array(x), z


def batch_solution(a, q, h, r, p0, z):
    """Information-form solution of the whole problem: one linear system over all states (brute force)."""
    steps, n = len(z), len(p0)
    info = np.zeros((steps * n, steps * n))
    vec = np.zeros(steps * n)
    blk = [slice(i * n, (i + 1) * n) for i in range(steps)]
    info[blk[0], blk[0]] += np.linalg.inv(p0)
    qi, ri = np.linalg.inv(q), np.linalg.inv(r)
    for i, ak in enumerate(a):  # x_{i+1} − A x_i ~ N(0, Q)
        d = np.zeros((n, steps * n))
        d[:, blk[i]], d[:, blk[i + 1]] = -ak, np.eye(n)
        info += d.T @ qi @ d
    for i, zi in enumerate(z):
        info[blk[i], blk[i]] += h.T @ ri @ h
        vec[blk[i]] += h.T @ ri @ zi
    cov = np.linalg.inv(info)
    return (cov @ vec).reshape(steps, n), np.array([cov[b, b] for b in blk])


def kalman(a, q, h, r, p0, z, reset: bool):
    """Linear KF; with ``reset`` the estimate is moved into a nominal state after every update."""
    n = len(p0)
    nominal = np.zeros(n)
    x, p = np.zeros(n), p0.copy()
    out = {"x_post": [], "p_post": [], "x_pred": [], "p_pred": [], "a": [], "nominal": []}
    for i, zi in enumerate(z):
        if i:
            nominal = a[i - 1] @ nominal
            x, p = a[i - 1] @ x, a[i - 1] @ p @ a[i - 1].T + q
            out["x_pred"].append(x.copy())
            out["p_pred"].append(p.copy())
            out["a"].append(a[i - 1])
        s = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(s)
        x = x + k @ (zi - h @ (nominal + x))
        p = (np.eye(n) - k @ h) @ p
        out["x_post"].append(x.copy())
        out["p_post"].append(p.copy())
        out["nominal"].append(nominal.copy())
        if reset:  # total = nominal + x: feed back and restart the error at zero
            nominal, x = nominal + x, np.zeros(n)
    return out


def test_rts_equals_batch_solution(rng):
    a, q, h, r, p0, _x, z = linear_problem(rng)
    mean, cov = batch_solution(a, q, h, r, p0, z)
    out = kalman(a, q, h, r, p0, z, reset=False)
    xs, ps = rts_smooth(out["x_post"], out["p_post"], out["x_pred"], out["p_pred"], out["a"])
    np.testing.assert_allclose(xs, mean, atol=1e-10)
    np.testing.assert_allclose(ps, cov, atol=1e-10)
    assert np.abs(xs[0] - np.array(out["x_post"][0])).max() > 1e-3  # smoothing changed something


def test_rts_with_resets_equals_batch_solution(rng):
    """Closed loop: errors reset after every update; the smoothed totals still equal the batch solution."""
    a, q, h, r, p0, _x, z = linear_problem(rng)
    mean, cov = batch_solution(a, q, h, r, p0, z)
    out = kalman(a, q, h, r, p0, z, reset=True)
    np.testing.assert_array_equal(np.array(out["x_pred"]), 0.0)  # the prediction carries no error mean
    xs, ps = rts_smooth(out["x_post"], out["p_post"], out["x_pred"], out["p_pred"], out["a"])
    np.testing.assert_allclose(np.array(out["nominal"]) + xs, mean, atol=1e-10)
    np.testing.assert_allclose(ps, cov, atol=1e-10)


def test_smoother_on_ekf_run(rng):
    """On a short aided run the smoother beats the filter and stays consistent."""
    arr, _errs, sim = simulated("paper10", 10.0, rng)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, load_filter_config(),
                     [fixes(sim.truth, rng)], smooth=True)
    smoothed, sigma = smooth_result(res)
    e_f = navigation_errors(res.trajectory, sim.truth)
    e_s = navigation_errors(smoothed, sim.truth)
    for b in range(3):
        s = slice(3 * b, 3 * b + 3)
        assert np.sqrt(np.mean(e_s[:, s] ** 2)) < np.sqrt(np.mean(e_f[:, s] ** 2))
    ratio = np.sqrt(np.mean((e_s / sigma) ** 2, axis=0))
    assert np.all(ratio < 2.5) and np.all(ratio > 0.2), ratio
    assert np.all(sigma <= res.sigma * (1 + 1e-3))  # σ at the epochs (reset Jacobian: 1e-3 relative)
