"""When the filter does what over a log: its covariance epochs, stretch ends and aiding updates per sample.

The schedule is built from the log's sample times chunk by chunk (:class:`ScheduleBuilder`), keeping only what it
needs of them, so a long log's times are never held at once; a whole log is one chunk (:func:`event_schedule`).
The rules, with h the log's sample interval (:func:`gfnav.validation.sample_interval`):

* an aiding value at time s goes to its nearest sample (the earlier one on a tie) when s lies in
  [t_first − h/2, t_last + h/2], and counts as unused otherwise;
* a zero-velocity interval [t0, t1] updates at the times t0 + k·interval < t1 + 10⁻¹² (k = 0, 1, …,
  ``aiding.zupt_interval``), each on the sample that the linear interpolation of the sample index at that time
  rounds to, kept where that sample lies in [t0 − h/2, t1 + h/2]; with an interval below h every sample within h/2
  of [t0, the last such time] is one; an interval that gets no sample counts as unused.  Each ZUPT sample gets a
  zero-velocity update, and a zero-rate update with ``aiding.zero_rate``;
* covariance epochs every ``numerics.covariance_interval`` (a whole number of samples), stretch ends every
  ``numerics.reset_interval`` and at every aiding sample; with a ``screening`` every sample where a fault's action
  starts or stops ends a stretch, and inside an exclusion every sample is an epoch and each covariance interval's
  step ends a stretch (the excluded sensor's error moves as fast as its output: its estimate is fed back often,
  keeping the nominal close and the error state small).

Example
-------
>>> import numpy as np
>>> from gfnav.filter.config import load_filter_config
>>> from gfnav.filter.measurements import AidingSeries
>>> fixes = AidingSeries("position", np.array([0.5004, 0.9]), np.zeros((2, 3)), np.ones(2))
>>> builder = ScheduleBuilder(load_filter_config(None), [fixes])
>>> for part in np.split(np.arange(1001) / 1000.0, [300, 700]):
...     builder.add(part)
>>> schedule = builder.finish()
>>> sorted(schedule.updates), schedule.n, schedule.epochs[:3]
([500, 900], 1001, array([ 0, 10, 20]))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gfnav.faults import Screening
from gfnav.filter.config import FilterConfig
from gfnav.filter.measurements import AidingSeries
from gfnav.validation import SAMPLE_INTERVAL_SPAN, sample_interval

__all__ = ["Schedule", "ScheduleBuilder", "event_schedule"]

#: Tolerance (s) on a ZUPT interval's end time t1 for its last update time.
ZUPT_END_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Schedule:
    """When the filter does what over a log of ``n`` samples at step ``h`` (s): the sample indices of the covariance
    epochs and of the stretch ends, the aiding updates per sample (sample → [(kind, value, σ, dt)]) and the number of
    aiding values not used (see the module docstring)."""

    n: int
    h: float
    epochs: np.ndarray
    ends: np.ndarray
    updates: dict
    unused: int


class ScheduleBuilder:
    """The :class:`Schedule` of a log whose sample times come in chunks (:meth:`add`, in order), for the
    configuration's intervals, the aiding series ``aiding`` (each with increasing times) and the zero-velocity
    intervals ``zupts`` (K, 2) s (increasing, not overlapping).  It holds the aiding values' samples and the ZUPT
    samples, and the first chunks' times only until they give the sample interval."""

    def __init__(self, cfg: FilterConfig, aiding: list[AidingSeries] = (), zupts: np.ndarray | None = None):
        self.cfg, self.aiding = cfg, list(aiding)
        self.zupts = np.zeros((0, 2)) if zupts is None else np.asarray(zupts, dtype=float).reshape(-1, 2)
        self.n = 0  # samples added so far
        self.h: float | None = None
        self.t_first: float | None = None
        self.t_last: float | None = None  # of the samples added so far
        self._placed, self._placed_last = 0, None  # samples placed so far, the last one's time
        self._pending: list[np.ndarray] = []  # times held until they give h
        self._done = [0] * len(self.aiding)  # per series: values placed so far
        self._near: list[list] = [[] for _ in self.aiding]  # per series: (samples, their times) of its values placed
        self._zupt_samples: list[list[np.ndarray]] = [[] for _ in range(len(self.zupts))]  # per interval

    def add(self, t: np.ndarray) -> None:
        """The next chunk's sample times (S,) s."""
        t = np.asarray(t, dtype=float)
        if not len(t):
            return
        if self.t_first is None:
            self.t_first = float(t[0])
        self.n += len(t)
        self.t_last = float(t[-1])
        if self.h is not None:
            self._place(t)
            return
        self._pending.append(t)
        if sum(len(p) for p in self._pending) > SAMPLE_INTERVAL_SPAN:
            self._release()

    def finish(self, screening: Screening | None = None) -> Schedule:
        """The schedule, after the last chunk; ``screening`` the log's faults (their samples end stretches)."""
        self._release()
        if self.n == 0:
            raise ValueError("a schedule needs at least one sample")
        h, n, cfg = self.h, self.n, self.cfg
        updates: dict[int, list] = {}
        unused = 0
        for series, done, parts in zip(self.aiding, self._done, self._near):
            beyond = len(series.t) - done  # after the last sample: on it
            near = np.concatenate([*(k for k, _ in parts), np.full(beyond, n - 1, dtype=int)])
            t_near = np.concatenate([*(tk for _, tk in parts), np.full(beyond, self.t_last)])
            inside = (series.t >= self.t_first - h / 2) & (series.t <= self.t_last + h / 2)
            unused += int(np.sum(~inside))
            for k in np.flatnonzero(inside):
                updates.setdefault(int(near[k]), []).append((series.kind, series.values[k], float(series.sigma[k]),
                                                             float(series.t[k] - t_near[k])))
        for i, samples in enumerate(self._zupt_samples):
            samples = self._beyond_last(i, samples)
            unused += int(len(samples) == 0)
            for k in samples:
                lst = updates.setdefault(int(k), [])
                lst.append(("zero_velocity", np.zeros(3), cfg.aiding_zupt_velocity_sigma, 0.0))
                if cfg.aiding_zero_rate:
                    lst.append(("zero_rate", np.zeros(3), cfg.aiding_zupt_rate_sigma, 0.0))
        step = max(1, int(round(cfg.numerics_covariance_interval / h)))
        reset = max(step, int(round(cfg.numerics_reset_interval / h)))
        ends = np.union1d(np.arange(reset, n - 1, reset), [k for k in updates if k > 0])
        exclusions = screening.exclusions if screening is not None else ()
        if screening is not None:
            ends = np.union1d(ends, [k for k in screening.action_samples() if 0 < k < n - 1])
        for ex in exclusions:
            ends = np.union1d(ends, np.arange(ex.start, min(ex.stop, n - 1), step))
        ends = np.union1d(ends, [n - 1]).astype(int)
        dense = [np.arange(ex.start, min(ex.stop, n)) for ex in exclusions]
        epochs = np.union1d(np.arange(0, n, step), np.concatenate([ends, *dense])).astype(int)
        return Schedule(n, h, epochs, ends, updates, unused)

    # ---- placing the chunks' samples
    def _release(self) -> None:
        """Place the held times, once they (or the whole log) give the sample interval."""
        if not self._pending:
            return
        t = np.concatenate(self._pending)
        self._pending = []
        self.h = sample_interval(t)
        self._place(t)

    def _place(self, t: np.ndarray) -> None:
        """Place the aiding values and ZUPT times up to the chunk's last sample time: the chunk is the samples
        after those placed so far, at times t (S,)."""
        first = self._placed == 0
        ext = t if first else np.concatenate([[self._placed_last], t])  # with the sample before the chunk
        base = self._placed if first else self._placed - 1
        for i, series in enumerate(self.aiding):
            done, stop = self._done[i], int(np.searchsorted(series.t, t[-1], side="right"))
            if stop > done:
                s = series.t[done:stop]  # after the sample before the chunk: j ≥ 1 but before the log's first sample
                j = np.searchsorted(ext, s)
                before = np.maximum(j - 1, 0)
                near = np.where((j == 0) | (np.abs(s - ext[before]) <= np.abs(s - ext[j])), before, j)
                self._near[i].append((base + near, ext[near]))
                self._done[i] = stop
        self._place_zupts(ext, base, first)
        self._placed += len(t)
        self._placed_last = float(t[-1])

    def _place_zupts(self, ext: np.ndarray, base: int, first: bool) -> None:
        """The ZUPT samples among ``ext`` (the chunk's times, after the sample before it unless ``first``; global
        index of ext[0] ``base``): the update times in (ext[0], ext[-1]] (up to ext[-1] in the first chunk)."""
        h, interval = self.h, self.cfg.aiding_zupt_interval
        z0, z1 = self.zupts[:, 0], self.zupts[:, 1]
        near_chunk = (z0 - h / 2 <= ext[-1]) & (z1 + h / 2 + ZUPT_END_TOLERANCE >= ext[0])
        own = ext if first else ext[1:]  # the chunk's own samples
        for i in np.flatnonzero(near_chunk):
            t0, t1 = float(z0[i]), float(z1[i])
            if interval < h:  # denser than the samples: every sample within h/2 of [t0, the last update time]
                t_end = t0 + math.floor((t1 + ZUPT_END_TOLERANCE - t0) / interval) * interval
                idx = base + (not first) + np.flatnonzero((own >= t0 - h / 2) & (own <= t1 + h / 2)
                                                          & (own <= t_end + h / 2))
            else:
                k0 = max(0, math.floor((ext[0] - t0) / interval) - 1)
                k1 = math.floor((ext[-1] - t0) / interval) + 1
                if k1 < k0:
                    continue
                times = t0 + np.arange(k0, k1 + 1) * interval
                times = times[((times > ext[0]) | first) & (times <= ext[-1]) & (times < t1 + ZUPT_END_TOLERANCE)]
                idx = np.unique(np.round(np.interp(times, ext, np.arange(base, base + len(ext)))).astype(int))
                idx = idx[(ext[idx - base] >= t0 - h / 2) & (ext[idx - base] <= t1 + h / 2)]
            self._add_zupt_samples(i, idx)

    def _add_zupt_samples(self, i: int, idx: np.ndarray) -> None:
        """ZUPT interval i's samples ``idx`` (increasing), but those it has already (the sample before a chunk)."""
        kept = self._zupt_samples[i]
        if kept and len(idx):
            idx = idx[idx > kept[-1][-1]]
        if len(idx):
            kept.append(idx)

    def _beyond_last(self, i: int, kept: list) -> np.ndarray:
        """ZUPT interval i's samples, with the last sample when an update time lies after it (before t1)."""
        t0, t1 = (float(v) for v in self.zupts[i])
        h, interval, n = self.h, self.cfg.aiding_zupt_interval, self.n
        samples = np.concatenate(kept) if kept else np.zeros(0, dtype=int)
        if interval < h or not t0 - h / 2 <= self.t_last <= t1 + h / 2 or (len(samples) and samples[-1] == n - 1):
            return samples
        k = max(0, math.floor((self.t_last - t0) / interval) - 1) + np.arange(4)
        times = t0 + k * interval
        after = times[times > self.t_last]
        if len(after) and after[0] < t1 + ZUPT_END_TOLERANCE:
            samples = np.append(samples, n - 1)
        return samples


def event_schedule(t: np.ndarray, cfg: FilterConfig, aiding: list[AidingSeries] = (), zupts: np.ndarray | None = None,
                   screening: Screening | None = None) -> Schedule:
    """The :class:`Schedule` of a log with sample times t (T,) s: one chunk of :class:`ScheduleBuilder`."""
    builder = ScheduleBuilder(cfg, aiding, zupts)
    builder.add(t)
    return builder.finish(screening)
