"""The initial rate from the data (no angular_rate in the init TOML): estimate, refusal, rest, EKF accuracy."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from ekf_data import fixes, simulated

from gfnav import io
from gfnav.cli import main
from gfnav.filter.config import load_filter_config
from gfnav.filter.initial_rate import LLR_THRESHOLD, initial_rate_from_data
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.geometry import builtin_array
from gfnav.motion import ConstantMotion
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState
from gfnav.strapdown import navigate_open_loop

CFG = load_filter_config()
REST = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))


def constant_rate_log(rate, duration: float, seed: int):
    """paper10 (d = 0.1 m) with the filter's error priors, under a constant specific force and rate."""
    rng = np.random.default_rng(seed)
    arr = builtin_array("paper10", 0.1)
    errs = SensorErrors.none(arr.n).with_values(bias=rng.normal(0, 0.03, arr.n),
                                                misalignment=rng.normal(0, 1.5e-3, (arr.n, 2)),
                                                noise_density=np.full(arr.n, 5e-4))
    motion = ConstantMotion(np.array([0.0, 0.0, -9.80665]), np.asarray(rate, dtype=float))
    return arr, simulate(arr, errs, motion, REST, duration, 1000.0, rng)


def write_log(d, arr, sim):
    """accel.csv and an init.toml without angular_rate."""
    io.write_accel_csv(d / "accel.csv", arr, sim.truth.t, sim.outputs)
    io.write_init_toml(d / "init.toml", replace(sim.init, angular_rate=None))
    assert "angular_rate" not in (d / "init.toml").read_text()
    return ["navigate", "--array", "paper10", "--accel", str(d / "accel.csv"), "--init", str(d / "init.toml")]


@pytest.mark.parametrize("name", ["paper10", "triad12"])
def test_rate_on_a_changing_motion_is_the_truth_within_its_sigma(name):
    _arr, _errs, sim = simulated(name, 2.0, np.random.default_rng(3))
    found = initial_rate_from_data(ArraySolver(sim.array), sim.truth.t, sim.outputs, CFG)
    assert found.status == "decided" and found.llr >= LLR_THRESHOLD
    assert found.window == pytest.approx(2.0)
    z = (found.rate - sim.truth.angular_rate[0]) / np.sqrt(np.diag(found.cov))
    assert np.all(np.abs(z) < 3.0), z  # |ω0| ≈ 2.3 rad/s, σ ≈ 0.02 rad/s: the sign is right
    assert np.all(np.linalg.eigvalsh(found.cov) > 0)


def test_constant_rate_log_is_refused_in_one_line(tmp_path, capsys):
    arr, sim = constant_rate_log([1.0, 2.0, 3.0], 1.0, seed=11)
    out = tmp_path / "out"
    assert main(write_log(tmp_path, arr, sim) + ["--out", str(out)]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("gfnav: error:")]
    assert len(errors) == 1
    assert errors[0].startswith(f"gfnav: error: {tmp_path / 'init.toml'}: angular_rate: not given")
    assert "cannot reveal the rate's sign" in errors[0] and f"< {LLR_THRESHOLD:g}" in errors[0]
    assert not out.exists()


def test_body_at_rest_needs_no_sign(tmp_path, capsys):
    arr, sim = constant_rate_log([0.0, 0.0, 0.0], 1.0, seed=12)
    found = initial_rate_from_data(ArraySolver(arr), sim.truth.t, sim.outputs, CFG)
    assert found.status == "rest"
    np.testing.assert_array_equal(found.rate, 0.0)
    assert np.all(np.sqrt(np.diag(found.cov)) > 0)
    out = tmp_path / "out"
    assert main(write_log(tmp_path, arr, sim) + ["--out", str(out)]) == 0
    assert "consistent with a body at rest" in capsys.readouterr().err
    given = navigate_open_loop(ArraySolver(arr), sim.truth.t, sim.outputs, replace(sim.init, angular_rate=np.zeros(3)))
    np.testing.assert_allclose(io.read_trajectory_csv(out / "openloop.csv").position, given.position, atol=1e-12)


def test_ekf_without_the_rate_is_as_accurate_as_with_it():
    rng = np.random.default_rng(21)
    arr, _errs, sim = simulated("paper10", 8.0, rng)
    solver = ArraySolver(arr)
    t, y, truth = sim.truth.t, sim.outputs, sim.truth
    fx = [fixes(truth, rng)]
    found = initial_rate_from_data(solver, t, y, CFG)
    assert found.status == "decided"
    late = t >= 5.0

    def rmse(result):
        err = navigation_errors(result.trajectory, truth)[late, 0:3]
        return np.sqrt(np.mean(np.sum(err**2, axis=1)))

    given = rmse(run_filter(solver, t, y, sim.init, CFG, fx))
    estimated = rmse(run_filter(solver, t, y, replace(sim.init, angular_rate=found.rate), CFG, fx,
                                rate_cov=found.cov))
    assert given < 2.0
    assert abs(estimated / given - 1.0) < 0.10


def test_rest_threshold_is_the_chi2_quantile():
    from scipy.special import chdtri

    from gfnav.filter.initial_rate import TEST_PROBABILITY, ZERO_THRESHOLD, _chi2_quantile

    for dof in (15, 18, 24, 36, 60):  # 3(p + 1) for the windows 0.5 … 8 s
        assert _chi2_quantile(dof) == pytest.approx(chdtri(dof, 1 - TEST_PROBABILITY), rel=5e-3)
    assert abs(ZERO_THRESHOLD - chdtri(3, 1 - TEST_PROBABILITY)) < 0.01


def test_summary_records_the_rate_found_in_the_data(tmp_path):
    from ekf_data import write_log as write_aided_log

    _arr, _errs, sim, _fx = write_aided_log(tmp_path, "paper10", 8.0, np.random.default_rng(5))
    io.write_init_toml(tmp_path / "init.toml", replace(sim.init, angular_rate=None))
    out = tmp_path / "out"
    assert main(["navigate", "--array", "paper10", "--accel", str(tmp_path / "accel.csv"), "--init",
                 str(tmp_path / "init.toml"), "--position", str(tmp_path / "pos.csv"), "--out", str(out)]) == 0
    entry = json.loads((out / "summary.json").read_text())["initial_rate"]
    assert entry["source"] == "data" and entry["status"] == "decided" and entry["llr"] >= LLR_THRESHOLD
    z = (np.array(entry["rate"]) - sim.truth.angular_rate[0]) / np.array(entry["sigma"])
    assert np.all(np.abs(z) < 4.0), z
