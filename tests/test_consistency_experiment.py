"""The told-the-truth consistency campaign (fast variant) and its two rules: the motion-class settings and what
the 90 %-of-epochs criterion asks of a consistent filter."""

from __future__ import annotations

import json

import numpy as np

from gfnav.experiments.consistency import BLOCKS, MOTIONS, consistent_filter_fractions, motion_class_settings, run
from gfnav.filter.kalman import nis_band


def test_motion_class_settings_are_the_time_averages_of_the_rate_derivatives():
    """q_j = τ_c·E[ω̈²] and σ_a = √E[ω̇²] against the time averages of numerical derivatives over 200 s."""
    t = np.arange(0.0, 200.0, 1e-3)
    for motion in MOTIONS.values():
        rate = motion.rate.value(t)[:, 0]
        first = np.gradient(rate, t)
        second = np.gradient(first, t)
        settings = motion_class_settings(motion, (0,))
        assert np.isclose(settings["initial_angular_accel_sigma"], np.sqrt(np.mean(first[100:-100] ** 2)), rtol=0.02)
        assert np.isclose(settings["motion_unobserved_angular_jerk_psd"], 0.5 * np.mean(second[100:-100] ** 2),
                          rtol=0.02)
    assert motion_class_settings(MOTIONS["slow"], ()) == {}  # an array that senses every ω̇ has no such states


def test_a_consistent_filter_meets_the_band_on_95_percent_of_epochs():
    fractions = consistent_filter_fractions(10, 20.0, 60, np.random.default_rng(3))
    # The band is a 95 % band and the reference filter is exact: the mean fraction is 0.95 within its standard error.
    assert abs(fractions.mean() - 0.95) < 3 * fractions.std() / np.sqrt(len(fractions))
    assert fractions.min() < 0.95 < fractions.max()


def test_fast_variant(tmp_path):
    results = run(tmp_path, fast=True)
    assert json.loads((tmp_path / "results.json").read_text())["setup"]["runs"] == 6
    assert (tmp_path / "anees_paper10_d0.2.png").stat().st_size > 1000
    case = results["cases"]["paper10 d=0.2 manoeuvre"]
    lo, hi = nis_band(6, 3)
    assert list(case["band_95"]) == [lo, hi]
    for block in BLOCKS:  # the time mean of 20 s of ANEES of 6 runs: inside the per-epoch band
        assert lo < case["anees"][block]["mean_over_time"] < hi, (block, case["anees"])
    for block, value in case["sensor_error_over_sigma_rms"].items():  # RMS of 6·10 values
        assert 0.6 < value < 1.5, (block, value)
    assert case["health"]["ok"] == 6 and case["silent_failures"] == 0
    assert 0.9 < results["criterion_for_a_consistent_filter"]["mean_fraction_of_epochs_inside"] < 1.0
