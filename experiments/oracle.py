"""Experiment ``oracle``: how close the EKF comes to the same filter linearised about the truth (issue 9, item 7).

For simulated data the best a linearised filter can do is the filter whose Jacobians are evaluated at the true
state (:class:`gfnav.filter.reference.Linearisation`): Φ, Q_d at the true attitude and specific force, the
centripetal H and the sensitivities at the true rate and kinematics, the unmixing Jacobians at the true sensor
errors; its nominal, predicted measurements and resets stay its own (closed loop).  The scenario is
``ekf-vs-openloop``'s (:mod:`gfnav.experiments.manoeuvres`, paper10 with d = 0.2 m and 0.1 m at 1 kHz, its sensor
errors, 1 Hz position fixes with σ 1 m, the shipped filter defaults) over 60 s and RUNS runs.  Each run draws one
log and one set of fixes and runs on it the EKF (the compiled kernel), the numpy reference at the filter's own
estimate (:class:`~gfnav.filter.reference.ReferencePropagator`, equal to the kernel up to rounding) and the
truth-linearised oracle.  Reported per lever arm (``results.json`` → ``lever_arms`` → ``"0.2"``, ``"0.1"``):
position, velocity and attitude RMSE (3-D norm) and RMS σ (3-D, over runs and time) of each, the ratios
EKF/oracle, the largest EKF − reference difference, and whether the issue's criterion (both ratios of position
within 10 %) holds.  Figure ``oracle.png``.  ``fast``: 3 runs of 10 s.  The command line keeps BLAS on one
thread (:mod:`gfnav.blas`): the reference's small matrix exponentials are many times slower with BLAS threads.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.experiments.consistency import RunContext
from gfnav.experiments.ekf_vs_openloop import (
    BIAS_SIGMA,
    LEVER_ARMS,
    MIS_SIGMA,
    NOISE_DENSITY,
    RATE,
    SEED,
    position_fixes,
    rms_norm,
)
from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START
from gfnav.filter.config import load_filter_config
from gfnav.filter.reference import Linearisation, ReferencePropagator
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.geometry import builtin_array
from gfnav.io import write_json
from gfnav.progress import step
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate_outputs, simulate_truth
from gfnav.solvers import ArraySolver

#: The filters compared: the EKF (compiled kernel), the numpy reference at its estimate, the truth-linearised one.
FILTERS = ("ekf", "reference", "oracle")
#: The issue's criterion: EKF position RMSE and σ within this fraction of the oracle's.
TOLERANCE = 0.10
_BLOCKS = (("position", "m"), ("velocity", "mps"), ("attitude", "rad"))


@dataclass(frozen=True)
class Setup:
    """Sizes of one variant: runs per lever arm and the duration (s)."""

    runs: int
    duration: float


def _run_task(ctx: RunContext, k: int) -> dict:
    """Run ``k`` (a Dask task): with ``ctx.seed`` = SEED, the log of ekf-vs-openloop's run ``k`` (the same stream)."""
    return _one_run(ctx.arr, ctx.truth, ctx.cfg, run_rng(ctx.seed, k), ctx.duration)


def _one_run(arr, truth, cfg, rng, duration: float) -> dict:
    """One log and its fixes through the three filters: per filter the errors (T, 9) and σ (T, 9), and the mean
    centripetal NIS; the largest position difference EKF − reference (m)."""
    n = arr.n
    errs = SensorErrors.none(n).with_values(bias=rng.normal(0, BIAS_SIGMA, n),
                                            misalignment=rng.normal(0, MIS_SIGMA, (n, 2)),
                                            noise_density=np.full(n, NOISE_DENSITY))
    y, _ = simulate_outputs(arr, errs, truth, RATE, rng)
    fixes = position_fixes(truth, rng, duration)
    solver, init = ArraySolver(arr), truth.initial_state(GRAVITY)
    noise_sigma = np.full(n, cfg.sensors_noise_density * math.sqrt(RATE))
    propagators = {"ekf": None, "reference": ReferencePropagator(),
                   "oracle": ReferencePropagator(Linearisation.at_truth(solver, cfg.error_state(n), truth, errs,
                                                                        noise_sigma))}
    out: dict = {}
    for name, propagator in propagators.items():
        res = run_filter(solver, truth.t, y, init, cfg, [fixes], propagator=propagator)
        out[f"err_{name}"], out[f"sigma_{name}"] = navigation_errors(res.trajectory, truth), res.sigma
        out[f"cnis_{name}"] = float(np.mean(res.centripetal_nis))
        out[f"gated_{name}"] = int(np.sum(res.innovations[:, 4] == 0))
    out["ekf_minus_reference_m"] = float(np.max(np.abs(out["err_ekf"][:, 0:3] - out["err_reference"][:, 0:3])))
    return out


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the comparison for every lever arm of LEVER_ARMS (its runs as the ``campaign``'s tasks); writes
    results.json and oracle.png; returns the results."""
    setup = Setup(3, 10.0) if fast else Setup(30, 60.0)
    setup = replace(setup, runs=campaign.size(setup.runs))
    start = time.monotonic()
    step(f"oracle: truth for {setup.duration:g} s at {RATE:g} Hz")
    truth = simulate_truth(MANOEUVRE, START, setup.duration, RATE)
    res: dict = {"setup": {"runs": setup.runs, "duration_s": setup.duration, "array": "paper10",
                           "lever_arms_m": list(LEVER_ARMS), "sample_rate_hz": RATE, "bias_sigma": BIAS_SIGMA,
                           "misalignment_sigma_rad": MIS_SIGMA, "noise_density": NOISE_DENSITY,
                           "filters": list(FILTERS), "tolerance": TOLERANCE}, "lever_arms": {}}
    curves = {}
    cfg = load_filter_config()
    contexts = {f"d{d:g}": RunContext(builtin_array("paper10", d), truth, cfg, setup.duration, SEED)
                for d in LEVER_ARMS}
    for d, (_group, runs) in zip(LEVER_ARMS, campaign.map_groups(_run_task, contexts, setup.runs, "Monte Carlo run")):
        step(f"oracle: paper10 with d = {d:g} m, {setup.runs} runs")
        res["lever_arms"][f"{d:g}"], curves[d] = _campaign(runs)
    _figure(Path(out_dir) / "oracle.png", truth.t, curves, setup)
    res["run_time_s"] = time.monotonic() - start
    write_json(Path(out_dir) / "results.json", res)
    step(f"oracle: results.json and oracle.png ({res['run_time_s']:.0f} s)")
    return res


def _campaign(runs: list[dict]) -> tuple[dict, dict]:
    """The summary of one array's runs and their RMS-over-runs curves (T, 3) of error and σ per filter."""
    stack = {k: np.stack([r[k] for r in runs]) for k in runs[0]}
    res: dict = {}
    curves: dict = {}
    for name in FILTERS:
        e, s = stack[f"err_{name}"], stack[f"sigma_{name}"]
        res[name] = {**{f"{block}_rmse_{unit}": float(rms_norm(e[..., 3 * b:3 * b + 3]))
                        for b, (block, unit) in enumerate(_BLOCKS)},
                     **{f"{block}_sigma_{unit}": float(rms_norm(s[..., 3 * b:3 * b + 3]))
                        for b, (block, unit) in enumerate(_BLOCKS)},
                     "centripetal_mean_nis": float(np.mean(stack[f"cnis_{name}"])),
                     "fixes_gated": int(np.sum(stack[f"gated_{name}"]))}
        curves[name] = [(rms_norm(e[..., 3 * b:3 * b + 3], axis=0), rms_norm(s[..., 3 * b:3 * b + 3], axis=0))
                        for b in range(3)]
    res["ratio_ekf_over_oracle"] = {f"{block}_{kind}": res["ekf"][f"{block}_{kind}_{unit}"]
                                    / res["oracle"][f"{block}_{kind}_{unit}"]
                                    for block, unit in _BLOCKS for kind in ("rmse", "sigma")}
    ratios = res["ratio_ekf_over_oracle"]
    res["within_tolerance"] = bool(abs(ratios["position_rmse"] - 1) <= TOLERANCE
                                   and abs(ratios["position_sigma"] - 1) <= TOLERANCE)
    res["ekf_minus_reference_max_m"] = float(np.max(stack["ekf_minus_reference_m"]))
    step("position RMSE / σ (m): " + ", ".join(
        f"{name} {res[name]['position_rmse_m']:.3f} / {res[name]['position_sigma_m']:.3f}" for name in FILTERS)
         + f"; EKF/oracle {ratios['position_rmse']:.3f} / {ratios['position_sigma']:.3f}")
    return res, curves


def _figure(path: Path, t: np.ndarray, curves: dict, setup: Setup) -> None:
    from gfnav.plots import COLORS, UNITS, figure_legend, log_floor, new_figure, save_figure

    fig, axes = new_figure(len(curves), 3, (15.0, 4.2 * len(curves)),
                           f"EKF against the truth-linearised oracle: RMS over {setup.runs} runs, paper10")
    for row, (d, by_filter) in zip(axes, curves.items()):
        for b, (ax, (block, _unit)) in enumerate(zip(row, _BLOCKS)):
            unit = UNITS[block]
            for name, label, color in (("ekf", "EKF", COLORS["EKF"]), ("oracle", "oracle (Jacobians at the truth)",
                                                                            COLORS["reference"])):
                err, sig = by_filter[name][b]
                ax.semilogy(t, unit.factor * err, color=color, label=f"{label}: RMSE", nonpositive="mask")
                ax.semilogy(t, unit.factor * sig, color=color, ls="--", label=f"{label}: σ (RMS, 3-D)",
                            nonpositive="mask")
            ax.set(title=f"{block} (3-D norm), d = {d:g} m", xlabel=UNITS["time"].axis(),
                   ylabel=unit.axis(f"{block} error"))
            log_floor(ax, 4.0)
    figure_legend(fig, ncols=4)
    save_figure(fig, path)
