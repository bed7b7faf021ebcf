"""Benchmark of long logs: peak memory and time of ``gfnav simulate`` and ``gfnav navigate --smooth --truth``.

``python -m gfnav.experiments.bench_navigate [--minutes 10 60] [--format parquet] [--out DIR] [--keep]``

For each duration, ``experiments/scenarios/manoeuvre_ned.toml`` (paper10 at 1 kHz, 1 Hz position fixes σ 1 m) is
simulated with that duration and navigated with ``--position --truth --smooth --format FMT``, each command in its
own process.  Printed per duration: the peak resident memory of each process (``os.wait4``'s ``ru_maxrss``), wall
times, navigate's phases (``run.json → phases_s``) and the ratio of navigate's wall time to the filter's and
smoother's compute time (the filter's own time, ``filter``, and the smoother's rerun of the filter with its RTS
pass, ``smoother (filter rerun and RTS)``).  Memory flat with the log's length means the same peak for every
duration.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENARIO = Path(__file__).resolve().parent / "scenarios" / "manoeuvre_ned.toml"


def _measured(argv: list[str]) -> tuple[float, float]:
    """Run ``argv``; (wall time s, peak resident memory MB) of that process."""
    began = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - began
    errors = proc.stderr.read()
    code = os.waitstatus_to_exitcode(status)
    if code not in (0,):
        raise SystemExit(f"{' '.join(argv)} exited {code}:\n{errors[-2000:]}")
    return wall, usage.ru_maxrss / 1024.0  # kB on Linux


def run_one(minutes: float, fmt: str, work: Path) -> dict:
    """Simulate and navigate ``minutes`` of the scenario in ``work``; the measured figures."""
    gfnav = [str(Path(sys.executable).with_name("gfnav"))]  # the installed command
    scenario = work / "scenario.toml"
    text = SCENARIO.read_text().replace("duration = 60.0", f"duration = {60.0 * minutes}")
    scenario.write_text(text)
    sim = work / "sim"
    wall_sim, rss_sim = _measured([*gfnav, "simulate", str(scenario), "--format", fmt, "--out", str(sim)])
    nav = work / "nav"
    wall_nav, rss_nav = _measured([*gfnav, "navigate", "--array", "paper10", "--accel", str(sim / f"accel.{fmt}"),
                                   "--init", str(sim / "init.toml"), "--position", str(sim / f"position.{fmt}"),
                                   "--truth", str(sim / f"truth.{fmt}"), "--smooth", "--format", fmt,
                                   "--out", str(nav)])
    phases = json.loads((nav / "run.json").read_text())["phases_s"]
    compute = phases["filter"] + phases["smoother (filter rerun and RTS)"]
    return {"minutes": minutes, "simulate_s": wall_sim, "simulate_peak_mb": rss_sim, "navigate_s": wall_nav,
            "navigate_peak_mb": rss_nav, "phases_s": phases, "wall_over_compute": wall_nav / compute}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gfnav.experiments.bench_navigate", description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0], help="log durations (min)")
    p.add_argument("--format", default="parquet", choices=("csv", "parquet"), help="file format of logs and outputs")
    p.add_argument("--out", help="keep the logs and outputs here (default: a temporary folder, removed)")
    args = p.parse_args(argv)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-navigate-"))
    rows = []
    try:
        for minutes in args.minutes:
            work = root / f"{minutes:g}min"
            work.mkdir(parents=True, exist_ok=True)
            row = run_one(minutes, args.format, work)
            rows.append(row)
            print(f"{minutes:g} min: simulate {row['simulate_s']:.1f} s, peak {row['simulate_peak_mb']:.0f} MB; "
                  f"navigate --smooth --truth {row['navigate_s']:.1f} s, peak {row['navigate_peak_mb']:.0f} MB; "
                  f"wall / (filter + smoother compute) = {row['wall_over_compute']:.2f}", flush=True)
            print("  phases (s): " + ", ".join(f"{k} {v:.1f}" for k, v in row["phases_s"].items()), flush=True)
            if not args.out:
                shutil.rmtree(work)
    finally:
        if not args.out:
            shutil.rmtree(root, ignore_errors=True)
    if len(rows) > 1:
        print(f"peak memory of navigate, longest over shortest log: "
              f"{rows[-1]['navigate_peak_mb'] / rows[0]['navigate_peak_mb']:.2f}; of simulate: "
              f"{rows[-1]['simulate_peak_mb'] / rows[0]['simulate_peak_mb']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
