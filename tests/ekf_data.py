"""Shared data for the EKF tests: a manoeuvring simulation and position fixes off the sample grid."""

from __future__ import annotations

import numpy as np

from gfnav.filter.measurements import AidingSeries
from gfnav.geometry import builtin_array
from gfnav.motion import Harmonic, HarmonicMotion
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.state import InitialState

GRAVITY = np.array([0.0, 0.0, 9.80665])
MOTION = HarmonicMotion(
    rate=Harmonic(np.array([0.3, 1.0, -0.5]), np.array([2.0, 1.5, 1.5]), np.array([0.05, 0.07, 0.11]),
                  np.array([0.0, 1.0, 2.0])),
    nav_acceleration=Harmonic(np.zeros(3), np.array([1.0, 1.0, 0.5]), np.array([0.03, 0.05, 0.08]), np.zeros(3)))
INIT = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), GRAVITY)


def simulated(name: str, duration: float, rng, errors: bool = True):
    arr = builtin_array(name, 0.1)
    n = arr.n
    errs = SensorErrors.none(n)
    if errors:
        errs = errs.with_values(bias=rng.normal(0, 0.03, n), misalignment=rng.normal(0, 1.5e-3, (n, 2)),
                                noise_density=np.full(n, 5e-4))
    return arr, errs, simulate(arr, errs, MOTION, INIT, duration, 1000.0, rng)


def fixes(truth, rng, sigma: float = 1.0) -> AidingSeries:
    tf = np.arange(1.0, truth.t[-1] + 1e-9, 1.0) - 0.0004  # off the sample grid
    pos = np.column_stack([np.interp(tf, truth.t, truth.position[:, i]) for i in range(3)])
    return AidingSeries("position", tf, pos + rng.normal(0, sigma, pos.shape), np.full(len(tf), sigma))
