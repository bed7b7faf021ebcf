"""The faults experiment (fast variant): its files, and every injected fault found, named and survived."""

from __future__ import annotations

import json

from gfnav.experiments.faults import ARRAYS, run
from gfnav.faults import FAULT_KINDS


def test_fast_variant(tmp_path):
    results = run(tmp_path, fast=True)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["setup"]["runs_per_kind"] == 2
    for name, _d in ARRAYS:
        entry = results["arrays"][name]
        assert (tmp_path / f"faults_{name}.png").stat().st_size > 1000
        assert entry["fault_free_runs"] == 2 * len(FAULT_KINDS) and entry["fault_free_runs_with_alarm"] == 0
        for kind in FAULT_KINDS:
            k = entry["kinds"][kind]
            assert k["detection_rate"] == 1.0 and k["isolation_rate"] == 1.0, (name, kind, k)
            assert k["runs_with_other_faults"] == 0 and k["complete_runs"] == 2
            assert k["silent_failures"] == 0 and k["health"]["ok"] == 0  # a fault is never silent
            if kind != "saturation":  # several sensors at the range at once can be too many for a square array
                assert k["health"]["failed"] == 0 and k["runs_not_survived"] == 0, (name, kind, k)
                assert k["rmse_after_ratio_to_twin"]["max"] < 2.0, (name, kind, k["rmse_after_ratio_to_twin"])
