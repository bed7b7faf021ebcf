"""Per-sensor noise densities in the filter configuration (``[sensors] noise_density`` as a table id → density)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gfnav.exceptions import InputError
from gfnav.filter import runner
from gfnav.filter.config import PerSensor, load_filter_config
from gfnav.filter.reference import ReferencePropagator
from gfnav.filter.runner import run_filter
from gfnav.geometry import design_matrix
from gfnav.solvers import ArraySolver
from tests.ekf_data import fixes, simulated


@pytest.fixture(scope="module")
def short_run():
    """A 1 s paper10 run (sensor errors, noise 5e-4 (m/s²)/√Hz) with 1 Hz position fixes."""
    rng = np.random.default_rng(20261222)
    arr, _errs, sim = simulated("paper10", 1.0, rng)
    return arr, sim, fixes(sim.truth, rng)


def _table(ids, values, source="test.toml") -> PerSensor:
    return PerSensor(tuple(zip(ids, map(float, values))), source)


def test_a_table_is_read_and_checked_against_the_array(tmp_path):
    ids = [f"m{k}" for k in range(1, 11)]
    path = tmp_path / "f.toml"
    path.write_text("[sensors.noise_density]\n" + "".join(f"{i} = {k}e-4\n" for k, i in enumerate(ids, 1)))
    cfg = load_filter_config(str(path))
    np.testing.assert_array_equal(cfg.noise_density(ids[::-1]), [float(f"{k}e-4") for k in range(10, 0, -1)])
    with pytest.raises(InputError, match=rf"^{path}: sensors.noise_density: unknown sensor id\(s\) m1 "):
        cfg.noise_density(ids[1:])
    with pytest.raises(InputError, match=rf"^{path}: sensors.noise_density: no value for sensor\(s\) m10 "):
        _table(ids[:9], np.ones(9), str(path)).for_ids(ids, "sensors.noise_density")
    path.write_text("[sensors.noise_density]\nm1 = 0.0\n")
    with pytest.raises(InputError, match=rf"^{path}: sensors.noise_density.m1: must be positive$"):
        load_filter_config(str(path))
    np.testing.assert_array_equal(load_filter_config().noise_density(ids), np.full(10, 5e-4))  # one number


def test_a_table_of_equal_densities_gives_bit_identical_results(short_run):
    arr, sim, fx = short_run
    cfg = load_filter_config()
    table = replace(cfg, sensors_noise_density=_table(arr.ids, np.full(arr.n, cfg.sensors_noise_density)))
    one, per = (run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, c, [fx]) for c in (cfg, table))
    for name in ("position", "velocity", "attitude", "angular_rate"):
        np.testing.assert_array_equal(getattr(one.trajectory, name), getattr(per.trajectory, name))
    np.testing.assert_array_equal(one.sigma, per.sigma)
    np.testing.assert_array_equal(one.final_cov, per.final_cov)
    np.testing.assert_array_equal(one.sensor_estimates, per.sensor_estimates)


def test_unequal_densities_weight_the_terms_as_the_model_says(short_run, monkeypatch):
    """The filter's unmixing is the generalised least squares of the outputs with Σ = diag(density²/h): its terms'
    covariance is (Mᵀ Σ⁻¹ M)⁻¹ on the observed terms.  The kernel and its numpy reference agree on such a run."""
    arr, sim, fx = short_run
    density = np.linspace(2e-4, 2e-3, arr.n)
    cfg = replace(load_filter_config(), sensors_noise_density=_table(arr.ids, density))
    seen = []

    def spy(solver, state, estimates, sigma, design=None):
        seen.append((sigma.copy(), design))
        return compensation(solver, state, estimates, sigma, design)

    compensation = runner.compensation
    monkeypatch.setattr(runner, "compensation", spy)
    solver = ArraySolver(arr)
    kern = run_filter(solver, sim.truth.t, sim.outputs, sim.init, cfg, [fx])
    h = float(np.median(np.diff(sim.truth.t)))
    assert seen and all(np.array_equal(sigma, density / np.sqrt(h)) for sigma, _ in seen)
    sigma = density / np.sqrt(h)
    _, umix = compensation(solver, cfg.error_state(arr.n), np.zeros(cfg.error_state(arr.n).dim - 12), sigma)
    obs = solver.observable
    m = design_matrix(arr.positions, arr.axes)[:, obs]
    gls = np.linalg.inv(m.T @ (m / sigma[:, None] ** 2))
    np.testing.assert_allclose((umix[obs] * sigma**2) @ umix[obs].T, gls, rtol=1e-9, atol=1e-12 * np.abs(gls).max())
    monkeypatch.setattr(runner, "compensation", compensation)
    ref = run_filter(solver, sim.truth.t, sim.outputs, sim.init, cfg, [fx], propagator=ReferencePropagator())
    np.testing.assert_allclose(ref.trajectory.position, kern.trajectory.position, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ref.sigma, kern.sigma, rtol=1e-9)
    equal = run_filter(solver, sim.truth.t, sim.outputs, sim.init, load_filter_config(), [fx])
    assert not np.allclose(equal.sigma, kern.sigma, rtol=1e-3)  # the densities matter
