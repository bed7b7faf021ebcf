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
