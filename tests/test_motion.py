"""gfnav.motion: truth profiles against an independent RK4, convergence orders and exact kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import harmonic, rk4_truth, rotation_distance

from gfnav.motion import ConstantMotion, Harmonic, HarmonicMotion, Segment, TableSchedule
from gfnav.rotation import quat_from_rotvec, quat_rotate

Q0 = quat_from_rotvec(np.array([0.3, -0.2, 0.5]))
V0, P0 = np.array([1.0, -2.0, 0.5]), np.array([10.0, 20.0, -5.0])
G = np.array([0.0, 0.0, 9.81])

# Every rate component crosses zero (|constant| < amplitude), at different times.
CROSSING_RATE = Harmonic(np.array([0.3, 1.0, -0.5]), np.array([1.5, 2.0, 1.0]), np.array([0.2, 0.15, 0.3]),
                         np.array([0.0, 1.0, 2.0]))
BODY_FORCE = Harmonic(np.array([5.0, 1.0, -2.0]), np.array([3.0, 2.0, 1.0]), np.array([0.1, 0.2, 0.25]), np.zeros(3))


def test_constant_motion_matches_rk4():
    t = np.linspace(0.0, 10.0, 2001)
    f, w = np.array([50.0, 10.0, 10.0]), np.array([1.0, 2.0, 3.0])
    truth = ConstantMotion(f, w).kinematics(t, P0, V0, Q0, G)
    ref = rk4_truth(harmonic(w), harmonic(f), t, Q0, V0, P0, G, substeps=4)
    assert rotation_distance(truth.attitude, ref.attitude).max() < 1e-10
    assert np.abs(truth.velocity - ref.velocity).max() < 1e-8
    assert np.abs(truth.position - ref.position).max() < 1e-8
    assert np.all(truth.angular_rate == w) and np.all(truth.specific_force == f) and not truth.angular_accel.any()


def test_constant_motion_without_rotation_is_a_parabola():
    t = np.linspace(2.0, 5.0, 7)
    f = np.array([1.0, 2.0, 3.0])
    truth = ConstantMotion(f, np.zeros(3)).kinematics(t, P0, V0, Q0, G)
    tau = (t - 2.0)[:, None]
    a = quat_rotate(Q0, f) + G
    np.testing.assert_allclose(truth.velocity, V0 + a * tau, atol=1e-13)
    np.testing.assert_allclose(truth.position, P0 + V0 * tau + a * tau**2 / 2, atol=1e-12)


def harmonic_truth(substeps: int, t: np.ndarray):
    return HarmonicMotion(CROSSING_RATE, specific_force=BODY_FORCE, substeps=substeps).kinematics(t, P0, V0, Q0, G)


def test_harmonic_truth_is_fourth_order():
    t = np.linspace(0.0, 4.0, 41)  # coarse 10 Hz grid so that the integration error shows
    reference = harmonic_truth(8, t)
    coarse, fine = harmonic_truth(1, t), harmonic_truth(2, t)
    att = [rotation_distance(k.attitude, reference.attitude).max() for k in (coarse, fine)]
    pos = [np.abs(k.position - reference.position).max() for k in (coarse, fine)]
    vel = [np.abs(k.velocity - reference.velocity).max() for k in (coarse, fine)]
    for errors in (att, pos, vel):
        assert 12 < errors[0] / errors[1] < 20  # 2⁴ = 16
    assert att[1] < 1e-6 and pos[1] < 1e-5


def test_harmonic_truth_matches_rk4():
    t = np.linspace(0.0, 4.0, 401)
    truth = harmonic_truth(8, t)
    ref = rk4_truth(CROSSING_RATE.value, BODY_FORCE.value, t, Q0, V0, P0, G, substeps=8)
    assert rotation_distance(truth.attitude, ref.attitude).max() < 1e-10
    assert np.abs(truth.position - ref.position).max() < 1e-9
    # every component does cross zero in this motion
    assert all(np.any(np.diff(np.sign(truth.angular_rate[:, c])) != 0) for c in range(3))


def test_harmonic_derivatives_are_consistent():
    t = np.linspace(0.0, 3.0, 3001)
    truth = harmonic_truth(4, t)
    h = t[1] - t[0]
    rate_fd = (truth.angular_rate[2:] - truth.angular_rate[:-2]) / (2 * h)
    np.testing.assert_allclose(rate_fd, truth.angular_accel[1:-1], atol=1e-4)
    np.testing.assert_allclose(truth.specific_force, BODY_FORCE.value(t), rtol=0, atol=0)


def test_harmonic_integrals_are_exact():
    h = Harmonic(np.array([0.5, -1.0, 0.0]), np.array([2.0, 1.0, 3.0]), np.array([0.3, 0.0, 1.1]),
                 np.array([0.4, 1.2, -0.7]))
    t = np.linspace(0.0, 2.0, 20001)
    first, second = h.integrals(t)
    v = h.value(t)
    trap = np.concatenate([np.zeros((1, 3)), np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(t)[:, None], axis=0)])
    np.testing.assert_allclose(first, trap, atol=1e-7)
    np.testing.assert_allclose(np.gradient(second, t, axis=0, edge_order=2), first, atol=1e-7)


def test_navigation_frame_translation_is_analytic_and_consistent():
    accel = Harmonic(np.array([0.5, -1.0, 9.81]), np.array([2.0, 1.0, 0.5]), np.array([0.3, 0.2, 0.5]),
                     np.array([0.1, 0.0, 1.0]))
    motion = HarmonicMotion(CROSSING_RATE, nav_acceleration=accel, substeps=4)
    t = np.linspace(1.0, 4.0, 3001)
    truth = motion.kinematics(t, P0, V0, Q0, G)
    h = t[1] - t[0]
    # central differences: error h²/6 · (third derivative) < 1e-5 here
    np.testing.assert_allclose((truth.position[2:] - truth.position[:-2]) / (2 * h), truth.velocity[1:-1], atol=1e-5)
    np.testing.assert_allclose((truth.velocity[2:] - truth.velocity[:-2]) / (2 * h), accel.value(t)[1:-1], atol=1e-5)
    np.testing.assert_allclose(truth.position[0], P0, atol=1e-14)
    np.testing.assert_allclose(truth.velocity[0], V0, atol=1e-14)
    # the body-frame specific force is what an accelerometer at the reference point senses
    np.testing.assert_allclose(quat_rotate(truth.attitude, truth.specific_force) + G, accel.value(t), atol=1e-12)
    # same rate profile → same attitude as the body-frame variant
    body = HarmonicMotion(CROSSING_RATE, specific_force=BODY_FORCE, substeps=4).kinematics(t, P0, V0, Q0, G)
    assert rotation_distance(truth.attitude, body.attitude).max() < 1e-14


def test_harmonic_motion_needs_exactly_one_translation():
    with pytest.raises(ValueError, match="exactly one"):
        HarmonicMotion(CROSSING_RATE)
    with pytest.raises(ValueError, match="exactly one"):
        HarmonicMotion(CROSSING_RATE, specific_force=BODY_FORCE, nav_acceleration=BODY_FORCE)


SCHEDULE = TableSchedule((
    Segment("static", 1.0, label="rest"),
    Segment("move", 2.0, axis=(1.0, 0.0, 0.0), angle=np.pi / 2),
    Segment("spin", 5.0, axis=(0.0, 1.0, 1.0), rate=3.0, ramp=1.5),
    Segment("static", 0.5),
    Segment("move", 1.5, axis=(0.0, 0.0, 1.0), angle=-1.0),
    Segment("spin", 3.0, axis=(1.0, 0.0, 0.0), rate=-2.0, ramp=1.0),
))


def schedule_rate(t: np.ndarray) -> np.ndarray:
    """Body rate of SCHEDULE at arbitrary times (the schedule starts at 0)."""
    return SCHEDULE.kinematics(np.concatenate([[0.0], t]), np.zeros(3), np.zeros(3), Q0, G).angular_rate[1:]


def test_table_rates_integrate_to_the_attitude():
    t = np.linspace(0.0, SCHEDULE.duration, 1301)
    truth = SCHEDULE.kinematics(t, P0, V0, Q0, G)
    ref = rk4_truth(schedule_rate, harmonic(np.zeros(3)), t, Q0, np.zeros(3), P0, np.zeros(3), substeps=4)
    assert rotation_distance(truth.attitude, ref.attitude).max() < 1e-9
    assert np.all(truth.position == P0) and not truth.velocity.any()


def test_table_static_specific_force_is_minus_gravity_in_body():
    t = np.linspace(0.0, SCHEDULE.duration, 500)
    truth = SCHEDULE.kinematics(t, P0, V0, Q0, G)
    np.testing.assert_allclose(quat_rotate(truth.attitude, truth.specific_force), np.tile(-G, (500, 1)), atol=1e-13)
    rest = SCHEDULE.segment_index(t - t[0]) == 0
    at_rest = quat_rotate(Q0 * [1, -1, -1, -1], -G)  # C(q0)ᵀ (−g)
    np.testing.assert_allclose(truth.specific_force[rest], np.tile(at_rest, (rest.sum(), 1)), atol=1e-13)


def test_table_angular_accel_is_the_rate_derivative():
    t = np.linspace(0.0, SCHEDULE.duration, 26001)
    truth = SCHEDULE.kinematics(t, P0, V0, Q0, G)
    h = t[1] - t[0]
    fd = (truth.angular_rate[2:] - truth.angular_rate[:-2]) / (2 * h)
    # O(h) near the segment edges, where the rate has a kink in its second derivative
    np.testing.assert_allclose(fd, truth.angular_accel[1:-1], atol=2e-3)


def test_spin_profile_is_continuous_at_ramp_boundaries():
    seg = Segment("spin", 5.0, rate=3.0, ramp=1.5)
    eps = 1e-7
    for edge in (1.5, 3.5):
        (a0, a1), (r0, r1), (d0, d1) = seg.profile(np.array([edge - eps, edge + eps]))
        assert abs(a1 - a0) < 1e-6 and abs(r1 - r0) < 1e-6 and abs(d1 - d0) < 1e-5
    angle, rate, accel = seg.profile(np.array([0.0, 2.5, 5.0]))
    np.testing.assert_allclose(rate, [0.0, 3.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(accel, [0.0, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(angle, [0.0, 3.0 * (2.5 - 1.5 / 2), 3.0 * (5.0 - 1.5)], rtol=1e-14)


def test_move_profile_reaches_the_angle_at_rest():
    seg = Segment("move", 2.0, angle=0.7)
    angle, rate, accel = seg.profile(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(angle, [0.0, 0.35, 0.7], atol=1e-15)
    np.testing.assert_allclose(rate[[0, 2]], 0.0, atol=1e-15)
    np.testing.assert_allclose(accel[[0, 2]], 0.0, atol=1e-14)


def test_schedule_bookkeeping():
    np.testing.assert_allclose(SCHEDULE.boundaries(), [0, 1, 3, 8, 8.5, 10, 13])
    assert SCHEDULE.duration == 13.0
    assert SCHEDULE.segment_index(np.array([0.0, 0.99, 1.0, 12.9, 13.0, 14.0])).tolist() == [0, 0, 1, 5, 5, 5]
