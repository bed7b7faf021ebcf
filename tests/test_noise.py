"""Allan deviation and noise identification (gfnav.allan, gfnav.noise) against closed forms and a direct oracle."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav.allan import allan_deviation, chi2_interval
from gfnav.experiments.noise_coverage import coverage
from gfnav.noise import identify_noise, local_slopes


def _oadev_oracle(y: np.ndarray, m: int, tau0: float) -> float:
    """Overlapping Allan deviation of one series by its definition: half the mean square difference of adjacent
    m-sample averages, over every start (NIST SP 1065, eq. 11), written with Python loops."""
    averages = [sum(y[k:k + m]) / m for k in range(len(y) - m + 1)]
    diffs = [(averages[k + m] - averages[k]) ** 2 for k in range(len(averages) - m)]
    return float(np.sqrt(sum(diffs) / (2 * len(diffs))))


def test_pooled_allan_deviation_equals_the_definition():
    rng = np.random.default_rng(1)
    tau0 = 0.01
    a, b = 3.0 + rng.standard_normal((203, 2)), -1.0 + 2.0 * rng.standard_normal((120, 2))
    ad = allan_deviation([a, b], tau0, factors=np.array([1, 3, 7, 40, 70]))
    assert ad.m.tolist() == [1, 3, 7, 40, 70]  # m = 70: only the first interval (203 ≥ 140) is long enough
    for k, m in enumerate(ad.m):
        for j in range(2):
            parts = [y[:, j] for y in (a, b) if len(y) >= 2 * m]
            # pooled: the sums of squared differences and their counts add
            sums = [_oadev_oracle(p, m, tau0) ** 2 * 2 * (len(p) - 2 * m + 1) for p in parts]
            counts = [len(p) - 2 * m + 1 for p in parts]
            assert ad.adev[k, j] == pytest.approx(np.sqrt(sum(sums) / (2 * sum(counts))), rel=1e-9)
    np.testing.assert_allclose(ad.tau, ad.m * tau0)


def test_white_noise_density_recovered_within_its_interval():
    rng = np.random.default_rng(2)
    rate, density = 62.5, np.array([4e-3, 6e-3, 1.2e-2])
    rest = [9.8 + rng.standard_normal((1250, 3)) * density * np.sqrt(rate) for _ in range(20)]  # 20 poses of 20 s
    ad = allan_deviation(rest, 1 / rate)
    terms = identify_noise(ad, np.std(np.vstack(rest), axis=0))
    for term, n in zip(terms, density):
        assert abs(term.white_density / n - 1) < 0.03
        assert term.white_interval[0] < n < term.white_interval[1]
        assert term.white_slope == pytest.approx(-0.5, abs=0.05)
        assert term.white_tau[0] == pytest.approx(1 / rate)
        assert term.bias_instability_kind == "upper bound"  # white noise: no floor within 5 s
        assert term.random_walk is None


def test_random_walk_against_its_closed_form():
    """White noise N plus a bias random walk K: σ²(τ) = N²/τ + K²τ/3 + K²τ₀/(6m) for the sampled walk (adjacent
    m-sample averages of a walk with steps w_j of variance K²τ₀ differ by Σ c_j w_j / m, c = 1 … m … 1, and
    Σ c_j² = m (2m² + 1)/3)."""
    rng = np.random.default_rng(3)
    rate, n_w, k_rw, samples = 100.0, 2e-4, 1e-3, 20_000
    tau0 = 1 / rate
    rest = []
    for _ in range(10):
        walk = np.cumsum(rng.standard_normal((samples, 2)) * k_rw * np.sqrt(tau0), axis=0)
        rest.append(walk + rng.standard_normal((samples, 2)) * n_w / np.sqrt(tau0))
    ad = allan_deviation(rest, tau0)
    closed = np.sqrt(n_w**2 / ad.tau + k_rw**2 * ad.tau / 3 + k_rw**2 * tau0 / (6 * ad.m))
    # each point within its 99.9 % interval (edf of the dominant noise type)
    edf = np.where(ad.tau < 0.5, ad.edf(0), ad.edf(-2))
    low, high = chi2_interval(ad.adev, edf[:, None], 0.999)
    assert np.all((low < closed[:, None]) & (closed[:, None] < high))
    terms = identify_noise(ad, np.ones(2))
    for term in terms:
        assert term.random_walk == pytest.approx(k_rw, rel=0.1)
        assert term.random_walk_interval[0] < k_rw < term.random_walk_interval[1]
        assert term.white_density == pytest.approx(n_w, rel=0.05)
        # the minimum of N²/τ + K²τ/3 is at τ = √3 N/K, σ_min² = 2 N K/√3
        tau_min = np.sqrt(3) * n_w / k_rw
        assert term.bias_instability_tau[0] <= tau_min * 2 and term.bias_instability_tau[1] >= tau_min / 2


def test_local_slopes_of_power_laws():
    tau = np.logspace(-2, 2, 40)
    adev = np.column_stack([tau**-0.5, np.ones_like(tau), 3 * tau**0.5])
    np.testing.assert_allclose(local_slopes(tau, adev), np.broadcast_to([-0.5, 0.0, 0.5], (40, 3)), atol=1e-12)


def test_intervals_cover_the_simulated_noise():
    """The small version of ``gfnav experiment noise-coverage``: 95 % intervals over repeated simulations."""
    result = coverage(runs=40, seed=4)
    # 40 runs × 4 sensors = 160 independent intervals per τ: a true 95 % coverage gives a share in [0.90, 0.99]
    # with probability 0.996 (binomial); the mean over the (correlated) τ varies less
    assert 0.90 <= result["adev_coverage"] <= 0.99
    assert 0.90 <= result["white_density_coverage"] <= 0.99
    assert result["white_density_max_error"] < 0.1
