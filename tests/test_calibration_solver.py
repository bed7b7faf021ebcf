"""Calibration solver: exact recovery, honest covariance, identifiability, separability."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_data import GRAVITY, RATE, paper10_case, short_schedule, simulate_outputs, true_parameters

from gfnav.calibration.design import crb_sigma, schedule_kinematics
from gfnav.calibration.model import CLASSES, budget_sigma, sensor_constants
from gfnav.calibration.schedule import AXES, schedule_from_plan
from gfnav.calibration.solver import (
    DEFAULT_ESTIMATE,
    Factors,
    LeastSquares,
    calibrate,
    estimate,
    free_mask,
    free_parameters,
    parse_estimate,
)
from gfnav.exceptions import InputError
from gfnav.geometry import builtin_array

ALL = tuple(CLASSES)


def test_noise_free_recovery_to_round_off():
    array, kin, theta, y = paper10_case(seed=5)
    result = calibrate(array, kin, y, ALL, explicit=True)
    err = np.abs(result.theta - theta)
    assert err[:, 0].max() < 1e-11  # m/s²
    assert err[:, 1].max() < 1e-11
    assert err[:, 2:4].max() < 1e-11  # rad
    assert err[:, 4:].max() < 1e-11  # m
    assert np.max(np.abs(result.residuals)) < 1e-11
    assert result.messages == []


def test_default_classes_recover_without_positions():
    array, kin, theta, _ = paper10_case(seed=6)
    theta[:, 4:] = 0.0
    y = simulate_outputs(array, theta, kin)
    result = calibrate(array, kin, y)
    assert not result.estimated[:, 4:].any()
    assert np.abs(result.theta[:, :4] - theta[:, :4]).max() < 1e-11


def test_covariance_matches_small_monte_carlo():
    array = builtin_array("paper10", 0.1)
    kin = schedule_kinematics(short_schedule(), RATE, GRAVITY)
    factors = Factors(array, kin, 13)
    mask, _ = free_parameters(array, factors.r, ALL, explicit=True)
    problem = LeastSquares(array.n, 13, mask)
    consts = sensor_constants(array)
    density = 2e-4
    rng = np.random.default_rng(7)
    errs, sigmas = [], []
    for _ in range(120):
        theta = true_parameters(rng, array.n)
        e = estimate(problem, consts, factors.compress(simulate_outputs(array, theta, kin, density, rng)), len(kin))
        errs.append(e.theta - theta)
        sigmas.append(np.sqrt(np.diagonal(e.covariance, axis1=1, axis2=2)))
    errs, sigmas = np.array(errs), np.array(sigmas)
    crb = crb_sigma(array, kin, density * np.sqrt(RATE))
    for slots in CLASSES.values():
        ratio = np.sqrt(np.mean(errs[:, :, slots] ** 2)) / np.sqrt(np.mean(crb[:, slots] ** 2))
        z = errs[:, :, slots] / sigmas[:, :, slots]
        assert 0.85 < ratio < 1.15
        assert abs(z.mean()) < 0.15 and 0.85 < z.std() < 1.15
        assert np.allclose(np.median(sigmas[:, :, slots], axis=0), crb[:, slots], rtol=0.05)


def test_joint_problem_equals_per_sensor_problems():
    array, kin, _, y = paper10_case(seed=8, noise_density=1e-3)
    joint = calibrate(array, kin, y, ALL, explicit=True)
    for k in (0, 6):
        single = builtin_array("paper10", 0.1)
        sub = type(single)(single.name, (single.ids[k],), single.positions[k:k + 1], single.axes[k:k + 1])
        alone = calibrate(sub, kin, y[:, k:k + 1], ALL, explicit=True)
        assert np.allclose(alone.theta[0], joint.theta[k], rtol=0, atol=1e-12)
        assert np.allclose(alone.covariance[0], joint.covariance[k], rtol=1e-9, atol=0)


def test_poor_schedule_requested_positions_is_an_error():
    array = builtin_array("paper10", 0.1)
    z_only = schedule_from_plan([("static", AXES["+z"]), ("spin", AXES["+z"], 2.0), ("spin", AXES["+z"], -2.0)],
                                static_time=2.0, spin_time=4.0, ramp=1.0)  # one pose, one spin axis
    kin = schedule_kinematics(z_only, RATE, GRAVITY)
    y = simulate_outputs(array, np.zeros((array.n, 7)), kin)
    with pytest.raises(InputError, match=r"cannot identify the requested parameter\(s\) .*m1\.dz"):
        calibrate(array, kin, y, ALL, explicit=True)
    with pytest.raises(InputError, match=r"m8\.scale"):  # m8 (on the spin axis, senses b1) sees nothing
        calibrate(array, kin, y, ("scale",), explicit=True)
    assert calibrate(array, kin, y, ("bias",), explicit=True).estimated[:, 0].all()


def test_poor_schedule_default_classes_fixed_at_prior():
    array = builtin_array("paper10", 0.1)
    two_poses = schedule_from_plan([("static", AXES["+z"]), ("static", AXES["+x"])], static_time=2.0,
                                   move_time=2.0)
    kin = schedule_kinematics(two_poses, RATE, GRAVITY)
    rng = np.random.default_rng(9)
    theta = true_parameters(rng, array.n, position=0.0)
    result = calibrate(array, kin, simulate_outputs(array, theta, kin, 1e-4, rng))
    assert "fixed at the prior 0" in result.messages[0] and "not identifiable" in result.messages[0]
    assert not result.estimated.all()
    requested = free_mask(array.n, DEFAULT_ESTIMATE)
    fixed = requested & ~result.estimated  # at their budget σ (the prior); positions not requested: exact
    assert np.array_equal(result.sigma[fixed], np.broadcast_to(budget_sigma(), fixed.shape)[fixed])
    assert np.all(result.sigma[~requested] == 0.0)
    assert np.all(np.isfinite(result.sigma))


def test_parse_estimate():
    assert parse_estimate(None) == (("bias", "scale", "axis"), False)
    assert parse_estimate("bias, position") == (("bias", "position"), True)
    with pytest.raises(InputError, match="unknown parameter class"):
        parse_estimate("bias,gyro")
