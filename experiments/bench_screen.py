"""Fault-screening benchmark: ``python -m gfnav.experiments.bench_screen [--minutes M ...] [--chunk N] [--repeats R]``.

``paper10`` at 1 kHz (the rigid-body outputs of a slow harmonic rotation and acceleration in gravity, white noise at
the filter's default ``noise_density``; a spike at a quarter of the log, a step at half, a stuck output at three
quarters), generated chunk by chunk from a seeded stream, screened with the filter's default ``[faults]`` settings,
each run in a fresh process (its peak RSS is the run's), alternately:

* **chunks**: :func:`gfnav.faults.screen_chunks` over chunks of ``--chunk`` samples (default 65 536) as they are
  generated (the log is never whole in memory), for each ``--minutes`` (default 10 and 60);
* **whole**: :func:`gfnav.faults.screen_outputs` on the log in memory, for the shortest duration.

Prints, per run, the screening's wall time (the generation excluded), its samples/s and the process's peak RSS
(``ru_maxrss``) with the RSS after the imports; then the medians, the ratio whole / chunks at the shortest duration,
the growth of peak RSS from the shortest to the longest log, and whether chunks and whole found the same (faults,
jumps, exclusions, untested seconds, noise ratio, replacements).  BLAS is limited to one thread.
"""

from __future__ import annotations

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # before numpy is imported: one core

import argparse  # noqa: E402
import hashlib  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402

import numpy as np  # noqa: E402

from gfnav.faults import Fault, Screening, inject_fault, screen_chunks, screen_outputs  # noqa: E402
from gfnav.filter.config import load_filter_config  # noqa: E402
from gfnav.geometry import builtin_array  # noqa: E402
from gfnav.validation import sample_interval  # noqa: E402

RATE = 1000.0
ARRAY = builtin_array("paper10", 0.1)


def paper10_chunks(seconds: float, chunk: int, seed: int = 13) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(start, t (n,) s, y (n, 10) m/s²) chunks of a paper10 log at 1 kHz: y = s·(f + ω̇×r + ω×(ω×r)) + noise, with
    ω = [0.3, 0.5, 0.2] sin(2π 0.05 t) rad/s and f = [0, 0, −9.80665] + 0.5 sin(2π 0.07 t) m/s², and its faults."""
    total = int(seconds * RATE)
    sigma = load_filter_config().noise_density(ARRAY.ids) * math.sqrt(RATE)
    faults = [Fault("m2", "spike", seconds / 4, size=0.5), Fault("m5", "step", seconds / 2, size=0.3),
              Fault("m8", "stuck", 3 * seconds / 4)]
    rng = np.random.default_rng(seed)
    held = None
    for start in range(0, total, chunk):
        t = np.arange(start, min(start + chunk, total)) / RATE
        phase = 2 * np.pi * 0.05 * t
        w = np.outer(np.sin(phase), [0.3, 0.5, 0.2])
        dw = np.outer(2 * np.pi * 0.05 * np.cos(phase), [0.3, 0.5, 0.2])
        f = np.outer(0.5 * np.sin(2 * np.pi * 0.07 * t), [1.0, 1.0, 1.0]) + [0.0, 0.0, -9.80665]
        r = ARRAY.positions[None]  # (1, N, 3)
        a = f[:, None] + np.cross(dw[:, None], r) + np.cross(w[:, None], np.cross(w[:, None], r))
        y = np.einsum("tnk,nk->tn", a, ARRAY.axes) + rng.normal(0.0, 1.0, (len(t), ARRAY.n)) * sigma
        for fault in faults:
            if fault.kind == "stuck" and held is not None:
                y[:, ARRAY.ids.index(fault.sensor)] = held
            elif t[0] <= fault.t_onset <= t[-1] or (fault.kind != "spike" and fault.t_onset < t[0]):
                y = inject_fault(t, y, fault, ARRAY.ids)
                held = y[-1, ARRAY.ids.index(fault.sensor)] if fault.kind == "stuck" else held
        yield start, t, y


def _settings() -> dict:
    cfg = load_filter_config()
    return dict(sigma=cfg.noise_density(ARRAY.ids) * math.sqrt(RATE), ids=ARRAY.ids,
                false_alarm_rate=cfg.faults_false_alarm_rate, output_range=cfg.sensors_range,
                stuck_window=cfg.faults_stuck_window)


def _digest(found: Screening) -> str:
    """A hash of what a screening found (not its outputs)."""
    fields = (found.faults, found.jumps, found.exclusions, found.untested, found.untested_s, found.noise_ratio,
              found.replacements)
    return hashlib.sha256(repr(fields).encode()).hexdigest()[:16]


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def child(mode: str, minutes: float, chunk: int) -> dict:
    """One run in this process: the screening's wall time (generation excluded), peak RSS and what it found."""
    import scipy.ndimage
    import scipy.special  # noqa: F401  (what the screening imports when it starts)

    import_mib, generating = _peak_mib(), [0.0]

    def timed_chunks():
        source = paper10_chunks(minutes * 60.0, chunk)
        while True:
            start = time.perf_counter()
            piece = next(source, None)
            generating[0] += time.perf_counter() - start
            if piece is None:
                return
            yield piece

    start = time.perf_counter()
    if mode == "chunks":  # the sample interval from the first chunk, as a reader in chunks knows it
        chunks = timed_chunks()
        first = next(chunks)
        found = screen_chunks(itertools.chain([first], chunks), sample_interval(first[1]), **_settings())
    else:
        t, y = (np.concatenate(parts) for parts in zip(*[(tc, yc) for _s, tc, yc in timed_chunks()]))
        found = screen_outputs(t, y, **_settings())
    seconds = time.perf_counter() - start - generating[0]
    return {"seconds": seconds, "peak_mib": _peak_mib(), "import_mib": import_mib, "digest": _digest(found),
            "faults": [(f.sensor, f.kind, round(f.t_onset, 3)) for f in found.faults]}


def _run(mode: str, minutes: float, chunk: int) -> dict:
    out = subprocess.run([sys.executable, "-m", "gfnav.experiments.bench_screen", "--child", mode, str(minutes),
                          str(chunk)], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0])
    parser.add_argument("--chunk", type=int, default=65536)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], float(args.child[1]), int(args.child[2]))))
        return {}
    shortest = min(args.minutes)
    runs = [("chunks", m) for m in args.minutes] + [("whole", shortest)]
    results: dict[tuple[str, float], list[dict]] = {run: [] for run in runs}
    for _repeat in range(args.repeats):
        for mode, minutes in runs:
            r = _run(mode, minutes, args.chunk)
            results[mode, minutes].append(r)
            samples = minutes * 60.0 * RATE
            print(f"{mode:6s} {minutes:g} min: {r['seconds']:.2f} s ({samples / r['seconds']:.3g} samples/s), peak RSS "
                  f"{r['peak_mib']:.0f} MiB (after imports {r['import_mib']:.0f} MiB), {len(r['faults'])} fault(s)",
                  flush=True)
    median = {run: statistics.median(r["seconds"] for r in rs) for run, rs in results.items()}
    peak = {run: max(r["peak_mib"] for r in rs) for run, rs in results.items()}
    longest = max(args.minutes)
    same = len({r["digest"] for run in (("chunks", shortest), ("whole", shortest)) for r in results[run]}) == 1
    print("median screening time: " + ", ".join(f"{mode} {m:g} min {median[mode, m]:.2f} s" for mode, m in runs))
    ratio = median["whole", shortest] / median["chunks", shortest]
    print(f"whole / chunks of {args.chunk} at {shortest:g} min: {ratio:.2f}"
          f"; peak RSS chunks {shortest:g} min {peak['chunks', shortest]:.0f} MiB, {longest:g} min "
          f"{peak['chunks', longest]:.0f} MiB (growth {peak['chunks', longest] - peak['chunks', shortest]:+.0f} MiB), "
          f"whole {shortest:g} min {peak['whole', shortest]:.0f} MiB; chunks and whole found the same: {same}")
    print(f"found: {results['chunks', shortest][0]['faults']}")
    return {"median_s": {f"{mode} {m:g}": v for (mode, m), v in median.items()},
            "peak_mib": {f"{mode} {m:g}": v for (mode, m), v in peak.items()}, "same": same}


if __name__ == "__main__":
    main()
