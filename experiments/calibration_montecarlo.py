"""Experiment ``calibration-montecarlo``: does the calibration reach its Cramér–Rao bound, are its
σ honest, which schedule is best, and what does calibration buy in navigation?

* Monte Carlo over ``paper10`` (d = 0.1 m) on the standard 15-minute table schedule at
  100 Hz with white noise of density 1e-4 (m/s²)/√Hz (σ = 1e-3 m/s² per sample):
  each run draws true errors (bias σ 0.05 m/s², scale σ 1e-3, misalignment σ 0.2°
  per angle, position offset σ 0.5 mm per axis), simulates, and estimates all four
  parameter classes.  Per class: RMSE against √CRB and the z-scores (θ̂ − θ)/σ̂.
* Schedule comparison: static only, spins only, combined and a grid-optimised variant,
  by √CRB per minute of table time (:mod:`gfnav.calibration.design`).
* Navigation: the paper scenario (f = [50, 10, 10] m/s², ω = [1, 2, 3] rad/s, 10 s, zero
  gravity, 1000 Hz, same noise density) with the true errors of the first runs:
  position error after 10 s uncalibrated, calibrated with the estimates, with the
  true values, and — the floor — ideal sensors with the same noise.

``fast``: 30 runs on a 4.5-minute schedule, navigation for 5 draws, design at 20 Hz.  Run k of the Monte Carlo
draws from ``run_rng(SEED, k)`` (:mod:`gfnav.experiments.campaign`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from gfnav.calibration.design import (
    compare_schedules,
    crb_sigma,
    optimise_schedule,
    plot_comparison,
    schedule_kinematics,
    standard_schedules,
)
from gfnav.calibration.model import CLASS_LABELS, CLASSES, PARAMS, sensor_constants
from gfnav.calibration.schedule import default_plan, schedule_from_plan
from gfnav.calibration.solver import Factors, LeastSquares, estimate, free_parameters
from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.geometry import SensorArray, builtin_array, kinematic_vector
from gfnav.io import write_json
from gfnav.motion import ConstantMotion, TableSchedule
from gfnav.progress import progress, step
from gfnav.sensor_model import SensorErrors, misaligned_axes, sensor_outputs
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState
from gfnav.strapdown import navigate_open_loop

NOISE_DENSITY = 1e-4  # (m/s²)/√Hz
SAMPLE_RATE = 100.0  # Hz
TRUE_SIGMA = {"bias": 0.05, "scale": 1e-3, "axis": float(np.radians(0.2)), "position": 5e-4}


def _draw(rng: np.random.Generator, n: int) -> np.ndarray:
    """True parameters θ (N, 7)."""
    sig = np.array([TRUE_SIGMA["bias"], TRUE_SIGMA["scale"], *[TRUE_SIGMA["axis"]] * 2, *[TRUE_SIGMA["position"]] * 3])
    return rng.standard_normal((n, 7)) * sig


def _true_array(array: SensorArray, theta: np.ndarray) -> tuple[SensorArray, SensorErrors]:
    """The array at its true positions, and the true errors (noise density included)."""
    true = SensorArray(array.name, array.ids, array.positions + theta[:, 4:], array.axes, array.scale_length)
    errors = SensorErrors.none(array.n).with_values(bias=theta[:, 0], scale=theta[:, 1], misalignment=theta[:, 2:4],
                                                    noise_density=np.full(array.n, NOISE_DENSITY))
    return true, errors


#: The Monte Carlo's seed: run k draws its true errors and noise from ``run_rng(SEED, k)``.
SEED = 4


@dataclass(frozen=True)
class RunContext:
    """What every calibration run shares: the array and the schedule; each process builds the least-squares
    problem once (:attr:`fit`, not pickled)."""

    array: SensorArray
    schedule: TableSchedule

    @cached_property
    def fit(self) -> tuple[np.ndarray, Factors, LeastSquares, np.ndarray, int]:
        """The schedule's kinematic vector x (T, 12), its QR factors, the problem, the sensor constants, T."""
        kin = schedule_kinematics(self.schedule, SAMPLE_RATE)
        factors = Factors(self.array, kin, 13)
        mask, _ = free_parameters(self.array, factors.r, tuple(CLASSES), explicit=True)
        return (kinematic_vector(kin[:, 0:3], kin[:, 3:6], kin[:, 6:9]), factors,
                LeastSquares(self.array.n, 13, mask), sensor_constants(self.array), len(kin))

    def __getstate__(self) -> dict:
        return {"array": self.array, "schedule": self.schedule}


def _run_task(ctx: RunContext, k: int) -> dict:
    """Run ``k``: draw the true errors, simulate the schedule, estimate (a Dask task)."""
    x, factors, problem, consts, samples = ctx.fit
    rng = run_rng(SEED, k)
    theta = _draw(rng, ctx.array.n)
    true, errors = _true_array(ctx.array, theta)
    y, _ = sensor_outputs(true, errors, x, 1.0 / SAMPLE_RATE, rng)
    e = estimate(problem, consts, factors.compress(y), samples)
    return {"truth": theta, "estimate": e.theta, "sigma": np.sqrt(np.diagonal(e.covariance, axis1=1, axis2=2)),
            "noise": e.noise_sigma,
            "iterations": e.stats.get("iter_count", 0) if e.stats.get("success") else -1}  # −1: the solver failed


def monte_carlo(array: SensorArray, n_runs: int, schedule, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the Monte Carlo (its runs as the ``campaign``'s tasks); per-run estimates, σ̂ and truths, and the CRB."""
    runs = campaign.map(_run_task, RunContext(array, schedule), n_runs, "calibration", "calibration runs")
    kin = schedule_kinematics(schedule, SAMPLE_RATE)
    return {key: np.array([r[key] for r in runs]) for key in runs[0]} | {
        "crb": crb_sigma(array, kin, NOISE_DENSITY * np.sqrt(SAMPLE_RATE))}


def class_statistics(mc: dict) -> dict:
    """Per class: RMSE, √(mean CRB), their ratio, per-parameter ratio range, z-score mean and std."""
    err = mc["estimate"] - mc["truth"]
    z = err / mc["sigma"]
    out = {}
    for name, slots in CLASSES.items():
        e, c = err[:, :, slots], mc["crb"][:, slots]
        per_param = np.sqrt(np.mean(e**2, axis=0)) / c
        rmse, root_crb = float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(c**2)))
        out[name] = {"rmse": rmse, "sqrt_crb": root_crb, "ratio": rmse / root_crb,
                     "ratio_per_parameter_min": float(per_param.min()),
                     "ratio_per_parameter_max": float(per_param.max()),
                     "z_mean": float(np.mean(z[:, :, slots])), "z_std": float(np.std(z[:, :, slots])),
                     "pass": bool(0.9 <= rmse / root_crb <= 1.15 and abs(np.mean(z[:, :, slots])) < 0.2
                                  and 0.9 <= np.std(z[:, :, slots]) <= 1.15)}
    return out


def navigation(array: SensorArray, mc: dict, n_draws: int, seed: int = 11) -> dict:
    """Paper scenario position error after 10 s: uncalibrated, calibrated, true values (m)."""
    motion = ConstantMotion(np.array([50.0, 10.0, 10.0]), np.array([1.0, 2.0, 3.0]))
    init = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0]),
                        np.zeros(3))
    rate = 1000.0
    cases: dict[str, list[float]] = {"uncalibrated": [], "calibrated": [], "true values": [], "noise only": []}
    for k in progress(range(n_draws), n_draws, "navigation draw"):
        theta, theta_hat = mc["truth"][k], mc["estimate"][k]
        true, errors = _true_array(array, theta)
        sim = simulate(true, errors, motion, init, 10.0, rate, np.random.default_rng(seed + k))
        ideal = simulate(array, errors.with_values(bias=np.zeros(array.n), scale=np.zeros(array.n),
                                                   misalignment=np.zeros((array.n, 2))),
                         motion, init, 10.0, rate, np.random.default_rng(seed + k))
        traj = navigate_open_loop(ArraySolver(array), ideal.truth.t, ideal.outputs, ideal.init)
        cases["noise only"].append(float(np.linalg.norm(traj.position[-1] - ideal.truth.position[-1])))
        for case, th in (("uncalibrated", None), ("calibrated", theta_hat), ("true values", theta)):
            if th is None:
                solver, y = ArraySolver(array), sim.outputs
            else:
                used = SensorArray(array.name, array.ids, array.positions + th[:, 4:],
                                   misaligned_axes(array.axes, th[:, 2:4]), array.scale_length)
                solver, y = ArraySolver(used, nominal=array), (sim.outputs - th[:, 0]) / (1.0 + th[:, 1])
            traj = navigate_open_loop(solver, sim.truth.t, y, sim.init)
            cases[case].append(float(np.linalg.norm(traj.position[-1] - sim.truth.position[-1])))
    return {case: {"median_m": float(np.median(v)), "rms_m": float(np.sqrt(np.mean(np.square(v)))),
                   "per_draw_m": v} for case, v in cases.items()}


def _plots(out_dir: Path, mc: dict, stats: dict, nav: dict) -> None:
    from gfnav.plots import COLORS, UNITS, figure_legend, new_figure, save_figure

    err = mc["estimate"] - mc["truth"]
    z = err / mc["sigma"]
    runs = len(err)
    fig, axes = new_figure(1, len(CLASSES), (14.0, 4.0), f"Are the calibration's σ honest? z-scores of {runs} "
                           "Monte Carlo runs", sharey=True)
    grid = np.linspace(-4, 4, 200)
    for ax, (name, slots) in zip(axes[0], CLASSES.items()):
        ax.hist(z[:, :, slots].ravel(), bins=40, range=(-4, 4), density=True, alpha=0.7, color=COLORS["EKF"],
                label="z of every run, sensor and parameter")
        ax.plot(grid, np.exp(-grid**2 / 2) / np.sqrt(2 * np.pi), color=COLORS["reference"], ls="--",
                label="N(0, 1): the z of honest σ")
        s = stats[name]
        ax.set(title=f"{CLASS_LABELS[name]}\nz mean {s['z_mean']:+.3f}, std {s['z_std']:.3f}",
               xlabel=UNITS["ratio"].axis("z = (estimate − truth) / σ"))
    axes[0, 0].set_ylabel(UNITS["ratio"].axis("probability density"))
    figure_legend(fig)
    save_figure(fig, out_dir / "zscores.png")

    fig, axes = new_figure(1, 1, (7.0, 6.0), "Does the calibration reach its Cramér–Rao bound?")
    ax = axes[0, 0]
    for name, slots in CLASSES.items():
        unit = UNITS[PARAMS[slots[0]]]
        ax.loglog(unit.factor * mc["crb"][:, slots].ravel(),
                  unit.factor * np.sqrt(np.mean(err[:, :, slots] ** 2, axis=0)).ravel(), "o",
                  label=f"{CLASS_LABELS[name]} [{unit.unit}]: RMSE/√CRB {stats[name]['ratio']:.3f}")
    lo, hi = ax.get_xlim()
    lim = np.array([lo, hi])
    spread = 2 / np.sqrt(2 * runs)  # RMSE of `runs` draws scatters by about σ/√(2·runs)
    ax.fill_between(lim, lim * (1 - spread), lim * (1 + spread), color=COLORS["sensors"], alpha=0.2, lw=0,
                    label=f"95 % scatter of the RMSE of {runs} runs")
    ax.plot(lim, lim, color=COLORS["reference"], ls="--", lw=1, label="RMSE = √CRB (the bound is reached)")
    ax.set(xlim=lim, title=f"every parameter of every sensor, {runs} runs",
           xlabel="√CRB, the best possible σ [unit of the parameter, see legend]",
           ylabel="Monte Carlo RMSE [unit of the parameter]")
    figure_legend(fig, ncols=2)
    save_figure(fig, out_dir / "rmse_vs_crb.png")

    labels = {"uncalibrated": "uncalibrated", "calibrated": "calibrated\n(estimates)",
              "true values": "corrected with\nthe true errors", "noise only": "ideal sensors\n(noise only)"}
    fig, axes = new_figure(1, 1, (7.0, 4.5), "What calibration buys: the paper's 10 s scenario")
    ax = axes[0, 0]
    bars = ax.bar([labels[n] for n in nav], [nav[n]["median_m"] for n in nav], color=COLORS["EKF"])
    ax.bar_label(bars, fmt="%.3g m")
    draws = len(nav["uncalibrated"]["per_draw_m"])
    ax.set(yscale="log", title=f"median over {draws} draws of the sensor errors",
           xlabel="sensor errors in the navigation",
           ylabel=UNITS["position"].axis("median |position error| after 10 s"))
    save_figure(fig, out_dir / "navigation.png")


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the experiment (the Monte Carlo's runs as the ``campaign``'s tasks); writes results.json, zscores.png,
    rmse_vs_crb.png, schedules.png, navigation.png."""
    start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    array = builtin_array("paper10", 0.1)
    if fast:
        schedule = schedule_from_plan(default_plan(), static_time=10.0, spin_time=15.0)
        n_runs, n_nav, design_rate = 30, 5, 20.0
    else:
        schedule = schedule_from_plan(default_plan())
        n_runs, n_nav, design_rate = 200, 20, SAMPLE_RATE
    n_runs = campaign.size(n_runs)
    n_nav = min(n_nav, n_runs)  # the navigation uses the true errors and estimates of the first runs
    step(f"Monte Carlo: {n_runs} runs of {schedule.duration / 60:.1f} min at {SAMPLE_RATE:g} Hz")
    mc = monte_carlo(array, n_runs, schedule, campaign)
    stats = class_statistics(mc)
    step("schedule comparison (Cramér-Rao bounds)")
    schedules = standard_schedules()
    optimised, opt_info = optimise_schedule(array, NOISE_DENSITY)
    schedules["optimised"] = optimised
    comparison = compare_schedules(array, NOISE_DENSITY, schedules, design_rate)
    plot_comparison(array, comparison, out_dir / "schedules.png")
    step(f"navigation: paper scenario, {n_nav} draws")
    nav = navigation(array, mc, n_nav)
    _plots(out_dir, mc, stats, nav)
    summary = {name: {cls: {"median": float(np.median(r["sigma_per_minute"][:, list(slots)])),
                            "max": float(np.max(r["sigma_per_minute"][:, list(slots)]))}
                      for cls, slots in CLASSES.items()} | {"duration_s": r["duration_s"]}
               for name, r in comparison.items()}
    results = {
        "settings": {"array": "paper10", "d_m": 0.1, "runs": n_runs, "schedule_duration_s": schedule.duration,
                     "sample_rate_hz": SAMPLE_RATE, "noise_density": NOISE_DENSITY,
                     "noise_sigma": NOISE_DENSITY * np.sqrt(SAMPLE_RATE), "true_error_sigma": TRUE_SIGMA,
                     "parameters": list(PARAMS), "fast": fast},
        "classes": stats,
        "all_pass": all(s["pass"] for s in stats.values()),
        "noise_sigma_estimated_mean": float(np.mean(mc["noise"])),
        "iterations_max": int(mc["iterations"].max()),
        "solver_failures": int(np.sum(mc["iterations"] < 0)),
        "schedules": {"sigma_per_minute": summary, "optimised": opt_info, "design_sample_rate_hz": design_rate},
        "navigation": nav,
        "runtime_s": time.perf_counter() - start,
    }
    write_json(out_dir / "results.json", results)
    for name, s in stats.items():
        step(f"{name}: RMSE/√CRB {s['ratio']:.3f}, z mean {s['z_mean']:+.3f}, z std {s['z_std']:.3f}")
    step("navigation median error (m): " + ", ".join(f"{k} {v['median_m']:.3g}" for k, v in nav.items()))
    step(f"calibration-montecarlo: results.json and figures ({results['runtime_s']:.1f} s)")
    return results
