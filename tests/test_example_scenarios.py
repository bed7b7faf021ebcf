"""The shipped example scenarios parse, simulate and navigate (shortened to 2 s)."""

from pathlib import Path

import numpy as np
import pytest

from gfnav.simulation import read_scenario, simulate
from gfnav.solvers import ArraySolver
from gfnav.strapdown import navigate_open_loop

SCENARIOS = sorted((Path(__file__).parent.parent / "experiments" / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_example_scenario_runs(path):
    sc = read_scenario(str(path))
    sim = simulate(sc.array, sc.errors, sc.motion, sc.init, 2.0, sc.sample_rate, np.random.default_rng(sc.seed))
    nav = navigate_open_loop(ArraySolver(sc.array), sim.truth.t, sim.outputs, sim.init)
    assert len(nav.t) == int(2.0 * sc.sample_rate) + 1
    # Error-free scenarios navigate to millimetres over 2 s; perturbed ones stay finite.
    error = np.abs(nav.position[-1] - sim.truth.position[-1]).max()
    perturbed = np.any(sc.errors.bias) or np.any(sc.errors.noise_density) or np.any(sc.errors.misalignment)
    assert np.isfinite(error) and (perturbed or error < 1e-3)


def test_simulated_fixes_and_aided_navigation_through_files(tmp_path):
    from gfnav.cli import main
    from gfnav.io import read_numeric_csv, read_trajectory_csv

    scenario = tmp_path / "sc.toml"
    scenario.write_text("""
duration = 12.0
sample_rate = 500.0
gravity = [0.0, 0.0, 9.80665]
seed = 3
array = "paper10"
[motion]
type = "harmonic"
[motion.rate]
constant = [0.5, 1.0, -0.5]
amplitude = [1.5, 1.0, 1.0]
frequency = [0.1, 0.07, 0.05]
[motion.nav_acceleration]
amplitude = [1.0, 1.0, 0.3]
frequency = [0.1, 0.1, 0.1]
[errors.random]
bias = 0.02
seed = 5
[errors.default]
noise_density = 5e-4
[aiding.position]
rate = 10.0
sigma = 0.5
""")
    sim, nav = tmp_path / "sim", tmp_path / "nav"
    assert main(["simulate", str(scenario), "--out", str(sim)]) == 0
    header, fixes = read_numeric_csv(sim / "position.csv")
    assert header == ["t", "px", "py", "pz", "sigma"] and len(fixes) == 120
    truth = read_trajectory_csv(sim / "truth.csv")
    idx = np.searchsorted(truth.t, fixes[:, 0])
    noise = fixes[:, 1:4] - truth.position[idx]
    assert 0.4 < noise.std() < 0.6 and np.all(fixes[:, 4] == 0.5)
    assert main(["navigate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--init",
                 str(sim / "init.toml"), "--position", str(sim / "position.csv"), "--truth",
                 str(sim / "truth.csv"), "--out", str(nav)]) == 0
    import json

    stats = json.loads((nav / "summary.json").read_text())["truth"]
    assert stats["ekf"]["rmse_position_m"] < 0.5 and stats["openloop"]["rmse_position_m"] > 10.0
