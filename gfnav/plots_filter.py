"""Figures of the aided filter (matplotlib is imported inside each function, Agg backend).

* :func:`plot_tracks` — open loop against EKF (and smoother, truth): horizontal track and position.
* :func:`plot_errors` — EKF (and smoother) errors against the truth with ±3σ envelopes.
* :func:`plot_sensor_errors` — sensor-error estimates with ±3σ over time (and the true values).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gfnav.filter.error_state import ErrorState
from gfnav.filter.report import navigation_errors
from gfnav.plots import save_figure
from gfnav.state import Trajectory

__all__ = ["plot_errors", "plot_sensor_errors", "plot_tracks"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tracks(path: Path, openloop: Trajectory, ekf: Trajectory, truth: Trajectory | None = None,
                smoothed: Trajectory | None = None) -> None:
    """Horizontal track (px, py) and position components over time, open loop vs EKF."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    runs = [("open loop", openloop, "tab:red"), ("EKF", ekf, "tab:blue")]
    if smoothed is not None:
        runs.append(("smoother", smoothed, "tab:green"))
    if truth is not None:
        runs.append(("truth", truth, "k"))
    for label, traj, color in runs:
        axes[0].plot(traj.position[:, 0], traj.position[:, 1], color=color, label=label, lw=1)
        axes[1].plot(traj.t, np.linalg.norm(traj.position - ekf.position[0], axis=1), color=color, label=label, lw=1)
    lim = np.abs(ekf.position[:, :2] - ekf.position[0, :2]).max() * 3 + 1.0
    axes[0].set_xlim(ekf.position[0, 0] - lim, ekf.position[0, 0] + lim)
    axes[0].set_ylim(ekf.position[0, 1] - lim, ekf.position[0, 1] + lim)
    axes[0].set(xlabel="px (m)", ylabel="py (m)", title="horizontal track (open loop clipped)")
    axes[1].set(xlabel="t (s)", ylabel="distance from start (m)", yscale="symlog", title="distance from start")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)


def plot_errors(path: Path, truth: Trajectory, ekf: Trajectory, sigma: np.ndarray,
                smoothed: Trajectory | None = None, smoothed_sigma: np.ndarray | None = None) -> None:
    """3×3 grid of position, velocity and attitude errors with ±3σ envelopes."""
    plt = _pyplot()
    err = navigation_errors(ekf, truth)
    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex=True)
    labels = ("position (m)", "velocity (m/s)", "attitude (rad)")
    for i in range(9):
        ax = axes[i // 3, i % 3]
        ax.plot(ekf.t, err[:, i], color="tab:blue", lw=0.8, label="EKF")
        ax.fill_between(ekf.t, -3 * sigma[:, i], 3 * sigma[:, i], color="tab:blue", alpha=0.15, label="EKF ±3σ")
        if smoothed is not None:
            ax.plot(smoothed.t, navigation_errors(smoothed, truth)[:, i], color="tab:green", lw=0.8, label="smoother")
            if smoothed_sigma is not None:
                ax.plot(smoothed.t, 3 * smoothed_sigma[:, i], color="tab:green", lw=0.5, ls="--")
                ax.plot(smoothed.t, -3 * smoothed_sigma[:, i], color="tab:green", lw=0.5, ls="--")
        ax.set_title(f"{labels[i // 3]} {'xyz'[i % 3]}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    save_figure(fig, path)


def plot_sensor_errors(path: Path, t: np.ndarray, estimates: np.ndarray, sigma: np.ndarray, state: ErrorState,
                       ids: tuple[str, ...], true_values: np.ndarray | None = None) -> None:
    """Per-sensor error estimates (R, dim − 12) in ``state`` order with ±3σ bands, one panel per block."""
    plt = _pyplot()
    n = len(ids)
    fig, axes = plt.subplots(len(state.blocks), 1, figsize=(11, 10), sharex=True, squeeze=False)
    axes = axes[:, 0]
    names = [f"{state.label(b)} ({state.unit(b)})" for b in state.blocks]
    colors = plt.cm.tab10(np.linspace(0, 1, max(n, 2)))
    for block, ax in enumerate(axes):
        for k in range(n):
            col = block * n + k
            ax.plot(t, estimates[:, col], color=colors[k], lw=1, label=ids[k])
            ax.fill_between(t, estimates[:, col] - 3 * sigma[:, col], estimates[:, col] + 3 * sigma[:, col],
                            color=colors[k], alpha=0.08)
            if true_values is not None:
                ax.axhline(true_values[col], color=colors[k], ls=":", lw=0.8)
        ax.set_title(f"{names[block]}: estimates with ±3σ" + (" (dotted: truth)" if true_values is not None else ""),
                     fontsize=9)
    axes[0].legend(ncol=min(n, 10), fontsize=7)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    save_figure(fig, path)
