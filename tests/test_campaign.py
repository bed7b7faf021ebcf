"""Monte Carlo campaigns on Dask (gfnav.experiments.campaign, ``gfnav experiment --runs/--workers/--scheduler``):
the same results.json whatever runs the tasks, and an interrupted campaign resumes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gfnav.cli import CAMPAIGN_WORK_DIR, main
from gfnav.experiments import consistency
from gfnav.experiments.campaign import NO_FIXED_PORT, Campaign, run_rng

FAST = ["experiment", "consistency", "--fast", "--runs", "2"]


def _draws(seed: int, k: int) -> np.ndarray:
    return run_rng(seed, k).normal(size=3)


def _summary(out) -> dict:
    results = json.loads((out / "results.json").read_text())
    results.pop("run_time_s")
    return results


def _account(out) -> dict:
    """The campaign's account in run.json; its phases (but the cluster's start, on its own thread) do not overlap."""
    account = json.loads((out / "run.json").read_text())["campaign"]
    phases = account["phases_s"]
    assert 0 < sum(phases.values()) - phases.get("cluster start (in the background)", 0.0) <= account["elapsed_s"]
    return account


def test_run_streams_are_the_seed_sequence_children():
    children = np.random.SeedSequence(7).spawn(3)
    for k, child in enumerate(children):
        assert np.array_equal(_draws(7, k), np.random.default_rng(child).normal(size=3))
    assert not np.array_equal(_draws(7, 0), _draws(7, 1))


def test_kept_runs_are_read_back_not_run_again(tmp_path):
    calls = []

    def task(seed, k):
        calls.append(k)
        return _draws(seed, k)

    first = Campaign(work_dir=tmp_path).map(task, 3, 2, "group", "run")
    again = Campaign(work_dir=tmp_path).map(task, 3, 4, "group", "run")  # a larger campaign: two more runs
    assert calls == [0, 1, 2, 3]
    assert all(np.array_equal(a, b) for a, b in zip(first, again[:2]))
    assert all(np.array_equal(r, _draws(3, k)) for k, r in enumerate(again))
    assert sorted(p.name for p in (tmp_path / "group").iterdir()) == ["0000.pkl", "0001.pkl", "0002.pkl", "0003.pkl"]


def test_workers_scheduler_and_resume_give_one_results_json(tmp_path, monkeypatch):
    """The campaign on 2 local workers, on an existing cluster (--scheduler), and in this process after an
    interruption: one results.json, bit for bit (run time aside)."""
    from distributed import LocalCluster

    assert main([*FAST, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    reference = _summary(tmp_path / "two")
    assert not (tmp_path / "two" / CAMPAIGN_WORK_DIR).exists()
    account = _account(tmp_path / "two")
    assert account["workers"] == 2 and account["runs_computed"] > 0

    with LocalCluster(n_workers=1, processes=False, protocol="tcp", dashboard_address=None,
                      scheduler_kwargs=NO_FIXED_PORT) as cluster:
        assert main([*FAST, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "cluster")]) == 0
        with Campaign(scheduler=cluster.scheduler_address) as campaign:
            assert campaign.submit(pow, 3, 4)() == 81
    assert _summary(tmp_path / "cluster") == reference

    real_task = consistency._run_task

    def interrupted(ctx, k):
        if k == 1:
            raise KeyboardInterrupt
        return real_task(ctx, k)

    out = tmp_path / "resumed"
    monkeypatch.setattr(consistency, "_run_task", interrupted)
    assert main([*FAST, "--workers", "1", "--out", str(out)]) == 130
    kept = out / CAMPAIGN_WORK_DIR / "consistency-fast" / "paper10-d=0.2-manoeuvre"
    assert [p.name for p in kept.iterdir()] == ["0000.pkl"] and not (out / "results.json").exists()
    monkeypatch.setattr(consistency, "_run_task", real_task)
    assert main([*FAST, "--workers", "1", "--out", str(out)]) == 0
    assert _summary(out) == reference
    assert not (out / CAMPAIGN_WORK_DIR).exists()
    assert _account(out)["runs_computed"] == account["runs_computed"] - 1  # the kept run is not run again


@pytest.mark.parametrize(("args", "message"), [
    (["consistency", "--runs", "0"], "--runs: must be a positive integer"),
    (["faults", "--workers", "0"], "--workers: must be a positive integer"),
    (["oracle", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers: the runs go to the --scheduler's"),
    (["paper-section6", "--runs", "3"], "--runs: experiment paper-section6 has no Monte Carlo runs"),
    (["noise-coverage", "--workers", "2"], "--workers: experiment noise-coverage has no Monte Carlo runs"),
])
def test_campaign_options_are_refused_where_they_mean_nothing(tmp_path, capsys, args, message):
    assert main(["experiment", *args, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
