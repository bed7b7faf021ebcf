"""The fast variant of ``gfnav experiment mimu4444`` on the real log exp_1 (issue 12)."""

from __future__ import annotations

import json

import pytest

from gfnav.cli import main


def test_fast_experiment_on_the_real_log(tmp_path, mimu4444_data, capsys):
    """exp_1: calibrated on two thirds of its poses, the other third agrees to the issue's targets (median RMS
    residual ≤ 10 mm/s², |f| spread ≤ 5 mm/s²; about 200 and 100 before); the rate from the accelerometers is far
    from the single-sample Cramér–Rao bound of the noise (the board's limits, docs/results.md); and the EKF's failure
    on this board is reported, not silent (health failed, exit 3 from gfnav navigate)."""
    assert main(["experiment", "mimu4444", "--fast", "--data", str(mimu4444_data), "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    exp = results["experiments"]["exp_1"]
    held = exp["calibration"]["held_out"]
    assert held["before"]["median_residual_mps2"] > 0.1 and held["before"]["magnitude_spread_mps2"] > 0.05
    assert held["after"]["median_residual_mps2"] <= 0.010 and held["after"]["magnitude_spread_mps2"] <= 0.005
    assert exp["calibration"]["poses"] == 21 and exp["calibration"]["poses_fitted"] == 14
    noise = exp["noise"]["filter_noise_density"]
    assert 0.004 < sorted(noise.values())[12] < 0.005  # the median density, (m/s²)/√Hz (about 4.5e-3)
    rate = exp["rate"]
    assert rate["samples_compared"] > 4000
    assert all(0.01 < b < 0.2 for b in rate["cramer_rao_median_rad_s"])
    assert all(e > 10 * b for e, b in zip(rate["error_median_abs_rad_s"], rate["cramer_rao_median_rad_s"]))
    # the best-conditioned product ωxωy is measured within 25 % of its RMS; the squares not at all
    terms = rate["terms_against_gyroscopes"]
    assert terms["wx*wy"]["error_rms"] < 0.25 * terms["wx*wy"]["signal_rms"]
    assert terms["wx*wx"]["error_rms"] > 0.5 * terms["wx*wx"]["signal_rms"]
    # Across the hand moves, ω̇ integrated from rest misses the gyroscopes' rate by far more than the noise explains,
    # even with the quadratic terms of the true rate taken out (so no rate state could carry the attitude across)
    moves = exp["angular_accel_across_moves"]
    given, twelve = moves["rate_error_rms_given_the_rate_rad_s"], moves["rate_error_rms_twelve_terms_rad_s"]
    noise_only = moves["rate_error_rms_noise_only_given_the_rate_rad_s"]
    assert given[0] < twelve[0] and all(g > 3 * n for g, n in zip(given, noise_only))
    assert exp["ekf"]["health"] == "failed" and exp["ekf"]["exit_code"] == 3
    assert (tmp_path / "mimu4444_calibration.png").is_file() and (tmp_path / "mimu4444_rate.png").is_file()
    # the navigate run's console and summary are kept beside the results, and its failure is in them
    log = (tmp_path / "exp_1_navigate.log").read_text()
    assert "the filter failed its health checks" in log
    assert json.loads((tmp_path / "exp_1_navigate_summary.json").read_text())["health"]["status"] == "failed"
    # the console holds one line per experiment, not the navigate run's warnings
    err = capsys.readouterr().err
    assert "EKF health failed (exit 3" in err and "warning: gated_fraction" not in err


def test_data_is_for_recorded_experiments_only(tmp_path, capsys):
    assert main(["experiment", "oracle", "--fast", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gfnav: error: --data:")


def test_a_held_out_experiment_is_refused(mimu4444_data):
    from gfnav.exceptions import InputError
    from gfnav.experiments.mimu4444 import read_log

    with pytest.raises(InputError, match="not one of the development experiments"):
        read_log(mimu4444_data, "exp_6")
