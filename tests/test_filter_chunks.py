"""The filter and the smoother run over a log in chunks give the in-memory results bit for bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ekf_data import fixes, simulated

from gfnav.filter.config import load_filter_config
from gfnav.filter.runner import Checkpoints, FilterRun, run_filter
from gfnav.filter.schedule import event_schedule
from gfnav.filter.smoother import smooth_batches, smooth_result
from gfnav.solvers import ArraySolver
from gfnav.state import Trajectory


def _pieces(t, y, sizes):
    """(start, t, y) pieces of the log with the given sizes (cycled)."""
    start, k = 0, 0
    while start < len(t):
        n = sizes[k % len(sizes)]
        yield start, t[start:start + n], y[start:start + n]
        start, k = start + n, k + 1


@pytest.fixture(scope="module")
def aided_run():
    rng = np.random.default_rng(11)
    arr, _errs, sim = simulated("paper10", 6.0, rng)
    aiding = [fixes(sim.truth, rng)]
    cfg = load_filter_config()
    whole = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg, aiding, smooth=True)
    return arr, sim, aiding, cfg, whole


@pytest.mark.parametrize("sizes", [[6001], [997], [1, 7, 1500, 333], [2500, 1]])
def test_chunks_equal_the_whole_log(aided_run, sizes):
    arr, sim, aiding, cfg, whole = aided_run
    run = FilterRun(ArraySolver(arr), event_schedule(sim.truth.t, cfg, aiding), sim.init, cfg)
    chunks = list(run.chunks(_pieces(sim.truth.t, sim.outputs, sizes)))
    assert [c.start for c in chunks] == [0] + [int(c.start) for c in chunks[1:]]
    assert np.all(np.diff([c.start for c in chunks]) > 0)
    joined = run.result(chunks)
    for name in ("t", "position", "velocity", "attitude", "angular_rate"):
        np.testing.assert_array_equal(getattr(joined.trajectory, name), getattr(whole.trajectory, name))
    np.testing.assert_array_equal(joined.sigma, whole.sigma)
    np.testing.assert_array_equal(joined.epoch_index, whole.epoch_index)
    np.testing.assert_array_equal(joined.epoch_cov, whole.epoch_cov)
    np.testing.assert_array_equal(joined.centripetal_nis, whole.centripetal_nis)
    np.testing.assert_array_equal(joined.log.centripetal_t, whole.log.centripetal_t)
    np.testing.assert_array_equal(joined.log.products_measured, whole.log.products_measured)
    np.testing.assert_array_equal(joined.final_cov, whole.final_cov)
    np.testing.assert_array_equal(joined.sensor_estimates, whole.sensor_estimates)
    np.testing.assert_array_equal(joined.innovations[:, :5], whole.innovations[:, :5])
    assert joined.gate_counts == whole.gate_counts


@pytest.mark.parametrize("sizes, definition", [([6001], "standard"), ([997], "standard"),
                                               ([1, 7, 1500, 333], "standard"), ([1, 7, 1500, 333], "invariant")])
def test_smoother_in_batches_equals_the_whole_run(aided_run, sizes, definition, tmp_path):
    """Also with the right-invariant errors (the origin of each epoch handed from batch to batch)."""
    arr, sim, aiding, cfg, whole = aided_run
    if definition != cfg.numerics_error_definition:
        cfg = replace(cfg, numerics_error_definition=definition)
        whole = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg, aiding, smooth=True)
    expected, expected_sigma = smooth_result(whole)
    run = FilterRun(ArraySolver(arr), event_schedule(sim.truth.t, cfg, aiding), sim.init, cfg)
    keep = Checkpoints(tmp_path)
    forward = list(run.chunks(_pieces(sim.truth.t, sim.outputs, sizes), keep=keep))
    final = run.step.p.copy()
    parts = list(smooth_batches(run, keep))[::-1]
    starts = [p[0] for p in parts]
    assert starts[0] == 0 and len(parts) == len(forward)
    assert all(a[0] + len(a[1].t) == b[0] for a, b in zip(parts, parts[1:]))
    smoothed = Trajectory.concatenate([p[1] for p in parts])
    sigma = np.concatenate([p[2] for p in parts])
    for name in ("t", "position", "velocity", "attitude", "angular_rate"):
        np.testing.assert_array_equal(getattr(smoothed, name), getattr(expected, name))
    np.testing.assert_array_equal(sigma, expected_sigma)
    np.testing.assert_array_equal(run.step.p, final)  # the rerun leaves the run as it was
