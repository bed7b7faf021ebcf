"""Health checks against their statistical definitions: false-alarm rates of a consistent filter, detection of
an inconsistent one, and the exact bookkeeping of gated runs, σ growth and rate signs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gfnav.filter.config import load_filter_config
from gfnav.filter.health import (
    Check,
    Health,
    HealthLimits,
    allowed_rejections,
    attitude_sigma_check,
    centripetal_check,
    consecutive_gated_check,
    gated_fraction_check,
    nis_check,
    rate_sign_check,
    sigma_growth_check,
)

LIM = HealthLimits(band_probability=0.999, gate_probability=0.9999, nis_fail_ratio=3.0, centripetal_tolerance=0.5,
                   window=1.0,
                   settle_time=10.0, gated_warning=0.01, gated_failure=0.25, recover_after=3, sigma_growth=10.0,
                   attitude_warning=0.05, attitude_failure=0.2, sign_warning=0.01, sign_failure=0.05)


def test_shipped_limits_are_read_from_the_default_toml():
    assert load_filter_config().health_limits() == LIM


def test_nis_band_false_alarm_rate_of_a_consistent_filter(rng):
    """60 fixes of χ²(3) NIS per run: the 99.9 % band flags 0.1 % of 4000 consistent runs (binomial bound)."""
    t = np.arange(1.0, 61.0)
    flagged = sum(nis_check("position", t, rng.chisquare(3, 60), np.ones(60, bool), 3, LIM).status != "ok"
                  for _ in range(4000))
    assert flagged <= 14  # expected 4; P(Binomial(4000, 1e-3) > 14) < 1e-4


def test_nis_check_flags_overconfidence_and_divergence(rng):
    t = np.arange(1.0, 61.0)
    ok = np.ones(60, bool)
    # σ too small by √2: mean NIS ≈ 6 for 3 dof, far above the band [2.3, 3.9] of 60 values.
    assert nis_check("position", t, 2 * rng.chisquare(3, 60), ok, 3, LIM).status == "warning"
    nis = rng.chisquare(3, 60)
    nis[30:] = 39.0
    check = nis_check("position", t, nis, ok, 3, LIM)
    assert check.status == "failed" and check.t == 31.0 and check.limit == 9.0
    none = nis_check("position", t, nis, np.zeros(60, bool), 3, LIM)
    assert none.status == "failed" and none.value is None and none.t == 1.0


def test_centripetal_band_tolerates_a_known_model_error_but_not_a_divergence(rng):
    t = np.arange(6000) * 0.01
    nis = 0.8 * rng.chisquare(5, 6000)  # mean 4.0 for 5 dof: inside the widened band [2.5, 7.5]
    accepted = np.ones(6000, bool)
    check = centripetal_check(t, nis, accepted, 5, LIM)
    assert check.status == "ok" and check.limit == [2.5, 7.5]
    nis[3000:3100] = 200.0  # one second of a lost rate, every update gated
    accepted[3000:3100] = False
    check = centripetal_check(t, nis, accepted, 5, LIM)
    assert check.status == "failed" and check.t == pytest.approx(30.0) and check.value == pytest.approx(200.0)


def test_allowed_rejections_is_the_binomial_quantile():
    """Against the Binomial tail written out: n = 50, rate 1e-4 → P(K > 0) = 5.0e-3, P(K > 1) = 1.2e-5."""
    assert allowed_rejections(50, 1e-4, 0.999) == 1
    assert allowed_rejections(50, 1e-4, 0.99) == 0
    # Large n: the 99.9 % quantile of Binomial(360000, 1e-4) (mean 36) is 56 (Poisson(36): P(K > 55) = 1.2e-3,
    # P(K > 56) = 7.4e-4).
    assert allowed_rejections(360000, 1e-4, 0.999) == 56


def test_gated_fraction_counts_only_after_the_settling_time():
    t = np.arange(1.0, 61.0)
    accepted = np.ones(60, bool)
    accepted[:9] = False  # all inside the first 10 s
    assert gated_fraction_check("position", t, accepted, LIM).status == "ok"
    accepted[20] = False  # 1 of the 50 updates after t0 + 10 s: allowed (P = 0.5 % for a consistent filter)
    assert gated_fraction_check("position", t, accepted, LIM).status == "ok"
    accepted[25] = False  # 2 of 50: P(K ≥ 2) = 1.2e-5 < 1e-3 → warning
    check = gated_fraction_check("position", t, accepted, LIM)
    assert check.status == "warning" and check.value == pytest.approx(2 / 50) and check.t == 21.0
    accepted[30:40] = False  # 11 of 50: 22 %, still a warning
    assert gated_fraction_check("position", t, accepted, LIM).status == "warning"
    accepted[40:43] = False  # 14 of 50: 28 % → failed
    assert gated_fraction_check("position", t, accepted, LIM).status == "failed"


@pytest.mark.parametrize(("run", "status"), [(2, "ok"), (3, "warning"), (8, "warning"), (9, "failed")])
def test_consecutive_gated_against_the_recovery_count(run, status):
    t = np.arange(1.0, 61.0)
    accepted = np.ones(60, bool)
    accepted[[3, 5]] = False
    accepted[20:20 + run] = False
    check = consecutive_gated_check("position", t, accepted, LIM)
    assert check.status == status and check.value == run
    assert check.t == (None if status == "ok" else 21.0)


def test_sigma_growth_while_aiding_is_rejected():
    t = np.arange(10.0)
    accepted = np.array([1, 1, 0, 0, 0, 1, 0, 1, 1, 0], bool)
    sigma = np.array([1.0, 0.9, 2.0, 5.0, 8.0, 1.0, 3.0, 1.0, 1.0, 1.5])
    check = sigma_growth_check(t, accepted, sigma, LIM)
    assert check.status == "ok" and check.value == pytest.approx(8.0 / 0.9)
    sigma[4] = 12.0
    check = sigma_growth_check(t, accepted, sigma, LIM)
    assert check.status == "failed" and check.value == pytest.approx(12.0 / 0.9) and check.t == 4.0


def test_attitude_sigma_limits():
    t = np.arange(3.0)
    assert attitude_sigma_check(t, np.full((3, 3), 0.01), LIM).status == "ok"
    sig = np.full((3, 3), 0.01)
    sig[2, 1] = 0.1
    check = attitude_sigma_check(t, sig, LIM)
    assert check.status == "warning" and check.t == 2.0
    sig[1, 0] = 0.3
    assert attitude_sigma_check(t, sig, LIM).status == "failed"


def test_rate_sign_counts_significant_opposite_products():
    t = np.arange(2000) * 0.01
    measured = np.ones((2000, 2))
    predicted = np.ones((2000, 2))
    predicted[1500:1600, 1] = -1.0  # 100 of the 1000 late intervals with a wrong sign: 10 %
    predicted[1700:1800, 0] = -0.01  # insignificant (below 3σ): not counted
    check = rate_sign_check(t, measured, predicted, np.full(2, 0.1), LIM)
    assert check.status == "failed" and check.value == pytest.approx(0.1) and check.t == pytest.approx(15.0)


def test_verdict_is_the_worst_check_and_serialises_to_json():
    checks = (Check("a", "ok", 1.0, 2.0, "fine"), Check("b", "warning", [1.0], [0.0, 2.0], "hm", 3.0),
              Check("c", "failed", None, 1.0, "bad"))
    health = Health(checks)
    assert health.status == "failed"
    assert [c.name for c in health.problems()] == ["c", "b"]
    data = json.loads(json.dumps(health.as_dict()))
    assert data["status"] == "failed" and data["checks"][1] == {"name": "b", "status": "warning", "value": [1.0],
                                                               "limit": [0.0, 2.0], "message": "hm", "t": 3.0}
    assert Health(()).status == "ok"


@pytest.mark.parametrize("key", ["aiding.gate_probability", "health.band_probability"])
def test_a_probability_above_one_is_bad_input(tmp_path, key):
    from gfnav.exceptions import InputError

    section, name = key.split(".")
    path = tmp_path / "filter.toml"
    path.write_text(f"[{section}]\n{name} = 2.0\n")
    with pytest.raises(InputError, match=f"{key}: must be a probability"):
        load_filter_config(str(path))
