"""The ``gfnav import FORMAT DATA --board BOARD --out DIR`` command: a real array log → gfnav's files.

Writes, as one set (:func:`gfnav.io.run_outputs`): ``accel.csv`` (m/s², each accelerometer along its own axis),
``gyro.csv`` (rad/s, each IMU's own axes; for comparison only), ``array.toml`` (the board's nominal layout) and
``import.json`` (the report of :func:`gfnav.importers.stream.assemble` with the format, board and file).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gfnav.importers import BOARDS, FORMATS
from gfnav.io import table_files

__all__ = ["OUTPUT_FILES", "add_arguments", "run"]

#: Every file ``import`` writes into ``--out`` (an earlier run's are replaced, see gfnav.io.run_outputs).
OUTPUT_FILES = (*table_files(("accel", "gyro")), "array.toml", "import.json")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``gfnav import``."""
    p.add_argument("format", choices=sorted(FORMATS), metavar="FORMAT",
                   help="log format: " + "; ".join(f"{name}: {module.DESCRIPTION}"
                                                   for name, module in sorted(FORMATS.items())))
    p.add_argument("data", metavar="DATA", help="the log file (binary)")
    p.add_argument("--board", required=True, choices=sorted(BOARDS), metavar="BOARD",
                   help="board layout: " + "; ".join(f"{name}: {board.description}"
                                                     for name, board in sorted(BOARDS.items())))
    p.add_argument("--out", required=True,
                   help="output directory: accel.csv, gyro.csv, array.toml, import.json (and run.json)")


def run(args: argparse.Namespace) -> None:
    """Run ``gfnav import``: decode, check, write the four files together, print one summary line."""
    import numpy as np

    from gfnav import io
    from gfnav.geometry import array_to_dict
    from gfnav.importers import read_log
    from gfnav.progress import step

    io.check_output(args.out, files=(*OUTPUT_FILES, io.RUN_MANIFEST))
    board = BOARDS[args.board]
    log = read_log(args.data, args.format, args.board)
    report = {"format": args.format, "board": board.name, "file": str(args.data), **log.report}
    with io.run_outputs(Path(args.out), "import", OUTPUT_FILES, [args.data], args.command_line) as staged:
        stage, staged.record["exit_status"] = staged.dir, 0
        suffix = io.TABLE_FORMATS[args.table_format]
        io.write_accel_csv(stage / f"accel{suffix}", board.array(), log.t, log.accel)
        io.write_csv(stage / f"gyro{suffix}", ("t", *board.gyro_ids), np.column_stack([log.t, log.gyro]))
        io.write_toml(stage / "array.toml", array_to_dict(board.array()),
                      f"nominal layout of board {board.name} (gfnav import): positions in m and sensitive axes, "
                      "array frame")
        io.write_json(stage / "import.json", report)
    gaps = report["counter_gaps"]
    step(f"imported {report['samples']} samples ({report['duration_s']:.1f} s) into {args.out}; skipped "
         f"{report['bytes_skipped']} bytes ({report['checksum_failures']} checksum failures, "
         f"{report['truncated_packets']} truncated packets), {gaps['count']} counter gaps "
         f"({gaps['missing_packets']} missing packets)")
