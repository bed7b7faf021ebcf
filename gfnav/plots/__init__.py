"""The plotting layer: one pyplot bootstrap, one style, one units table and the atomic PNG writer.

Every figure of gfnav, ``calibration`` and ``experiments`` is made with
:func:`pyplot` (or :func:`new_figure`) and written with :func:`save_figure` (or drawn to bytes by
:func:`figure_bytes`, e.g. in a campaign's task);
axis labels come from :data:`UNITS`, colours of the recurring curves from
:data:`COLORS`.  Matplotlib is imported only when a figure is made (Agg
backend), so ``import gfnav.plots`` stays as light as ``import gfnav``.

Figure modules: :mod:`gfnav.plots.series` (per-component time series),
:mod:`gfnav.plots.filter` (figures of ``gfnav navigate``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["COLORS", "STYLE", "UNITS", "Quantity", "figure_bytes", "figure_legend", "log_floor", "missing_labels",
           "new_figure", "plain_log_ticks", "pyplot", "save_figure", "side_legend"]

#: Matplotlib settings of every figure (applied by :func:`pyplot`).
STYLE = {
    "font.size": 9.0, "axes.titlesize": 10.0, "axes.labelsize": 9.0, "figure.titlesize": 12.0,
    "legend.fontsize": 8.0, "xtick.labelsize": 8.0, "ytick.labelsize": 8.0,
    "lines.linewidth": 1.2, "lines.markersize": 4.0, "axes.grid": True, "grid.alpha": 0.3,
    "legend.framealpha": 0.9, "savefig.dpi": 110.0,
}

#: Colours of the curves that recur across figures; other series take matplotlib's tab10 cycle.
COLORS = {
    "truth": "black",  # drawn wide and light, under the estimates
    "open loop": "tab:red",
    "EKF": "tab:blue",
    "smoother": "tab:green",
    "sigma": "tab:purple",  # a filter's own uncertainty (σ) next to its actual error
    "sensors": "tab:gray",  # one thin line per sensor where the sensors are not told apart
    "reference": "black",  # bounds, expected values, reference distributions (dashed)
    "fault": "tab:orange",  # a sensor fault: its onset over time, its sensor in per-sensor panels
}


@dataclass(frozen=True)
class Quantity:
    """How a quantity is shown: its axis text, the display unit and the factor SI value → display value."""

    label: str
    unit: str
    factor: float = 1.0

    def axis(self, text: str | None = None) -> str:
        """Axis label ``<text> [<unit>]`` (``text`` defaults to the quantity's own label)."""
        return f"{text or self.label} [{self.unit}]"


#: Units table of the figures, keyed like the navigation blocks (:data:`gfnav.filter.error_state.NAV_BLOCKS`)
#: and the sensor-error parameters (:data:`gfnav.filter.error_state.SENSOR_BLOCKS`, ``calibration.model.PARAMS``).
UNITS = {
    "time": Quantity("time", "s"),
    "position": Quantity("position", "m"),
    "velocity": Quantity("velocity", "m/s"),
    "attitude": Quantity("attitude", "mrad", 1e3),
    "rate": Quantity("angular rate", "rad/s"),
    "angle": Quantity("angle", "deg", float(np.degrees(1.0))),
    "bias": Quantity("bias", "mm/s²", 1e3),
    "scale": Quantity("scale-factor error", "ppm", 1e6),
    "alpha": Quantity("misalignment α", "mrad", 1e3),
    "beta": Quantity("misalignment β", "mrad", 1e3),
    **{f"d{c}": Quantity(f"position offset {c}", "mm", 1e3) for c in "xyz"},
    "residual": Quantity("residual", "mm/s²", 1e3),  # of the accelerometer outputs
    "ratio": Quantity("ratio", "dimensionless"),
}


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend with :data:`STYLE` applied."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(STYLE)
    return plt


def new_figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (8.0, 6.0), title: str | None = None,
               **kwargs):
    """A figure (constrained layout, optional title) and its axes (``squeeze=False``: always 2-D)."""
    fig, axes = pyplot().subplots(rows, cols, figsize=size, layout="constrained", squeeze=False, **kwargs)
    if title:
        fig.suptitle(title)
    return fig, axes


def figure_legend(fig, ncols: int | None = None) -> None:
    """One legend for the whole figure, below the axes (never over data): every labelled artist once."""
    entries: dict[str, object] = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    if entries:
        fig.legend(list(entries.values()), list(entries), loc="outside lower center",
                   ncols=ncols or min(len(entries), 5))


def side_legend(ax) -> None:
    """The legend of one axes, to its right (never over data); for figures whose panels show different series."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def log_floor(ax, decades: float = 5.0) -> None:
    """Raise the lower limit of a log y axis to ``decades`` below its top (start-up values near 0 waste space)."""
    bottom, top = ax.get_ylim()
    ax.set_ylim(max(bottom, top / 10**decades), top)


def plain_log_ticks(ax) -> None:
    """Label a log y axis with plain numbers (0.02, 3) instead of 2×10⁻², 3×10⁰ (matplotlib's choice of ticks)."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        def _num_to_string(self, x, vmin, vmax):
            return f"{x:g}"

    ax.yaxis.set_major_formatter(Plain())
    ax.yaxis.set_minor_formatter(Plain(labelOnlyBase=False))


def missing_labels(fig) -> list[str]:
    """What ``fig`` lacks to be read at a glance: axes without a title, an x label or a y label.

    A label on an axes that shares x (or y) with this one counts; a colour bar needs only its label.
    """
    problems = []
    for k, ax in enumerate(fig.axes):
        name = f"axes {k} ({ax.get_title() or 'untitled'})"
        if ax.get_label() == "<colorbar>":
            if not (ax.get_xlabel() or ax.get_ylabel()):
                problems.append(f"{name}: colour bar without a label")
            continue
        if not ax.get_title():
            problems.append(f"{name}: no title")
        if not any(a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)):
            problems.append(f"{name}: no x label")
        if not any(a.get_ylabel() for a in ax.get_shared_y_axes().get_siblings(ax)):
            problems.append(f"{name}: no y label")
    return problems


def figure_bytes(fig, format: str = "png") -> bytes:
    """The figure drawn in ``format`` (e.g. ``"png"``), then closed.

    A figure with a layout engine (:func:`new_figure`'s constrained layout) is drawn once, as laid out; one without
    is cropped to its contents (``bbox_inches="tight"``, which draws it twice)."""
    import io

    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, bbox_inches=None if fig.get_layout_engine() is not None else "tight", format=format)
    finally:
        pyplot().close(fig)
    return buffer.getvalue()


def save_figure(fig, path: str | os.PathLike) -> None:
    """Draw the figure (:func:`figure_bytes`, in the format of the file's extension) and close it; write it
    atomically (temporary file, then rename; nothing is left behind on failure)."""
    from gfnav.io import atomic_write

    path = Path(path)
    data = figure_bytes(fig, path.suffix.lstrip(".") or "png")
    with atomic_write(path, "wb") as handle:
        handle.write(data)
