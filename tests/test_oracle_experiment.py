"""The oracle experiment (fast variant): files, the reference equal to the kernel, the EKF near the oracle."""

from __future__ import annotations

import json

from gfnav.experiments.ekf_vs_openloop import LEVER_ARMS
from gfnav.experiments.oracle import FILTERS, run


def test_fast_variant(tmp_path):
    results = run(tmp_path, fast=True)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["setup"]["runs"] == 3 and on_disk["setup"]["filters"] == list(FILTERS)
    assert (tmp_path / "oracle.png").stat().st_size > 1000
    for d in LEVER_ARMS:
        res = results["lever_arms"][f"{d:g}"]
        assert res["ekf_minus_reference_max_m"] < 1e-8  # the numpy reference is the kernel (to rounding)
        ratios = res["ratio_ekf_over_oracle"]
        # Same logs and fixes for both filters, so their errors are strongly correlated: over 3 runs × 10 s the
        # ratio's spread is TOLERANCE_NOTE below; the σ ratio hardly depends on the draws.
        assert abs(ratios["position_rmse"] - 1) < 0.15, (d, ratios)
        assert abs(ratios["position_sigma"] - 1) < 0.10, (d, ratios)
        assert res["oracle"]["position_rmse_m"] < 1.5 and res["ekf"]["position_rmse_m"] < 1.5
