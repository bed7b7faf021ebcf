"""The plotting layer: atomic PNG writes, readable figures (the conftest checks every saved figure's labels),
sensor-error figures for 10, 12 and 24 sensors, and no matplotlib import until a figure is made."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gfnav.filter.error_state import ErrorState
from gfnav.plots import missing_labels, new_figure, save_figure
from gfnav.plots.filter import plot_errors, plot_sensor_errors, plot_tracks
from gfnav.plots.series import plot_axes_series
from gfnav.state import Trajectory

T = np.linspace(0.0, 5.0, 51)


def _written(path) -> None:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(path.parent.glob(".*.part"))


def _trajectory(rng, offset: float = 0.0) -> Trajectory:
    n = len(T)
    q = np.column_stack([np.ones(n), rng.normal(0, 1e-3, (n, 3))])
    return Trajectory(T, np.cumsum(rng.normal(offset, 1.0, (n, 3)), axis=0), rng.normal(0, 1, (n, 3)),
                      q / np.linalg.norm(q, axis=1, keepdims=True), np.zeros((n, 3)))


def test_save_figure_is_atomic(tmp_path):
    path = tmp_path / "figure.png"
    path.write_bytes(b"previous")

    def disk_full(target, **kwargs):  # fails half-way through drawing
        target.write(b"partial")
        raise OSError("disk full")

    fig, axes = new_figure(title="a figure")
    axes[0, 0].set(title="t", xlabel="x [m]", ylabel="y [m]")
    fig.savefig = disk_full
    with pytest.raises(OSError, match="disk full"):
        save_figure(fig, path)
    assert path.read_bytes() == b"previous" and not list(tmp_path.glob(".*.part"))
    fig, axes = new_figure()
    axes[0, 0].set(title="t", xlabel="x [m]", ylabel="y [m]")
    save_figure(fig, path)
    _written(path)


def test_unreadable_figures_are_caught(tmp_path):
    fig, axes = new_figure(1, 2)
    axes[0, 0].set(title="titled", xlabel="x [m]")
    assert missing_labels(fig) == ["axes 0 (titled): no y label", "axes 1 (untitled): no title",
                                   "axes 1 (untitled): no x label", "axes 1 (untitled): no y label"]
    with pytest.raises(AssertionError, match="not readable"):  # the conftest's check of every saved figure
        save_figure(fig, tmp_path / "unreadable.png")


def test_series_and_filter_figures(tmp_path, rng):
    truth, ekf, smoothed, openloop = (_trajectory(rng, o) for o in (0.0, 0.0, 0.0, 3.0))
    plot_axes_series(tmp_path / "series.png", T, {"truth": truth.position, "estimate": ekf.position}, "position",
                     "Position", styles={"truth": {"color": "k"}})
    sigma = np.full((len(T), 9), 0.5)
    plot_tracks(tmp_path / "tracks.png", openloop, ekf, truth, smoothed)
    plot_tracks(tmp_path / "tracks_no_truth.png", openloop, ekf)
    plot_errors(tmp_path / "errors.png", truth, ekf, sigma, smoothed, sigma / 2)
    plot_errors(tmp_path / "errors_ekf.png", truth, ekf, sigma)
    for name in ("series", "tracks", "tracks_no_truth", "errors", "errors_ekf"):
        _written(tmp_path / f"{name}.png")


@pytest.mark.parametrize(("n", "blocks", "with_truth"), [(10, ("bias", "alpha", "beta"), False),
                                                         (12, ("bias", "alpha", "beta"), True),
                                                         (24, ("bias", "beta"), True)])
def test_sensor_error_figure(tmp_path, rng, n, blocks, with_truth):
    state = ErrorState(n, blocks)
    size = n * len(blocks)
    t = np.arange(8.0)
    sigma = np.geomspace(1e-2, 1e-3, len(t))[:, None] * np.ones(size)
    truth = rng.normal(0, 1e-2, size)
    estimates = truth + sigma * rng.normal(size=(len(t), size))
    path = tmp_path / "sensor_errors.png"
    plot_sensor_errors(path, t, estimates, sigma, state, tuple(f"s{k + 1}" for k in range(n)),
                       truth if with_truth else None)
    _written(path)


def test_schedule_comparison_marks_unidentifiable_parameters(tmp_path):
    from gfnav.calibration.design import plot_comparison
    from gfnav.geometry import builtin_array

    array = builtin_array("paper10", 0.1)
    good = np.full((array.n, 7), 1e-4)
    bad = good.copy()
    bad[:3, 4:] = np.inf
    plot_comparison(array, {"a": {"sigma_per_minute": good}, "b": {"sigma_per_minute": bad}},
                    tmp_path / "schedules.png")
    _written(tmp_path / "schedules.png")


def test_the_plotting_layer_imports_matplotlib_only_for_a_figure():
    code = ("import sys, gfnav.plots, gfnav.plots.filter, gfnav.plots.series; "
            "assert 'matplotlib' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_units_table_covers_every_error_state_block_and_calibration_parameter():
    from gfnav.calibration.model import PARAMS
    from gfnav.filter.error_state import NAV_BLOCKS, SENSOR_BLOCKS
    from gfnav.plots import UNITS

    names = [b[0] for b in NAV_BLOCKS] + [b.name for b in SENSOR_BLOCKS] + list(PARAMS)
    assert all(name in UNITS for name in names)
    assert UNITS["attitude"].axis("attitude error") == "attitude error [mrad]" and UNITS["bias"].factor == 1e3
