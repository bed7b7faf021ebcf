"""gfnav.strapdown: exactness where the rules are exact, the issue's acceptance figures, convergence order."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import harmonic, rk4_truth, rotation_distance

from gfnav.geometry import builtin_array
from gfnav.motion import ConstantMotion, Harmonic, HarmonicMotion
from gfnav.rotation import quat_from_rotvec, quat_multiply, quat_rotate
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState
from gfnav.strapdown import mechanize, navigate_open_loop, rotation_increments

Q0 = quat_from_rotvec(np.array([0.1, 0.4, -0.3]))


def test_constant_rate_attitude_is_exact_at_any_step():
    w = np.array([1.0, -2.0, 3.0])
    t = np.linspace(0.0, 5.0, 51)  # 0.1 s steps: 0.37 rad per step
    init = InitialState(np.zeros(3), np.zeros(3), Q0, w, np.zeros(3))
    traj = mechanize(t, np.zeros((51, 3)), np.tile(w, (51, 1)), init)
    exact = quat_multiply(Q0, quat_from_rotvec(w * t[:, None]))
    assert rotation_distance(traj.attitude, exact).max() < 1e-13
    np.testing.assert_allclose(rotation_increments(t, np.tile(w, (51, 1))), np.tile(w * 0.1, (50, 1)), rtol=1e-14)


def test_linear_acceleration_is_integrated_exactly(rng):
    t = np.cumsum(rng.uniform(0.01, 0.1, 40))
    a0, a1 = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.2, -0.1])
    g = np.array([0.0, 0.0, -9.81])
    f_nav = a0 + a1 * (t - t[0])[:, None] - g  # specific force, navigation frame
    f_body = quat_rotate(Q0 * [1, -1, -1, -1], f_nav)  # constant attitude, no rotation
    init = InitialState(np.array([1.0, 2.0, 3.0]), np.array([-1.0, 0.0, 2.0]), Q0, np.zeros(3), g)
    traj = mechanize(t, f_body, np.zeros((40, 3)), init)
    tau = (t - t[0])[:, None]
    np.testing.assert_allclose(traj.velocity, init.velocity + a0 * tau + a1 * tau**2 / 2, atol=1e-12)
    np.testing.assert_allclose(traj.position, init.position + init.velocity * tau + a0 * tau**2 / 2 + a1 * tau**3 / 6,
                               atol=1e-12)
    np.testing.assert_allclose(traj.attitude, np.tile(Q0, (40, 1)), atol=1e-15)


ZERO = np.zeros(3)
# (rate, specific force) of the acceptance motions, as independent functions for the RK4 truth
ACCEPTANCE = {
    "paper": (harmonic([1.0, 2.0, 3.0]), harmonic([50.0, 10.0, 10.0])),
    "r crosses": (harmonic([1.0, 2.0, 0.3], [0, 0, 2.0], [0, 0, 0.2]), harmonic([50.0, 10.0, 10.0])),
    "p crosses": (harmonic([0.2, 2.0, 1.0], [1.0, 0, 0], [0.3, 0, 0]), harmonic([50.0, 10.0, 10.0])),
    "reversal": (harmonic(ZERO, [1.0, 2.0, 3.0], [0.1] * 3, [np.pi / 2] * 3), harmonic([50.0, 10.0, 10.0])),
}
MOTIONS = {
    "paper": ConstantMotion(np.array([50.0, 10.0, 10.0]), np.array([1.0, 2.0, 3.0])),
    "r crosses": HarmonicMotion(Harmonic(np.array([1.0, 2.0, 0.3]), np.array([0, 0, 2.0]), np.array([0, 0, 0.2])),
                                specific_force=Harmonic(np.array([50.0, 10.0, 10.0]))),
    "p crosses": HarmonicMotion(Harmonic(np.array([0.2, 2.0, 1.0]), np.array([1.0, 0, 0]), np.array([0.3, 0, 0])),
                                specific_force=Harmonic(np.array([50.0, 10.0, 10.0]))),
    "reversal": HarmonicMotion(Harmonic(ZERO, np.array([1.0, 2.0, 3.0]), np.full(3, 0.1), np.full(3, np.pi / 2)),
                               specific_force=Harmonic(np.array([50.0, 10.0, 10.0]))),
}


@pytest.mark.parametrize(("motion", "limit"), [("paper", 0.01), ("r crosses", 0.01), ("p crosses", 0.01),
                                               ("reversal", 0.10)])
def test_acceptance_open_loop_error_after_10_s(motion, limit):
    """Issue 2, "Done when": error-free paper10 at 1 kHz, zero gravity, against an independent truth."""
    array = builtin_array("paper10")
    start = InitialState(ZERO, ZERO, np.array([1.0, 0.0, 0.0, 0.0]), ZERO, ZERO)
    sim = simulate(array, SensorErrors.none(10), MOTIONS[motion], start, 10.0, 1000.0)
    rate, force = ACCEPTANCE[motion]
    np.testing.assert_allclose(sim.init.angular_rate, rate(np.zeros(1))[0], atol=1e-15)
    traj = navigate_open_loop(ArraySolver(array), sim.truth.t, sim.outputs, sim.init)
    truth = rk4_truth(rate, force, sim.truth.t, start.attitude, ZERO, ZERO, ZERO)
    error = np.linalg.norm(traj.position[-1] - truth.position[-1])
    assert error < limit
    assert np.linalg.norm(truth.position[-1]) > 100  # a real trajectory: the error is relative to ~km
    # the truth simulator itself is far more accurate than what it tests
    assert np.linalg.norm(sim.truth.position[-1] - truth.position[-1]) < 1e-6


def test_mechanization_is_second_order_in_the_sample_rate():
    rate, force = ACCEPTANCE["r crosses"]
    errors = []
    for fs in (50.0, 100.0, 200.0):
        t = np.arange(0.0, 4.0 + 1e-9, 1 / fs)
        init = InitialState(ZERO, np.array([1.0, 0.0, 0.0]), Q0, rate(t[:1])[0], np.array([0.0, 0.0, -9.81]))
        traj = mechanize(t, force(t), rate(t), init)
        truth = rk4_truth(rate, force, t, Q0, init.velocity, ZERO, init.gravity, substeps=int(800 / fs))
        errors.append((np.abs(traj.position[-1] - truth.position[-1]).max(),
                       rotation_distance(traj.attitude, truth.attitude).max()))
    for coarse, fine in zip(errors, errors[1:]):
        for e0, e1 in zip(coarse, fine):
            assert 3.6 < e0 / e1 < 4.4  # 2² = 4


@pytest.mark.parametrize("n", [1, 2, 10])
def test_trajectory_starts_at_the_initial_state(rng, n):
    t = np.arange(n) * 0.01
    init = InitialState(rng.standard_normal(3), rng.standard_normal(3), Q0, ZERO, ZERO)
    traj = mechanize(t, rng.standard_normal((n, 3)), rng.standard_normal((n, 3)), init)
    np.testing.assert_array_equal(traj.position[0], init.position)
    np.testing.assert_array_equal(traj.velocity[0], init.velocity)
    np.testing.assert_allclose(traj.attitude[0], Q0, rtol=1e-15)
    assert traj.position.shape == traj.velocity.shape == traj.angular_rate.shape == (n, 3)
    assert traj.attitude.shape == (n, 4)
    solution = ArraySolver(builtin_array("paper10")).solve(t, rng.standard_normal((n, 10)), np.ones(3))
    assert solution.angular_rate.shape == solution.specific_force.shape == (n, 3)
