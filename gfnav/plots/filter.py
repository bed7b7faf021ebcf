"""Figures of the aided filter (``gfnav navigate``).

* :func:`plot_tracks` — open loop against EKF (and smoother, truth): horizontal track and position error.
* :func:`plot_errors` — EKF (and smoother) errors against the truth with their ±3σ envelopes.
* :func:`plot_sensor_errors` — sensor-error estimates: σ or error/σ over time, final values ±3σ per sensor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gfnav.filter.error_state import NAV_BLOCKS, ErrorState
from gfnav.filter.report import navigation_errors
from gfnav.plots import COLORS, UNITS, figure_legend, log_floor, new_figure, save_figure
from gfnav.state import Trajectory

__all__ = ["plot_errors", "plot_sensor_errors", "plot_tracks"]

_TRUTH_STYLE = {"color": COLORS["truth"], "lw": 4.0, "alpha": 0.3}  # wide and light: the estimates stay visible


def plot_tracks(path: Path, openloop: Trajectory, ekf: Trajectory, truth: Trajectory | None = None,
                smoothed: Trajectory | None = None) -> None:
    """Horizontal track (framed on the filtered solution) and, over time, the position error against the truth
    (without truth: the open loop's distance from the EKF)."""
    fig, axes = new_figure(1, 2, (12.0, 5.0), "Open-loop navigation against the aided filter")
    track, err = axes[0]
    pos = UNITS["position"]
    estimates = [("EKF", ekf, {"color": COLORS["EKF"]})]
    if smoothed is not None:
        estimates.append(("smoother", smoothed, {"color": COLORS["smoother"], "ls": "--"}))
    open_style = {"color": COLORS["open loop"]}
    if truth is not None:
        track.plot(truth.position[:, 0], truth.position[:, 1], label="truth", **_TRUTH_STYLE)
    for label, traj, style in estimates:
        track.plot(traj.position[:, 0], traj.position[:, 1], label=label, **style)
    track.plot(openloop.position[:, 0], openloop.position[:, 1], label="open loop", scalex=False, scaley=False,
               **open_style)
    track.set(title="Horizontal track (framed on the aided solution)", aspect="equal", adjustable="datalim",
              xlabel=pos.axis("x"), ylabel=pos.axis("y"))
    if truth is not None:
        for _label, traj, style in [*estimates, ("open loop", openloop, open_style)]:
            err.semilogy(traj.t, np.linalg.norm(traj.position - truth.position[:len(traj.t)], axis=1),
                         nonpositive="mask",
                         **style)
        err.set(title="Position error against the truth", ylabel=pos.axis("|position error|"))
    else:
        err.semilogy(ekf.t, np.linalg.norm(openloop.position[:len(ekf.t)] - ekf.position, axis=1),
                     nonpositive="mask", **open_style)  # a diverged filter stops early
        err.set(title="Open loop's distance from the EKF solution", ylabel=pos.axis("|open loop − EKF|"))
    err.set_xlabel(UNITS["time"].axis())
    log_floor(err)
    figure_legend(fig)
    save_figure(fig, path)


def plot_errors(path: Path, truth: Trajectory, ekf: Trajectory, sigma: np.ndarray,
                smoothed: Trajectory | None = None, smoothed_sigma: np.ndarray | None = None) -> None:
    """3×3 grid: position, velocity and attitude errors (estimate − truth) per axis with ±3σ envelopes;
    ``sigma`` (T, 9) in the column order of :func:`gfnav.filter.report.navigation_errors`."""
    fig, axes = new_figure(3, 3, (13.0, 9.0), "Navigation errors against the truth (estimate − truth) with "
                           "the filter's ±3σ", sharex=True)
    err = navigation_errors(ekf, truth)
    err_s = navigation_errors(smoothed, truth) if smoothed is not None else None
    for i, ax in enumerate(axes.ravel()):
        block, _offset, _unit, text, comps = NAV_BLOCKS[i // 3]
        f = UNITS[block].factor
        ax.fill_between(ekf.t, -3 * f * sigma[:, i], 3 * f * sigma[:, i], color=COLORS["EKF"], alpha=0.15, lw=0,
                        label="EKF ±3σ")
        ax.plot(ekf.t, f * err[:, i], color=COLORS["EKF"], lw=0.8, label="EKF error")
        if err_s is not None:
            ax.plot(smoothed.t, f * err_s[:, i], color=COLORS["smoother"], lw=0.8, label="smoother error")
        if err_s is not None and smoothed_sigma is not None:
            for sign, label in ((3, "smoother ±3σ"), (-3, None)):
                ax.plot(smoothed.t, sign * f * smoothed_sigma[:, i], color=COLORS["smoother"], lw=0.7, ls="--",
                        label=label)
        ax.set(title=f"{block} {comps[i % 3]}", ylabel=UNITS[block].axis(f"{text} {comps[i % 3]}"))
    for ax in axes[-1]:
        ax.set_xlabel(UNITS["time"].axis())
    figure_legend(fig, ncols=4)
    save_figure(fig, path)


def _mark_faults(hist, final, faults, ids: tuple[str, ...]) -> None:
    """Dashed lines at the onsets of ``faults`` (over time) and shaded bars at their sensors (per sensor)."""
    seen = set()
    for f in faults:
        label = f"fault onset ({f.kind}, {f.sensor})" if (f.kind, f.sensor) not in seen else None
        seen.add((f.kind, f.sensor))
        hist.axvline(f.t_onset, color=COLORS["fault"], ls="--", lw=0.9, label=label)
        final.axvspan(ids.index(f.sensor) - 0.4, ids.index(f.sensor) + 0.4, color=COLORS["fault"], alpha=0.15, lw=0)


def plot_sensor_errors(path: Path, t: np.ndarray, estimates: np.ndarray, sigma: np.ndarray, state: ErrorState,
                       ids: tuple[str, ...], true_values: np.ndarray | None = None, faults=()) -> None:
    """Sensor-error estimates of the EKF, one row per estimated block of ``state``.

    ``estimates``, ``sigma``: (R, N·B) at the reset times ``t`` (s), in the state order of ``state``
    (SI units); ``true_values``: (N·B,) or None.  Left: over time, each sensor's error/σ against the
    ±3 band when the truth is given, else each sensor's 3σ; right: every sensor's final estimate
    ±3σ (and its true value), so the figure reads the same for 10 or 24 sensors.  ``faults``
    (:class:`gfnav.faults.Fault`) are marked at their onsets on the left and at their sensors on the right.
    """
    est, sig = state.unpack_sensors(estimates), state.unpack_sensors(sigma)
    true = state.unpack_sensors(true_values) if true_values is not None else None
    rows = len(state.blocks)
    title = f"Sensor-error estimates of the EKF ({state.n} sensors)"
    fig, axes = new_figure(rows, 2, (13.0, 2.9 * rows + 1.0), title, sharex="col", width_ratios=(1, 1.4))
    x = np.arange(state.n)
    for (hist, final), block in zip(axes, state.blocks):
        unit, text = UNITS[block], state.label(block)
        if true is not None:
            hist.axhspan(-3, 3, color=COLORS["sensors"], alpha=0.15, lw=0, label="±3 (where 99.7 % should lie)")
            lines = hist.plot(t, (est[block] - true[block]) / sig[block], color=COLORS["sensors"], lw=0.7,
                              alpha=0.8)
            hist.set(title=f"{text}: (estimate − truth) / σ", ylabel=UNITS["ratio"].axis("error / σ"))
        else:
            lines = hist.plot(t, 3 * sig[block] * unit.factor, color=COLORS["sensors"], lw=0.7, alpha=0.8)
            hist.set(title=f"{text}: uncertainty 3σ over time", ylabel=unit.axis(f"3σ of {text}"), ylim=(0, None))
        lines[0].set_label("each sensor")
        final.errorbar(x, est[block][-1] * unit.factor, yerr=3 * sig[block][-1] * unit.factor, fmt="o",
                       color=COLORS["EKF"], capsize=2, label="estimate ±3σ")
        if true is not None:
            final.plot(x, true[block] * unit.factor, "x", color=COLORS["truth"], ms=6, label="true value")
        final.set(title=f"{text} at t = {t[-1]:g} s, per sensor", ylabel=unit.axis(text))
        _mark_faults(hist, final, faults, ids)
    hist.set_xlabel(UNITS["time"].axis())
    final.set_xlabel("sensor")
    final.set_xticks(x, ids, rotation=90 if state.n > 12 else 0)
    figure_legend(fig)
    save_figure(fig, path)
