"""Shared data for the EKF tests: a manoeuvring simulation and position fixes off the sample grid."""

from __future__ import annotations

import numpy as np

from gfnav.experiments.manoeuvres import MANOEUVRE, START
from gfnav.filter.measurements import AidingSeries
from gfnav.geometry import builtin_array
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate


def simulated(name: str, duration: float, rng, errors: bool = True):
    arr = builtin_array(name, 0.1)
    n = arr.n
    errs = SensorErrors.none(n)
    if errors:
        errs = errs.with_values(bias=rng.normal(0, 0.03, n), misalignment=rng.normal(0, 1.5e-3, (n, 2)),
                                noise_density=np.full(n, 5e-4))
    return arr, errs, simulate(arr, errs, MANOEUVRE, START, duration, 1000.0, rng)


def fixes(truth, rng, sigma: float = 1.0) -> AidingSeries:
    tf = np.arange(1.0, truth.t[-1] + 1e-9, 1.0) - 0.0004  # off the sample grid
    pos = np.column_stack([np.interp(tf, truth.t, truth.position[:, i]) for i in range(3)])
    return AidingSeries("position", tf, pos + rng.normal(0, sigma, pos.shape), np.full(len(tf), sigma))
