"""The CasADi measurement model agrees with gfnav's numpy model; the compression is exact."""

from __future__ import annotations

import numpy as np
from calibration_data import paper10_case

from gfnav.calibration.model import (
    coefficient_functions,
    features,
    map_samples,
    one_sample_function,
    sensor_constants,
)
from gfnav.calibration.solver import Factors
from gfnav.geometry import builtin_array


def test_casadi_model_matches_numpy_model():
    array, kin, theta, y = paper10_case(seed=1)
    theta = theta * 20  # larger errors: the models must agree beyond the small-angle range
    from calibration_data import simulate_outputs

    y = simulate_outputs(array, theta, kin)
    y_hat = map_samples(one_sample_function(array.n), [theta.T, sensor_constants(array).T], kin, chunk=700)
    assert np.max(np.abs(y_hat - y)) < 1e-12 * np.max(np.abs(y))


def test_features_times_coefficients_is_the_model():
    array = builtin_array("chen6", 0.07)
    rng = np.random.default_rng(3)
    kin = rng.standard_normal((50, 9)) * [9, 9, 9, 4, 4, 4, 3, 3, 3]
    theta = rng.standard_normal((array.n, 7)) * 1e-2
    consts = sensor_constants(array)
    y_hat = map_samples(one_sample_function(array.n), [theta.T, consts.T], kin)
    coeff, _ = coefficient_functions(13)
    for k in range(array.n):
        g = np.asarray(coeff(theta[k], consts[k])).ravel()
        assert np.allclose(features(kin, array.positions[k], 13) @ g, y_hat[:, k], rtol=0, atol=1e-12)


def test_compressed_objective_equals_sum_of_squares():
    array, kin, theta, y = paper10_case(seed=2, noise_density=1e-3)
    factors = Factors(array, kin, 13)
    data = factors.compress(y)
    consts = sensor_constants(array)
    coeff, _ = coefficient_functions(13)
    trial = theta + 1e-3
    raw = np.sum((y - map_samples(one_sample_function(array.n), [trial.T, consts.T], kin)) ** 2, axis=0)
    for k in range(array.n):
        g = np.asarray(coeff(trial[k], consts[k])).ravel()
        assert np.isclose(np.sum((data.z[k] - data.r[k] @ g) ** 2) + data.rest[k], raw[k], rtol=1e-10)
