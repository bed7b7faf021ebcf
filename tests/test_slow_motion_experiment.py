"""The slow-motion study: the second-order attitude term's moments against sampling, and the fast variant."""

from __future__ import annotations

import json

import numpy as np

from gfnav.experiments.slow_motion import FILTERS, run, second_order_covariance, second_order_term
from gfnav.filter.model import attitude_mean_drift
from gfnav.rotation import quat_from_rotvec, quat_rotate, skew

#: A navigation-frame specific force of the slow motion (m/s²): gravity's reaction and a horizontal acceleration.
SPECIFIC_FORCE = np.array([0.4, -0.7, -9.8])


def test_second_order_term_is_the_rotations_second_order_part():
    """w − exp(−[φ]×) w = [φ]× w − ½ [φ]×² w + O(φ³), exact rotation as the reference; the filter's mean
    (attitude_mean_drift with P = φφᵀ, the diagnostic's moment) is the same expression."""
    rng = np.random.default_rng(1)
    for scale in (1e-2, 3e-2):
        phi = rng.normal(0, scale, 3)
        exact = SPECIFIC_FORCE - quat_rotate(quat_from_rotvec(-phi), SPECIFIC_FORCE)
        remainder = exact - skew(phi) @ SPECIFIC_FORCE - second_order_term(phi, SPECIFIC_FORCE)
        assert np.linalg.norm(remainder) < np.linalg.norm(phi) ** 3 * np.linalg.norm(SPECIFIC_FORCE)
        np.testing.assert_allclose(attitude_mean_drift(np.outer(phi, phi), np.eye(3), SPECIFIC_FORCE),
                                   second_order_term(phi, SPECIFIC_FORCE), rtol=1e-12, atol=1e-15)


def test_second_order_moments_against_sampling():
    """Mean and covariance of −½ [φ]×² w for Gaussian φ against 4·10⁵ draws: the mean is the filter's modelled
    second-order drift, the covariance ½ tr(M_i P M_j P)."""
    rng = np.random.default_rng(2)
    a = rng.normal(0, 0.02, (3, 3))
    p_att = a @ a.T + np.diag([1e-4, 2e-4, 4e-4])
    phi = rng.multivariate_normal(np.zeros(3), p_att, 400_000)
    samples = second_order_term(phi, SPECIFIC_FORCE)
    cov = second_order_covariance(p_att, SPECIFIC_FORCE)
    scale = np.sqrt(np.diag(cov))
    # Sampling error of a variance: √(2/n) ≈ 0.22 %, of the mean σ/√n: 0.16 % of σ; fourth moments widen both.
    np.testing.assert_allclose(np.cov(samples.T) / np.outer(scale, scale), cov / np.outer(scale, scale), atol=0.02)
    np.testing.assert_allclose(samples.mean(axis=0), attitude_mean_drift(p_att, np.eye(3), SPECIFIC_FORCE),
                               atol=0.01 * scale.max())
    stacked = second_order_covariance(np.stack([p_att, 4 * p_att]), np.stack([SPECIFIC_FORCE, SPECIFIC_FORCE]))
    np.testing.assert_allclose(stacked, [cov, 16 * cov], rtol=1e-12)  # batched, and quadratic in P


def test_fast_variant(tmp_path):
    results = run(tmp_path, fast=True)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["setup"]["runs"] == 2 and on_disk["setup"]["filters"] == list(FILTERS)
    assert (tmp_path / "slow_motion.png").stat().st_size > 1000
    case = results["cases"]["paper10 d=0.2"]
    filters = case["filters"]
    # The hook acts: the same filter with the term at the actual attitude error has a different vertical velocity
    # error (measured 0.93 → 0.43 over these 2 × 5 s) and nearly the same position ANEES (2.80 / 2.79).
    assert filters["ekf_actual_second_order"]["vertical_error_sq_over_sigma_sq"]["velocity"] < \
        filters["ekf"]["vertical_error_sq_over_sigma_sq"]["velocity"]
    assert abs(filters["ekf_actual_second_order"]["anees"]["position"] / filters["ekf"]["anees"]["position"] - 1) < 0.1
    fluct = case["ekf_second_order_fluctuation"]
    # The prediction from P_φφ against the actual errors (measured 0.72: the early attitude error is the prior's draw).
    assert 0.5 < fluct["actual_rms_mps2"] / fluct["predicted_rms_mps2"] < 1.5
