"""Open-loop throughput benchmark: ``python -m gfnav.experiments.bench_openloop [--samples N] [--repeats R]``.

The paper's section-6 motion (f = [50, 10, 10] m/s², ω = [1, 2, 3] rad/s, no
gravity) sampled by ``paper10`` at 1 kHz with white noise 10⁻⁴ (m/s²)/√Hz is
written to an accel CSV in a temporary directory; then, each repeat:

* **end to end**: read the accel CSV and the init TOML, solve, mechanize
  (writing the output trajectory is not included);
* **compute**: ``ArraySolver.solve`` + ``mechanize`` on the arrays in memory;
* **loop**: a plain per-sample Python implementation of the same open-loop
  algorithm (closed form, sign choice with the block-anchored ω̇ reference,
  two-sample attitude update, trapezoid velocity) on the first
  ``--loop-samples`` samples, in the same process.

Medians over the repeats are printed as samples/s and as ratios to the loop,
with the largest difference between loop and vectorised results on the slice.
BLAS is limited to one thread and the process is pinned to one CPU.
"""

from __future__ import annotations

import os

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # before numpy is imported: one core

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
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
from gfnav.strapdown import navigate_open_loop  # noqa: E402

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


def timed(call: Callable[[], object]) -> tuple[float, object]:
    start = time.perf_counter()
    result = call()
    return time.perf_counter() - start, result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000, help="accel samples (default 10⁶)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported (default 5)")
    parser.add_argument("--loop-samples", type=int, default=20_000, help="slice for the per-sample loop")
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    n, n_loop = args.samples, min(args.loop_samples, args.samples)

    array = builtin_array("paper10")
    start = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    motion = ConstantMotion(np.array([50.0, 10.0, 10.0]), np.array([1.0, 2.0, 3.0]))
    errors = SensorErrors.none(10).with_values(noise_density=np.full(10, NOISE_DENSITY))
    sim = simulate(array, errors, motion, start, (n - 1) / SAMPLE_RATE, SAMPLE_RATE, np.random.default_rng(1))
    tmp = Path(tempfile.mkdtemp(prefix="gfnav-bench-"))
    accel_path, init_path = tmp / "accel.csv", tmp / "init.toml"
    print(f"writing {n} samples to {accel_path} ...", flush=True)
    io.write_accel_csv(accel_path, array, sim.truth.t, sim.outputs)
    io.write_init_toml(init_path, sim.init)

    def end_to_end() -> Trajectory:
        solver = ArraySolver(io.load_array("paper10"))
        t, y = io.read_accel_csv(accel_path, solver.array)
        return navigate_open_loop(solver, t, y, io.read_init_toml(init_path))

    solver = ArraySolver(array)
    t, y = io.read_accel_csv(accel_path, array)
    init = io.read_init_toml(init_path)
    times: dict[str, list[float]] = {"end to end": [], "compute": [], "loop": []}
    for _ in range(args.repeats):
        times["end to end"].append(timed(end_to_end)[0])
        elapsed, vectorised = timed(lambda: navigate_open_loop(solver, t, y, init))
        times["compute"].append(elapsed)
        elapsed, looped = timed(lambda: loop_open_loop(solver, t[:n_loop], y[:n_loop], init))
        times["loop"].append(elapsed)

    rates = {name: (n_loop if name == "loop" else n) / float(np.median(v)) for name, v in times.items()}
    print(f"open-loop throughput, paper10, {n} samples at {SAMPLE_RATE:g} Hz; medians of {args.repeats} repeats; "
          f"one core ({platform.processor() or platform.machine()}, numpy {np.__version__})")
    labels = {"end to end": "end to end (CSV read + solve + mechanize)", "compute": "compute (solve + mechanize)",
              "loop": f"per-sample Python loop ({n_loop} samples)"}
    for name, label in labels.items():
        print(f"  {label:44s} {rates[name]:12.4g} samples/s   {rates[name] / rates['loop']:8.1f} x loop")
    ok = "meets" if rates["compute"] >= 1e6 else "misses"
    print(f"  compute {ok} the target of 1e6 samples/s")
    head = vectorised.slice(0, n_loop)
    diffs = {name: float(np.abs(getattr(head, name) - getattr(looped, name)).max())
             for name in ("position", "velocity", "attitude", "angular_rate")}
    print("  loop vs vectorised on the slice, max |difference|: "
          + ", ".join(f"{name} {value:.2e}" for name, value in diffs.items()))
    for path in (accel_path, init_path):
        path.unlink()
    tmp.rmdir()


if __name__ == "__main__":
    main()
