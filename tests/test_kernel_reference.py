"""The compiled kernel against its plain numpy specification (:mod:`gfnav.filter.reference`) on a short run.

Both evaluate the same model: the kernel as closed-form polynomials in T and 4-point Gauss–Legendre
quadrature (exact for them), the reference by matrix exponentials (Φ = expm(F T), Van Loan's Q_d, the noise
integrals from one augmented exponential) and numpy.  They differ by rounding only: about 1e-15 relative
per operation, 1e-12 per interval after the exponentials, and the filter carries it along; measured over
this 2 s run: ≤ 3e-13 relative.  The tolerance 1e-9 leaves a factor of 3000 and still fails for any model
difference (a dropped Q_d term or a wrong H column changes the results at 1e-6 or more).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gfnav.filter.config import load_filter_config
from gfnav.filter.reference import ReferencePropagator
from gfnav.filter.runner import run_filter
from gfnav.solvers import ArraySolver
from tests.ekf_data import fixes, simulated

RTOL = 1e-9


@pytest.fixture(scope="module")
def both_runs():
    """A 2 s paper10 run (d = 0.1 m, bias, misalignment, scale errors, noise; fixes off the sample grid) through
    the kernel and through the reference; 7-sample covariance intervals, so intervals of odd and even length."""
    rng = np.random.default_rng(20260613)
    arr, _errs, sim = simulated("paper10", 2.0, rng)
    cfg = replace(load_filter_config(), numerics_covariance_interval=0.007)
    solver, fx = ArraySolver(arr), fixes(sim.truth, rng)
    args = (solver, sim.truth.t, sim.outputs, sim.init, cfg, [fx])
    return run_filter(*args, smooth=True), run_filter(*args, smooth=True, propagator=ReferencePropagator())


def _close(ref: np.ndarray, kern: np.ndarray) -> None:
    """Agreement to RTOL relative to the largest magnitude of the quantity."""
    np.testing.assert_allclose(ref, kern, rtol=RTOL, atol=RTOL * np.max(np.abs(kern)))


def _agree(ref, kern) -> None:
    """Two runs (with the smoother's quantities) agree to RTOL: outputs, σ, covariances, sensor estimates, NIS."""
    assert len(kern.trajectory.t) == len(ref.trajectory.t) == 2001
    for name in ("position", "velocity", "attitude", "angular_rate"):
        _close(getattr(ref.trajectory, name), getattr(kern.trajectory, name))
    _close(ref.sigma, kern.sigma)
    _close(ref.final_cov, kern.final_cov)
    _close(ref.epoch_cov, kern.epoch_cov)
    _close(ref.sensor_estimates, kern.sensor_estimates)
    _close(ref.sensor_sigma, kern.sensor_sigma)
    np.testing.assert_allclose(ref.centripetal_nis, kern.centripetal_nis, rtol=RTOL)
    _close(ref.log.products_measured, kern.log.products_measured)  # the rate-sign check's inputs
    _close(ref.log.products_predicted, kern.log.products_predicted)
    assert len(kern.centripetal_nis) > 250
    for name in ("x_pred", "p_pred", "x_post", "p_post", "a", "origin"):  # what the smoother is given
        _close(np.array(ref.smoother[name]), np.array(kern.smoother[name]))


def test_kernel_agrees_with_the_numpy_reference(both_runs):
    kern, ref = both_runs
    _agree(ref, kern)
    # The run is not trivial: the sensor estimates moved and the rate states were updated.
    assert np.max(np.abs(kern.sensor_estimates[-1])) > 1e-3
    assert 3.0 < np.mean(kern.centripetal_nis) < 7.0


@pytest.fixture(scope="module")
def invariant_runs():
    """A 2 s slow-motion paper10 run (d = 0.2 m, calibrated-array statistics drawn as the filter is told, fixes every
    second off the sample grid, resets every 0.5 s, 7-sample covariance intervals) with the right-invariant errors:
    through the kernel and through the reference with the modelled second-order mean; and through the kernel with
    the standard errors."""
    from gfnav.experiments.consistency import CALIBRATED, MOTIONS, case_config, draw_run
    from gfnav.experiments.manoeuvres import START
    from gfnav.geometry import builtin_array
    from gfnav.simulation import simulate_truth

    arr, truth = builtin_array("paper10", 0.2), simulate_truth(MOTIONS["slow"], START, 2.0, 1000.0)
    solver = ArraySolver(arr)
    cfg = replace(case_config(solver, "slow", CALIBRATED), numerics_error_definition="invariant",
                  numerics_covariance_interval=0.007, numerics_reset_interval=0.5)
    rng = np.random.default_rng(20261222)
    draws = draw_run(arr, truth, cfg, rng, 2.0)
    args, fx = (solver, truth.t, draws.outputs, draws.init), [fixes(truth, rng)]
    return (run_filter(*args, cfg, fx, smooth=True),
            run_filter(*args, cfg, fx, smooth=True, propagator=ReferencePropagator(error_definition="invariant",
                                                                                   second_order_mean=True)),
            run_filter(*args, replace(cfg, numerics_error_definition="standard"), fx))


def test_invariant_kernel_agrees_with_the_numpy_reference(invariant_runs):
    """The compiled right-invariant filter is the reference prototype's (F with [g]× and the rate couplings [v̂]× Ĉ,
    [p̂ − o]× Ĉ, the second-order mean, outputs exp(−ξ̂) X̂, σ from T P Tᵀ) to rounding: measured ≤ 9e-14 relative
    here (≤ 2.5e-12 on triad12 over 3 s), so the standard errors' tolerance; the definitions differ by 2 mm and
    6 % in σ, and dropping the rate coupling [v̂]× Ĉ or the second-order mean fails the test."""
    kern, ref, standard = invariant_runs
    assert len(kern.reset_t) == 5
    _agree(ref, kern)
    assert np.abs(kern.trajectory.position - standard.trajectory.position).max() > 1e-3  # m
    assert np.abs(kern.sigma / standard.sigma - 1).max() > 0.01
