"""Campaign speed-up benchmark: ``python -m gfnav.experiments.bench_campaign [--runs N] [--workers W] [--repeats R]``.

Runs ``gfnav experiment ekf-vs-openloop --fast --runs N`` (default 16) as a fresh process with ``--workers 1`` and
with ``--workers W`` (default 2), alternately, ``R`` times each (default 3), each into its own temporary ``--out``;
prints each wall time (process start included) with the 1-minute load average before it, then side by side the
medians of each phase (the campaign's account in ``run.json``, :meth:`gfnav.experiments.campaign.Campaign.record`:
seconds of each phase in the gfnav process, the rest being process start, imports and exit), the CPU seconds of the
gfnav process, the runs' own compute time (wall and CPU: a wall time above the CPU time is time the run waited for a
core) and the bytes each run returns; the speed-up; the speed-up Amdahl's law allows ``W`` free cores given what the
``--workers 1`` run spent outside the runs and the figures (tasks on the workers when ``W`` > 1); and whether every
results.json is the same as the first one (``run_time_s`` aside).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _results(out: Path) -> dict:
    results = json.loads((out / "results.json").read_text())
    results.pop("run_time_s")
    return results


def _run(runs: int, workers: int, out: Path) -> dict[str, float]:
    """One campaign as a fresh process: its phases (s) as rows of the table, the wall and CPU time included."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gfnav.cli", "experiment", "ekf-vs-openloop", "--fast", "--runs", str(runs),
                    "--workers", str(workers), "--out", str(out)], check=True, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    record = json.loads((out / "run.json").read_text())["campaign"]
    compute = record["run_compute_s"]
    return {"process start, imports and exit": wall - record["elapsed_s"], **record["phases_s"],
            "wall (process start included)": wall, "CPU of the gfnav process": record["process_cpu_s"],
            "runs' compute, sum over the runs": compute["sum"], "runs' compute, median per run": compute["median"],
            "runs' CPU, sum over the runs": compute["cpu_sum"],
            "first run started (s after the campaign opened)": record["runs_from_s"],
            "after the last run ended (to the campaign's end)": record["elapsed_s"] - record["runs_until_s"],
            "MB returned per run": record["kept_result_bytes"] / record["runs_computed"] / 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rows: dict[int, list[dict[str, float]]] = {1: [], args.workers: []}
    reference, same = None, True
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for workers in rows:
                load = os.getloadavg()[0]
                out = Path(tmp) / f"w{workers}-{repeat}"
                rows[workers].append(_run(args.runs, workers, out))
                results = _results(out)
                reference = results if reference is None else reference
                same = same and results == reference
                print(f"--workers {workers}: {rows[workers][-1]['wall (process start included)']:.1f} s "
                      f"(load before {load:.2f})", flush=True)
    medians = {w: {name: statistics.median(r.get(name, 0.0) for r in rs) for name in dict.fromkeys(
        name for r in rs for name in r)} for w, rs in rows.items()}
    names = list(dict.fromkeys(name for m in medians.values() for name in m))
    heading = f"medians of {args.repeats} (s unless stated)"
    print(f"\n{heading:50}" + "".join(f"{f'--workers {w}':>14}" for w in medians))
    for name in names:
        print(f"{name:50}" + "".join(f"{m[name]:14.2f}" if name in m else f"{'-':>14}" for m in medians.values()))
    one, many = (m["wall (process start included)"] for m in medians.values())
    parallel = medians[1]["runs' compute, sum over the runs"] + medians[1]["figures"]  # tasks with W workers
    serial = one - parallel
    bound = one / (serial + parallel / args.workers)
    print(f"\nekf-vs-openloop --fast --runs {args.runs}: median --workers 1 {one:.1f} s, --workers {args.workers} "
          f"{many:.1f} s, speed-up {one / many:.2f}x on {os.cpu_count()} cores; results.json identical: {same}")
    print(f"serial (--workers 1 outside the runs and figures, which are tasks): {serial:.1f} s of {one:.1f} s "
          f"({100 * serial / one:.0f} %): Amdahl's bound on {args.workers} free cores {bound:.2f}x")


if __name__ == "__main__":
    main()
