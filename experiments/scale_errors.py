"""What the scale-factor states buy: position RMSE with true scale errors N(0, 1e-3) against the same runs without.

``python -m gfnav.experiments.scale_errors ARRAY D SEEDS DURATION``

Per seed two runs of the experiment's manoeuvre (1 kHz, fixes at 1 Hz σ 1 m, the shipped filter with its
scale states): the same biases (σ 0.03 m/s²), misalignments (σ 1.5 mrad), noise and fixes, once without
and once with scale errors (σ 10⁻³, drawn from their own generator).  Prints per seed and pooled the
position RMSE (m), the attitude RMSE (mrad) and the final scale-estimate error (RMS, in units of its truth σ).
"""

from __future__ import annotations

import sys

import numpy as np

from gfnav.experiments.ekf_vs_openloop import BIAS_SIGMA, MIS_SIGMA, NOISE_DENSITY, RATE, position_fixes
from gfnav.experiments.manoeuvres import MANOEUVRE, START
from gfnav.filter.config import load_filter_config
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.geometry import builtin_array
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver

SCALE_SIGMA = 1e-3


def run_pair(name: str, d: float, seed: int, duration: float) -> np.ndarray:
    """[[position RMSE, attitude RMSE, scale error/σ] without, with scale errors] of one seed."""
    arr, cfg = builtin_array(name, d), load_filter_config()
    n, rows = arr.n, []
    for sd in (0.0, SCALE_SIGMA):
        rng = np.random.default_rng(9000 + seed)
        errs = SensorErrors.none(n).with_values(
            bias=rng.normal(0, BIAS_SIGMA, n), misalignment=rng.normal(0, MIS_SIGMA, (n, 2)),
            noise_density=np.full(n, NOISE_DENSITY), scale=sd * np.random.default_rng(5000 + seed).normal(size=n))
        sim = simulate(arr, errs, MANOEUVRE, START, duration, RATE, rng)
        fixes = [position_fixes(sim.truth, rng, duration)]
        res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg, fixes)
        err = navigation_errors(res.trajectory, sim.truth.slice(0, len(res.trajectory.t)))
        scale = res.state.unpack_sensors(res.sensor_estimates[-1]).get("scale")
        kerr = np.sqrt(np.mean((scale - errs.scale) ** 2)) / sd if sd and scale is not None else np.nan
        rows.append([np.sqrt(np.mean(np.sum(err[:, 0:3] ** 2, axis=1))),
                     1e3 * np.sqrt(np.mean(np.sum(err[:, 6:9] ** 2, axis=1))), kerr])
    return np.array(rows)


def main(argv: list[str]) -> None:
    name, d, seeds, duration = argv[0], float(argv[1]), int(argv[2]), float(argv[3])
    runs = []
    for s in range(seeds):
        r = run_pair(name, d, s, duration)
        runs.append(r)
        print(f"seed {s}: position {r[0, 0]:.3f} → {r[1, 0]:.3f} m, attitude {r[0, 1]:.2f} → {r[1, 1]:.2f} mrad, "
              f"scale error {r[1, 2]:.2f} σ", flush=True)
    pooled = np.sqrt(np.mean(np.square(runs), axis=0))
    print(f"{name} d = {d:g} m, {seeds} seeds of {duration:g} s: position RMSE {pooled[0, 0]:.3f} m without scale "
          f"errors, {pooled[1, 0]:.3f} m with (ratio {pooled[1, 0] / pooled[0, 0]:.3f}); attitude {pooled[0, 1]:.2f}"
          f" → {pooled[1, 1]:.2f} mrad")


if __name__ == "__main__":
    main(sys.argv[1:])
