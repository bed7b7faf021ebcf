"""Measurement of the initial rate from the data (no ``angular_rate``): EKF accuracy, refusals, the null LLR.

``python -m gfnav.experiments.initial_rate [--runs 12] [--duration 30]``

Per case and seed: a log with per-run sensor errors, 1 Hz position fixes (σ 1 m), the EKF
from the true ω(0) (prior σ ``initial.rate_sigma``) and from the estimate
(:func:`gfnav.filter.initial_rate.initial_rate_from_data`, its covariance as the prior).
Printed as a Markdown table: the position RMSE from 5 s to the end, pooled over the seeds
(√ of the mean of the squares), their ratio (data / true), the per-seed ratio's median and
maximum, the largest |error/σ| of the estimated ω(0) and the statuses.  Cases: the EKF
experiment's manoeuvre (:mod:`gfnav.experiments.manoeuvres`) on paper10 d = 0.1 and 0.2 m and
triad12 d = 0.1 m (bias σ 0.03 m/s², misalignment σ 1.5 mrad), the scenario example
``manoeuvre_ned.toml`` (its σ 0.02 m/s², 1.3 mrad, the filter's priors set to match).  Then
logs the rate cannot be found on (constant rate [1, 2, 3] rad/s, paper10 d = 0.1 m, 8 s: the
statuses and the largest sign LLR, the null of the threshold) and logs at rest.
BLAS threads are limited to one before numpy is imported.
"""

from __future__ import annotations

from gfnav.blas import one_thread_by_default

one_thread_by_default()

import argparse  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from gfnav.experiments.manoeuvres import MANOEUVRE, START  # noqa: E402
from gfnav.filter.config import load_filter_config  # noqa: E402
from gfnav.filter.initial_rate import initial_rate_from_data  # noqa: E402
from gfnav.filter.measurements import AidingSeries  # noqa: E402
from gfnav.filter.report import navigation_errors  # noqa: E402
from gfnav.filter.runner import run_filter  # noqa: E402
from gfnav.geometry import builtin_array  # noqa: E402
from gfnav.motion import ConstantMotion  # noqa: E402
from gfnav.sensor_model import SensorErrors  # noqa: E402
from gfnav.simulation import read_scenario, simulate_outputs, simulate_truth, simulated_fixes  # noqa: E402
from gfnav.solvers import ArraySolver  # noqa: E402

RATE = 1000.0
NED = Path(__file__).parent / "scenarios" / "manoeuvre_ned.toml"


def _case(name: str, duration: float):
    """(array, truth, bias σ, misalignment σ) of a case."""
    if name == "manoeuvre_ned":
        sc = read_scenario(NED)
        return sc.array, simulate_truth(sc.motion, sc.init, min(duration, sc.duration), RATE), 0.02, 1.3e-3
    array, d = name.split(" d=")
    return builtin_array(array, float(d)), simulate_truth(MANOEUVRE, START, duration, RATE), 0.03, 1.5e-3


def _outputs(array, truth, bias: float, mis: float, rng) -> np.ndarray:
    n = array.n
    errs = SensorErrors.none(n).with_values(bias=rng.normal(0, bias, n), misalignment=rng.normal(0, mis, (n, 2)),
                                            noise_density=np.full(n, 5e-4))
    return simulate_outputs(array, errs, truth, RATE, rng)[0]


def _rmse_after(result, truth, t0: float = 5.0) -> float:
    err = navigation_errors(result.trajectory, truth)[truth.t >= truth.t[0] + t0, 0:3]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def ekf_row(name: str, runs: int, duration: float) -> str:
    """One table row: the EKF from the true ω(0) against the EKF from the estimate."""
    array, truth, bias, mis = _case(name, duration)
    cfg = replace(load_filter_config(), sensors_bias_sigma=bias, sensors_misalignment_sigma=mis)
    solver, init = ArraySolver(array), truth.initial_state(START.gravity)  # both cases: NED, g = 9.80665 m/s²
    pairs, z_max, statuses = [], 0.0, Counter()
    for seed in range(runs):
        rng = np.random.default_rng(5000 + seed)
        y = _outputs(array, truth, bias, mis, rng)
        f = simulated_fixes(truth, "position", 1.0, 1.0, rng)
        fixes = [AidingSeries("position", f[:, 0], f[:, 1:4], f[:, 4])]
        found = initial_rate_from_data(solver, truth.t, y, cfg)
        statuses[found.status] += 1
        if found.status != "decided":
            continue
        z_max = max(z_max, float(np.max(np.abs(found.rate - truth.angular_rate[0]) / np.sqrt(np.diag(found.cov)))))
        given = _rmse_after(run_filter(solver, truth.t, y, init, cfg, fixes), truth)
        estimated = _rmse_after(run_filter(solver, truth.t, y, replace(init, angular_rate=found.rate), cfg, fixes,
                                           rate_cov=found.cov), truth)
        pairs.append((given, estimated))
        print(f"  {name} seed {seed}: {found.line()}; RMSE {given:.3f} → {estimated:.3f} m", flush=True)
    a = np.array(pairs).reshape(-1, 2)
    pooled = np.sqrt(np.mean(a**2, axis=0))
    ratio = a[:, 1] / a[:, 0]
    return (f"| {name} | {len(a)} | {pooled[0]:.3f} | {pooled[1]:.3f} | {pooled[1] / pooled[0]:.3f} | "
            f"{np.median(ratio):.3f} | {ratio.max():.3f} | {z_max:.2f} | {dict(statuses)} |")


def refusal_row(rate, runs: int, duration: float) -> str:
    """Statuses and the largest sign LLR on constant-rate logs (paper10 d = 0.1 m)."""
    array = builtin_array("paper10", 0.1)
    cfg = load_filter_config()
    rest_start = replace(START, gravity=np.zeros(3))
    truth = simulate_truth(ConstantMotion(np.array([0.0, 0.0, -9.80665]), np.asarray(rate, float)), rest_start,
                           duration, RATE)
    found = [initial_rate_from_data(ArraySolver(array), truth.t,
                                    _outputs(array, truth, 0.03, 1.5e-3, np.random.default_rng(6000 + s)), cfg)
             for s in range(runs)]
    llr = max(f.llr for f in found)
    statuses = dict(Counter(f.status for f in found))
    return f"| constant ω = {list(rate)} rad/s, {duration:g} s | {runs} | {statuses} | {llr:.3g} |"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=12, help="seeds per case (default 12)")
    parser.add_argument("--duration", type=float, default=30.0, help="log length of the EKF cases, s (default 30)")
    args = parser.parse_args(argv)
    rows = [ekf_row(name, args.runs, args.duration)
            for name in ("paper10 d=0.1", "paper10 d=0.2", "triad12 d=0.1", "manoeuvre_ned")]
    print()
    print(r"| case | seeds | RMSE true ω(0), m | RMSE from data, m | ratio | median | max | max \|err/σ\| | statuses |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\n| log | seeds | statuses | largest sign LLR |\n|---|---|---|---|")
    print(refusal_row([1.0, 2.0, 3.0], args.runs, 8.0))
    print(refusal_row([0.0, 0.0, 0.0], args.runs, 8.0))


if __name__ == "__main__":
    main()
