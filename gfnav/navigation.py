"""The ``gfnav navigate`` command: logged array outputs → open-loop and, with aiding, filtered navigation.

Every input is read and checked before anything is written; bad input is an
InputError (exit 2, one line).  The outputs are screened for sensor faults first
(:func:`gfnav.filter.runner.screen`, one ``gfnav: warning:`` line per fault): the open
loop and the filter see them with spikes replaced, the open loop also with the steps taken
out; the filter re-estimates the stepped biases and excludes stuck or saturated sensors
(the open loop cannot drop a sensor of a square array).
Outputs in ``--out DIR``: ``openloop.csv`` always; with any aiding ``ekf.csv``,
``sensor_errors.csv``, ``innovations.csv``, ``summary.json`` and PNG plots;
``smoothed.csv`` with ``--smooth``; the tables as ``.parquet`` with ``--format parquet``.
``--output-rate HZ`` keeps every k-th sample of the per-sample tables (openloop, ekf, smoothed),
k = round(sample rate / HZ).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gfnav.exceptions import InputError
from gfnav.filter.error_state import ErrorState
from gfnav.io import TABLE_FORMATS, table_files
from gfnav.validation import number

__all__ = ["SIGMA_COLUMNS", "add_arguments", "output_step", "run", "sensor_error_columns"]

SIGMA_COLUMNS = ("sigma_px", "sigma_py", "sigma_pz", "sigma_vx", "sigma_vy", "sigma_vz",
                 "sigma_ax", "sigma_ay", "sigma_az")
INNOVATION_COLUMNS = ("t", "kind", "dim", "nis", "accepted", "nu1", "nu2", "nu3", "std1", "std2", "std3")
#: The tables ``navigate`` may write (``--format``: ``.csv`` or ``.parquet``); the first three have a row per sample.
TABLE_OUTPUTS = ("openloop", "ekf", "smoothed", "sensor_errors", "innovations")
#: Every file ``navigate`` may write into ``--out`` (an earlier run's are replaced, see gfnav.io.run_outputs).
OUTPUT_FILES = (*table_files(TABLE_OUTPUTS), "summary.json", "openloop_vs_ekf.png", "sensor_errors.png",
                "errors_3sigma.png")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``gfnav navigate`` (the array options come from ``gfnav.cli``)."""
    p.add_argument("--accel", required=True, help="accel log, CSV or .parquet: t,<id>,<id>,...")
    p.add_argument("--init", required=True,
                   help="init TOML: position, velocity, attitude, gravity, angular_rate (else estimated from the log)")
    p.add_argument("--position", help="position fixes, CSV or .parquet: t,px,py,pz[,sigma] (navigation frame, m)")
    p.add_argument("--velocity", help="velocity fixes, CSV or .parquet: t,vx,vy,vz[,sigma] (m/s)")
    p.add_argument("--attitude", help="attitude fixes, CSV or .parquet: t,qw,qx,qy,qz[,sigma] (rad)")
    p.add_argument("--zupt", help="zero-velocity intervals, CSV or .parquet: t_start,t_end (s)")
    p.add_argument("--filter", help="filter configuration TOML (defaults: gfnav/data/filter_default.toml)")
    p.add_argument("--calibration", help="calibration file cal.json (corrects outputs, gives the EKF priors)")
    p.add_argument("--truth", help="truth trajectory (CSV or .parquet) on the accel times (error plots and statistics)")
    p.add_argument("--smooth", action="store_true", help="also run the RTS smoother: smoothed.csv")
    p.add_argument("--output-rate", type=float, metavar="HZ",
                   help="write every k-th sample of openloop, ekf and smoothed, k = round(sample rate / HZ) "
                        "(no averaging; default: every sample)")
    p.add_argument("--out", required=True, help="output directory")


def sensor_error_columns(state: ErrorState, ids: tuple[str, ...]) -> list[str]:
    """Columns of sensor_errors.csv: t, then per id each per-sensor block of ``state`` (bias, α, β, scale), its σ."""
    cols = ["t"]
    for sid in ids:
        for name in state.blocks:
            cols += [f"{sid}_{name}", f"{sid}_{name}_sigma"]
    return cols


def _sensor_error_table(result) -> np.ndarray:
    """The rows of sensor_errors.csv (:func:`sensor_error_columns`): one per reset."""
    state = result.state
    est, sig = state.unpack_sensors(result.sensor_estimates), state.unpack_sensors(result.sensor_sigma)
    cols = [result.reset_t]
    for k in range(state.n):
        for name in state.blocks:
            cols += [est[name][:, k], sig[name][:, k]]
    return np.column_stack(cols)


def output_step(t: np.ndarray, output_rate: float | None) -> int:
    """k of ``--output-rate HZ``: every k-th sample of the log (times ``t``, s) is written, k = round(rate / HZ) with
    the log's rate 1/median step; HZ must be positive and at most that rate (None: k = 1)."""
    if output_rate is None:
        return 1
    hz = number(output_rate, "--output-rate", positive=True)
    rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else hz
    if hz > rate * (1 + 1e-9):
        raise InputError(f"{hz:g} Hz is above the log's sample rate, {rate:.6g} Hz", where="--output-rate")
    return max(1, round(rate / hz))


def _read_truth(path: str, t: np.ndarray):
    from gfnav import io

    truth = io.read_trajectory_csv(path)
    if len(truth.t) != len(t) or np.max(np.abs(truth.t - t)) > 1e-6:
        raise InputError("truth times must equal the accel times (same samples)", source=path)
    return truth


def _truth_stats(truth, runs: dict) -> dict:
    """RMSE and RMS(error/σ) of each run against the truth (over the run's samples: a diverged filter stops early)."""
    from gfnav.filter.report import navigation_errors

    out = {}
    for name, (traj, sigma) in runs.items():
        err = navigation_errors(traj, truth.slice(0, len(traj.t)))
        entry = {"rmse_position_m": float(np.sqrt(np.mean(np.sum(err[:, 0:3] ** 2, axis=1)))),
                 "rmse_velocity_mps": float(np.sqrt(np.mean(np.sum(err[:, 3:6] ** 2, axis=1)))),
                 "rmse_attitude_rad": float(np.sqrt(np.mean(np.sum(err[:, 6:9] ** 2, axis=1))))}
        if sigma is not None:
            entry["rms_error_over_sigma"] = [float(v) for v in np.sqrt(np.mean((err / sigma) ** 2, axis=0))]
        out[name] = entry
    return out


def run(args: argparse.Namespace) -> int:
    """Run ``gfnav navigate`` (see module doc); the exit code: 0, or 3 when the filter failed its health checks."""
    from gfnav import io
    from gfnav.filter.config import load_filter_config
    from gfnav.filter.initial_rate import with_initial_rate
    from gfnav.filter.runner import screen
    from gfnav.progress import Progress, step, waiting
    from gfnav.solvers import DEFAULT_NOISE_STD, ArraySolver
    from gfnav.strapdown import navigate_open_loop

    # ---- read and check everything first
    io.check_output(args.out, files=(*OUTPUT_FILES, io.RUN_MANIFEST))
    array = io.load_array(args.array, args.d)
    init = io.read_init_toml(args.init)
    cfg = load_filter_config(args.filter)
    # Unequal noise densities: the open loop's weighted least squares (equal ones: its default, unweighted solver).
    density = cfg.noise_density(array.ids)
    weighting = {} if np.all(density == density[0]) else {
        "noise_std": DEFAULT_NOISE_STD * density / density.max(), "method": "least-squares"}
    aiding = [io.read_aiding_csv(getattr(args, kind), kind, getattr(cfg, f"aiding_{kind}_sigma"))
              for kind in ("position", "velocity", "attitude") if getattr(args, kind)]
    zupts = io.read_zupt_csv(args.zupt) if args.zupt else None
    aided = bool(aiding) or zupts is not None
    if args.smooth and not aided:
        raise InputError("--smooth needs at least one aiding file (--position, --velocity, --attitude, --zupt)")
    cal = None
    if args.calibration:
        from gfnav.calibration.calfile import read_calibration

        cal = read_calibration(args.calibration, array)
    with waiting(f"reading {args.accel}"):
        t, y = io.read_accel_csv(args.accel, array)
    step(f"read {len(t)} samples from {args.accel}")
    if abs(t[0] - init.t0) > 1e-9 * max(1.0, abs(t[0])):
        raise InputError(f"the first accel sample is at t = {float(t[0])!r} but the initial state is at "
                         f"t0 = {float(init.t0)!r}",
                         source=args.init, where="t0")
    with waiting(f"reading {args.truth}"):
        truth = _read_truth(args.truth, t) if args.truth else None
    every = output_step(t, args.output_rate)
    bias_sigma, mis_sigma, scale_sigma = None, None, None
    if cal is not None:
        from gfnav.calibration.calfile import apply_calibration

        nav_array, correct = apply_calibration(array, cal)
        y = correct(y)
        solver = ArraySolver(nav_array, nominal=array, **weighting)
        bias_sigma = np.where(np.isfinite(cal.bias_sigma), cal.bias_sigma, cfg.sensors_bias_sigma)
        mis_sigma = np.where(np.isfinite(cal.axis_sigma), cal.axis_sigma, cfg.sensors_misalignment_sigma)
        scale_sigma = np.where(np.isfinite(cal.scale_sigma), cal.scale_sigma, cfg.sensors_scale_sigma)
    else:
        solver = ArraySolver(array, **weighting)

    # ---- compute and write (all files staged, then put in place together: io.run_outputs)
    out = Path(args.out)
    inputs = [path for path in (args.accel, args.init, args.position, args.velocity, args.attitude, args.zupt,
                                args.filter, args.calibration, args.truth) if path]
    suffix = TABLE_FORMATS[args.table_format]
    with io.run_outputs(out, "navigate", OUTPUT_FILES, inputs, args.command_line) as staged:
        stage = staged.dir
        screening = screen(t, y, solver, cfg)
        y = screening.outputs
        for f in screening.faults:
            print(f"gfnav: warning: sensor {f.sensor}: {f.kind} from t = {f.t_onset:.6g} s (detected at "
                  f"{f.t_detect:.6g} s, size {f.size:.4g} m/s²): {f.action}"
                  + ("" if f.handled else ", NOT HANDLED (more sensors excluded at once than the array can spare)"),
                  file=sys.stderr)
        if screening.noise_ratio is not None:
            print(f"gfnav: warning: the outputs show {screening.noise_ratio:.2g}× the noise sensors.noise_density "
                  "says: no stuck-output test (set noise_density to the sensors' noise)", file=sys.stderr)
        if screening.untested:
            longest = max(screening.untested_s.values())
            print(f"gfnav: warning: no spike or step test for up to {longest:.3g} s of the {t[-1] - t[0]:.3g} s log in "
                  f"{len(screening.untested)} sensor(s) ({', '.join(screening.untested)}): their outputs change more "
                  "from one sample to the next than sensors.noise_density allows there (motion fast for the sample "
                  "rate, or the noise density too small)", file=sys.stderr)
        init, rate_cov, found_rate = with_initial_rate(solver, t, y, init, cfg, bias_sigma, mis_sigma, source=args.init)
        step(f"open-loop navigation over {len(t)} samples ({solver.method})")
        with waiting(f"open-loop navigation over {len(t)} samples"):
            openloop = navigate_open_loop(solver, t, screening.without_jumps(0, y), init)
        if not aided:
            io.write_trajectory_csv(stage / f"openloop{suffix}", openloop, every=every)
            step(f"writing {out / f'openloop{suffix}'}")
            staged.record["exit_status"] = 0
            return 0
        from gfnav.filter.health import assess
        from gfnav.filter.report import filter_summary
        from gfnav.filter.runner import run_filter

        step(f"error-state EKF: {len(aiding)} aiding file(s), {0 if zupts is None else len(zupts)} ZUPT interval(s)")
        result = run_filter(solver, t, y, init, cfg, aiding, zupts, bias_sigma, mis_sigma, scale_sigma,
                            smooth=args.smooth, progress=Progress("EKF stretch", every=5.0), rate_cov=rate_cov,
                            screening=screening)
        health = assess(result, cfg.health_limits())
        smoothed = None
        if args.smooth and result.smoother is not None:
            from gfnav.filter.smoother import smooth_result

            step("RTS smoother")
            smoothed, smoothed_sigma = smooth_result(result, Progress("RTS smoother epoch", every=5.0))
        summary = filter_summary(result, array.ids)
        summary["calibration"] = args.calibration
        summary["fault_screening"] = {"spike_and_step_tests_not_made": screening.untested,
                                      "spike_and_step_tests_not_made_s": screening.untested_s,
                                      "stuck_test_not_made": screening.noise_ratio is not None,
                                      "noise_over_configured": screening.noise_ratio}
        summary["initial_rate"] = found_rate.as_dict() if found_rate is not None else {
            "source": "init file", "rate": np.asarray(init.angular_rate).tolist(),
            "sigma": [cfg.initial_rate_sigma] * 3}
        summary["health"] = health.as_dict()
        if truth is not None:
            runs = {"openloop": (openloop, None), "ekf": (result.trajectory, result.sigma)}
            if smoothed is not None:
                runs["smoother"] = (smoothed, smoothed_sigma)
            summary["truth"] = _truth_stats(truth, runs)

        # ---- write
        from gfnav.plots.filter import plot_errors, plot_sensor_errors, plot_tracks

        io.write_trajectory_csv(stage / f"openloop{suffix}", openloop, every=every)
        io.write_trajectory_csv(stage / f"ekf{suffix}", result.trajectory, dict(zip(SIGMA_COLUMNS, result.sigma.T)),
                                every=every)
        if smoothed is not None:
            io.write_trajectory_csv(stage / f"smoothed{suffix}", smoothed, dict(zip(SIGMA_COLUMNS, smoothed_sigma.T)),
                                    every=every)
        io.write_csv(stage / f"sensor_errors{suffix}", sensor_error_columns(result.state, array.ids),
                     _sensor_error_table(result))
        rows = [[t_m, code, dim, nis, float(ok), *np.pad(nu, (0, 3 - dim)), *np.pad(std, (0, 3 - dim))]
                for t_m, code, dim, nis, ok, nu, std in result.innovations]
        io.write_csv(stage / f"innovations{suffix}", INNOVATION_COLUMNS,
                     np.array(rows).reshape(-1, len(INNOVATION_COLUMNS)))
        io.write_json(stage / "summary.json", summary)
        figures, drawn = 2 if truth is None else 3, Progress("figure", every=5.0)
        plot_tracks(stage / "openloop_vs_ekf.png", openloop, result.trajectory, truth, smoothed)
        drawn(1, figures)
        plot_sensor_errors(stage / "sensor_errors.png", result.reset_t, result.sensor_estimates, result.sensor_sigma,
                           result.state, array.ids, faults=screening.faults)
        drawn(2, figures)
        if truth is not None:
            plot_errors(stage / "errors_3sigma.png", truth.slice(0, len(result.trajectory.t)), result.trajectory,
                        result.sigma, smoothed, smoothed_sigma if smoothed is not None else None)
            drawn(3, figures)
        tables = [stem + suffix for stem in TABLE_OUTPUTS if stem != "smoothed" or smoothed is not None]
        step(f"wrote {', '.join(tables)}, summary.json and plots to {out}")
        if result.log.unused_aiding:
            print(f"gfnav: warning: {result.log.unused_aiding} aiding value(s) (fixes, ZUPT intervals) lie outside the "
                  f"log's time span [{t[0]:.6g}, {t[-1]:.6g}] s and were not used", file=sys.stderr)
        for check in health.problems():
            if check.name == "faults" and check.status == "warning":  # one line per fault above
                continue
            print(f"gfnav: warning: {check.name} ({check.status}): {check.message}", file=sys.stderr)
        if health.status == "failed":
            print(f"gfnav: the filter failed its health checks (see {out / 'summary.json'} → health): its estimates "
                  "and σ cannot be trusted", file=sys.stderr)
        staged.record["exit_status"] = 3 if health.status == "failed" else 0
        return staged.record["exit_status"]
