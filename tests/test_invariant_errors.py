"""The right-invariant (SE₂(3)) error definition of the reference prototype: F and the reset Jacobian against finite
differences of the true dynamics and of the reset, and the filter with it on a short run."""

from __future__ import annotations

import json

import numpy as np

from gfnav.filter.model import (
    continuous_error_model,
    invariant_correction,
    invariant_error,
    invariant_error_model,
    invariant_reset_jacobian,
    invariant_second_order,
    invariant_second_order_mean,
    standard_error_map,
)
from gfnav.rotation import quat_from_rotvec, quat_multiply, quat_to_matrix

GRAVITY = np.array([0.0, 0.0, 9.81])
NO_SENSORS = np.zeros((6, 0))


def _pose(rng, speed: float = 5.0, distance: float = 3.0):
    """A random extended pose (q, v, p) and origin o with p − o of about ``distance`` m."""
    q = quat_from_rotvec(rng.normal(0, 1.0, 3))
    origin = rng.normal(0, 100.0, 3)
    return q, rng.normal(0, speed, 3), origin + rng.normal(0, distance, 3), origin


def _moved(q, v, p, w, f, t):
    """The pose after t (s) along its tangent: Ċ = C[ω]×, v̇ = Cf + g, ṗ = v (enough for a first derivative)."""
    return quat_multiply(q, quat_from_rotvec(w * t)), v + t * (quat_to_matrix(q) @ f + GRAVITY), p + t * v


def _error_rate(truth, nominal, origin, inputs, hat_inputs, h=1e-5):
    """dξ/dt by central differences of ξ = log(X̂ X⁻¹) along both poses' dynamics."""
    def at(t):
        return invariant_error(_moved(*nominal, *hat_inputs, t), _moved(*truth, *inputs, t), origin)
    return (at(h) - at(-h)) / (2 * h)


def _perturbed(rng, truth, origin, scale):
    """A nominal X̂ = exp(ξ) X = exp(−(−ξ)) X with ξ ~ N(0, scale²) per component, and ξ = log(X̂ X⁻¹)."""
    q, v, p = truth
    xi = rng.normal(0, scale, 9)
    q_hat, v_hat, p_rel = invariant_correction(q, v, p - origin, -xi)
    nominal = (q_hat, v_hat, origin + p_rel)
    np.testing.assert_allclose(invariant_error(nominal, truth, origin), xi, atol=1e-12)  # exp and log agree
    return nominal, xi


def test_invariant_navigation_error_is_exactly_linear_without_sensor_errors():
    """Without rate and specific-force errors ξ̇ = A ξ exactly (log-linear), even at a 0.3 rad attitude error: the
    second-order term −½[φ]×²Ĉf of the standard velocity error has no counterpart; the standard model's F, in its
    own coordinates, misses the same derivative by that term."""
    rng = np.random.default_rng(3)
    truth_q, v, p, origin = _pose(rng)
    w, f = rng.normal(0, 0.5, 3), np.array([0.3, -0.5, -9.7])
    nominal, xi = _perturbed(rng, (truth_q, v, p), origin, 0.15)
    assert np.linalg.norm(xi[6:9]) > 0.15
    c_hat = quat_to_matrix(nominal[0])
    f_model, _ell = invariant_error_model(c_hat, GRAVITY, nominal[1], nominal[2] - origin, NO_SENSORS)
    rate = _error_rate((truth_q, v, p), nominal, origin, (w, f), (w, f))
    np.testing.assert_allclose(rate, f_model[:9, :9] @ xi, atol=1e-6 * np.abs(rate).max())
    # the standard errors (p̂ − p, v̂ − v, φ) with the standard F: first order only
    std = np.concatenate([nominal[2] - p, nominal[1] - v, xi[6:9]])
    f_std, _ = continuous_error_model(c_hat, f, NO_SENSORS)
    v_rate = c_hat @ f - quat_to_matrix(truth_q) @ f  # d(v̂ − v)/dt
    assert np.linalg.norm(v_rate - (f_std[:9, :9] @ std)[3:6]) > 0.05  # ½|φ|²|f| ≈ 0.2 m/s² of second order


def test_invariant_error_model_against_finite_differences():
    """With rate and specific-force errors δω, δf, F (and L's δf column) is the first-order part of the true ξ̇:
    the remainder falls as the square of the errors (×1/100 for errors ×1/10).  Without δf, the rate error's
    second-order terms (invariant_second_order) are that remainder: what is left falls as the cube."""
    rng = np.random.default_rng(4)
    truth_q, v, p, origin = _pose(rng)
    w, f = rng.normal(0, 0.5, 3), np.array([0.3, -0.5, -9.7])
    remainders, third = [], []
    for scale in (1e-2, 1e-3):
        sub = np.random.default_rng(5)
        nominal, xi = _perturbed(sub, (truth_q, v, p), origin, scale)
        dw, df = sub.normal(0, scale, 3), sub.normal(0, 10 * scale, 3)
        c_hat = quat_to_matrix(nominal[0])
        f_model, ell = invariant_error_model(c_hat, GRAVITY, nominal[1], nominal[2] - origin, NO_SENSORS)
        predicted = f_model[:9, :12] @ np.concatenate([xi, dw]) + ell[:9, 3:6] @ df
        actual = _error_rate((truth_q, v, p), nominal, origin, (w, f), (w + dw, f + df))
        assert np.linalg.norm(actual) > 10 * scale  # the linear part is what is tested
        remainders.append(np.linalg.norm(actual - predicted))
        no_df = _error_rate((truth_q, v, p), nominal, origin, (w, f), (w + dw, f))[:6] - (
            f_model[:6, :12] @ np.concatenate([xi, dw]))
        second = np.concatenate([invariant_second_order(xi[6:9], xi[0:3], c_hat @ dw, nominal[2] - origin),
                                 invariant_second_order(xi[6:9], xi[3:6], c_hat @ dw, nominal[1])])
        third.append(np.linalg.norm(no_df - second))
        assert third[-1] < 0.01 * np.linalg.norm(no_df)
    assert 50 < remainders[0] / remainders[1] < 200, remainders
    assert 500 < third[0] / third[1] < 2000, third


def test_second_order_mean_against_sampling():
    """The mean of the rate error's second-order terms over a Gaussian ξ (the filter's modelled part) against
    2·10⁵ draws, within 4 standard errors of the sample mean; it is not small against their spread."""
    rng = np.random.default_rng(8)
    a = rng.normal(size=(12, 12))
    moment = a @ a.T * 1e-3
    c, v, p_rel = quat_to_matrix(quat_from_rotvec(rng.normal(0, 1, 3))), rng.normal(0, 5, 3), rng.normal(0, 3, 3)
    xi = rng.multivariate_normal(np.zeros(12), moment, 200_000)
    c_dw = xi[:, 9:12] @ c.T
    for block, reference, mean in zip((slice(0, 3), slice(3, 6)), (p_rel, v),
                                      invariant_second_order_mean(moment, c, v, p_rel)):
        samples = invariant_second_order(xi[:, 6:9], xi[:, block], c_dw, reference)
        standard_error = samples.std(axis=0) / np.sqrt(len(samples))
        np.testing.assert_array_less(np.abs(samples.mean(axis=0) - mean), 4 * standard_error)
        assert np.linalg.norm(mean) > 0.1 * np.linalg.norm(samples.std(axis=0))


def test_invariant_reset_jacobian_against_finite_differences():
    """G of the reset X̂ ← exp(−ξ̂) X̂ with the origin moved to the new nominal position: ∂ξ⁺/∂ξ by finite
    differences of that reset, within O(|ξ̂|²) (the next BCH term) of G; the origin shift (3 m) enters exactly."""
    rng = np.random.default_rng(6)
    q, v, p, origin = _pose(rng)
    x_hat = rng.normal(0, 1e-2, 9)
    q_plus, v_plus, p_rel_plus = invariant_correction(q, v, p - origin, x_hat)
    nominal_plus = (q_plus, v_plus, origin + p_rel_plus)
    shift = p_rel_plus  # the new origin: the corrected nominal position

    def after_reset(xi):
        tq, tv, tp = invariant_correction(q, v, p - origin, xi)  # the truth X = exp(−ξ) X̂
        return invariant_error(nominal_plus, (tq, tv, origin + tp), origin + shift)

    h = 1e-6
    g_fd = np.column_stack([(after_reset(x_hat + h * e) - after_reset(x_hat - h * e)) / (2 * h) for e in np.eye(9)])
    np.testing.assert_allclose(after_reset(x_hat), 0.0, atol=1e-12)  # the reset leaves no mean
    g = invariant_reset_jacobian(x_hat, shift, 12)[:9, :9]
    assert np.abs(g_fd - np.eye(9)).max() > 1.0  # the origin shift
    first_order = np.abs(g_fd - invariant_reset_jacobian(np.zeros(9), shift, 12)[:9, :9]).max()
    assert first_order > 1e-3  # the BCH term −½ ad_ξ̂ is visible …
    assert np.abs(g_fd - g).max() < 0.02 * first_order  # … and G has it


def test_standard_error_map_against_the_exact_errors():
    """e_std = T ξ to first order: p̂ − p and v̂ − v of a nominal with a small invariant error."""
    rng = np.random.default_rng(7)
    q, v, p, origin = _pose(rng)
    nominal, xi = _perturbed(rng, (q, v, p), origin, 1e-4)
    t_map = standard_error_map(nominal[1], nominal[2] - origin)
    exact = np.concatenate([nominal[2] - p, nominal[1] - v, xi[6:9]])
    np.testing.assert_allclose((t_map[:9, :9] @ xi), exact, atol=1e-6)
    assert np.abs(exact - xi).max() > 1e-4  # the map is not the identity here


def test_fast_variant(tmp_path):
    """The study's fast variant (2 runs × 5 s, slow calibrated paper10): both definitions estimate the same
    trajectory (the invariant reset, fix Jacobian and output correction are in use), and the invariant filter's own
    coordinates are about as consistent as its standard errors."""
    from gfnav.experiments.invariant import FILTERS, run

    results = run(tmp_path, fast=True)
    assert json.loads((tmp_path / "results.json").read_text())["setup"]["filters"] == list(FILTERS)
    assert (tmp_path / "invariant.png").stat().st_size > 1000
    filters = results["cases"]["paper10 d=0.2 slow calibrated"]["filters"]
    standard, invariant = filters["standard"], filters["invariant"]
    # measured 0.7424 / 0.7426 m: a wrong sign in the reset or the fix Jacobian moves the position by metres
    assert abs(invariant["position_rmse_m"] / standard["position_rmse_m"] - 1) < 0.01
    own = invariant["own_coordinates_anees"]  # measured 3.15 / 3.16 against 2.80 / 3.17 in the standard errors
    assert abs(own["position"] / invariant["anees"]["position"] - 1) < 0.3
    assert abs(own["velocity"] / invariant["anees"]["velocity"] - 1) < 0.3


def test_kernel_second_order_mean_is_the_model_s():
    """The compiled kernel's mean of the rate error's second-order terms (gfnav.filter.kernel.invariant_mean_drift,
    over P + x xᵀ at the nominal q̂, v̂, p̂ − o) equals the model's invariant_second_order_mean (sampled above)."""
    from gfnav.filter import kernel

    rng = np.random.default_rng(9)
    a = rng.normal(size=(15, 15))
    p, x = a @ a.T * 1e-4, rng.normal(0, 1e-2, 15)  # 12 navigation states and three more, as in the filter
    q, v, p_rel = quat_from_rotvec(rng.normal(0, 1, 3)), rng.normal(0, 5, 3), rng.normal(0, 3, 3)
    drift_p, drift_v = np.empty(3), np.empty(3)
    kernel.invariant_mean_drift(p, x, q, v, p_rel, drift_p, drift_v)
    expected = invariant_second_order_mean(p + np.outer(x, x), quat_to_matrix(q), v, p_rel)
    np.testing.assert_allclose(drift_p, expected[0], rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(drift_v, expected[1], rtol=1e-12, atol=1e-16)
    assert np.abs(expected[0]).min() > 1e-6 and np.abs(expected[1]).min() > 1e-6
