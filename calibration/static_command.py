"""``gfnav calibrate --static``: from an accel log to the calibration file contents and the printed pose report."""

from __future__ import annotations

import numpy as np

from gfnav import validation as check
from gfnav.calibration.calfile import Calibration
from gfnav.calibration.static import GAUGES, StaticFit, calibrate_static, check_classes
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray

__all__ = ["calibrate_log", "pose_lines", "static_summary"]


def calibrate_log(array: SensorArray, accel: str, gravity_text: str, classes: tuple[str, ...],
                  budget: dict[str, float]) -> tuple[StaticFit, Calibration]:
    """Read the accel CSV ``accel``, find its poses at rest (:mod:`gfnav.static_intervals`) and calibrate with the
    gravity magnitude ``gravity_text`` (m/s², the ``--gravity-magnitude`` text); the fit and the cal.json contents."""
    from gfnav import io
    from gfnav.calibration.report import to_calibration
    from gfnav.progress import step
    from gfnav.static_intervals import find_static_intervals

    gravity = check.numbers(gravity_text, "--gravity-magnitude", size=1, positive=True, what="G in m/s²")[0]
    if gravity > check.MAX_ACCELERATION:
        raise InputError(check.beyond(*check.ACCELERATION), where="--gravity-magnitude")
    check_classes(classes)
    step(f"reading {accel}")
    t, y = io.read_accel_csv(accel, array)
    intervals = find_static_intervals(t, y)
    step(f"calibrating {', '.join(classes)} of {array.n} sensors from {intervals.count} poses at rest "
         f"({len(t)} samples)")
    if not intervals.count:
        raise InputError("no static interval found in the log: the array must rest in six or more poses",
                         source=accel)
    fit = calibrate_static(array, t, y, intervals, gravity, classes, budget)
    cal = to_calibration(fit.result, static_summary(t, fit, gravity))
    cal.extra["gauges"] = GAUGES
    return fit, cal


def static_summary(t: np.ndarray, fit: StaticFit, gravity: float) -> dict:
    """The cal.json ``schedule`` of a static calibration: the log, and per pose its time, samples, the gravity
    direction (array frame, unit; opposite to the specific force) with its 1σ angle, and the fit's χ²/dof."""
    rest = fit.rest
    return {"kind": "static poses", "duration_s": float(t[-1] - t[0]), "samples": len(t),
            "sample_rate_hz": 1.0 / float(np.median(np.diff(t))), "poses": len(rest.rows),
            "static_s": float(sum(t[r[-1]] - t[r[0]] for r in rest.rows)), "gravity_magnitude": gravity,
            "chi2_per_dof": fit.chi2_dof,
            "pose_list": [{"label": label, "samples": len(r), "gravity_direction": [float(v) for v in -u],
                           "direction_sigma_rad": float(s)}
                          for label, r, u, s in zip(rest.labels, rest.rows, fit.directions, fit.direction_sigma)]}


def pose_lines(fit: StaticFit) -> str:
    """The printed pose report: how many poses, and the gravity direction of each (array frame)."""
    lines = [f"{len(fit.rest.rows)} poses at rest; gravity direction in the array frame (unit), fit χ²/dof "
             f"{fit.chi2_dof:.2f} (1 when the pose means scatter as the noise at rest predicts):"]
    lines += [f"  {label}: [{', '.join(f'{v:+.4f}' for v in -u)}] ±{s * 1e3:.2f} mrad"
              for label, u, s in zip(fit.rest.labels, fit.directions, fit.direction_sigma)]
    return "\n".join(lines)
