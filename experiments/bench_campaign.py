"""Campaign speed-up benchmark: ``python -m gfnav.experiments.bench_campaign [--runs N] [--workers W] [--repeats R]``.

Runs ``gfnav experiment ekf-vs-openloop --fast --runs N`` (default 16) as a fresh process with ``--workers 1`` and
with ``--workers W`` (default 2), alternately, ``R`` times each (default 3), each into its own temporary ``--out``;
prints each wall time (process start included), the medians, their ratio, the 1-minute load average before each
run, and whether every results.json is the same as the first one (``run_time_s`` aside).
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


def _run(runs: int, workers: int, out: Path) -> float:
    """Wall time (s) of one campaign run as a fresh process."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gfnav.cli", "experiment", "ekf-vs-openloop", "--fast", "--runs", str(runs),
                    "--workers", str(workers), "--out", str(out)], check=True, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    times: dict[int, list[float]] = {1: [], args.workers: []}
    reference, same = None, True
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for workers in times:
                load = os.getloadavg()[0]
                out = Path(tmp) / f"w{workers}-{repeat}"
                times[workers].append(_run(args.runs, workers, out))
                results = _results(out)
                reference = results if reference is None else reference
                same = same and results == reference
                print(f"--workers {workers}: {times[workers][-1]:.1f} s (load before {load:.2f})", flush=True)
    one, many = (statistics.median(times[w]) for w in times)
    print(f"ekf-vs-openloop --fast --runs {args.runs}: median --workers 1 {one:.1f} s, --workers {args.workers} "
          f"{many:.1f} s, speed-up {one / many:.2f}x on {os.cpu_count()} cores; results.json identical: {same}")


if __name__ == "__main__":
    main()
