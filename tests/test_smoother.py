"""RTS smoother: against the batch (information-form) solution, with and without filter resets, and on the EKF."""

from __future__ import annotations

import numpy as np
import pytest
from ekf_data import attitude_reset_run, fixes, simulated

from gfnav.filter.config import load_filter_config
from gfnav.filter.model import invariant_error, invariant_reset_jacobian, reset_jacobian, standard_covariance
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.filter.smoother import rts_smooth, rts_smooth_reference, smooth_result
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
    """On a short aided run the smoother beats the filter in velocity and attitude, its σ is below the filter's
    at every epoch, and its errors are consistent with its σ.

    Bounds from 50 seeds (10 s runs): the smoothed/filtered RMS is at most 0.98 (velocity) and 0.58 (attitude);
    in position a single run may go either way (seed 20: 1.44), so there only σ is compared.  The RMS of
    error/σ pooled over the 9 components lies in 0.49 … 1.90 (per component 0.11 … 3.2: a 10 s run holds few
    independent errors)."""
    arr, _errs, sim = simulated("paper10", 10.0, rng)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, load_filter_config(),
                     [fixes(sim.truth, rng)], smooth=True)
    smoothed, sigma = smooth_result(res)
    e_f = navigation_errors(res.trajectory, sim.truth)
    e_s = navigation_errors(smoothed, sim.truth)
    for b in (1, 2):
        s = slice(3 * b, 3 * b + 3)
        assert np.sqrt(np.mean(e_s[:, s] ** 2)) < np.sqrt(np.mean(e_f[:, s] ** 2))
    # At each epoch the smoothed σ is below the filter's, in the same (pre-reset) coordinates.
    filtered = np.sqrt([np.diag(p)[:9] for p in res.smoother["p_post"]])
    assert np.all(sigma[res.epoch_index] <= filtered * (1 + 1e-9))
    assert np.mean(sigma[:, 0:3] / res.sigma[:, 0:3]) < 0.9
    assert 0.4 < np.sqrt(np.mean((e_s / sigma) ** 2)) < 2.2


@pytest.mark.parametrize("definition", ["standard", "invariant"])
def test_smoother_with_attitude_resets_equals_batch_solution(rng, definition):
    """EKF run with attitude resets (φ̂ ≈ 25 mrad at the first fix, G ≠ I): the smoothed error states and
    covariances at every epoch equal the batch solution of the linear-Gaussian problem the filter linearised.

    The batch problem is built without the smoother's stored transitions: e_{k+1} = Φ_k G_k e_k + c_k + w_k
    with Φ_k the kernel's transition rows, G_k = reset_jacobian(φ̂_k) after a reset (I elsewhere; for the
    right-invariant errors invariant_reset_jacobian(ξ̂_k, Δo) with the origin's move Δo, and the smoothed σ those of
    the standard errors, T P^s Tᵀ at the smoothed state), c_k and
    Q_k = P⁻_{k+1} − Φ_k G_k P_k G_kᵀ Φ_kᵀ from the filter's predictions, the attitude fixes z = H e + v
    with H = [0, 0, −I, 0] (on the sample grid) and z = ν + H x⁻.  Solved by conditioning the joint Gaussian
    of all epochs on all fixes (covariance form: Q_k may be singular)."""
    run = attitude_reset_run(rng, error_definition=definition)
    res, store = run.result, run.result.smoother
    origin = store["origin"]
    dim, n_ep = res.state.dim, len(res.epoch_index)
    reset_epochs = set(np.searchsorted(res.epoch_index, np.searchsorted(res.trajectory.t, res.reset_t)).tolist())
    x_post, p_post = np.array(store["x_post"]), np.array(store["p_post"])
    assert len(x_post) == n_ep and len(run.stretch_phi) == n_ep - 1
    phi_hat_first = x_post[min(reset_epochs - {0})][6:9]
    assert np.linalg.norm(phi_hat_first) > 0.01  # the reset Jacobian is far from I
    # Prior mean and joint covariance of all epochs.
    mean = np.zeros((n_ep, dim))
    cov = np.zeros((n_ep * dim, n_ep * dim))
    blk = [slice(i * dim, (i + 1) * dim) for i in range(n_ep)]
    cov[blk[0], blk[0]] = p_post[0]  # no update at t0: the prior
    for k in range(n_ep - 1):
        a = np.eye(dim)
        a[:12] = run.stretch_phi[k]
        if k in reset_epochs:
            a = a @ (reset_jacobian(x_post[k][6:9], dim) if definition == "standard" else
                     invariant_reset_jacobian(x_post[k][:9], origin[k + 1] - origin[k], dim))
        q = store["p_pred"][k] - a @ p_post[k] @ a.T
        mean[k + 1] = a @ mean[k] + (store["x_pred"][k] - a @ x_post[k])
        cov[blk[k + 1], : (k + 1) * dim] = a @ cov[blk[k], : (k + 1) * dim]
        cov[: (k + 1) * dim, blk[k + 1]] = cov[blk[k + 1], : (k + 1) * dim].T
        cov[blk[k + 1], blk[k + 1]] = a @ cov[blk[k], blk[k]] @ a.T + (q + q.T) / 2
    # The attitude fixes.
    fix_t = np.array([i[0] for i in res.innovations])
    fix_epoch = np.searchsorted(res.epoch_index, np.searchsorted(res.trajectory.t, fix_t))
    h = np.zeros((3 * len(fix_t), n_ep * dim))
    z = np.zeros(3 * len(fix_t))
    for i, (e, inn) in enumerate(zip(fix_epoch, res.innovations)):
        h[3 * i:3 * i + 3, e * dim + 6:e * dim + 9] = -np.eye(3)
        z[3 * i:3 * i + 3] = inn[5:8] - store["x_pred"][e - 1][6:9]  # ν + H x⁻
    gain = np.linalg.solve(h @ cov @ h.T + np.eye(len(z)) * run.fix_sigma**2, h @ cov).T
    batch_mean = mean.ravel() + gain @ (z - h @ mean.ravel())
    batch_cov = cov - gain @ h @ cov
    xs, ps = rts_smooth(store["x_post"], store["p_post"], store["x_pred"], store["p_pred"], store["a"])
    for k in range(n_ep):
        ref = batch_cov[blk[k], blk[k]]
        scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
        np.testing.assert_allclose(ps[k] / scale, ref / scale, rtol=0, atol=1e-9, err_msg=f"epoch {k}")
        np.testing.assert_allclose(xs[k] / np.sqrt(np.diag(ref)), batch_mean[blk[k]] / np.sqrt(np.diag(ref)),
                                   rtol=0, atol=1e-9, err_msg=f"epoch {k}")
    traj, sigma = smooth_result(res)
    ks = res.epoch_index
    reported = [batch_cov[b, b] if definition == "standard" else
                standard_covariance(batch_cov[b, b], traj.velocity[k], traj.position[k] - o)
                for b, k, o in zip(blk, ks, origin)]
    np.testing.assert_allclose(sigma[ks], np.sqrt([np.diag(c)[:9] for c in reported]), rtol=1e-9)
    if definition == "invariant":  # the smoothed state is exp(−ξ^s) X̂ at the epochs: its invariant error is ξ^s
        assert np.abs(np.diff(origin, axis=0)).max() > 0.1  # the origin moves (m)
        assert not np.allclose(sigma[ks], np.sqrt([np.diag(batch_cov[b, b])[:9] for b in blk]), rtol=1e-3)
        for i, (k, row) in enumerate(zip(ks, store["nominal"])):
            xi = invariant_error((row[6:10], row[3:6], row[0:3]),
                                 (traj.attitude[k], traj.velocity[k], traj.position[k]), origin[i])
            np.testing.assert_allclose(xi, xs[i][:9], rtol=0, atol=1e-9, err_msg=f"epoch {i}")


def test_compiled_recursion_equals_its_numpy_specification(rng):
    """On an EKF run with attitude resets (G ≠ I folded into the stored transitions' first rows) the compiled RTS
    pass, with and without the covariances, equals the step-by-step numpy recursion to rounding: a different
    order of the same exact algebra (the means alone through one solve of a vector, C d = P Aᵀ (P⁻)⁻¹ d)."""
    res = attitude_reset_run(rng).result
    store = res.smoother
    args = [store[name] for name in ("x_post", "p_post", "x_pred", "p_pred", "a")]
    assert store["a"].shape[1:] == (12, res.state.dim)
    xs_ref, ps_ref = rts_smooth_reference(*args)
    steps = []
    xs, ps = rts_smooth(*args, progress=lambda j, n: steps.append((j, n)))
    xs_means, no_ps = rts_smooth(*args, covariances=False)
    scale = np.sqrt(np.diagonal(ps_ref, axis1=1, axis2=2))
    assert no_ps is None and steps[-1] == (len(xs) - 1, len(xs) - 1)
    assert np.abs(xs_ref[0] - store["x_post"][0]).max() / scale[0].max() > 1e-3  # the pass changed something
    for got in (xs, xs_means):
        np.testing.assert_allclose(got / scale, xs_ref / scale, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ps / (scale[:, :, None] * scale[:, None, :]),
                               ps_ref / (scale[:, :, None] * scale[:, None, :]), rtol=0, atol=1e-11)
    traj, sigma = smooth_result(res)
    traj_means, no_sigma = smooth_result(res, sigma=False)
    assert no_sigma is None
    np.testing.assert_array_equal(sigma[res.epoch_index], np.sqrt(np.diagonal(ps, axis1=1, axis2=2)[:, :9]))
    for name in ("position", "velocity", "attitude", "angular_rate"):
        np.testing.assert_allclose(getattr(traj_means, name), getattr(traj, name), rtol=0, atol=1e-12)
