"""The ekf-vs-openloop experiment (fast variant): files, and its acceptance figures at the small size."""

from __future__ import annotations

import json

import numpy as np

from gfnav.experiments.ekf_vs_openloop import LEVER_ARMS, run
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
