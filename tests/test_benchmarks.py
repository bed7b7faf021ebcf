"""The benchmarks run (``make bench`` must not break silently), on tiny sizes, and their filters agree with the
independent per-sample filterpy baseline (another discretisation and a simplified centripetal update: σ within
15 %; measured ≤ 6 % on a 2-minute run, ≤ 1.1 % on this one)."""

from __future__ import annotations

from gfnav.experiments import bench_ekf, bench_openloop


def test_ekf_benchmark_runs_and_agrees_with_the_filterpy_baseline(capsys):
    out = bench_ekf.main(["--minutes", "0.1", "--repeats", "1", "--baseline-seconds", "2"])
    assert out["samples"] == 6001 and out["samples_per_s"] > 0 and out["baseline_samples_per_s"] > 0
    assert out["final_min_eigenvalue"] > 0 and out["final_max_asymmetry"] < 1e-15
    assert max(out["sigma_relative_difference"].values()) < 0.15, out["sigma_relative_difference"]


def test_openloop_benchmark_runs(capsys):
    bench_openloop.main(["--samples", "5000", "--repeats", "1", "--loop-samples", "500"])
    assert "samples/s" in capsys.readouterr().out


def test_ekf_block_costs_time_each_configurable_block_set(capsys):
    out = bench_ekf.main(["--minutes", "0.05", "--repeats", "1", "--block-costs"])
    rows = out["block_costs"]
    # paper10: 12 + 10 per block + δa(ω̇x); the consider misalignments stay in the state.
    assert [r["dim"] for r in rows] == [53, 43, 43]
    assert all(r["samples_per_s"] > 0 for r in rows) and rows[0]["time_vs_default"] == 1.0
    assert "samples/s" in capsys.readouterr().out
