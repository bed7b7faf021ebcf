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
        # Same logs and fixes for both filters, so their errors are strongly correlated and the ratio measures the
        # linearisation, not the draws.  The first 10 s are the sensor-learning phase, where linearising at the
        # estimate costs most (measured 1.05 at d = 0.2 m, 1.09 at 0.1 m): hence 15 % here against the issue's
        # 10 % for the 60 s campaign.  σ follows from the same model at nearly the same point (measured 0.997–0.999).
        assert abs(ratios["position_rmse"] - 1) < 0.15, (d, ratios)
        assert abs(ratios["position_sigma"] - 1) < 0.02, (d, ratios)
        assert res["oracle"]["position_rmse_m"] < 1.5 and res["ekf"]["position_rmse_m"] < 1.5
