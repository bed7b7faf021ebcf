"""Shared data for the EKF tests: a manoeuvring simulation, position fixes off the sample grid, and a run
with attitude resets whose kernel inputs are kept."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from gfnav.experiments.manoeuvres import MANOEUVRE, START
from gfnav.filter import kernel
from gfnav.filter.config import FilterConfig, load_filter_config
from gfnav.filter.measurements import AidingSeries
from gfnav.filter.runner import FilterResult, run_filter
from gfnav.geometry import builtin_array
from gfnav.rotation import quat_from_rotvec, quat_multiply
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver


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


@dataclass(frozen=True)
class AttitudeResetRun:
    """A smoothed EKF run whose resets feed back a clearly non-zero attitude estimate φ̂ (G ≠ I).

    ``stretch_p`` (S, dim, dim) is P as each stretch starts, ``stretch_phi`` (J, 12, dim) Φ's top rows
    of every covariance interval, both captured from the kernel's arguments; ``fix_sigma`` the σ (rad)
    of the attitude fixes (on the sample grid: dt = 0).
    """

    sim: object
    cfg: FilterConfig
    result: FilterResult
    stretch_p: np.ndarray
    stretch_phi: np.ndarray
    fix_sigma: float


def attitude_reset_run(rng, duration: float = 2.0, error_definition: str = "standard") -> AttitudeResetRun:
    """paper10 started 25 mrad off in attitude, attitude fixes every 0.5 s, covariance epochs every 0.1 s,
    no centripetal updates (the only measurements are the fixes: a linear-Gaussian problem a batch solution
    can be written for); ``error_definition`` that of ``numerics.error_definition``."""
    arr, _errs, sim = simulated("paper10", duration, rng)
    init = replace(sim.init, attitude=quat_multiply(quat_from_rotvec([0.02, -0.015, 0.005]), sim.init.attitude))
    cfg = replace(load_filter_config(), initial_attitude_sigma=0.03, numerics_covariance_interval=0.1,
                  numerics_centripetal=False, aiding_gate_probability=1.0, numerics_error_definition=error_definition)
    sigma = 1e-3
    idx = np.arange(500, len(sim.truth.t) - 1, 500)
    noise = quat_from_rotvec(rng.normal(0, sigma, (len(idx), 3)))
    att = AidingSeries("attitude", sim.truth.t[idx], quat_multiply(noise, sim.truth.attitude[idx]),
                       np.full(len(idx), sigma))
    p_in, phis = [], []
    propagate = kernel.propagate_stretch

    def spy(nominal, x, p, stretch, model, out, log, smoother, invariant):
        p_in.append(p.copy())
        status = propagate(nominal, x, p, stretch, model, out, log, smoother, invariant)
        phis.append(smoother.phi.copy())
        return status

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(kernel, "propagate_stretch", spy)
        res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, init, cfg, [att], smooth=True)
    return AttitudeResetRun(sim, cfg, res, np.array(p_in), np.concatenate(phis), sigma)


def write_log(d, name: str, duration: float, rng):
    """A simulated log in folder d: accel.csv, truth.csv, init.toml and 1 Hz position fixes pos.csv.

    Returns the array, the true errors, the simulation and the fixes."""
    from gfnav import io

    arr, errs, sim = simulated(name, duration, rng)
    io.write_accel_csv(d / "accel.csv", arr, sim.truth.t, sim.outputs)
    io.write_trajectory_csv(d / "truth.csv", sim.truth)
    io.write_init_toml(d / "init.toml", sim.init)
    fx = fixes(sim.truth, rng)
    io.write_csv(d / "pos.csv", ("t", "px", "py", "pz", "sigma"), np.column_stack([fx.t, fx.values, fx.sigma]))
    return arr, errs, sim, fx
