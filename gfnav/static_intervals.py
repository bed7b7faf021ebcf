"""Static intervals of a log, found from the accelerometer outputs alone (no gyroscopes: gfnav is gyro-free).

A sample is static when every window of ``window_s`` seconds that contains it is quiet (so a rest loses up to one
window at each end: the slow start of a move hides in the noise of a window that covers the rest as well). A window
is quiet when its outputs vary no more than their noise: the window variances of all sensors, each over its noise
variance, average to a value the χ² distribution of white noise allows. ``false_alarm_rate`` is the number of rests
per hour that the test may break in two by chance (one test per sample, Bonferroni: each window's probability is
rate·dt / 3600 s). The noise of each sensor is given, or taken from the quietest windows of the log itself (the
``quiet_fraction`` of windows with the smallest variance, corrected for the bias of choosing them), so a log needs at
least that share of rest; the σ returned are then measured over the rests found. A log with no rest whose motion
varies as evenly as noise (a steady rotation, a periodic shake) is taken for rest: give ``noise_sigma`` then.

Used by the static calibration (the poses), the noise identification (where Allan deviations are computed) and
zero-velocity aiding.

Example:

>>> import numpy as np
>>> from gfnav.static_intervals import find_static_intervals
>>> rng = np.random.default_rng(0)
>>> t = np.arange(0, 30, 0.01)
>>> y = 0.01 * rng.standard_normal((len(t), 3)) + np.where(np.abs(t - 15) < 1, np.sin(t), 0.0)[:, None]
>>> static = find_static_intervals(t, y)
>>> static.count, [round(float(t[i]), 1) for i in static.start]
(2, [0.0, 17.0])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StaticIntervals", "find_static_intervals"]


@dataclass(frozen=True)
class StaticIntervals:
    """Static intervals as sample ranges ``start[i] <= k < stop[i]`` of a log, in time order.

    ``noise_sigma`` (N,) is the per-sample noise σ of each sensor (m/s²) the test used (given or estimated).
    """

    start: np.ndarray
    stop: np.ndarray
    noise_sigma: np.ndarray

    @property
    def count(self) -> int:
        return len(self.start)

    def slices(self) -> list[slice]:
        """One slice of the log's samples per interval."""
        return [slice(int(a), int(b)) for a, b in zip(self.start, self.stop)]

    def means(self, y: np.ndarray) -> np.ndarray:
        """Mean output of every sensor in every interval, (count, N)."""
        return np.array([y[s].mean(axis=0) for s in self.slices()]).reshape(self.count, y.shape[1])

    def mask(self, samples: int) -> np.ndarray:
        """(samples,) bool: True inside a static interval."""
        inside = np.zeros(samples, dtype=bool)
        for s in self.slices():
            inside[s] = True
        return inside


def _window_variances(y: np.ndarray, window: int) -> np.ndarray:
    """Variance of each sensor over every window of ``window`` consecutive samples, (T − window + 1, N).

    Running sums of the outputs less their first value (so the sums stay small and exact enough for hours of log).
    """
    centred = y - y[0]
    zero = np.zeros((1, y.shape[1]))
    s1 = np.concatenate([zero, np.cumsum(centred, axis=0)])
    s2 = np.concatenate([zero, np.cumsum(centred**2, axis=0)])
    m1 = (s1[window:] - s1[:-window]) / window
    m2 = (s2[window:] - s2[:-window]) / window
    return np.maximum(m2 - m1**2, 0.0) * window / (window - 1)


def find_static_intervals(t: np.ndarray, y: np.ndarray, *, window_s: float = 1.0, min_duration_s: float = 2.0,
                          noise_sigma: np.ndarray | None = None, false_alarm_rate: float = 0.1,
                          quiet_fraction: float = 0.1) -> StaticIntervals:
    """The static intervals of a log (times ``t`` (T,) s, outputs ``y`` (T, N) m/s²).

    An interval is a run of static windows; it is kept when it lasts at least ``min_duration_s``. Without
    ``noise_sigma`` (N,), each sensor's noise is estimated from the ``quiet_fraction`` of its quietest windows.
    """
    from scipy.special import chdtri  # χ² quantile from the upper tail: chdtri(k, p) = χ²_{1−p}(k)

    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    dt = float(np.median(np.diff(t)))
    window = max(int(round(window_s / dt)), 2)
    if len(t) < window:
        return StaticIntervals(np.zeros(0, int), np.zeros(0, int), np.full(y.shape[1], np.nan))
    variances = _window_variances(y, window)
    dof = window - 1
    if noise_sigma is None:
        # The q-quantile of a noise variance is σ²·χ²_q(dof)/dof: undo that to estimate σ² from the quiet windows.
        quiet = np.quantile(variances, quiet_fraction, axis=0)
        noise_var = quiet * dof / chdtri(dof, 1.0 - quiet_fraction)
    else:
        noise_var = np.broadcast_to(np.asarray(noise_sigma, dtype=float) ** 2, (y.shape[1],))
    ratio = (variances / np.maximum(noise_var, np.finfo(float).tiny)).mean(axis=1)
    n_dof = dof * y.shape[1]
    quiet_window = ratio <= chdtri(n_dof, false_alarm_rate * dt / 3600.0) / n_dof
    # A run of quiet window starts a..b: the samples a + window − 1 .. b lie in quiet windows only (at the ends of
    # the log, where no other window contains them, the samples before a + window − 1 or after b too).
    edges = np.diff(np.concatenate([[0], quiet_window.astype(np.int8), [0]]))
    first, last = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    start = np.where(first == 0, 0, first + window - 1)
    stop = np.where(last == len(quiet_window) - 1, len(t), last + 1)
    start, stop = start[stop > start], stop[stop > start]
    keep = (t[stop - 1] - t[start]) >= min_duration_s
    start, stop = start[keep], stop[keep]
    if noise_sigma is None and len(start):
        # The noise, now from every window inside the rests (the quiet-window estimate served the test only).
        inside = np.concatenate([np.arange(a, b - window + 1) for a, b in zip(start, stop)])
        if len(inside):
            noise_var = variances[inside].mean(axis=0)
    return StaticIntervals(start, stop, np.sqrt(noise_var))
