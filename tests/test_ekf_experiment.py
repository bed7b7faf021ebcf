"""The ekf-vs-openloop experiment (fast variant): files, and its acceptance figures at the small size."""

from __future__ import annotations

import json

import numpy as np

from gfnav.experiments.ekf_vs_openloop import FIGURE_STEP, LEVER_ARMS, rmse_summary, run, squared_error_sums
from gfnav.filter.kalman import nis_band


def test_fast_variant(tmp_path):
    results = run(tmp_path, fast=True)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["setup"]["runs"] == 6 and on_disk["setup"]["lever_arms_m"] == list(LEVER_ARMS)
    band = nis_band(6, 3)
    for d in LEVER_ARMS:
        for name in ("rmse", "anees", "release"):
            assert (tmp_path / f"{name}_d{d:g}.png").stat().st_size > 1000
        res = results["lever_arms"][f"{d:g}"]
        assert res["release"]["ratio_ekf_over_openloop"] < 0.2
        assert res["position_rmse_ratio_open_over_ekf_at_end"] > 100
        assert res["rmse"]["ekf"]["position_m"] < 1.3
        assert res["rmse"]["smooth"]["position_m"] < res["rmse"]["ekf"]["position_m"]
        for block in ("position", "velocity", "attitude"):
            assert band[0] < res["anees"][block]["mean_over_time"] < band[1], (d, block)
        for kind in ("bias", "alpha", "beta"):
            assert 0.5 < res["sensor_errors"][kind]["rms_error_over_sigma"] < 1.6, (d, kind)
    small, large = (results["lever_arms"][f"{d:g}"]["rmse"]["ekf"]["attitude_rad"] for d in (0.1, 0.2))
    assert np.isfinite(small) and large < small  # a larger array senses ω better


def test_rmse_from_the_runs_sums_equals_that_of_the_errors(rng):
    """A run returns its sums of squared errors (11 numbers per estimator, not 9 errors per sample): the RMSEs
    computed from them are those of the reduction of the full errors (runs, samples, 9) to round-off, and the figure
    curves are the squared 3-D norms at every FIGURE_STEP-th sample."""
    errors = rng.normal(size=(5, 3001, 9)) * np.repeat([10.0, 0.1, 1e-3], 3)
    runs = [squared_error_sums(e, "ekf") for e in errors]
    summary = rmse_summary({key: np.stack([r[key] for r in runs]) for key in runs[0]}, "ekf", 3001)

    def rms(e, axis=None):  # the reduction of the errors, as written before
        return np.sqrt(np.mean(np.sum(e**2, axis=-1), axis=axis))

    expected = {"position_m": rms(errors[..., 0:3]), "velocity_mps": rms(errors[..., 3:6]),
                "attitude_rad": rms(errors[..., 6:9]), "position_at_end_m": rms(errors[:, -1, 0:3])}
    for key, value in expected.items():
        assert abs(summary[key] - value) <= 1e-13 * value, key
    np.testing.assert_allclose(summary["position_per_axis_m"], np.sqrt(np.mean(errors[..., 0:3] ** 2, axis=(0, 1))),
                               rtol=1e-13)
    curve = runs[2]["ekf_sq_curve"]
    assert curve.shape == (len(range(0, 3001, FIGURE_STEP)), 3)
    np.testing.assert_allclose(curve[7], [np.sum(errors[2, 7 * FIGURE_STEP, b:b + 3] ** 2) for b in (0, 3, 6)],
                               rtol=1e-15)
