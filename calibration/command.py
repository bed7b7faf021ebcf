"""The ``gfnav calibrate`` command (CasADi is imported only when it runs)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from gfnav import validation as check
from gfnav.calibration.model import ERROR_BUDGET
from gfnav.exceptions import InputError

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``gfnav calibrate`` (the array options come from ``gfnav.cli``)."""
    p.add_argument("--accel", required=True, help="accel CSV: t,<id>,<id>,...")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--table",
                        help="table CSV: t,qw,qx,qy,qz,wx,wy,wz[,dwx,dwy,dwz][,ax,ay,az] (body->navigation attitude, "
                             "body rate rad/s, angular acceleration rad/s², origin acceleration m/s² navigation "
                             "frame); with --gravity")
    source.add_argument("--static", action="store_true",
                        help="no table: calibrate from the poses at rest found in the accel log; with "
                             "--gravity-magnitude")
    gravity = p.add_mutually_exclusive_group(required=True)
    gravity.add_argument("--gravity", help="gravity vector GX,GY,GZ in m/s² (navigation frame; with --table)")
    gravity.add_argument("--gravity-magnitude", help="local gravity magnitude G in m/s² (with --static)")
    p.add_argument("--out", required=True, help="calibration file to write (cal.json); the report PNG goes beside it")
    p.add_argument("--estimate", help="parameter classes to estimate: comma list of bias,scale,axis,position "
                                      "(default bias,scale,axis; a requested class the schedule cannot "
                                      "identify is an error, a default one is fixed at its prior)")
    p.add_argument("--budget", help="sensor error budget before calibration, 1σ: BIAS,SCALE,AXIS,POSITION in m/s², "
                                    "1, rad, m (default " + ",".join(f"{v:.3g}" for v in ERROR_BUDGET.values())
                                    + "); the tolerance of the set-up checks and the prior of the parameters the "
                                    "schedule cannot identify")
    p.set_defaults(usage_error=p.error)


def run(args: argparse.Namespace) -> None:
    """Run ``gfnav calibrate`` (from a table log, or ``--static`` from poses at rest): writes cal.json,
    <stem>_report.png and <stem>_run.json together (``io.file_outputs``), prints a short report."""
    import numpy as np

    from gfnav import io
    from gfnav.calibration.calfile import write_calibration
    from gfnav.calibration.report import plot_report, schedule_summary, text_report, to_calibration
    from gfnav.calibration.schedule import align_logs, read_table_csv, segment_log, segments_found
    from gfnav.calibration.solver import calibrate, model_inputs, parse_estimate
    from gfnav.progress import step

    if args.static == (args.gravity_magnitude is None):
        args.usage_error("--static goes with --gravity-magnitude, --table with --gravity")
    start = time.perf_counter()
    out = Path(args.out)
    figure = out.with_name(out.stem + "_report.png")
    io.check_output(out, directory=False)
    io.check_output(figure, "--out (its report beside it)", directory=False)
    io.check_output(io.file_record(out), "--out (its run record beside it)", directory=False)
    estimate, explicit = parse_estimate(args.estimate)
    budget = dict(ERROR_BUDGET)
    if args.budget is not None:
        budget = dict(zip(ERROR_BUDGET, check.numbers(args.budget, "--budget", size=4, positive=True,
                                                      what="BIAS,SCALE,AXIS,POSITION")))
    array = io.load_array(args.array, args.d)
    if args.static:
        from gfnav.calibration.static_command import calibrate_log, pose_lines

        fit, cal = calibrate_log(array, args.accel, args.gravity_magnitude, estimate, budget)
        result, poses = fit.result, pose_lines(fit) + "\n"
    else:
        gravity = np.array(check.numbers(args.gravity, "--gravity", size=3, what="GX,GY,GZ in m/s²"))
        if np.linalg.norm(gravity) > check.MAX_ACCELERATION:
            raise InputError(check.beyond(*check.ACCELERATION), where="--gravity")
        step(f"reading {args.accel} and {args.table}")
        t, y = io.read_accel_csv(args.accel, array)
        table = read_table_csv(args.table)
        n_accel, n_table = len(t), len(table.t)
        y, table = align_logs(t, y, table, args.accel, args.table)
        kin = model_inputs(table, gravity)
        segment, labels = segment_log(table, kin[:, 0:3])
        step(f"calibrating {', '.join(estimate)} of {array.n} sensors from the {len(table.t)} common samples "
             f"(accel log {n_accel}, table log {n_table}; {segments_found(labels)})")
        result = calibrate(array, kin, y, estimate, explicit, segment, labels, budget)
        cal, poses = to_calibration(result, schedule_summary(table.t, table.angular_rate, result)), ""
    inputs = [path for path in (args.accel, args.table) if path]
    with io.file_outputs(out, [figure.name], "calibrate", inputs, args.command_line) as staged:
        write_calibration(staged.dir / out.name, cal, array)
        plot_report(result, staged.dir / figure.name)
        staged.record["exit_status"] = 0
    print(poses + text_report(result, cal))
    step(f"wrote {out} and {figure} ({time.perf_counter() - start:.2f} s)")
