"""Command-line interface: ``gfnav simulate | navigate | calibrate | schedule | import | noise | experiment |
geometry``.

Bad input ends with one line ``gfnav: error: FILE: WHERE: what is wrong`` on
standard error and exit code 2; nothing is written then.
BLAS runs on one thread unless the environment says otherwise (:mod:`gfnav.blas`, before numpy loads).
"""

from __future__ import annotations

from gfnav.blas import one_thread_by_default

one_thread_by_default()

import argparse  # noqa: E402
import importlib  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from gfnav import __version__, navigation, noise_cli  # noqa: E402
from gfnav.calibration import command, schedule  # noqa: E402
from gfnav.exceptions import InputError  # noqa: E402
from gfnav.importers import command as import_command  # noqa: E402
from gfnav.io import TABLE_FORMATS, table_files  # noqa: E402
from gfnav.progress import ENVIRONMENT  # noqa: E402

#: Experiments by CLI name: (module in ``gfnav.experiments`` with ``run(out_dir, fast=False) -> dict``, what it does).
EXPERIMENTS = {
    "paper-section6": ("gfnav.experiments.paper_section6", "the reference paper's section 6 reproduced"),
    "ekf-vs-openloop": ("gfnav.experiments.ekf_vs_openloop", "Monte Carlo of the aided EKF against the open loop"),
    "calibration-montecarlo": ("gfnav.experiments.calibration_montecarlo",
                               "the table calibration against its Cramér–Rao bound"),
    "consistency": ("gfnav.experiments.consistency", "is the EKF consistent when told the truth?"),
    "oracle": ("gfnav.experiments.oracle", "the EKF against the same filter linearised about the truth"),
    "slow-motion": ("gfnav.experiments.slow_motion", "why the EKF is overconfident in slow motion with calibrated "
                    "sensors (a study)"),
    "invariant": ("gfnav.experiments.invariant", "standard against right-invariant (SE₂(3)) errors in slow motion "
                  "(a study of the numpy reference)"),
    "faults": ("gfnav.experiments.faults", "single-sensor faults found, named and handled"),
    "noise-coverage": ("gfnav.experiments.noise_coverage", "do gfnav noise's 95 % intervals cover the truth?"),
    "mimu4444": ("gfnav.experiments.mimu4444", "the real MIMU4444 logs: import, static calibration, noise, rate "
                 "against the gyroscopes, EKF (--data)"),
}
#: Experiments on recorded data: they take ``--data`` (``run(out_dir, fast, data)``).
DATA_EXPERIMENTS = ("mimu4444",)
#: Experiments whose runs are Dask tasks (``run(out_dir, fast, campaign)``, :mod:`gfnav.experiments.campaign`): they
#: take ``--workers`` and ``--scheduler``, and all but paper-section6 (four fixed error cases) take ``--runs``.
CAMPAIGNS = ("ekf-vs-openloop", "calibration-montecarlo", "faults", "consistency", "oracle", "slow-motion",
             "invariant", "paper-section6")
SIZED_CAMPAIGNS = tuple(name for name in CAMPAIGNS if name != "paper-section6")
#: The folder in ``--out`` that keeps a campaign's finished runs until the campaign completes (then it is removed;
#: an interrupted campaign restarted with the same name and ``--fast`` resumes from it).
CAMPAIGN_WORK_DIR = ".gfnav-runs"


#: The exit codes, in the help texts: of every command, of a command that runs a filter (navigate), and of
#: ``experiment``, whose runs' filters report their health in results.json instead.
EXIT_CODES = ("Exit codes: 0 done (also with warnings), 2 bad input (one line on standard error, nothing written), "
              "3 navigate's filter failed its health checks, 130 interrupted, 143 terminated.")
FILTER_EXIT_CODES = ("Exit codes: 0 done (also with warnings), 2 bad input (one line on standard error, nothing "
                     "written), 3 the filter failed its health checks (the outputs are written; summary.json → "
                     "health says which check failed and why).")
EXPERIMENT_EXIT_CODES = ("Exit codes: 0 done, 2 bad input (one line on standard error, nothing written). The filters "
                         "an experiment runs record their health in results.json; a failed one does not change the "
                         "exit code (no experiment exits with 3).")


class _Parser(argparse.ArgumentParser):
    """The parser of ``gfnav`` and of each command: an unknown option is reported as such by the command it was
    given to, before any missing required argument (argparse checks those first)."""

    unknown: tuple[str, ...] = ()  # the options of the arguments being parsed that this parser does not know

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        self.unknown = self._unknown_options(args)
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras

    def _unknown_options(self, args: list[str]) -> tuple[str, ...]:
        """The arguments before ``--`` that look like options (not negative numbers) and that no option of this
        parser's starts with (argparse takes unambiguous abbreviations)."""
        unknown = []
        for arg in args:
            if arg == "--":
                break
            name = arg.split("=", 1)[0]
            if (arg.startswith("-") and arg != "-" and not self._negative_number_matcher.match(arg)
                    and not any(option.startswith(name) for option in self._option_string_actions)):
                unknown.append(arg)
        return tuple(unknown)

    def error(self, message: str) -> None:
        """A usage error: the one line ``gfnav: error: COMMAND: message (see gfnav COMMAND --help)``, exit 2."""
        if self.unknown and message.startswith("the following arguments are required"):
            message = f"unrecognized arguments: {' '.join(self.unknown)}"
        command = self.prog.removeprefix("gfnav").strip()
        print(f"gfnav: error: {command + ': ' if command else ''}{message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def add_array_arguments(p: argparse.ArgumentParser, positional: bool = False, default: str | None = None,
                        optional: str | None = None) -> None:
    """The array options of a command: ``--array`` (or the positional ``array``) and ``--d``.

    ``--array`` is required unless it has a ``default`` or is ``optional`` (the text says what it adds then); read
    them with ``io.load_array(args.array, args.d)``.
    """
    what = "built-in array name or array TOML file"
    if positional:
        p.add_argument("array", help=what)
    else:
        p.add_argument("--array", required=default is None and optional is None, default=default,
                       help=what + (f" (default {default})" if default else f" ({optional})" if optional else ""))
    p.add_argument("--d", type=float, default=0.1, help="sensor distance of a built-in array, m (default 0.1)")


def add_format_argument(p: argparse.ArgumentParser, tables: str) -> None:
    """The option ``--format csv|parquet`` of a command that writes the tables ``tables`` (help text) into ``--out``;
    read it with ``io.TABLE_FORMATS[args.table_format]``, the files' name ending (``import`` has a positional
    ``format``: the log's)."""
    p.add_argument("--format", dest="table_format", choices=tuple(TABLE_FORMATS), default="csv",
                   help=f"file format of {tables} in --out (default csv; parquet: columnar, smaller, faster)")


#: Every file ``simulate`` may write into ``--out`` (an earlier run's are replaced, see gfnav.io.run_outputs).
SIMULATE_TABLES = ("accel", "truth", "table", "position", "velocity", "attitude")
SIMULATE_FILES = (*table_files(SIMULATE_TABLES), "init.toml", "sensor_errors.toml")
#: The columns of ``table.csv``, the rotation table's truth: time, attitude, rate and angular acceleration.
TABLE_COLUMNS = ("t", "qw", "qx", "qy", "qz", "wx", "wy", "wz", "dwx", "dwy", "dwz")
#: The least a value takes in ``simulate``'s files (bytes: float64 in Parquet; CSV text takes about twice that): a
#: scenario whose samples would not fit in the space free for ``--out`` is refused.
SIMULATED_VALUE_BYTES = 8


def _cmd_simulate(args: argparse.Namespace) -> None:
    import contextlib
    import shutil

    import numpy as np

    from gfnav import io
    from gfnav.faults import FaultInjection
    from gfnav.motion import TableSchedule
    from gfnav.progress import Progress, step
    from gfnav.sensor_model import errors_to_dict
    from gfnav.simulation import AIDING_KINDS, FixSampler, SampleTimes, read_scenario, simulate_pieces

    io.check_output(args.out, files=(*SIMULATE_FILES, io.RUN_MANIFEST))
    if args.seed is not None and args.seed < 0:
        raise InputError("must be a non-negative integer", where="--seed")
    scenario = read_scenario(args.scenario)
    times, array = SampleTimes.of(scenario.init, scenario.duration, scenario.sample_rate), scenario.array
    tables = {"accel": ("t", *array.ids), "truth": io.TRAJECTORY_COLUMNS}
    if isinstance(scenario.motion, TableSchedule):
        tables["table"] = TABLE_COLUMNS
    disk = next(folder for folder in Path(args.out).absolute().parents if folder.exists())
    need = len(times) * sum(map(len, tables.values())) * SIMULATED_VALUE_BYTES
    if need > (free := shutil.disk_usage(disk).free):
        raise InputError(f"{scenario.duration:g} s at {scenario.sample_rate:g} Hz is {len(times):.3g} samples: the "
                         f"files would take at least {need / 2**30:.3g} GiB, more than the {free / 2**30:.3g} GiB "
                         f"free in {disk} (shorten the scenario or lower sample_rate)", source=args.scenario,
                         where="duration")
    seed = args.seed if args.seed is not None else scenario.seed
    step(f"simulating {scenario.duration:g} s at {scenario.sample_rate:g} Hz, array {array.name}")
    faults = [FaultInjection(fault, array.ids) for fault in scenario.faults]
    fixes = {kind: FixSampler(times[0], times[-1], rate) for kind, (rate, _) in scenario.aiding.items()}
    out, suffix = Path(args.out), io.TABLE_FORMATS[args.table_format]
    report, saturated = Progress("simulating samples"), 0
    with io.run_outputs(out, "simulate", SIMULATE_FILES, [args.scenario], args.command_line) as staged:
        stage, staged.record["exit_status"] = staged.dir, 0
        with contextlib.ExitStack() as files:
            writers = {name: files.enter_context(io.TableWriter(stage / f"{name}{suffix}", columns))
                       for name, columns in tables.items()}
            first = 0
            for piece in simulate_pieces(array, scenario.errors, scenario.motion, scenario.init, scenario.duration,
                                         scenario.sample_rate, np.random.default_rng(seed)):
                truth, outputs = piece.truth, piece.outputs
                if first == 0:
                    io.write_init_toml(stage / "init.toml", piece.init)
                saturated += int(piece.saturated.sum())
                for fault in faults:
                    outputs = fault(truth.t, outputs)
                writers["accel"].write(first, np.column_stack([truth.t, outputs]))
                writers["truth"].write(first, io.trajectory_table(truth))
                if "table" in writers:
                    writers["table"].write(first, np.column_stack([truth.t, truth.attitude, truth.angular_rate,
                                                                   truth.angular_accel]))
                for sampler in fixes.values():
                    sampler.add(truth)
                first += len(truth.t)
                report(first, len(times))
        if saturated:
            step(f"warning: {saturated} outputs saturated")
        for fault in scenario.faults:
            step(f"injected a {fault.kind} fault into {fault.sensor} at t = {fault.t_onset:g} s")
        rng = np.random.default_rng(None if seed is None else seed + 1)
        for kind, (_, sigma) in scenario.aiding.items():
            io.write_csv(stage / f"{kind}{suffix}", ("t", *AIDING_KINDS[kind], "sigma"),
                         fixes[kind].fixes(kind, sigma, rng))
        io.write_toml(stage / "sensor_errors.toml", errors_to_dict(scenario.errors, array),
                      "true sensor errors of this simulation (see README: sensor error model)")
        step(f"wrote {len(times)} samples to {out}")


def _cmd_experiment(args: argparse.Namespace) -> None:
    import contextlib
    import shutil

    from gfnav import io
    from gfnav.experiments.campaign import Campaign, all_cores
    from gfnav.progress import step

    io.check_output(args.out, files=(io.RUN_MANIFEST,))
    if args.data is not None and args.name not in DATA_EXPERIMENTS:
        raise InputError(f"experiment {args.name} runs on simulated data: --data is for "
                         f"{', '.join(DATA_EXPERIMENTS)}", where="--data")
    for option, value, names in (("--runs", args.runs, SIZED_CAMPAIGNS), ("--workers", args.workers, CAMPAIGNS),
                                 ("--scheduler", args.scheduler, CAMPAIGNS)):
        if value is not None and args.name not in names:
            raise InputError(f"experiment {args.name} has no Monte Carlo runs to size or spread: {option} is for "
                             f"{', '.join(names)}", where=option)
    for option, value in (("--runs", args.runs), ("--workers", args.workers)):
        if value is not None and value < 1:
            raise InputError("must be a positive integer", where=option)
    if args.workers is not None and args.scheduler is not None:
        raise InputError("the runs go to the --scheduler's workers: give --workers or --scheduler, not both",
                         where="--workers")
    options: dict = {} if args.data is None else {"data": Path(args.data)}
    work_dir = Path(args.out) / CAMPAIGN_WORK_DIR / f"{args.name}{'-fast' if args.fast else ''}"
    # A cluster (for a campaign only) starts in the background while the experiment is imported.
    workers = (args.workers or all_cores()) if args.name in CAMPAIGNS else 1
    with Campaign(args.runs, workers, args.scheduler, work_dir) as campaign:
        module = importlib.import_module(EXPERIMENTS[args.name][0])
        if args.name in CAMPAIGNS:
            options["campaign"] = campaign
        with io.run_outputs(args.out, f"experiment {args.name}", command_line=args.command_line) as staged:
            module.run(staged.dir, fast=args.fast, **options)
            if args.name in CAMPAIGNS:
                campaign.close()  # before the record, which accounts for its time
                staged.record["campaign"] = campaign.record()
            staged.record["exit_status"] = 0
    shutil.rmtree(work_dir, ignore_errors=True)
    with contextlib.suppress(OSError):
        work_dir.parent.rmdir()  # unless another experiment's interrupted campaign is kept there
    step(f"experiment {args.name}: moved its results into {args.out}")


def _cmd_geometry(args: argparse.Namespace) -> None:
    from gfnav import io
    from gfnav.solvers import geometry_report

    print(geometry_report(io.load_array(args.array, args.d)).text())


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to document the CLI)."""
    parser = _Parser(prog="gfnav", description="Gyro-free inertial navigation with accelerometer arrays.",
                     epilog=f"Progress with rate and ETA shows on a terminal; {ENVIRONMENT}=1 shows it also in "
                            f"logs and pipes, {ENVIRONMENT}=0 never. {EXIT_CODES}")
    parser.add_argument("--version", action="version", version=f"gfnav {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("simulate", help="simulate a scenario into accel, truth and init files",
                       description="Simulate a scenario TOML: writes accel.csv, truth.csv, init.toml, "
                                   "sensor_errors.toml (the true errors), for table motions table.csv, and "
                                   "for each [aiding.<kind>] table noisy fixes <kind>.csv.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, help="random seed (overrides the scenario's)")
    add_format_argument(p, "accel, truth, table and aiding files")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("navigate", help="navigate from logged array outputs",
                       description="Solve logged accelerometer-array outputs for f and ω and integrate "
                                   "attitude, velocity and position: DIR/openloop.csv (open loop), and with "
                                   "aiding the error-state EKF outputs.", epilog=FILTER_EXIT_CODES)
    add_array_arguments(p)
    navigation.add_arguments(p)
    add_format_argument(p, "openloop, ekf, smoothed, sensor_errors and innovations")
    p.set_defaults(func=navigation.run)

    p = sub.add_parser("calibrate", help="calibrate the array from rotation-table logs or poses at rest",
                       description="Estimate each sensor's bias, scale factor and misalignment (with "
                                   "uncertainties) from rotation-table logs (--table), or with --static from the "
                                   "poses at rest in the accel log; writes cal.json and a report.")
    add_array_arguments(p)
    command.add_arguments(p)
    p.set_defaults(func=command.run)

    p = sub.add_parser("schedule", help="write a rotation-table calibration scenario",
                       description="Write the standard rotation-table plan (six static poses; at the +z, +x "
                                   "and +y up poses spins about the vertical axis at every --rates rate in both "
                                   "directions) as a scenario TOML for gfnav simulate, whose logs gfnav "
                                   "calibrate reads.")
    add_array_arguments(p, default="paper10")
    schedule.add_arguments(p)
    p.set_defaults(func=schedule.run)

    p = sub.add_parser("import", help="import a real array log (packets) into accel, gyro and array files",
                       description="Decode a real array log (FORMAT: packet format, --board: the layout) into "
                                   "DIR/accel.csv (m/s², each accelerometer a<k><axis> along its own axis), "
                                   "DIR/gyro.csv (rad/s, g<k><axis> in each IMU's own axes, for comparison only), "
                                   "DIR/array.toml (the board's nominal layout) and DIR/import.json (packets, "
                                   "skipped bytes, checksum failures, counter gaps, time-stamp wraps, sample "
                                   "intervals, outputs at range). t = 0 is the first packet's time stamp. Bad "
                                   "packets are skipped and counted; a file with no valid packet is an error.")
    import_command.add_arguments(p)
    add_format_argument(p, "accel and gyro")
    p.set_defaults(func=import_command.run)

    p = sub.add_parser("noise", help="identify the sensors' noise from the static intervals of a log",
                       description="Allan deviation of every sensor over the static intervals of a log (found "
                                   "from the outputs alone), its white-noise density, bias instability and bias "
                                   "random walk with 95 % confidence intervals: DIR/noise.json, DIR/allan.png and "
                                   "DIR/filter_noise.toml, the per-sensor [sensors] noise_density for gfnav "
                                   "navigate --filter.")
    add_array_arguments(p, optional="optional: checks the CSV's sensor ids and orders the outputs")
    noise_cli.add_arguments(p)
    p.set_defaults(func=noise_cli.run)

    p = sub.add_parser("experiment", help="run a named experiment",
                       description="Run a named experiment; results.json and figures go to --out. Experiments: "
                                   + "; ".join(f"{name}: {what}" for name, (_, what) in EXPERIMENTS.items()) + ".",
                       epilog=EXPERIMENT_EXIT_CODES)
    p.add_argument("name", choices=sorted(EXPERIMENTS), help="experiment name")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--fast", action="store_true", help="a small, quick variant")
    p.add_argument("--runs", type=int, help="Monte Carlo runs (per case; default: the experiment's, or --fast's) "
                                            "of " + ", ".join(SIZED_CAMPAIGNS))
    p.add_argument("--workers", type=int, help="local Dask worker processes for the runs (default: every core; "
                                               "1 runs them in this process)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler to run the runs on (e.g. "
                                       "tcp://host:8786; its workers need gfnav installed)")
    p.add_argument("--data", help="folder of recorded logs for " + ", ".join(DATA_EXPERIMENTS)
                                  + " (default ../shared/data/mimu4444-bcd)")
    p.set_defaults(func=_cmd_experiment)

    p = sub.add_parser("geometry", help="what an array can observe",
                       description="Report the design-matrix rank, the observable terms and the solver.")
    add_array_arguments(p, positional=True)
    p.set_defaults(func=_cmd_geometry)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM: ends a run like Ctrl-C (staged outputs removed, nothing half-written), exit 143."""


def _terminated(_signum, _frame) -> None:
    raise Terminated


#: glibc's M_ARENA_MAX parameter of mallopt, and the number of malloc arenas gfnav asks for.
_M_ARENA_MAX, MALLOC_ARENAS = -8, 2


def _fewer_malloc_arenas() -> None:
    """Two malloc arenas, as ``MALLOC_ARENA_MAX=2`` (unless the environment sets it; glibc only).  By default glibc
    gives threads arenas of their own (up to 8 per core), and the chunks that pyarrow's reader and writer threads
    allocate and free then fragment them: `navigate --smooth` of an hour peaked at 649 MB against 610 MB with two
    arenas, and the 10 min log at 574–584 against 549–568 MB (issue 13, docs/design.md "Logs in chunks")."""
    import contextlib
    import ctypes
    import os

    if "MALLOC_ARENA_MAX" in os.environ or not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):  # not glibc
        ctypes.CDLL("libc.so.6").mallopt(_M_ARENA_MAX, MALLOC_ARENAS)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gfnav`` console script."""
    _fewer_malloc_arenas()
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = build_parser().parse_args(argv)
        args.command_line = ["gfnav", *argv]
        try:
            code = args.func(args)
        except InputError as exc:
            print(f"gfnav: error: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:  # the file system refused: a full disk, a read-only or vanished folder
            where = exc.filename if exc.filename else "the file system"
            print(f"gfnav: error: {where}: {exc.strerror or exc}; nothing was written into the output folder",
                  file=sys.stderr)
            return 2
        except Terminated:
            print("gfnav: terminated", file=sys.stderr)
            return 143
        except KeyboardInterrupt:
            print("gfnav: interrupted", file=sys.stderr)
            return 130
        return code or 0
    finally:
        signal.signal(signal.SIGTERM, previous)  # in-process callers (tests) get their handler back


if __name__ == "__main__":
    raise SystemExit(main())
