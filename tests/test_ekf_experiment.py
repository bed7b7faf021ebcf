"""The ekf-vs-openloop experiment (fast variant): files, and its acceptance figures at the small size."""

from __future__ import annotations

import json

import numpy as np

from gfnav.experiments.ekf_vs_openloop import LEVER_ARMS, rmse_summary, run, squared_errors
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


def test_rmse_from_the_squared_errors_is_bit_equal_to_that_of_the_errors(rng):
    """A run returns its squared errors only (5 numbers per sample instead of 9): the RMSEs computed from them are
    the very numbers the reduction of the full errors (runs, samples, 9) gives, the published one before."""
    errors = rng.normal(size=(5, 3001, 9)) * np.repeat([10.0, 0.1, 1e-3], 3)
    runs = [squared_errors(e, "ekf") for e in errors]
    summary = rmse_summary({key: np.stack([r[key] for r in runs]) for key in runs[0]}, "ekf")

    def rms(e, axis=None):  # the reduction of the errors, as written before
        return np.sqrt(np.mean(np.sum(e**2, axis=-1), axis=axis))

    assert summary == {"position_m": float(rms(errors[..., 0:3])),
                       "position_per_axis_m": [float(v) for v in np.sqrt(np.mean(errors[..., 0:3] ** 2, axis=(0, 1)))],
                       "velocity_mps": float(rms(errors[..., 3:6])), "attitude_rad": float(rms(errors[..., 6:9])),
                       "position_at_end_m": float(rms(errors[:, -1, 0:3]))}
