"""Figures (PNG).  Matplotlib is imported only when a plot is made (Agg backend)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["new_figure", "plot_axes_series", "plot_trajectory_3d", "save_figure"]

AXIS_NAMES = ("x", "y", "z")


def new_figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (8.0, 6.0), **kwargs):
    """A figure and its axes on the non-interactive backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(rows, cols, figsize=size, **kwargs)


def save_figure(fig, path: str | os.PathLike) -> None:
    """Save atomically (temporary file, then rename) and close the figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.part")
    fig.savefig(tmp, dpi=110, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
    os.replace(tmp, path)
    plt.close(fig)


def plot_axes_series(path: str | os.PathLike, t: np.ndarray, series: Mapping[str, np.ndarray], ylabel: str,
                     title: str, component_names: Sequence[str] = AXIS_NAMES,
                     styles: Mapping[str, str] | None = None) -> None:
    """One panel per vector component, one line per labelled (T, 3) series."""
    fig, axes = new_figure(len(component_names), 1, (8.0, 2.2 * len(component_names) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for label, values in series.items():
        values = np.asarray(values)
        style = (styles or {}).get(label, "-")
        tt = t if len(values) == len(t) else np.linspace(t[0], t[-1], len(values))
        for k, ax in enumerate(axes):
            ax.plot(tt, values[:, k], style, label=label, lw=1.2)
    for name, ax in zip(component_names, axes):
        ax.set_ylabel(f"{name} [{ylabel}]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    save_figure(fig, path)


def plot_trajectory_3d(path: str | os.PathLike, trajectories: Mapping[str, np.ndarray], title: str) -> None:
    """3-D paths (T, 3) in the navigation frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    for label, p in trajectories.items():
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label=label, lw=1.2)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    save_figure(fig, path)
