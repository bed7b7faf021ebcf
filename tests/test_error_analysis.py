"""Analytical error model against closed forms, finite differences and full simulation."""

import numpy as np
import pytest

from gfnav.error_analysis import (
    kinematic_errors,
    output_sensitivities,
    paper10_bias_errors,
    propagate_first_order,
    rate_cramer_rao,
    solver_jacobian,
)
from gfnav.geometry import builtin_array, kinematic_vector
from gfnav.motion import ConstantMotion, rotation_integrals
from gfnav.sensor_model import SensorErrors, sensor_outputs, specific_force_at_sensors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState
from gfnav.strapdown import navigate_open_loop

F = np.array([50.0, 10.0, 10.0])
W = np.array([1.0, 2.0, 3.0])


def _solve_constant(solver, errors, f=F, w=W):
    x = kinematic_vector(f, np.zeros(3), w)[None, :]
    y, _ = sensor_outputs(solver.array, errors, x, 1e-3)
    sol = solver.solve(np.array([0.0]), y, w)
    return sol.specific_force[0], sol.angular_rate[0]


def test_equal_bias_gives_f_error_equal_to_bias_and_no_rate_error():
    bias = np.full(10, 0.37)
    df, dw = paper10_bias_errors(bias, W, 0.1)
    np.testing.assert_allclose(df, 0.37, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dw, 0.0, atol=1e-15)


def test_paper10_closed_form_matches_solver_jacobian():
    rng = np.random.default_rng(3)
    array = builtin_array("paper10", 0.1)
    solver = ArraySolver(array)
    bias = rng.normal(0, 0.01, 10)
    df_closed, dw_closed = paper10_bias_errors(bias, W, 0.1)
    errors = SensorErrors.none(10).with_values(bias=bias)
    df, _, dw = kinematic_errors(solver, errors, F[None], np.zeros((1, 3)), W[None])
    np.testing.assert_allclose(df[0], df_closed, atol=1e-14)
    np.testing.assert_allclose(dw[0], dw_closed, atol=1e-13)


@pytest.mark.parametrize("name", ["paper10", "triad12"])
def test_first_order_errors_match_finite_differences_of_the_full_solver(name):
    rng = np.random.default_rng(5)
    array = builtin_array(name, 0.1)
    solver = ArraySolver(array)
    eps = 1e-7
    errors = SensorErrors.none(array.n).with_values(
        bias=rng.normal(0, 1, array.n) * eps, scale=rng.normal(0, 1, array.n) * eps,
        misalignment=rng.normal(0, 1, (array.n, 2)) * eps)
    f0, w0 = _solve_constant(solver, SensorErrors.none(array.n))
    f1, w1 = _solve_constant(solver, errors)
    df, _, dw = kinematic_errors(solver, errors, F[None], np.zeros((1, 3)), W[None])
    np.testing.assert_allclose((f1 - f0) / eps, df[0] / eps, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose((w1 - w0) / eps, dw[0] / eps, rtol=1e-4, atol=1e-6)


def test_output_sensitivities_match_the_model():
    rng = np.random.default_rng(8)
    array = builtin_array("paper10", 0.1)
    f, dw, w = rng.normal(0, 5, 3), rng.normal(0, 2, 3), rng.normal(0, 2, 3)
    x = kinematic_vector(f, dw, w)[None, :]
    sens = output_sensitivities(array, f[None], dw[None], w[None])[0]
    base, _ = sensor_outputs(array, SensorErrors.none(10), x, 1e-3)
    eps = 1e-7
    for col, field in enumerate(["bias", "scale", "alpha", "beta"]):
        errors = SensorErrors.none(10)
        if field in ("alpha", "beta"):
            m = np.zeros((10, 2))
            m[:, col - 2] = eps
            errors = errors.with_values(misalignment=m)
        else:
            errors = errors.with_values(**{field: np.full(10, eps)})
        moved, _ = sensor_outputs(array, errors, x, 1e-3)
        np.testing.assert_allclose((moved - base)[0] / eps, sens[:, col], rtol=1e-5, atol=1e-6)


def test_rate_jacobian_is_singular_at_zero_rate():
    solver = ArraySolver(builtin_array("triad12", 0.1))
    jac = solver_jacobian(solver, np.array([[0.0, 1.0, 2.0]]))
    assert np.isinf(jac[0, 6]).any() and np.isfinite(jac[0, 7:9]).all()


def test_propagation_of_a_constant_force_error_matches_the_closed_form():
    t = np.linspace(0, 10, 10001)
    zero, q0 = np.zeros(3), np.array([1.0, 0, 0, 0])
    truth = ConstantMotion(F, W).kinematics(t, zero, zero, q0, zero)
    df = np.array([0.01, -0.02, 0.03])
    _, dv, dp = propagate_first_order(truth, truth.specific_force, np.tile(df, (len(t), 1)), np.zeros((len(t), 3)))
    _, first, second = rotation_integrals(W, t[-1:])
    np.testing.assert_allclose(dv[-1], first[0] @ df, rtol=1e-6)
    np.testing.assert_allclose(dp[-1], second[0] @ df, rtol=1e-6)


def test_first_order_propagation_matches_full_simulation_for_small_errors():
    rng = np.random.default_rng(11)
    array = builtin_array("paper10", 0.1)
    solver = ArraySolver(array)
    errors = SensorErrors.none(10).with_values(bias=rng.normal(0, 1e-4, 10),
                                               misalignment=rng.normal(0, 1e-5, (10, 2)))
    init = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), W, np.zeros(3))
    sim = simulate(array, errors, ConstantMotion(F, W), init, 5.0, 1000.0)
    nav = navigate_open_loop(solver, sim.truth.t, sim.outputs, sim.init)
    truth = sim.truth
    df, _, dw = kinematic_errors(solver, errors, truth.specific_force, truth.angular_accel, truth.angular_rate)
    _, _, dp = propagate_first_order(truth, truth.specific_force, df, dw)
    numerical = nav.position[-1] - truth.position[-1]
    assert np.all(np.abs(numerical - dp[-1]) < 0.01 * np.abs(dp[-1]).max())


def test_rate_cramer_rao_against_finite_differences_of_the_sensor_model(rng):
    """The bound from the design matrix equals √diag((HᵀH)⁻¹)σ with H by central differences of the vector model."""
    array = builtin_array("triad12", 0.1)
    f, dw, w = rng.normal(0, 3, 3), rng.normal(0, 2, 3), rng.normal(0, 2, 3)
    theta = np.concatenate([dw, f, w])

    def outputs(th):
        a = specific_force_at_sensors(array, th[3:6], th[0:3], th[6:9])
        return np.sum(a * array.axes, axis=-1).ravel()

    h = np.column_stack([(outputs(theta + e) - outputs(theta - e)) / 2e-6 for e in 1e-6 * np.eye(9)])
    sigma = 0.02
    expected = sigma * np.sqrt(np.diag(np.linalg.inv(h.T @ h))[6:9])
    assert rate_cramer_rao(array, w, sigma)[0] == pytest.approx(expected, rel=1e-6)
    # The bound scales with the noise and falls as 1/|ω| when the rate grows along its own direction.
    assert rate_cramer_rao(array, 10 * w, 2 * sigma)[0] == pytest.approx(expected / 5, rel=1e-6)
    assert np.all(np.isinf(rate_cramer_rao(array, np.zeros(3), sigma)))
