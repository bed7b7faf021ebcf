"""The figure of ``gfnav noise``: Allan deviations with their fitted noise lines, small multiples of 3 sensors."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from gfnav.allan import AllanDeviation
from gfnav.noise import BIAS_INSTABILITY_FACTOR, NoiseTerms
from gfnav.plots import COLORS, UNITS, Quantity, figure_legend, new_figure, save_figure

__all__ = ["plot_allan"]

#: Sensors per panel (a triad, for arrays of triads such as the MIMU4444's IMUs).
PER_PANEL = 3
ADEV = Quantity("Allan deviation", "mm/s²", 1e3)
_ORDINALS = ("1st", "2nd", "3rd")


def plot_allan(path: str | os.PathLike, ad: AllanDeviation, ids: Sequence[str], terms: Sequence[NoiseTerms],
               title: str) -> None:
    """Allan deviation of every sensor (lines with dots), its white-noise line (dashed, slope −½, over its fit
    range extended to τ = 1 s), random-walk line (dotted) and bias-instability level (× marker); every panel
    also shows the median over all sensors (grey) for comparison."""
    panels = math.ceil(len(ids) / PER_PANEL)
    cols = min(panels, 4)
    rows = math.ceil(panels / cols)
    fig, axes = new_figure(rows, cols, (3.2 * cols + 0.6, 2.7 * rows + 1.2), title, sharex=True, sharey=True)
    f = ADEV.factor
    median = np.median(ad.adev, axis=1) * f
    for p, ax in enumerate(axes.flat):
        members = range(p * PER_PANEL, min((p + 1) * PER_PANEL, len(ids)))
        if not members:
            ax.set_visible(False)
            continue
        ax.loglog(ad.tau, median, color=COLORS["sensors"], lw=3, alpha=0.35, label="median of all sensors")
        for c, j in enumerate(members):
            colour, term = f"C{c}", terms[j]
            ax.loglog(ad.tau, ad.adev[:, j] * f, ".-", color=colour, ms=3,
                      label=f"{_ORDINALS[c]} sensor of the panel's title")
            if term.white_density is not None:
                span = np.array([min(term.white_tau[0], 1.0), max(term.white_tau[1], 1.0)])
                ax.loglog(span, term.white_density / np.sqrt(span) * f, "--", color=colour, lw=0.9,
                          label="white noise N/√τ (fit)")
            if term.random_walk is not None:
                span = np.array(term.random_walk_tau)
                ax.loglog(span, term.random_walk * np.sqrt(span / 3.0) * f, ":", color=colour, lw=1.2,
                          label="random walk K√(τ/3) (fit)")
            tau_b = math.sqrt(term.bias_instability_tau[0] * term.bias_instability_tau[1])
            ax.plot(tau_b, term.bias_instability * BIAS_INSTABILITY_FACTOR * f, "x", color=colour, ms=7, mew=1.5,
                    label="0.664 B (flat minimum or bound)")
        ax.set_title(", ".join(ids[j] for j in members))
        if p % cols == 0:
            ax.set_ylabel(ADEV.axis())
        if p // cols == rows - 1 or p + cols >= panels:
            ax.set_xlabel(UNITS["time"].axis("averaging time τ"))
            ax.xaxis.set_tick_params(labelbottom=True)
    figure_legend(fig, ncols=3)
    save_figure(fig, path)
