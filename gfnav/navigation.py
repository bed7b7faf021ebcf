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
import contextlib
import itertools
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gfnav.exceptions import InputError
from gfnav.filter.error_state import ErrorState
from gfnav.filter.measurements import INNOVATION_COLUMNS
from gfnav.io import TABLE_FORMATS, TRAJECTORY_COLUMNS, table_files, trajectory_table
from gfnav.strapdown import OpenLoop
from gfnav.streaming import (
    CHUNK_SAMPLES,
    SMOOTHER_BATCH_SAMPLES,
    AlignedTruth,
    Pieces,
    Thinned,
    ThinnedRows,
    TruthErrors,
    pieces_of,
)
from gfnav.validation import number

if TYPE_CHECKING:
    from gfnav.faults import Screening
    from gfnav.filter.schedule import Schedule

__all__ = ["SIGMA_COLUMNS", "add_arguments", "output_step", "run", "sensor_error_columns"]

SIGMA_COLUMNS = ("sigma_px", "sigma_py", "sigma_pz", "sigma_vx", "sigma_vy", "sigma_vz",
                 "sigma_ax", "sigma_ay", "sigma_az")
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


def _sensor_error_table(state, reset_t: np.ndarray, estimates: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The rows of sensor_errors.csv (:func:`sensor_error_columns`) of the resets at ``reset_t`` (R,) s, after which
    the sensor-error estimates of ``state`` were ``estimates`` (R, N·B) with σ ``sigma`` (R, N·B)."""
    est, sig = state.unpack_sensors(estimates), state.unpack_sensors(sigma)
    cols = [reset_t]
    for k in range(state.n):
        for name in state.blocks:
            cols += [est[name][:, k], sig[name][:, k]]
    return np.column_stack(cols)


def output_step(h: float, n: int, output_rate: float | None) -> int:
    """k of ``--output-rate HZ``: every k-th sample of a log of n samples at step h (s) is written, k = round(rate /
    HZ) with the log's rate 1/h; HZ must be positive and at most that rate (None: k = 1)."""
    if output_rate is None:
        return 1
    hz = number(output_rate, "--output-rate", positive=True)
    rate = 1.0 / h if n > 1 else hz
    if hz > rate * (1 + 1e-9):
        raise InputError(f"{hz:g} Hz is above the log's sample rate, {rate:.6g} Hz", where="--output-rate")
    return max(1, round(rate / hz))


def run(args: argparse.Namespace) -> int:
    """Run ``gfnav navigate`` (see module doc); the exit code: 0, or 3 when the filter failed its health checks."""
    from gfnav import io
    from gfnav.faults import Screening, screen_chunks
    from gfnav.filter.config import load_filter_config
    from gfnav.progress import step, waiting
    from gfnav.solvers import DEFAULT_NOISE_STD, ArraySolver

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
    cal, correct = None, None
    log = io.open_accel(args.accel, array)
    priors = (None, None, None)  # bias, misalignment, scale σ of the filter's sensor errors (None: the config's)
    if args.calibration:
        from gfnav.calibration.calfile import apply_calibration, read_calibration

        cal = read_calibration(args.calibration, array)
        nav_array, correct = apply_calibration(array, cal)
        solver = ArraySolver(nav_array, nominal=array, **weighting)
        priors = tuple(np.where(np.isfinite(c), c, d) for c, d in (
            (cal.bias_sigma, cfg.sensors_bias_sigma), (cal.axis_sigma, cfg.sensors_misalignment_sigma),
            (cal.scale_sigma, cfg.sensors_scale_sigma)))
    else:
        solver = ArraySolver(array, **weighting)

    if args.truth:  # opened (its columns checked) now; its times are checked against the log's as it is read
        io.open_trajectory(args.truth)

    def outputs():  # the log's chunks, calibrated
        for start, t, y in log.chunks(CHUNK_SAMPLES):
            yield start, t, (correct(y) if correct is not None else y)

    # ---- first pass: the fault screening, and the filter's schedule from the sample times (not kept)
    from gfnav.filter.schedule import ScheduleBuilder

    builder = ScheduleBuilder(cfg, aiding, zupts)

    def timed():
        for start, t, y in outputs():
            builder.add(t)
            yield start, t, y

    began = time.perf_counter()
    with waiting(f"reading {args.accel}" + (" and screening its outputs" if cfg.faults_screen else "")):
        if cfg.faults_screen:
            screening = screen_chunks(timed(), log.h, cfg.noise_density(array.ids) / np.sqrt(log.h), array.ids,
                                      cfg.faults_false_alarm_rate, cfg.sensors_range, cfg.faults_stuck_window,
                                      _solved_design(solver))
        else:
            screening = Screening()
            for _ in timed():
                pass
    step(f"read {builder.n} samples from {args.accel}")
    if abs(builder.t_first - init.t0) > 1e-9 * max(1.0, abs(builder.t_first)):
        raise InputError(f"the first accel sample is at t = {builder.t_first!r} but the initial state is at "
                         f"t0 = {float(init.t0)!r}",
                         source=args.init, where="t0")
    every = output_step(log.h, builder.n, args.output_rate)
    schedule = builder.finish(screening) if aided else None
    first = FirstPass(screening, schedule, builder.n, (builder.t_first, builder.t_last), len(aiding),
                      0 if zupts is None else len(zupts), time.perf_counter() - began)

    # ---- compute and write (all files staged, then put in place together: io.run_outputs)
    out = Path(args.out)
    inputs = [path for path in (args.accel, args.init, args.position, args.velocity, args.attitude, args.zupt,
                                args.filter, args.calibration, args.truth) if path]
    with io.run_outputs(out, "navigate", OUTPUT_FILES, inputs, args.command_line) as staged:
        _print_screening(screening, first.span)
        nav = _Navigation(args, solver, log, cfg, init, first, priors, staged.dir,
                          staged.record.setdefault("phases_s", {}), every)
        began = time.perf_counter()
        try:
            status = nav.run(outputs())
            nav.phases["total"] = first.seconds + time.perf_counter() - began
        finally:
            nav.close()
        staged.record["exit_status"] = status
        return status


def _solved_design(solver) -> np.ndarray:
    """The design-matrix columns of the terms ``solver`` solves for (the fault screening's parity space)."""
    from gfnav.geometry import design_matrix

    arr = solver.array
    return design_matrix(arr.positions, arr.axes)[:, solver.observable]


def _print_screening(screening, span: tuple[float, float]) -> None:
    """One warning line per fault found, and about the tests that could not be made."""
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
        print(f"gfnav: warning: no spike or step test for up to {longest:.3g} s of the {span[1] - span[0]:.3g} s log "
              f"in {len(screening.untested)} sensor(s) ({', '.join(screening.untested)}): their outputs change more "
              "from one sample to the next than sensors.noise_density allows there (motion fast for the sample "
              "rate, or the noise density too small)", file=sys.stderr)


@dataclass(frozen=True)
class FirstPass:
    """What the first pass over the log found: its ``screening``, the filter's ``schedule`` (None unaided), the
    number of samples ``n``, the time ``span`` (first, last) s, the aiding files and ZUPT intervals given, and its
    seconds."""

    screening: Screening
    schedule: Schedule | None
    n: int
    span: tuple[float, float]
    aiding_files: int
    zupt_intervals: int
    seconds: float


class _Navigation:
    """The second pass of ``navigate`` over the log's chunks: the initial rate from the first seconds, the open
    loop and the filter chunk by chunk with their rows written as they come, then the smoother (batches, last
    first), the summary, the health verdict and the figures (see :mod:`gfnav.streaming`)."""

    def __init__(self, args, solver, log, cfg, init, first: FirstPass, priors, stage: Path, phases: dict,
                 every: int):
        from gfnav import io

        self.args, self.solver, self.log, self.cfg, self.init, self.priors = args, solver, log, cfg, init, priors
        self.screening, self.schedule, self.n, self.span = first.screening, first.schedule, first.n, first.span
        self.stage, self.suffix, self.every = stage, TABLE_FORMATS[args.table_format], every
        self.aided = first.schedule is not None
        self.writers: dict = {}  # the per-sample tables being written (opened by run)
        self.truth = {}  # output → its truth reader: one pass for the open loop and the filter, one for the smoother
        if args.truth:
            second_pass = AlignedTruth(io.open_trajectory(args.truth).chunks(CHUNK_SAMPLES), args.truth,
                                       ("openloop", "ekf") if self.aided else ("openloop",))
            self.truth = {"openloop": second_pass, **({"ekf": second_pass} if self.aided else {})}
            if args.smooth:
                self.truth["smoother"] = AlignedTruth(io.open_trajectory(args.truth).chunks(CHUNK_SAMPLES),
                                                      args.truth, ("smoother",))
        self.errors = {name: TruthErrors() for name in self.truth}
        self.thinned = {name: Thinned(first.n) for name in ("openloop", "ekf", "smoother", "truth")}
        self.scratch: list = []  # temporary folders in the staging folder
        self.filter_line = (f"error-state EKF: {first.aiding_files} aiding file(s), {first.zupt_intervals} ZUPT "
                            "interval(s)")
        self.phases = phases  # seconds per phase (run.json → phases_s)
        phases["read and screen (first pass)"] = first.seconds

    def close(self) -> None:
        for scratch in self.scratch:
            scratch.cleanup()

    def run(self, chunks) -> int:
        """Navigate the log's chunks (start, t, y calibrated); the exit code."""
        from gfnav import io

        with contextlib.ExitStack() as tables:
            self.writers["openloop"] = tables.enter_context(io.TableWriter(
                self.stage / f"openloop{self.suffix}", TRAJECTORY_COLUMNS, self.every))
            if self.aided:
                self.writers["ekf"] = tables.enter_context(io.TableWriter(
                    self.stage / f"ekf{self.suffix}", (*TRAJECTORY_COLUMNS, *SIGMA_COLUMNS), self.every))
            return self._run(chunks)

    def _run(self, chunks) -> int:
        from gfnav.filter.initial_rate import with_initial_rate
        from gfnav.progress import step

        chunks = iter(self._screened(chunks))
        head = _take_head(chunks, self.log.h)
        t_head, y_head = np.concatenate([c[1] for c in head]), np.concatenate([c[2] for c in head])
        b_s, m_s = self.priors[0], self.priors[1]
        self.init, rate_cov, found_rate = with_initial_rate(self.solver, t_head, y_head, self.init, self.cfg, b_s,
                                                             m_s, source=self.args.init)
        del t_head, y_head
        step(f"open-loop navigation over {self.n} samples ({self.solver.method})")
        open_loop = OpenLoop(self.solver, self.init)
        stream = self._open_loop(itertools.chain(head, chunks), open_loop)
        if not self.aided:
            for _ in stream:
                pass
            if self.truth:
                self.truth["openloop"].finish(self.n)
            step(f"writing {Path(self.args.out) / f'openloop{self.suffix}'}")
            return 0
        return self._filter(stream, rate_cov, found_rate)

    def _screened(self, chunks):
        """(start, t, y screened, y screened and without the steps' jumps) of each chunk."""
        for start, t, y in chunks:
            screened = self.screening.screened(start, y)
            yield start, t, screened, self.screening.without_jumps(start, screened)

    def _open_loop(self, chunks, open_loop):
        """The open loop over each chunk (rows written, reductions added); the chunks passed on for the filter."""
        done = 0  # samples of the open loop written (it may hold the last few back: OpenLoop.lag)
        for start, t, y, y_open in chunks:
            done = self._open_loop_rows(done, open_loop.advance(t, y_open))
            yield start, t, y
        self._open_loop_rows(done, open_loop.finish())

    def _open_loop_rows(self, start: int, traj) -> int:
        """Write and reduce the open loop's samples from ``start``; the samples written after them."""
        self.writers["openloop"].write(start, trajectory_table(traj))
        truth = self._reduce("openloop", start, traj)
        if truth is not None:
            self.thinned["truth"].add(start, truth)
        return start + len(traj.t)

    def _filter(self, chunks, rate_cov, found_rate) -> int:
        """The filter over the chunks (and the smoother), the tables, summary, verdict and figures; the exit code."""
        from gfnav import io
        from gfnav.filter.health import AttitudeTally, CentripetalTally, assess
        from gfnav.filter.report import filter_summary
        from gfnav.filter.runner import Checkpoints, FilterRun
        from gfnav.progress import Progress, step

        args, cfg, stage = self.args, self.cfg, self.stage
        step(self.filter_line)
        run = FilterRun(self.solver, self.schedule, self.init, cfg, *self.priors, rate_cov=rate_cov,
                        screening=self.screening)
        lim = cfg.health_limits()
        centripetal, attitude = CentripetalTally(lim), AttitudeTally(lim)
        keep = Checkpoints(self._scratch("smoother")) if args.smooth else None
        batches = pieces_of(chunks, SMOOTHER_BATCH_SAMPLES) if args.smooth else chunks
        state, ids = run.step.state, self.solver.array.ids
        resets, n_sensors = 0, state.sensors.stop - state.sensors.start  # rows of sensor_errors written
        thinned_resets = ThinnedRows(len(self.schedule.ends) + 1, 1 + 2 * n_sensors)  # at most a reset a stretch
        with io.TableWriter(stage / f"sensor_errors{self.suffix}", sensor_error_columns(state, ids)) as sensor_rows:
            for chunk in run.chunks(batches, Progress("EKF stretch", every=5.0), keep=keep):
                self.writers["ekf"].write(chunk.start, np.hstack([io.trajectory_table(chunk.trajectory), chunk.sigma]))
                centripetal.add(chunk.centripetal_t, chunk.centripetal_nis, chunk.centripetal_accepted,
                                chunk.products_measured, chunk.products_predicted, chunk.products_sigma)
                attitude.add(chunk.trajectory.t, chunk.sigma[:, 6:9])
                self._reduce("ekf", chunk.start, chunk.trajectory, chunk.sigma)
                sensor_rows.write(resets, _sensor_error_table(state, chunk.reset_t, chunk.sensor_estimates,
                                                              chunk.sensor_sigma))
                thinned_resets.add(resets, np.column_stack([chunk.reset_t, chunk.sensor_estimates, chunk.sensor_sigma]))
                resets += len(chunk.reset_t)
        if self.truth:
            self.truth["ekf"].release("ekf")
        for _ in chunks:  # after a divergence the open loop goes on to the end of the log
            pass
        self.phases["filter"] = run.seconds
        result = run.result([])
        health = assess(result, lim, centripetal, attitude)
        smoothed = args.smooth and run.diverged is None
        if smoothed:
            self._smooth(run, keep)
        summary = filter_summary(result, self.solver.array.ids, centripetal)
        summary["calibration"] = args.calibration
        screening = self.screening
        summary["fault_screening"] = {"spike_and_step_tests_not_made": screening.untested,
                                      "spike_and_step_tests_not_made_s": screening.untested_s,
                                      "stuck_test_not_made": screening.noise_ratio is not None,
                                      "noise_over_configured": screening.noise_ratio}
        summary["initial_rate"] = found_rate.as_dict() if found_rate is not None else {
            "source": "init file", "rate": np.asarray(self.init.angular_rate).tolist(),
            "sigma": [cfg.initial_rate_sigma] * 3}
        summary["health"] = health.as_dict()
        if self.truth:
            self.truth["openloop"].finish(self.n)
            summary["truth"] = {name: self.errors[name].as_dict() for name in ("openloop", "ekf", "smoother")
                                if name != "smoother" or smoothed}

        # ---- write
        io.write_csv(stage / f"innovations{self.suffix}", INNOVATION_COLUMNS, result.innovations)
        io.write_json(stage / "summary.json", summary)
        self._figures(result, smoothed, np.split(thinned_resets.rows, [1, 1 + n_sensors], axis=1))
        out = Path(args.out)
        tables = [stem + self.suffix for stem in TABLE_OUTPUTS if stem != "smoothed" or smoothed]
        step(f"wrote {', '.join(tables)}, summary.json and plots to {out}")
        if result.log.unused_aiding:
            print(f"gfnav: warning: {result.log.unused_aiding} aiding value(s) (fixes, ZUPT intervals) lie outside "
                  f"the log's time span [{self.span[0]:.6g}, {self.span[1]:.6g}] s and were not used", file=sys.stderr)
        for check in health.problems():
            if check.name == "faults" and check.status == "warning":  # one line per fault above
                continue
            print(f"gfnav: warning: {check.name} ({check.status}): {check.message}", file=sys.stderr)
        if health.status == "failed":
            print(f"gfnav: the filter failed its health checks (see {out / 'summary.json'} → health): its estimates "
                  "and σ cannot be trusted", file=sys.stderr)
        return 3 if health.status == "failed" else 0

    def _scratch(self, name: str) -> Path:
        """A temporary folder in the staging folder (removed by :meth:`close`)."""
        import tempfile

        scratch = tempfile.TemporaryDirectory(prefix=f".{name}-", dir=self.stage)
        self.scratch.append(scratch)
        return Path(scratch.name)

    def _reduce(self, name: str, start: int, trajectory, sigma=None):
        """Add a chunk of output ``name`` to its figure's samples and its errors against the truth; the truth's
        rows there (None without a truth)."""
        self.thinned[name].add(start, trajectory, sigma)
        if name not in self.truth:
            return None
        truth = self.truth[name].take(start, trajectory.t, name)
        self.errors[name].add(trajectory, truth, sigma)
        return truth

    def _smooth(self, run, keep) -> None:
        """The smoother over the batches kept (last first, into pieces on disk), then its table in time order."""
        from gfnav import io
        from gfnav.filter.smoother import smooth_batches
        from gfnav.progress import Progress, step

        step("RTS smoother")
        pieces, began = Pieces(self._scratch("smoothed")), time.perf_counter()
        for start, traj, sigma in smooth_batches(run, keep, Progress("RTS smoother batch", every=5.0)):
            pieces.add(start, traj, sigma)
        self.phases["smoother (filter rerun and RTS)"] = time.perf_counter() - began
        began = time.perf_counter()
        with io.TableWriter(self.stage / f"smoothed{self.suffix}", (*TRAJECTORY_COLUMNS, *SIGMA_COLUMNS),
                            self.every) as writer:
            for start, traj, sigma in pieces.in_order():
                writer.write(start, np.hstack([io.trajectory_table(traj), sigma]))
                self._reduce("smoother", start, traj, sigma)
        self.phases["smoothed table"] = time.perf_counter() - began

    def _figures(self, result, smoothed: bool, resets: list[np.ndarray]) -> None:
        """The figures; ``resets``: the times (R, 1) s, sensor-error estimates and σ (R, N·B) of the resets the
        sensor-error figure draws (every k-th)."""
        from gfnav.plots.filter import plot_errors, plot_sensor_errors, plot_tracks
        from gfnav.progress import Progress

        began, stage, thin = time.perf_counter(), self.stage, self.thinned
        ekf, smooth = thin["ekf"].trajectory, thin["smoother"].trajectory if smoothed else None
        truth = thin["truth"].trajectory if self.truth else None
        figures, drawn = 2 if truth is None else 3, Progress("figure", every=5.0)
        plot_tracks(stage / "openloop_vs_ekf.png", thin["openloop"].trajectory, ekf, truth, smooth)
        drawn(1, figures)
        reset_t, estimates, sigma = resets
        plot_sensor_errors(stage / "sensor_errors.png", reset_t[:, 0], estimates, sigma, result.state,
                           self.solver.array.ids, faults=self.screening.faults)
        drawn(2, figures)
        if truth is not None:
            plot_errors(stage / "errors_3sigma.png", truth.slice(0, len(ekf.t)), ekf, thin["ekf"].sigma, smooth,
                        thin["smoother"].sigma if smoothed else None)
            drawn(3, figures)
        self.phases["figures"] = time.perf_counter() - began


def _take_head(chunks, h: float) -> list:
    """The first chunks of ``chunks`` (an iterator) covering a second more than the initial rate's longest window
    and more than :data:`gfnav.validation.SAMPLE_INTERVAL_SPAN` samples, or all of them: what the initial rate is
    found from, with the log's sample interval."""
    from gfnav.filter.initial_rate import REFINE_WINDOW, WINDOWS
    from gfnav.validation import SAMPLE_INTERVAL_SPAN

    seconds = max((*WINDOWS, REFINE_WINDOW)) + 1.0
    head, samples = [], 0
    for chunk in chunks:
        head.append(chunk)
        samples += len(chunk[1])
        if samples > SAMPLE_INTERVAL_SPAN and chunk[1][-1] - head[0][1][0] >= seconds:
            break
    return head
