"""The calibration checks itself: wrong set-ups and bad sensors are refused naming the cause, and the σ stay
honest when the schedule cannot identify every parameter (one static pose)."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_data import GRAVITY, RATE, paper10_case, short_schedule, simulate_outputs, true_parameters

from gfnav.calibration.design import schedule_kinematics
from gfnav.calibration.model import budget_sigma
from gfnav.calibration.report import to_calibration
from gfnav.calibration.schedule import schedule_from_plan
from gfnav.calibration.solver import calibrate
from gfnav.exceptions import InputError
from gfnav.sensor_model import tangent_basis

NOISE = 1e-4  # (m/s²)/√Hz: σ = 0.7 mm/s² per sample at 50 Hz


@pytest.fixture(scope="module")
def case():
    """paper10 on the short schedule, true bias, scale and axis errors, nominal positions."""
    array, kin, theta, _ = paper10_case(seed=4)
    theta[:, 4:] = 0.0
    return array, kin, theta, simulate_outputs(array, theta, kin, NOISE, np.random.default_rng(4))


@pytest.mark.parametrize("gravity, message", [
    (-GRAVITY, "gravity sign flipped"),
    (np.zeros(3), "wrong gravity magnitude"),
    (np.array([0.0, 0.0, -9.0]), "wrong gravity magnitude"),
])
def test_wrong_gravity_is_refused_before_the_fit(case, gravity, message):
    array, _, _, y = case
    kin = schedule_kinematics(short_schedule(), RATE, gravity)  # the table log with the user's --gravity
    with pytest.raises(InputError, match=message) as info:
        calibrate(array, kin, y)
    assert info.value.where == "--gravity"


def test_table_log_in_another_frame_is_refused(case):
    array, _, _, y = case
    kin = schedule_kinematics(short_schedule(), RATE, np.array([-9.80665, 0.0, 0.0]))  # navigation frame turned 90°
    with pytest.raises(InputError, match=r"table log in another frame\? .* up to (89|90)\.\d°") as info:
        calibrate(array, kin, y)
    assert info.value.where == "--table"


def _with_column(y, k, column):
    out = y.copy()
    out[:, k] = column
    return out


@pytest.mark.parametrize("column, message", [
    (lambda y: 0.0, r"dead or stuck sensor\(s\): m3 \(constant at 0 m/s²"),
    (lambda y: 0.3, r"dead or stuck sensor\(s\): m3 \(constant at 0.3 m/s²"),
    (lambda y: np.random.default_rng(0).normal(0, 7e-4, len(y)), r"dead, saturated or miswired sensor\): m3 \("),
    (lambda y: np.clip(y[:, 2], -9.0, 9.0), r"dead, saturated or miswired sensor\): m3 \(-?9 m/s² instead of"),
])
def test_dead_stuck_or_saturated_sensor_is_named(case, column, message):
    array, kin, _, y = case
    with pytest.raises(InputError, match=message) as info:
        calibrate(array, kin, _with_column(y, 2, column(y)))
    assert "m1" not in str(info.value) and "m4" not in str(info.value)


def test_a_sensor_that_saturates_in_the_spins_fails_the_fit_check(case):
    array, kin, _, y = case
    spinning = np.linalg.norm(kin[:, 6:9], axis=1) > 0.5
    clipped = np.where(spinning, np.clip(y[:, 0], -0.5, 0.5), y[:, 0])
    with pytest.raises(InputError, match=r"for sensor\(s\) m1 \(m1: residual RMS .* a dead, saturated or faulty"):
        calibrate(array, kin, _with_column(y, 0, clipped))


def test_unmodelled_position_offsets_fail_the_fit_check(case):
    array, kin, theta, _ = case
    rng = np.random.default_rng(5)
    theta = theta.copy()
    theta[:, 4:] = rng.normal(0, 2e-3, (array.n, 3))
    y = simulate_outputs(array, theta, kin, NOISE, rng)
    with pytest.raises(InputError, match="outputs at rest fit: the motion does not, position offsets not estimated"):
        calibrate(array, kin, y)
    result = calibrate(array, kin, y, ("bias", "scale", "axis", "position"), explicit=True)
    assert np.max(np.abs(result.theta[:, 4:] - theta[:, 4:]) / result.sigma[:, 4:]) < 5


def test_a_good_set_up_passes_with_the_noise_at_rest(case):
    array, kin, _, y = case
    result = calibrate(array, kin, y)
    assert result.messages == []
    assert np.allclose(result.noise_sigma, NOISE * np.sqrt(RATE), rtol=0.05)


# --------------------------------------------------------------------------- one static pose

def _one_pose(up):
    """Model inputs of 5 s at rest with the specific force along the body direction ``up``."""
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    return schedule_kinematics(schedule_from_plan([("static", (0.0, 0.0, 1.0))], static_time=5.0), RATE,
                               -9.80665 * up)


@pytest.mark.parametrize("up", [(0.0, 0.0, 1.0), (1.0, 2.0, 3.0)])
def test_one_static_pose_reports_honest_sigma(up):
    """One pose determines one combination per sensor: the bias is estimated, σ including the budget of the
    scale and misalignment it is confounded with; everything else is not estimated (σ null)."""
    array = paper10_case()[0]
    kin = _one_pose(up)
    rng = np.random.default_rng(11)
    prior = budget_sigma()
    z = []
    for _ in range(10):
        theta = true_parameters(rng, array.n, position=0.0)
        result = calibrate(array, kin, simulate_outputs(array, theta, kin, NOISE, rng))
        assert np.array_equal(result.estimated[:, :4], np.tile([True, False, False, False], (array.n, 1)))
        z.append((result.theta[:, 0] - theta[:, 0]) / result.sigma[:, 0])
    z = np.concatenate(z)
    assert 0.8 < np.sqrt(np.mean(z**2)) < 1.25 and np.max(np.abs(z)) < 4.5
    # The bias σ is the closed form: noise, and the budget of scale and tilt times the specific force.
    f = kin[0, 0:3]
    u1, u2 = tangent_basis(array.axes)
    closed = np.sqrt(result.noise_sigma**2 / len(kin) + (array.axes @ f) ** 2 * prior[1] ** 2
                     + ((u1 @ f) ** 2 + (u2 @ f) ** 2) * prior[2] ** 2)
    assert np.allclose(result.sigma[:, 0], closed, rtol=1e-6, atol=0)
    assert any("fixed at the prior 0" in m for m in result.messages)
    cal = to_calibration(result, {})
    assert np.isnan(cal.scale_sigma).all() and np.isnan(cal.axis_sigma).all() and np.isfinite(cal.bias_sigma).all()
    assert np.all(cal.scale == 0.0) and np.array_equal(cal.axis, array.axes)  # the prior values
