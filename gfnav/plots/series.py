"""Vector time series: one panel per component, one line per labelled series."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from gfnav.plots import UNITS, figure_legend, new_figure, save_figure

__all__ = ["plot_axes_series"]


def plot_axes_series(path: str | os.PathLike, t: np.ndarray, series: Mapping[str, np.ndarray], quantity: str,
                     title: str, text: str | None = None, components: Sequence[str] = ("x", "y", "z"),
                     styles: Mapping[str, Mapping] | None = None) -> None:
    """Series (T, C) in SI units on times ``t`` (s), shown in the unit of ``UNITS[quantity]``.

    ``text`` names the plotted quantity on the y axes (default: the quantity's label); ``styles``
    gives matplotlib line keywords per series label; series are drawn in the order given.
    """
    unit = UNITS[quantity]
    fig, axes = new_figure(len(components), 1, (8.0, 2.0 * len(components) + 1.2), title, sharex=True)
    for k, (name, ax) in enumerate(zip(components, axes[:, 0])):
        for label, values in series.items():
            ax.plot(t, np.asarray(values)[:, k] * unit.factor, label=label, **(styles or {}).get(label, {}))
        ax.set(title=f"{name} {text or unit.label}", ylabel=unit.axis(text))
    axes[-1, 0].set_xlabel(UNITS["time"].axis())
    figure_legend(fig)
    save_figure(fig, path)
