"""The ``gfnav navigate`` command: logged array outputs → open-loop (and, with aiding, filtered) navigation."""

from __future__ import annotations

import argparse
from pathlib import Path

from gfnav.exceptions import InputError

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``gfnav navigate``."""
    p.add_argument("--array", required=True, help="built-in array name or array TOML file")
    p.add_argument("--d", type=float, default=0.1, help="sensor distance of a built-in array, m (default 0.1)")
    p.add_argument("--accel", required=True, help="accel CSV: t,<id>,<id>,...")
    p.add_argument("--init", required=True, help="init TOML: position, velocity, attitude, angular_rate, gravity")
    p.add_argument("--out", required=True, help="output directory")


def run(args: argparse.Namespace) -> None:
    """Run ``gfnav navigate``: writes DIR/openloop.csv."""
    from gfnav import io
    from gfnav.progress import step
    from gfnav.solvers import ArraySolver
    from gfnav.strapdown import navigate_open_loop

    array = io.load_array(args.array, args.d)
    init = io.read_init_toml(args.init)
    solver = ArraySolver(array)
    step(f"reading {args.accel}")
    t, y = io.read_accel_csv(args.accel, array)
    if abs(t[0] - init.t0) > 1e-9 * max(1.0, abs(t[0])):
        raise InputError(f"the first accel sample is at t = {t[0]!r} but the initial state is at t0 = {init.t0!r}",
                         source=args.init, where="t0")
    step(f"open-loop navigation over {len(t)} samples ({solver.method})")
    traj = navigate_open_loop(solver, t, y, init)
    out = Path(args.out)
    io.write_trajectory_csv(out / "openloop.csv", traj)
    step(f"wrote {out / 'openloop.csv'}")
