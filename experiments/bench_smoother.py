"""Benchmark of the RTS smoother in a campaign run: ``python -m gfnav.experiments.bench_smoother [--repeats R]``.

One run of ``ekf-vs-openloop --fast`` (paper10, d = 0.2 m, 30 s at 1 kHz, 1 Hz fixes, run 0's draws), on one BLAS
thread.  Prints, as medians of ``R`` repeats (default 7) taken alternately, wall and CPU times:

* the RTS pass alone on that run's stored quantities (3001 epochs of 53 states): the numpy recursion
  (:func:`gfnav.filter.smoother.rts_smooth_reference`, the pass before issue 13's smoother work) against the
  compiled one with the covariances and with the means only, the ratios, and their largest differences from the
  numpy recursion (scaled by the smoothed σ);
* the campaign run (:func:`gfnav.experiments.ekf_vs_openloop._one_run`) whole and its parts timed alone on the
  same inputs: the filter keeping the smoother's quantities, the smoothing (:func:`smooth_result`, with and without
  σ), the release run's filter; then per run the CPU time in the kernel (sys), the minor page faults and the peak
  of the memory numpy and Python allocate (tracemalloc, one run), and the bytes the smoother's store holds.
"""

from __future__ import annotations

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # before numpy is imported: one core

import argparse  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from gfnav.experiments import ekf_vs_openloop as campaign  # noqa: E402
from gfnav.experiments.campaign import run_rng  # noqa: E402
from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START  # noqa: E402
from gfnav.filter.config import load_filter_config  # noqa: E402
from gfnav.filter.measurements import AidingSeries  # noqa: E402
from gfnav.filter.runner import run_filter  # noqa: E402
from gfnav.filter.smoother import rts_smooth, rts_smooth_reference, smooth_result  # noqa: E402
from gfnav.geometry import builtin_array  # noqa: E402
from gfnav.sensor_model import SensorErrors  # noqa: E402
from gfnav.simulation import simulate_outputs, simulate_truth  # noqa: E402
from gfnav.solvers import ArraySolver  # noqa: E402

SETUP = campaign.Setup(1, 30.0, 20.0)  # the --fast sizes


def _medians(jobs: dict, repeats: int) -> dict[str, tuple[float, float]]:
    """Median wall and CPU time (s) of each of ``jobs`` (name → callable), the repeats interleaved (the CPU time
    does not count the waits for a core on a loaded machine)."""
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in jobs}
    for _ in range(repeats):
        for name, job in jobs.items():
            wall, cpu = time.perf_counter(), time.process_time()
            job()
            times[name].append((time.perf_counter() - wall, time.process_time() - cpu))
    return {name: tuple(statistics.median(column) for column in zip(*t)) for name, t in times.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gfnav.experiments.bench_smoother", description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args(argv)
    truth = simulate_truth(MANOEUVRE, START, SETUP.duration, campaign.RATE)
    cfg, init, arr = load_filter_config(), truth.initial_state(GRAVITY), builtin_array("paper10", 0.2)
    rng = run_rng(campaign.SEED, 0)
    errs = SensorErrors.none(arr.n).with_values(bias=rng.normal(0, campaign.BIAS_SIGMA, arr.n),
                                                misalignment=rng.normal(0, campaign.MIS_SIGMA, (arr.n, 2)),
                                                noise_density=np.full(arr.n, campaign.NOISE_DENSITY))
    y, _ = simulate_outputs(arr, errs, truth, campaign.RATE, rng)
    fixes = campaign.position_fixes(truth, rng, SETUP.duration)
    released = [AidingSeries("position", *(v[fixes.t <= SETUP.release] for v in (fixes.t, fixes.values, fixes.sigma)))]
    solver = ArraySolver(arr)
    res = run_filter(solver, truth.t, y, init, cfg, [fixes], smooth=True)
    store = res.smoother
    inputs = [store[name] for name in ("x_post", "p_post", "x_pred", "p_pred", "a")]
    smooth_result(res)  # compiles once (or loads the cache)
    print(f"load average {os.getloadavg()[0]:.2f} before; {len(store['x_post'])} epochs of "
          f"{res.state.dim} states; medians of {args.repeats}", flush=True)

    rts = _medians({"numpy recursion (before)": lambda: rts_smooth_reference(*inputs),
                    "compiled, covariances": lambda: rts_smooth(*inputs),
                    "compiled, means only": lambda: rts_smooth(*inputs, covariances=False)}, args.repeats)
    base = rts["numpy recursion (before)"][1]
    (xs_ref, ps_ref), (xs, ps), (xs_means, _) = (rts_smooth_reference(*inputs), rts_smooth(*inputs),
                                                 rts_smooth(*inputs, covariances=False))
    sig = np.sqrt(np.diagonal(ps_ref, axis1=1, axis2=2))
    print("\nRTS pass alone" + " " * 28 + "wall s    CPU s   CPU ratio to the numpy recursion")
    for name, (wall, cpu) in rts.items():
        print(f"  {name:40}{wall:9.3f}{cpu:9.3f}{base / cpu:9.2f}x")
    print(f"  largest difference from the numpy recursion, in σ: means {np.abs((xs - xs_ref) / sig).max():.1e}, "
          f"means only {np.abs((xs_means - xs_ref) / sig).max():.1e}, covariances "
          f"{np.abs((ps - ps_ref) / (sig[:, :, None] * sig[:, None, :])).max():.1e}")

    def one_run():
        campaign._one_run(arr, truth, init, cfg, run_rng(campaign.SEED, 0), SETUP)

    before = resource.getrusage(resource.RUSAGE_SELF)
    parts = _medians({"campaign run (_one_run), whole": one_run,
                      "filter, keeping the smoother's quantities": lambda: run_filter(solver, truth.t, y, init, cfg,
                                                                                       [fixes], smooth=True),
                      "smooth_result with σ": lambda: smooth_result(res),
                      "smooth_result without σ": lambda: smooth_result(res, sigma=False),
                      "filter of the release run": lambda: run_filter(solver, truth.t, y, init, cfg, released)},
                     args.repeats)
    after = resource.getrusage(resource.RUSAGE_SELF)
    print("\ncampaign run and its parts alone                 wall s    CPU s")
    for name, (wall, cpu) in parts.items():
        print(f"  {name:46}{wall:9.3f}{cpu:9.3f}")
    tracemalloc.start()
    one_run()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    held = sum(v.nbytes for v in store.values())
    print(f"  per repeat of the five: sys {(after.ru_stime - before.ru_stime) / args.repeats:.3f} s, "
          f"{(after.ru_minflt - before.ru_minflt) / args.repeats:.0f} minor page faults; one run's allocation peak "
          f"(tracemalloc) {peak / 1e6:.0f} MB; the smoother's store {held / 1e6:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
