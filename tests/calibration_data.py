"""Shared fixtures of the calibration tests: short table schedules and simulated logs."""

from __future__ import annotations

import numpy as np

from gfnav.calibration.design import schedule_kinematics
from gfnav.calibration.schedule import default_plan, schedule_from_plan
from gfnav.geometry import SensorArray, builtin_array, kinematic_vector
from gfnav.sensor_model import SensorErrors, sensor_outputs

GRAVITY = np.array([0.0, 0.0, -9.80665])
RATE = 50.0  # Hz


def short_schedule(**kw):
    """The standard plan with short segments (about 80 s)."""
    return schedule_from_plan(default_plan(**kw), static_time=3.0, move_time=2.0, spin_time=5.0, ramp=1.0)


def true_parameters(rng: np.random.Generator, n: int, position: float = 5e-4) -> np.ndarray:
    """Random true θ (N, 7): bias 0.05 m/s², scale 1e-3, misalignment 0.2°, position offsets."""
    sig = np.array([0.05, 1e-3, np.radians(0.2), np.radians(0.2), position, position, position])
    return rng.standard_normal((n, 7)) * sig


def simulate_outputs(array: SensorArray, theta: np.ndarray, kin: np.ndarray, noise_density: float = 0.0,
                     rng: np.random.Generator | None = None) -> np.ndarray:
    """Outputs (T, N) of the array with true parameters θ for model inputs kin (T, 9), via gfnav."""
    true = SensorArray(array.name, array.ids, array.positions + theta[:, 4:], array.axes)
    errors = SensorErrors.none(array.n).with_values(bias=theta[:, 0], scale=theta[:, 1], misalignment=theta[:, 2:4],
                                                    noise_density=np.full(array.n, noise_density))
    y, _ = sensor_outputs(true, errors, kinematic_vector(kin[:, 0:3], kin[:, 3:6], kin[:, 6:9]), 1.0 / RATE, rng)
    return y


def paper10_case(seed: int = 0, noise_density: float = 0.0):
    """paper10, the short schedule's model inputs, true θ and simulated outputs."""
    array = builtin_array("paper10", 0.1)
    kin = schedule_kinematics(short_schedule(), RATE, GRAVITY)
    rng = np.random.default_rng(seed)
    theta = true_parameters(rng, array.n)
    return array, kin, theta, simulate_outputs(array, theta, kin, noise_density, rng)
