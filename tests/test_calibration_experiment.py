"""The calibration-montecarlo experiment (fast variant) runs and meets its own acceptance."""

from __future__ import annotations

import json

from gfnav.experiments.calibration_montecarlo import run


def test_fast_variant(tmp_path):
    results = run(tmp_path, fast=True)
    assert json.loads((tmp_path / "results.json").read_text())["settings"]["runs"] == 30
    for name in ("zscores.png", "rmse_vs_crb.png", "schedules.png", "navigation.png"):
        assert (tmp_path / name).stat().st_size > 1000
    for stats in results["classes"].values():
        assert 0.8 < stats["ratio"] < 1.2 and abs(stats["z_mean"]) < 0.25
    nav = results["navigation"]
    assert nav["calibrated"]["median_m"] < 0.05 * nav["uncalibrated"]["median_m"]
    assert set(results["schedules"]["sigma_per_minute"]) == {"static only", "spins only", "combined", "optimised"}
