"""The ``gfnav calibrate`` command (CasADi is imported only when it runs)."""

from __future__ import annotations

import argparse

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``gfnav calibrate``."""
    p.add_argument("--array", required=True, help="built-in array name or array TOML file")
    p.add_argument("--accel", required=True, help="accel CSV")
    p.add_argument("--table", required=True, help="table CSV")
    p.add_argument("--gravity", required=True, help="gravity vector GX,GY,GZ in m/s² (navigation frame)")
    p.add_argument("--out", required=True, help="calibration file to write (cal.json)")


def run(args: argparse.Namespace) -> None:
    """Run ``gfnav calibrate``."""
    raise NotImplementedError("calibration is being built (issue 4)")
