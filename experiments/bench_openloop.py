"""Open-loop throughput benchmark: ``python -m gfnav.experiments.bench_openloop [--samples N] [--repeats R]``.

The paper's section-6 motion (f = [50, 10, 10] m/s², ω = [1, 2, 3] rad/s, no
gravity) sampled by ``paper10`` at 1 kHz with white noise 10⁻⁴ (m/s²)/√Hz
(600 000 samples: 10 min) is written to an accel CSV and an accel Parquet file in
a temporary directory; then, each repeat, side by side:

* **gfnav navigate** (CSV in, ``openloop.csv`` out): the command in a new process,
  process start, fault screening and the staged outputs included;
* **reference**: the simple reference in a new process — the accel CSV read with
  Python's csv module, the per-sample loop below, the trajectory written with
  Python's csv module (``repr``: exact, like gfnav's);
* **read + compute + write**, CSV and Parquet, in this process, through the chunked
  blocks the streaming pipeline uses: :func:`gfnav.io.open_accel` chunks →
  :class:`gfnav.strapdown.OpenLoop` (the solve without fault screening, then the
  mechanization) → :class:`gfnav.io.TableWriter`; each phase's share of the time
  (read: parsing and the checks; solve; mechanize; write) is printed;
* **compute**: ``ArraySolver.solve`` + ``mechanize`` on the arrays in memory;
* **writing** the (T, 14) trajectory table: ``numpy.savetxt`` with ``%.15g`` (the
  writer before issue 13, not exact) against :func:`gfnav.io.write_csv` (pyarrow's
  CSV writer, exact) and Parquet;
* **loop**: a plain per-sample Python implementation of the same open-loop
  algorithm (closed form, sign choice with the block-anchored ω̇ reference,
  two-sample attitude update, trapezoid velocity) on the first
  ``--loop-samples`` samples, in the same process.

Medians over the repeats are printed as seconds, samples/s and ratios, against the
targets of issue 13 (gfnav navigate ≥ 3× the reference; read + compute + write
≥ 4·10⁵ samples/s with CSV, ≥ 10⁶ with Parquet), with the largest difference
between loop and vectorised results on the slice. BLAS is limited to one thread
and the process (and its children) is pinned to one CPU.
"""

from __future__ import annotations

import os

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # before numpy is imported: one core

import argparse  # noqa: E402
import csv  # noqa: E402
import functools  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from gfnav import io  # noqa: E402
from gfnav.geometry import builtin_array  # noqa: E402
from gfnav.motion import ConstantMotion  # noqa: E402
from gfnav.sensor_model import SensorErrors  # noqa: E402
from gfnav.simulation import simulate  # noqa: E402
from gfnav.solvers import ArraySolver  # noqa: E402
from gfnav.state import InitialState, Trajectory  # noqa: E402
from gfnav.strapdown import OpenLoop, mechanize, navigate_open_loop  # noqa: E402

SAMPLE_RATE = 1000.0
NOISE_DENSITY = 1e-4
SIGNS = [(a, b, c) for a in (1, -1) for b in (1, -1) for c in (1, -1)]  # the solver's pattern order
PAIRS = ((0, 1), (0, 2), (1, 2))


def _closed_form(row: list[float], d: float) -> tuple[tuple[float, ...], ...]:
    """paper10 outputs of one sample → f, ω̇ (ṗ unobservable: 0), |ω| and the products (p·q, p·r, 0)."""
    y1, y2, y3, y4, y5, y6, y7, y8, y9, y10 = row
    f1, f2, f3 = (y1 + y2) / 2, (y3 + y4) / 2, (y5 + y6) / 2
    s_qr, s_pr, s_pq = (y2 - y1) / (2 * d), (y4 - y3) / (2 * d), (y6 - y5) / (2 * d)
    squares = ((s_pr + s_pq - s_qr) / 2, (s_qr + s_pq - s_pr) / 2, (s_qr + s_pr - s_pq) / 2)
    return ((f1, f2, f3), (0.0, (y8 - y7 - f1 + f3) / (2 * d), (y9 - y10 - f2 + f1) / (2 * d)),
            tuple(math.sqrt(max(v, 0.0)) for v in squares),
            ((y9 + y10 - f1 - f2) / (2 * d), (y7 + y8 - f1 - f3) / (2 * d), 0.0))


def _best_rate(mag: tuple[float, ...], prod: tuple[float, ...], ref: list[float], ref_weight: list[float],
               pair_weight: list[float]) -> list[float]:
    """The sign pattern of least cost (reference misfit + product misfit), first one on a tie."""
    best, rate = math.inf, None
    for signs in SIGNS:
        cand = [s * m for s, m in zip(signs, mag)]
        cost = sum(wc * (c - r) ** 2 for wc, c, r in zip(ref_weight, cand, ref))
        cost += sum(pw * (cand[i] * cand[j] - p) ** 2 for pw, (i, j), p in zip(pair_weight, PAIRS, prod))
        if cost < best:
            best, rate = cost, cand
    return rate


def _attitude_step(q: list[float], w0: list[float], w1: list[float], h: float) -> list[float]:
    """q ⊗ exp(θ), θ = h/2 (ω0 + ω1) + h²/12 ω0 × ω1, renormalised."""
    cross = (w0[1] * w1[2] - w0[2] * w1[1], w0[2] * w1[0] - w0[0] * w1[2], w0[0] * w1[1] - w0[1] * w1[0])
    theta = [h / 2 * (a + b) + h * h / 12 * c for a, b, c in zip(w0, w1, cross)]
    angle = math.sqrt(sum(v * v for v in theta))
    k = math.sin(angle / 2) / angle if angle > 1e-4 else 0.5 - angle * angle / 48
    rw, (rx, ry, rz) = math.cos(angle / 2), [k * v for v in theta]
    qw, qx, qy, qz = q
    out = [qw * rw - qx * rx - qy * ry - qz * rz, qw * rx + qx * rw + qy * rz - qz * ry,
           qw * ry - qx * rz + qy * rw + qz * rx, qw * rz + qx * ry - qy * rx + qz * rw]
    norm = math.sqrt(sum(v * v for v in out))
    return [v / norm for v in out]


def _nav_accel(q: list[float], f: tuple[float, ...], g: list[float]) -> list[float]:
    """C(q) f + g."""
    qw, qx, qy, qz = q
    f1, f2, f3 = f
    return [(1 - 2 * (qy * qy + qz * qz)) * f1 + 2 * (qx * qy - qw * qz) * f2 + 2 * (qx * qz + qw * qy) * f3 + g[0],
            2 * (qx * qy + qw * qz) * f1 + (1 - 2 * (qx * qx + qz * qz)) * f2 + 2 * (qy * qz - qw * qx) * f3 + g[1],
            2 * (qx * qz - qw * qy) * f1 + 2 * (qy * qz + qw * qx) * f2 + (1 - 2 * (qx * qx + qy * qy)) * f3 + g[2]]


def loop_open_loop(solver: ArraySolver, t: np.ndarray, y: np.ndarray, init: InitialState) -> Trajectory:
    """The open-loop navigator for ``paper10``, one sample at a time on Python floats (the baseline)."""
    d, block = solver.array.scale_length, solver.block
    ref_weight = [(1.0 if ok else 0.1) / solver.reference_sigma**2 for ok in solver.observable[0:3]]
    pair_weight = [1.0 / s**2 if ok else 0.0 for s, ok in zip(solver.product_sigma, solver.pairs_observed)]
    g = [float(v) for v in init.gravity]
    times, rows = t.tolist(), y.tolist()
    q, vel, pos = ([float(v) for v in x] for x in (init.attitude, init.velocity, init.position))
    anchor, anchor_integral, integral = [float(v) for v in init.angular_rate], [0.0] * 3, [0.0] * 3
    f, dw, mag, prod = _closed_form(rows[0], d)
    w = _best_rate(mag, prod, anchor, ref_weight, pair_weight)
    a = _nav_accel(q, f, g)
    out = np.empty((len(t), 13))
    out[0] = pos + vel + q + w
    for k in range(1, len(times)):
        h = times[k] - times[k - 1]
        f, dw_k, mag, prod = _closed_form(rows[k], d)
        if k % block == 0:  # a new block: anchor on the rate recovered at the previous sample
            anchor, anchor_integral = w, integral
        integral = [i + h * (u + v) / 2 for i, u, v in zip(integral, dw, dw_k)]  # ∫ω̇ (trapezoid)
        ref = [(r + i) - i0 for r, i, i0 in zip(anchor, integral, anchor_integral)]
        w_k = _best_rate(mag, prod, ref, ref_weight, pair_weight)
        q = _attitude_step(q, w, w_k, h)
        a_k = _nav_accel(q, f, g)
        pos = [p + h * v + h * h * (2 * u + u1) / 6 for p, v, u, u1 in zip(pos, vel, a, a_k)]
        vel = [v + h * (u + u1) / 2 for v, u, u1 in zip(vel, a, a_k)]
        out[k] = pos + vel + q + w_k
        dw, w, a = dw_k, w_k, a_k
    return Trajectory(t.copy(), out[:, 0:3], out[:, 3:6], out[:, 6:10], out[:, 10:13])


def reference_main(accel: str, init_path: str, out: str) -> None:
    """The simple reference, end to end: accel CSV → :func:`loop_open_loop` → trajectory CSV (Python's csv module)."""
    with open(accel, newline="") as handle:
        rows = csv.reader(handle)
        next(rows)
        data = np.array([[float(v) for v in row] for row in rows])
    traj = loop_open_loop(ArraySolver(builtin_array("paper10")), data[:, 0], data[:, 1:], io.read_init_toml(init_path))
    with open(out, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(io.TRAJECTORY_COLUMNS)
        writer.writerows(io.trajectory_table(traj).tolist())


def timed(call: Callable[[], object]) -> tuple[float, object]:
    start = time.perf_counter()
    result = call()
    return time.perf_counter() - start, result


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark (module doc); print the table and return the medians: seconds by name, ``rates``
    (samples/s) and ``ratios``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=600_000, help="accel samples (default 600 000: 10 min)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; medians are reported (default 3)")
    parser.add_argument("--loop-samples", type=int, default=20_000, help="slice for the in-process loop")
    parser.add_argument("--reference", nargs=3, metavar=("ACCEL", "INIT", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.reference:
        reference_main(*args.reference)
        return {}
    cores = os.sched_getaffinity(0) if hasattr(os, "sched_setaffinity") else None
    if cores is not None:
        os.sched_setaffinity(0, {min(cores)})
    n, n_loop = args.samples, min(args.loop_samples, args.samples)

    array = builtin_array("paper10")
    start = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    motion = ConstantMotion(np.array([50.0, 10.0, 10.0]), np.array([1.0, 2.0, 3.0]))
    errors = SensorErrors.none(10).with_values(noise_density=np.full(10, NOISE_DENSITY))
    sim = simulate(array, errors, motion, start, (n - 1) / SAMPLE_RATE, SAMPLE_RATE, np.random.default_rng(1))
    tmp = Path(tempfile.mkdtemp(prefix="gfnav-bench-"))
    init_path = tmp / "init.toml"
    inputs = {suffix: tmp / f"accel{suffix}" for suffix in (".csv", ".parquet")}
    print(f"writing {n} samples to {tmp} ...", flush=True)
    for path in inputs.values():
        io.write_accel_csv(path, array, sim.truth.t, sim.outputs)
    io.write_init_toml(init_path, sim.init)
    command = [sys.executable, "-m", "gfnav.cli", "navigate", "--array", "paper10", "--accel", str(inputs[".csv"]),
               "--init", str(init_path), "--out", str(tmp / "nav")]
    reference = [sys.executable, "-m", "gfnav.experiments.bench_openloop", "--reference", str(inputs[".csv"]),
                 str(init_path), str(tmp / "reference.csv")]

    phases = ("read", "solve", "mechanize", "write")

    def pipeline(suffix: str) -> dict[str, float]:
        """Read + compute + write through the chunked blocks; the seconds of each phase."""
        spent = dict.fromkeys(phases, 0.0)
        clock = time.perf_counter()

        def lap(phase: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            spent[phase] += now - clock
            clock = now

        log = io.open_accel(inputs[suffix], array)
        navigator = OpenLoop(ArraySolver(array), io.read_init_toml(init_path))
        lap("read")
        with io.TableWriter(tmp / f"openloop{suffix}", io.TRAJECTORY_COLUMNS) as writer:
            for start, t_chunk, y_chunk in log.chunks():
                lap("read")
                t_done, solution = navigator.solver.solve(t_chunk, y_chunk)
                lap("solve")
                traj = navigator.mechanization.advance(t_done, solution.specific_force, solution.angular_rate)
                lap("mechanize")
                writer.write(start, io.trajectory_table(traj))
                lap("write")
            lap("read")
        lap("write")
        return spent

    solver = ArraySolver(array)
    t, y = io.read_accel_csv(inputs[".csv"], array)
    init = io.read_init_toml(init_path)
    names = ("navigate", "reference", "csv", "parquet", "compute", "solve", "mechanize", "savetxt", "write csv",
             "write parquet", "loop", "csv all cores", "parquet all cores")
    table = io.trajectory_table(sim.truth)
    times: dict[str, list[float]] = {name: [] for name in names}
    shares: dict[str, list[dict[str, float]]] = {"csv": [], "parquet": []}
    for _ in range(args.repeats):
        times["navigate"].append(timed(lambda: subprocess.run(command, check=True, capture_output=True))[0])
        times["reference"].append(timed(lambda: subprocess.run(reference, check=True, capture_output=True))[0])
        for suffix in (".csv", ".parquet"):
            spent = pipeline(suffix)
            times[suffix[1:]].append(sum(spent.values()))
            shares[suffix[1:]].append(spent)
            if cores is not None and len(cores) > 1:  # the same on every core (the CSV writer formats in threads)
                os.sched_setaffinity(0, cores)
                times[f"{suffix[1:]} all cores"].append(sum(pipeline(suffix).values()))
                os.sched_setaffinity(0, {min(cores)})
        elapsed, vectorised = timed(lambda: navigate_open_loop(solver, t, y, init))
        times["compute"].append(elapsed)
        elapsed, solution = timed(lambda: solver.solve(t, y, init.angular_rate))
        times["solve"].append(elapsed)
        times["mechanize"].append(timed(functools.partial(mechanize, t, solution.specific_force,
                                                          solution.angular_rate, init))[0])
        times["savetxt"].append(timed(lambda: np.savetxt(tmp / "savetxt.csv", table, fmt="%.15g", delimiter=","))[0])
        for suffix in (".csv", ".parquet"):
            write = functools.partial(io.write_csv, tmp / f"written{suffix}", io.TRAJECTORY_COLUMNS, table)
            times[f"write {suffix[1:]}"].append(timed(write)[0])
        elapsed, looped = timed(lambda: loop_open_loop(solver, t[:n_loop], y[:n_loop], init))
        times["loop"].append(elapsed)
    same = {name: io.read_trajectory_csv(path) for name, path in
            (("navigate", tmp / "nav" / "openloop.csv"), ("reference", tmp / "reference.csv"),
             ("parquet", tmp / "openloop.parquet"))}

    times = {name: v for name, v in times.items() if v}  # "all cores" only on a machine with more than one
    names = tuple(name for name in names if name in times)
    median = {name: float(np.median(v)) for name, v in times.items()}
    rates = {name: (n_loop if name == "loop" else n) / median[name] for name in names}
    ratios = {"navigate_vs_reference": median["reference"] / median["navigate"],
              "compute_vs_loop": rates["compute"] / rates["loop"],
              "savetxt_vs_csv_writer": median["savetxt"] / median["write csv"]}
    print(f"open loop, paper10, {n} samples at {SAMPLE_RATE:g} Hz; medians of {args.repeats} repeats; one core "
          f"unless said ({platform.processor() or platform.machine()}, numpy {np.__version__})")
    labels = {"navigate": "gfnav navigate, CSV in/out (new process)",
              "reference": "simple reference, CSV in/out (new process)",
              "csv": "read + compute + write, CSV", "parquet": "read + compute + write, Parquet",
              "compute": "compute (solve + mechanize)", "solve": "  solve (ArraySolver.solve)",
              "mechanize": "  mechanize", "savetxt": "write (T, 14): numpy.savetxt %.15g (inexact)",
              "write csv": "write (T, 14): gfnav CSV (pyarrow, exact)", "write parquet": "write (T, 14): Parquet",
              "loop": f"per-sample Python loop ({n_loop} samples)",
              "csv all cores": f"read + compute + write, CSV, {len(cores or ())} cores",
              "parquet all cores": f"read + compute + write, Parquet, {len(cores or ())} cores"}
    labels = {name: label for name, label in labels.items() if name in median}
    for name, label in labels.items():
        print(f"  {label:46s} {median[name]:8.3f} s {rates[name]:12.4g} samples/s")
    targets = (("gfnav navigate vs the reference", ratios["navigate_vs_reference"], 3.0, "x"),
               ("read + compute + write, CSV", rates["csv"], 4e5, "samples/s"),
               ("read + compute + write, Parquet", rates["parquet"], 1e6, "samples/s"),
               ("compute", rates["compute"], 1e6, "samples/s"),
               *((f"read + compute + write, {kind}, {len(cores)} cores", rates[f"{kind} all cores"], target,
                  "samples/s") for kind, target in (("csv", 4e5), ("parquet", 1e6)) if f"{kind} all cores" in rates))
    for kind, spent in shares.items():
        total = sum(float(np.median([run[phase] for run in spent])) for phase in phases)
        print(f"  read + compute + write, {kind}, share of the time: " + ", ".join(
            f"{phase} {float(np.median([run[phase] for run in spent])) / total:.0%}" for phase in phases))
    for label, value, target, unit in targets:
        print(f"  {label:46s} {value:12.4g} {unit:9s} target >= {target:g}: {'met' if value >= target else 'MISSED'}")
    print(f"  compute vs the loop: {ratios['compute_vs_loop']:.1f} x; savetxt vs the CSV writer: "
          f"{ratios['savetxt_vs_csv_writer']:.1f} x the time")
    head = vectorised.slice(0, n_loop)
    diffs = {name: float(np.abs(getattr(head, name) - getattr(looped, name)).max())
             for name in ("position", "velocity", "attitude", "angular_rate")}
    print("  loop vs vectorised on the slice, max |difference|: "
          + ", ".join(f"{name} {value:.2e}" for name, value in diffs.items()))
    pipeline(".csv")
    full = io.read_trajectory_csv(tmp / "openloop.csv")
    print("  the same trajectory in every output, max |difference| to read + compute + write: "
          + ", ".join(f"{name} {float(np.abs(trajectory.position - full.position).max()):.1e} m"
                      for name, trajectory in same.items()))
    shutil.rmtree(tmp)
    return {"seconds": median, "rates": rates, "ratios": ratios,
            "shares": {kind: {phase: float(np.median([run[phase] for run in spent])) for phase in phases}
                       for kind, spent in shares.items()}}


if __name__ == "__main__":
    main()
