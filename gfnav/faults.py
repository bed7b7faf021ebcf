"""Single-sensor faults at the output level: what a fault is, how one is injected, and the screening of outputs.

A **fault** (:class:`Fault`) is one sensor's output going wrong from ``t_onset``: a *step* (a bias jump),
*stuck* (the output holds a value), a *spike* (one outlying sample) or *saturation* (outputs at or beyond
the sensor's range).  :func:`inject_fault` puts one into simulated outputs (the truth side; the simulator's
``saturation`` is the truth side of a range).  :func:`screen_outputs` finds them per sensor, from that
sensor's own samples, before any solver sees the outputs: at a high sample rate the motion changes an
output by far less than its noise from one sample to the next, so a jump, a lost noise or an outlier
shows in the sensor's own series and names the sensor at once (no redundancy is needed, which the square
arrays paper10 and triad12 do not have).

**Tests** (σ = the configured white-noise σ per sample, h the sample step; the thresholds follow from
``faults.false_alarm_rate``, false alarms per hour of log, shared equally by the stuck, spike and step
tests — on an array with spare sensors the parity test takes half of the step share — and spread over every
test one of them makes, so a fault-free log of an hour raises a false alarm with about that probability when the
noise is as configured):

* *stuck* — in windows of ``faults.stuck_window`` s, the W independent differences dⱼ = y₂ⱼ₊₁ − y₂ⱼ of
  a working sensor have Σdⱼ²/(2σ²) ≥ χ²_W (the motion only adds); a window below the lower χ²_W quantile
  shows less noise than the sensor has: stuck (or ``noise_density`` overstated by more than the ratio of
  that quantile to W, about 2× in variance at the defaults).  When more than half of the sensors look stuck
  throughout, the configured noise is what is wrong (single faults are what the tests are for): the stuck test is
  not made and ``Screening.noise_ratio`` holds the array's noise over the configured one.  Onset: the first sample
  equal to its predecessor in the run of unchanged outputs that reaches the window, else the window's start.
* *spike* — the sample's distance from the mean of its neighbours, zᵢ = (yᵢ − (yᵢ₋₁ + yᵢ₊₁)/2)/(σ√1.5),
  above the two-sided normal quantile, larger than both neighbours' |z| (a spike shifts theirs by half),
  and the neighbours consistent with each other (|yᵢ₊₁ − yᵢ₋₁| below the same quantile of σ√2; a step
  fails this).  Valid while the motion's curvature ÿh²/2 is well below σ (at 1 kHz by orders of magnitude).
* *step* — after the spikes are replaced, a jump yᵢ − yᵢ₋₁ less the local trend (the mean of the 20
  neighbouring differences) above the two-sided normal quantile of σ√2 and the largest within ±10 samples (a
  step's jump enters its neighbours' trends by 1/20): steps larger than about 7σ√2
  (0.15 m/s² at the defaults); the size is that jump.  Valid while the motion's change per sample ẏh
  stays below σ away from its local trend.

Where that does not hold, the thresholds would not mean what they say, and the test is not made, for every sensor:
in every block of ``VALIDITY_BLOCK`` s (at least ``VALIDITY_SAMPLES`` samples) where the 90th percentile of one
sensor's |statistic| (z, standard normal for noise alone) is above twice its noise-only value 1.645, and in the
blocks next to it (a move's slow start and end). That is where the outputs change faster from sample to sample
than the configured noise allows: a fast move for the sample rate (a hand move at 62.5 Hz, which the step test's
20-sample trend cannot follow), or ``noise_density`` too small throughout. The motion is the body's: a sensor whose
axis sees little of a move (or of the knock when the array is set down) would otherwise test a sample the others
show moving. A fault's few samples (a spike moves three values of the spike statistic, a step one of the step
statistic) stay above that percentile; a move of a tenth of the block does not. With white noise alone no block of
32 samples in 37 497 went above the limit. A jolt too short to move a block's percentile (the knock when the array
is set down) moves several sensors at once: a sample where at least two other sensors' statistics also exceed
their thresholds within ±1 sample (``JOLT_SENSORS``) is not a fault either (three real faults at once are then
missed). ``Screening.untested`` lists the sensors with such samples
and ``Screening.untested_s`` the seconds of log without one of the two tests, per sensor.
* *saturation* — |y| ≥ ``sensors.range`` (0: no range): one fault per span of consecutive samples.

**In chunks** (:func:`screen_chunks`; :func:`screen_outputs` is the whole log as one chunk): every statistic is a
function of a few samples around its own (a spike ±1, a step ±10 and the 21-sample trend, the validity blocks and
their neighbours, a jolt ±1, the parity test 2W, the stuck windows counted from the log's first sample, the 5 s
before an exclusion), so each test decides as far as the samples it needs have come and keeps only those; sums run
in the same order whatever the chunking (running sums carried over, sums over sensors and pairs accumulated in
turn), so the result is the same for every chunking, bit for bit.  The stuck test's decision that the configured
noise is wrong takes the median window energy over the whole log: the energies (one per window and sensor) are kept
and it is made at the end, as are the stops of the stuck exclusions (the log's end).  :class:`Screening` then holds
what was found, not the outputs: :meth:`Screening.screened` and :meth:`Screening.without_jumps` apply it to any
chunk.

Where the array has spare sensors (more than the terms it solves for, e.g. a 24-sensor MIMU layout), steps too
small for one sample are found in its **parity space**: with the whitened outputs ỹ = y/σ and Π the projector on the
complement of the design's columns, ρ = Π ỹ holds no motion; the mean of ρ over ``PARITY_WINDOW`` s less its mean
over the window before, d, has covariance (2/W) Π, and a step Δ of sensor k moves it by Π eₖ Δ/σₖ.  The GLR of a
step of sensor k is dₖ²/((2/W) Πₖₖ) (χ²₁ without one), the sensor the largest (by Cauchy–Schwarz the true one
unless two have parallel columns of Π), the size σₖ dₖ/Πₖₖ with variance σₖ² (2/W)/Πₖₖ, the onset the peak over
±W.  Sensors with parallel columns (``Fault.alike``: a triad at the centre and one on an arm both see f along an
axis) look alike here but not to the filter's rate dynamics: the bias of each is re-opened by the step it would be
(mean unchanged, variance its size² plus its variance) and the filter tells them apart.  Constant biases leave d
at zero; misalignment and scale errors move it by their share of the output's change over W, which is why W is
short.  A step is one sensor's: what remains of
|d|²/(2/W) after the best sensor's GLR is χ² with one degree of freedom fewer than the parity space, and a step is
taken only where that remainder is below its ``SINGLE_FAULT_PROBABILITY`` quantile. On the real MIMU4444 logs a knock
(the array set down) moves the parity of many sensors at once — the model does not fit a jolt seen by IMUs sampled
at slightly different times — and was otherwise taken for steps of up to 7 m/s².

An array without redundancy (paper10, triad12) can lose one sensor at a time (measured, ``gfnav experiment
faults``): faults whose exclusions overlap exclusions of more other sensors than the array has spare are marked not
handled (the run's health fails: several sensors saturated at once left σ too small in about 6 % of such runs).

Actions: a spike is replaced by the mean of its neighbours (``"flagged"``); a step re-opens the sensor's
bias (:class:`BiasJump`: the estimate moves by the jump, its variance grows by 4σ², twice the jump's noise
variance; ``"bias re-estimated"``); a stuck output from its onset to the end, and a saturated span, are
*excluded* (:class:`Exclusion`): the filter lets that sensor's error follow a random walk as fast as its
output moves (:func:`exclusion_psd`), predicts it as a ramp from its estimate's last change
(:mod:`gfnav.filter.runner`) and updates at every sample there, so what the sensor no longer measures is
taken, sample by sample, from the rate state and the other sensors.  (The error of a stuck output,
y_stuck − y(t), is a ramp at about the rate the body turns gravity across the axis, |ω| g.  Measured on
the 60 s manoeuvre, ``paper10`` with m8 stuck: a random walk alone, with 10 ms intervals, lost the rate
(position RMSE 33 m against 0.97 m without the fault); at every sample it kept it (1.2 m) but was
overconfident — attitude ANEES after the fault 3.6 against 1.6 for the same sensor excluded while healthy
(4 runs), and the truth-linearised oracle the same, so a model error, not the linearisation: the ramp's
effect inside each interval is systematic, and a walk has none.  With the ramp predicted, 1.6.)

Example
-------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> t = np.arange(20000) / 1000.0
>>> y = rng.normal(0.0, 0.016, (20000, 3))
>>> y = inject_fault(t, y, Fault("s2", "stuck", 12.0), ("s1", "s2", "s3"))
>>> found = screen_outputs(t, y, np.full(3, 0.016), ("s1", "s2", "s3"), 0.1)
>>> [(f.sensor, f.kind, f.t_onset, round(f.t_detect, 1)) for f in found.faults]
[('s2', 'stuck', 12.0, 12.2)]
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from typing import ClassVar

import numpy as np

from gfnav.validation import sample_interval

__all__ = [
    "DETECTORS",
    "FAULT_KINDS",
    "BiasJump",
    "Exclusion",
    "Fault",
    "FaultInjection",
    "Replacement",
    "Screening",
    "exclusion_psd",
    "inject_fault",
    "per_test_probability",
    "screen_chunks",
    "screen_outputs",
]

#: Block (s, and at least samples) over which the validity of the spike and step tests is judged.
VALIDITY_BLOCK, VALIDITY_SAMPLES = 0.1, 32
#: A jolt of the body moves at least this many sensors' statistics over their thresholds at once (two sensors with
#: faults at one sample do happen when faults are dense, e.g. ten spikes in a few seconds).
JOLT_SENSORS = 3
#: Probability that a true single-sensor step is refused by the parity test's check that one sensor explains it.
SINGLE_FAULT_PROBABILITY = 1e-3
#: Window (s) of the parity step test: the mean parity residual over it against the one before.
PARITY_WINDOW = 0.05
#: The fault kinds, in the order of ``summary.json → faults[].kind``.
FAULT_KINDS = ("step", "stuck", "spike", "saturation")
#: The tests that share the false-alarm rate (saturation is not a statistical test).
DETECTORS = ("step", "stuck", "spike")


@dataclass(frozen=True)
class Fault:
    """One fault of one sensor: id, kind (:data:`FAULT_KINDS`), onset and detection times (s), size (a step's
    m/s², a spike's, a stuck output's held value), the action taken (``"excluded"``, ``"bias re-estimated"``,
    ``"flagged"``; empty when only injected) and whether it was handled."""

    sensor: str
    kind: str
    t_onset: float
    t_detect: float | None = None
    size: float = 0.0
    action: str = ""
    handled: bool = True
    alike: tuple[str, ...] = ()  # other sensors the test cannot tell from this one (their biases re-opened too)

    def as_dict(self) -> dict:
        """The ``summary.json → faults`` entry."""
        return asdict(self)


@dataclass(frozen=True)
class Exclusion:
    """Sensor ``sensor`` (index) not measuring from sample ``start`` to ``stop`` (exclusive): its error follows a
    random walk of PSD ``psd`` (m/s²)²/s there, and the filter updates at every sample."""

    sensor: int
    start: int
    stop: int
    psd: float


@dataclass(frozen=True)
class BiasJump:
    """Sensor ``sensor`` (index) jumps at sample ``sample`` by ``size`` m/s², known to a variance ``variance``."""

    sensor: int
    sample: int
    size: float
    variance: float


@dataclass(frozen=True)
class Replacement:
    """Sample ``sample`` of sensor ``sensor`` (index) replaced by ``value`` m/s² (a spike: the mean of its
    neighbours)."""

    sample: int
    sensor: int
    value: float


@dataclass
class Screening:
    """What :func:`screen_chunks` found: the faults, what the filter does about them (bias jumps, exclusions) and the
    spikes' replacements, which :meth:`screened` and :meth:`without_jumps` apply to any chunk of the log."""

    faults: list[Fault] = field(default_factory=list)
    jumps: list[BiasJump] = field(default_factory=list)
    exclusions: list[Exclusion] = field(default_factory=list)
    untested: list[str] = field(default_factory=list)  # sensors whose spike and step tests did not apply somewhere
    untested_s: dict[str, float] = field(default_factory=dict)  # for those, the seconds of log without the tests
    noise_ratio: float | None = None  # set when the stuck test was not made: the array's noise / the configured
    replacements: list[Replacement] = field(default_factory=list)  # in sample order
    outputs: np.ndarray | None = None  # the whole log screened, for callers that hold it (:func:`screen_outputs`)

    def screened(self, start: int, y: np.ndarray) -> np.ndarray:
        """A copy of the outputs y (n, N) of samples ``start`` … start + n − 1 with the spikes among them replaced."""
        out = np.array(y, dtype=float)
        first = bisect.bisect_left(self.replacements, start, key=lambda r: r.sample)
        for r in self.replacements[first:bisect.bisect_left(self.replacements, start + len(out),
                                                               key=lambda r: r.sample)]:
            out[r.sample - start, r.sensor] = r.value
        return out

    def without_jumps(self, start: int, y: np.ndarray) -> np.ndarray:
        """A copy of the :meth:`screened` outputs y (n, N) of samples ``start`` … with every step's jump taken out
        from its sample on (what the open loop, which has no bias states, navigates with)."""
        out = np.array(y, dtype=float)
        for jump in self.jumps:
            if jump.sample < start + len(out):
                out[max(jump.sample - start, 0):, jump.sensor] -= jump.size
        return out

    def action_samples(self) -> list[int]:
        """The samples where the filter must end a stretch: every jump, every exclusion's start and stop."""
        return sorted({j.sample for j in self.jumps} | {e.start for e in self.exclusions}
                      | {e.stop for e in self.exclusions})


def inject_fault(t: np.ndarray, y: np.ndarray, fault: Fault, ids: tuple[str, ...]) -> np.ndarray:
    """A copy of outputs y (T, N) with ``fault`` in sensor ``fault.sensor`` from ``fault.t_onset`` (s): the one-piece
    case of :class:`FaultInjection`.

    step: + ``size`` (m/s²) from the onset; stuck: the last value before the onset held; spike: + ``size`` at
    the sample nearest the onset; saturation: clipped to ± ``size`` (the range, m/s²) from the onset.
    """
    return FaultInjection(fault, ids)(t, y)


class FaultInjection:
    """:func:`inject_fault` into outputs that come piece by piece (consecutive samples of one log, in order): the
    onset is the first sample at or after ``fault.t_onset`` over all pieces, and a stuck output holds the value
    before it, also when that was in an earlier piece."""

    def __init__(self, fault: Fault, ids: tuple[str, ...]):
        if fault.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {fault.kind!r}; known: {FAULT_KINDS}")
        self.fault, self.column = fault, ids.index(fault.sensor)
        self.started = False  # the onset is in an earlier piece
        self.before: float | None = None  # the sensor's last output so far before the onset
        self.held: float | None = None  # stuck: the output held from the onset

    def __call__(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """A copy of the next outputs y (T, N) at times t (T,) s with the fault."""
        out, k, fault = np.array(y, dtype=float), self.column, self.fault
        i0 = 0 if self.started else int(np.searchsorted(t, fault.t_onset))
        if i0 == len(out):  # not yet
            self.before = out[-1, k] if len(out) else self.before
            return out
        if fault.kind == "step":
            out[i0:, k] += fault.size
        elif fault.kind == "stuck":
            if self.held is None:
                self.held = out[i0 - 1, k] if i0 > 0 else out[0, k] if self.before is None else self.before
            out[i0:, k] = self.held
        elif fault.kind == "spike":
            if not self.started:
                out[i0, k] += fault.size
        else:  # saturation
            out[i0:, k] = np.clip(out[i0:, k], -fault.size, fault.size)
        self.started = True
        return out


def per_test_probability(false_alarm_rate: float, tests_per_second: float) -> float:
    """False-alarm probability of one test: one detector's share of ``false_alarm_rate`` (per hour) spread over
    ``tests_per_second`` tests (over sensors and time)."""
    return false_alarm_rate / len(DETECTORS) / 3600.0 / tests_per_second


def exclusion_psd(y: np.ndarray, h: float, sigma: float, base: float = 0.01) -> float:
    """PSD (m/s²)²/s of the random walk an excluded sensor's error follows, from its outputs y (T,) before the
    exclusion at step h (s) with noise σ per sample: ẏ²_max h, so that the walk's increment over one sample is
    as large as the output's fastest change (ẏ_max the largest difference of the output's means over ``base`` s,
    divided by ``base``; at least their noise σ√(2/n)).

    The largest rate and not the RMS one: the error of a stuck output is a ramp, not a walk, and where it runs
    faster than the walk's increments for a while the filter loses it (measured, ``paper10`` m8 stuck on the
    60 s manoeuvre: with the RMS rate's PSD, 0.059, position RMSE 3.1 m and mean centripetal NIS 108; with
    1.03× it, 1.18 m and 5.8; with 5× to 50× it, 1.16–1.17 m and 4.2–4.7 for 5 degrees of freedom).
    """
    n = max(1, int(round(base / h)))
    means = y[: len(y) // n * n].reshape(-1, n).mean(axis=1)
    change = float(np.max(np.abs(np.diff(means)))) if len(means) >= 2 else 0.0
    rate = max(change, sigma * math.sqrt(2.0 / n)) / (n * h)  # m/s³
    return rate**2 * h


def screen_outputs(t: np.ndarray, y: np.ndarray, sigma: np.ndarray, ids: tuple[str, ...], false_alarm_rate: float,
                   output_range: float = 0.0, stuck_window: float = 0.2,
                   design: np.ndarray | None = None) -> Screening:
    """:func:`screen_chunks` of a whole log in memory: outputs y (T, N) at times t (T,), in one chunk, at the sample
    interval :func:`gfnav.validation.sample_interval` gives; ``outputs`` holds y screened (spikes replaced)."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    found = screen_chunks([(0, t, y)], sample_interval(t), sigma, ids, false_alarm_rate, output_range, stuck_window,
                          design)
    found.outputs = found.screened(0, y)
    return found


def screen_chunks(chunks: Iterable[tuple[int, np.ndarray, np.ndarray]], h: float, sigma: np.ndarray,
                  ids: tuple[str, ...], false_alarm_rate: float, output_range: float = 0.0, stuck_window: float = 0.2,
                  design: np.ndarray | None = None) -> Screening:
    """Spikes, steps, stuck outputs and saturation of a log given in ``chunks`` (start sample, times t (n,) s,
    outputs y (n, N) m/s²; in order, any sizes) at sample interval h (s), with noise σ (N,) per sample.

    ``false_alarm_rate`` per hour of log (all detectors); ``output_range`` m/s² (0: none); ``stuck_window`` s,
    also the longest gap inside one saturation span.  An exclusion's PSD comes from the 5 s of outputs before
    it (:func:`exclusion_psd`).  ``design`` (N, m) holds the design-matrix columns of the terms the array solves
    for; its spare sensors (N less its rank) give the parity test for steps (which then shares the step test's
    part of the false-alarm rate with the one-sample test), and the filter takes one excluded sensor's share
    from its rate state (measured), so an exclusion that overlaps exclusions of more other sensors than there
    are spare is a fault not handled.  Without ``design`` no sensor is spare.  The result is the same for every
    chunking of a log; memory holds a chunk, about 5 s of samples and one energy per stuck window and sensor.
    """
    screener = _Screener(h, np.asarray(sigma, dtype=float), tuple(ids), false_alarm_rate, output_range, stuck_window,
                         design)
    for start, t, y in chunks:
        screener.feed(start, np.asarray(t, dtype=float), np.asarray(y, dtype=float))
    return screener.finish()


def _too_many_at_once(excluding: list[tuple[Fault, Exclusion]], spare: int) -> list[Fault]:
    """The faults of the exclusions, each marked not handled where its exclusion overlaps exclusions of more than
    ``spare`` other sensors."""
    out = []
    for fault, ex in excluding:
        others = {o.sensor for _f, o in excluding if o.sensor != ex.sensor and o.start < ex.stop and ex.start < o.stop}
        out.append(replace(fault, handled=False) if len(others) > spare else fault)
    return out


def _alone(exceeds: np.ndarray) -> np.ndarray:
    """(T, N) False where at least :data:`JOLT_SENSORS` − 1 other sensors' statistics also exceed their thresholds
    within ±1 sample: a jolt of the body (the knock when the array is set down), not a fault of one sensor —
    independent faults of that many sensors at one sample are improbable."""
    near = exceeds.copy()
    near[1:] |= exceeds[:-1]
    near[:-1] |= exceeds[1:]
    others = near.sum(axis=1, keepdims=True) - near
    return others < JOLT_SENSORS - 1


class _Validity:
    """The validity blocks of one per-sample statistic |z| (module doc): for each block of ``block`` rows judged so
    far, whether every sensor's 90th percentile is at most twice its noise-only value 1.645."""

    def __init__(self, block: int):
        self.block, self.ok, self.first = block, np.zeros(0, dtype=bool), 0  # ok[b − first] for block b
        self.decided = 0  # blocks whose rows are decided

    @property
    def judged(self) -> int:
        return self.first + len(self.ok)

    def judge(self, a: np.ndarray, last: bool) -> None:
        """Judge the blocks of rows a (|z|, from the first row not judged); ``last``: a ends the statistic, and a
        short last block is judged alone."""
        whole = len(a) // self.block * self.block
        quantiles = [np.quantile(a[:whole].reshape(-1, self.block, a.shape[1]), 0.9, axis=1)] if whole else []
        if last and whole < len(a):
            quantiles.append(np.quantile(a[whole:], 0.9, axis=0, keepdims=True))
        if quantiles:
            self.ok = np.concatenate([self.ok, (np.concatenate(quantiles) <= 2.0 * 1.645).all(axis=1)])

    def fine(self, lo: int, hi: int) -> np.ndarray:
        """(hi − lo, 1) for rows lo … hi − 1: their block and both its neighbours (those judged) are valid."""
        b0, b1 = lo // self.block, (hi - 1) // self.block + 1
        ok = self.ok[max(b0 - 1, self.first) - self.first:min(b1 + 1, self.judged) - self.first]
        fine = ok.copy()  # the motion is the body's: where one sensor shows it, every sensor's test is off
        fine[1:] &= ok[:-1]
        fine[:-1] &= ok[1:]
        fine = fine[b0 - max(b0 - 1, self.first):][:b1 - b0]
        return fine[np.arange(lo, hi) // self.block - b0, None]

    def forget(self, block: int) -> None:
        """Drop the blocks before ``block``."""
        if block > self.first:
            self.ok, self.first = self.ok[block - self.first:], block


class _Screener:
    """:func:`screen_chunks` between chunks.  The samples the tests still need are kept from global sample ``first``
    on (``rows``); every test decides as far as the samples it needs are known (``end``: the log is complete) in
    this order — spikes, steps (on the outputs with spikes replaced), parity (with the steps taken out), stuck
    windows, saturation spans — and keeps what it found and what it will need again, nothing else."""

    #: The per-sample rows kept: name → dtype, and whether there is one column per sensor.
    _ROWS: ClassVar[dict[str, tuple[type, bool]]] = {
        "t": (float, False), "y": (float, True), "saturated": (bool, True), "screened": (float, True),
        "spike_z": (float, True), "spike_tested": (bool, True), "jump": (float, True), "step_z": (float, True),
        "step_tested": (bool, True), "parity_sum": (float, True), "parity_d": (float, True),
        "parity_worst": (float, False), "parity_best": (int, False), "parity_single": (bool, False)}

    def __init__(self, h: float, sigma: np.ndarray, ids: tuple[str, ...], rate: float, output_range: float,
                 stuck_window: float, design: np.ndarray | None):
        from scipy.special import chdtri, ndtri

        n = len(ids)
        self.h, self.sigma, self.ids, self.n, self.range = h, sigma, ids, n, output_range
        self.spare = design.shape[0] - int(np.linalg.matrix_rank(design)) if design is not None else 0
        self.before = int(round(5.0 / h))  # samples before an exclusion that give its PSD
        self.gap = max(1, int(round(stuck_window / h)))  # samples: the longest gap inside a saturation span
        block = max(VALIDITY_SAMPLES, int(round(VALIDITY_BLOCK / h)))
        self.spike_limit = -ndtri(0.5 * per_test_probability(rate, n / h))
        self.step_limit = -ndtri(0.5 * per_test_probability(rate / (2 if self.spare else 1), n / h))
        self.pairs = max(2, int(round(stuck_window / h / 2)))
        self.stuck_low = chdtri(self.pairs, 1.0 - per_test_probability(rate, n / (2 * self.pairs * h)))
        if self.spare:
            self.w = max(2, int(round(PARITY_WINDOW / h)))
            basis, _ = np.linalg.qr(design / sigma[:, None])
            self.proj = np.eye(n) - basis @ basis.T  # Π: whitened outputs → parity residual
            self.share = np.diag(self.proj)  # 0 for a sensor the solution needs whole: no parity test for it
            self.cos = self.proj / np.sqrt(np.maximum(np.outer(self.share, self.share), 1e-300))
            self.parity_limit = chdtri(1, per_test_probability(rate / 2, n / h))
            self.single_limit = chdtri(self.spare - 1, SINGLE_FAULT_PROBABILITY) if self.spare > 1 else np.inf
            self.parity_carry = np.zeros(n)  # the parity residuals' running sum before the first not summed
        self.total = self.first = 0
        self.rows = {name: np.zeros((0, n) if wide else 0, dtype) for name, (dtype, wide) in self._ROWS.items()
                     if self.spare or not name.startswith("parity")}
        self.spike_valid, self.step_valid = _Validity(block), _Validity(block)
        # how far each test has come: samples (statistics) computed and decided
        self.n_spike_z = self.n_screened = self.n_step_z = self.n_steps = self.n_parity_sum = self.n_parity_d = 0
        self.n_parity = self.n_windows = self.n_saturation = self.n_counted = 0
        # what was found
        self.replacements: list[Replacement] = []
        self.spikes: list[Fault] = []
        self.steps: list[Fault] = []
        self.step_jumps: list[BiasJump] = []
        self.parity: list[Fault] = []
        self.parity_jumps: list[BiasJump] = []
        self.energy: list[np.ndarray] = []  # per stuck window and sensor
        self.stuck: dict[int, tuple[int, float, float, float, float]] = {}  # sensor → onset, its t, t_detect, size, PSD
        self.last_change: dict[int, int] = {}  # sensor → last m < first with screened[m + 1] ≠ screened[m]
        self.held: dict[int, tuple[int, float, float]] = {}  # sensor → onset of a long held run, its PSD and t
        self.saturated_last: dict[int, int] = {}  # sensor → last saturated sample
        self.spans: dict[int, list[list]] = {}  # sensor → saturation spans [start, stop, t, size, PSD]
        self.untested = np.zeros(n, dtype=np.int64)  # samples without the spike or the step test, per sensor

    # ---- the sample buffer
    def _get(self, name: str, lo: int, hi: int) -> np.ndarray:
        return self.rows[name][lo - self.first:hi - self.first]

    def _put(self, name: str, lo: int, values) -> None:
        self.rows[name][lo - self.first:lo - self.first + len(values)] = values

    def feed(self, start: int, t: np.ndarray, y: np.ndarray) -> None:
        """Take the next chunk: samples ``start`` … (times t (n,), outputs y (n, N))."""
        if start != self.total or y.shape != (len(t), self.n):
            raise ValueError(f"chunk at sample {start} with outputs {y.shape}: expected sample {self.total} and "
                             f"({len(t)}, {self.n})")
        saturated = np.abs(y) >= self.range if self.range > 0 else np.zeros(y.shape, dtype=bool)
        given = {"t": t, "y": y, "saturated": saturated}
        for name in self.rows:
            dtype, wide = self._ROWS[name]
            new = given.get(name)
            if new is None:
                new = np.zeros((len(t), self.n) if wide else len(t), dtype)
            self.rows[name] = np.concatenate([self.rows[name], new])
        self.total += len(t)
        self._advance(end=False)
        self._forget()

    def finish(self) -> Screening:
        """Decide the rest of the log and collect what was found."""
        self._advance(end=True)
        n_s, n = self.total, self.n
        found = Screening(jumps=self.step_jumps + self.parity_jumps, replacements=self.replacements)
        excluding: list[tuple[Fault, Exclusion]] = []
        if self.energy:
            ratio = np.median(np.concatenate(self.energy), axis=0) / self.pairs  # typical noise variance / configured
            if np.count_nonzero(ratio < self.stuck_low / self.pairs) > n // 2:  # most "stuck": the configuration
                found.noise_ratio = float(np.sqrt(np.median(ratio)))
            else:
                for k, (onset, t_onset, t_detect, size, psd) in sorted(self.stuck.items()):
                    excluding.append((Fault(self.ids[k], "stuck", t_onset, t_detect, size, "excluded"),
                                      Exclusion(k, onset, n_s, psd)))
        for k in sorted(self.spans):
            for start, stop, t0, size, psd in self.spans[k]:
                excluding.append((Fault(self.ids[k], "saturation", t0, t0, size, "excluded"),
                                  Exclusion(k, start, stop, psd)))
        found.exclusions = [ex for _f, ex in excluding]
        found.faults = sorted(self.spikes + self.steps + self.parity + _too_many_at_once(excluding, self.spare),
                              key=lambda f: (f.t_onset, f.sensor))
        untested_s = self.untested * self.h
        found.untested = [sid for sid, s in zip(self.ids, untested_s) if s > 0]
        found.untested_s = {sid: float(s) for sid, s in zip(self.ids, untested_s) if s > 0}
        return found

    def _advance(self, end: bool) -> None:
        self._spikes(end)
        self._steps(end)
        if self.spare:
            self._parity(end)
        self._stuck_windows()
        if self.range > 0:
            self._saturation(end)
        self._count_untested()

    def _forget(self) -> None:
        """Drop the samples no test will read again (what the stuck test may still need from a long held run is
        kept in ``held``)."""
        # what the step test (±10 jumps), the parity test (±2W) and the stuck test (the 5 s before a window) will
        # read again; the spike test, the untested count and the saturation spans read less far back: their
        # frontiers are at or beyond the step test's and the stuck windows' (5 s before the first not yet made)
        needs = [self.n_steps - 10, self.n_windows * 2 * self.pairs - self.before - 1]
        if self.spare:
            needs.append(self.n_parity - 2 * self.w)
        keep = min(needs)
        if keep <= self.first:
            return
        self._remember_held_runs(keep)
        for name in self.rows:
            self.rows[name] = self.rows[name][keep - self.first:]
        self.first = keep
        self.spike_valid.forget(self.spike_valid.decided - 1)
        self.step_valid.forget(self.step_valid.decided - 1)

    # ---- spikes
    def _spikes(self, end: bool) -> None:
        """Replace and report the spikes, block by block; the samples where the test was made (``spike_tested``)."""
        n_s, lo = self.total, self.n_spike_z
        if end and n_s < 3:  # too short for the test
            self._put("screened", self.n_screened, self._get("y", self.n_screened, n_s))
            self.rows["spike_tested"][self.n_screened - self.first:] = True
            self.n_screened = n_s
            return
        hi = n_s if end else n_s - 1  # |z| of a sample needs the next; 0 at both ends of the log
        if hi > lo:
            z = np.zeros((hi - lo, self.n))
            i0, i1 = max(lo, 1), min(hi, n_s - 1)
            if i1 > i0:
                y = self._get("y", i0 - 1, i1 + 1)
                z[i0 - lo:i1 - lo] = (y[1:-1] - 0.5 * (y[:-2] + y[2:])) / (self.sigma * math.sqrt(1.5))
            self._put("spike_z", lo, np.abs(z))
            self.spike_valid.judge(self._get("spike_z", self.spike_valid.judged * self.spike_valid.block, hi), end)
            self.n_spike_z = hi
        lo, hi = self._decidable(self.spike_valid, self.n_screened, n_s, end)
        if hi <= lo:
            return
        limit = self.spike_limit
        e0, e1 = max(lo - 1, 0), min(hi + 1, self.n_spike_z)
        a = self._get("spike_z", e0, e1)
        tested = self.spike_valid.fine(lo, hi) & _alone(a > limit)[lo - e0:hi - e0]
        out = self._get("y", lo, hi).copy()
        p0, p1 = max(lo, 1), min(hi, n_s - 1)  # a spike has both neighbours
        if p1 > p0:
            y, a = self._get("y", p0 - 1, p1 + 1), self._get("spike_z", p0 - 1, p1 + 1)
            peak = (a[1:-1] > limit) & (a[1:-1] >= a[:-2]) & (a[1:-1] >= a[2:])
            peak &= np.abs(y[2:] - y[:-2]) < limit * self.sigma * math.sqrt(2.0)
            peak &= tested[p0 - lo:p1 - lo]
            t = self._get("t", p0, p1 + 1)
            for r, k in zip(*np.nonzero(peak)):
                value = 0.5 * (y[r, k] + y[r + 2, k])
                out[p0 + r - lo, k] = value
                self.replacements.append(Replacement(int(p0 + r), int(k), float(value)))
                self.spikes.append(Fault(self.ids[k], "spike", float(t[r]), float(t[r + 1]),
                                         float(y[r + 1, k] - value), "flagged"))
        self._put("screened", lo, out)
        self._put("spike_tested", lo, tested)
        self.n_screened = hi

    @staticmethod
    def _decidable(valid: _Validity, done: int, length: int, end: bool) -> tuple[int, int]:
        """Rows done … hi − 1 of a statistic of ``length`` rows (when the log is complete) whose validity is known:
        their blocks' neighbours are judged (``valid.decided`` moves on to them)."""
        blocks = valid.judged if end else valid.judged - 1
        if blocks <= valid.decided:
            return done, done
        valid.decided = blocks
        return done, min(blocks * valid.block, length)

    # ---- steps
    def _steps(self, end: bool) -> None:
        """Report the steps of the screened outputs and the bias jumps they call for; where the test was made, per
        jump yᵢ − yᵢ₋₁ (``step_tested``, at row i − 1)."""
        from scipy.ndimage import maximum_filter1d

        n_s, lo = self.total, self.n_step_z
        if end and n_s < 22:  # too short for the test
            self.rows["step_tested"][self.n_steps - self.first:] = True
            self.n_steps = max(n_s - 1, 0)
            return
        hi = n_s - 1 if end else self.n_screened - 11  # a jump's trend needs the 10 jumps after it
        if hi > lo:
            j, f, y = np.arange(lo, hi), self.first, self.rows["screened"]
            jump = self._get("screened", lo + 1, hi + 1) - self._get("screened", lo, hi)  # jump j = y[j + 1] − y[j]
            # the mean of the 20 neighbouring differences (they telescope), the log's ends held
            trend = (y[np.minimum(j + 11, n_s - 1) - f] - y[np.maximum(j - 10, 0) - f] - jump) / 20.0
            self._put("jump", lo, jump - trend)
            self._put("step_z", lo, np.abs(jump - trend) / (self.sigma * math.sqrt(2.0)))
            self.step_valid.judge(self._get("step_z", self.step_valid.judged * self.step_valid.block, hi), end)
            self.n_step_z = hi
        lo, hi = self._decidable(self.step_valid, self.n_steps, n_s - 1, end)
        if hi <= lo:
            return
        limit = self.step_limit
        e0, e1 = max(lo - 10, 0), min(hi + 10, self.n_step_z)
        z = self._get("step_z", e0, e1)
        # a step's own z is the largest within ±10 samples (its jump enters its neighbours' trends by 1/20)
        peak = (z >= maximum_filter1d(z, 21, axis=0, mode="nearest"))[lo - e0:hi - e0]
        a0, a1 = max(lo - 1, 0), min(hi + 1, self.n_step_z)
        tested = self.step_valid.fine(lo, hi) & _alone(self._get("step_z", a0, a1) > limit)[lo - a0:hi - a0]
        sizes = self._get("jump", lo, hi)
        for r, k in zip(*np.nonzero((z[lo - e0:hi - e0] > limit) & peak & tested)):
            j = lo + int(r)
            size = float(sizes[r, k])
            self.steps.append(Fault(self.ids[k], "step", float(self.rows["t"][j + 1 - self.first]),
                                    float(self.rows["t"][min(j + 11, n_s - 1) - self.first]), size,
                                    "bias re-estimated"))
            self.step_jumps.append(BiasJump(int(k), j + 1, size, 4.0 * self.sigma[k] ** 2))
        self._put("step_tested", lo, tested)
        self.n_steps = hi

    # ---- parity
    def _parity(self, end: bool) -> None:
        """Steps too small for one sample, in the parity space of an array with spare sensors (module doc)."""
        from scipy.ndimage import maximum_filter1d

        n_s, w, n = self.total, self.w, self.n
        if end and n_s < 2 * w + 1:  # too short for the test
            return
        # running sum of ρ = Π ỹ over the samples whose steps are known (row i holds Σ ρ₀ … ρᵢ)
        lo, hi = self.n_parity_sum, min(self.n_screened, self.n_steps + 1)
        if hi > lo:
            y = self._get("screened", lo, hi).copy()
            for jump in self.step_jumps:
                if jump.sample < hi:
                    y[max(jump.sample - lo, 0):, jump.sensor] -= jump.size
            white = y / self.sigma
            rho = white[:, :1] * self.proj[0]  # ỹ Π column by column: the same sums whatever the chunk
            for k in range(1, n):
                rho = rho + white[:, k:k + 1] * self.proj[k]
            running = np.cumsum(np.vstack([self.parity_carry, rho]), axis=0)[1:]
            self._put("parity_sum", lo, running)
            self.parity_carry = running[-1]
            self.n_parity_sum = hi
        # d: the mean of the w samples from i less the w before, i = w … T − w (the sum c[k] = Σ ρ₀ … ρₖ₋₁)
        lo, hi = self.n_parity_d, self.n_parity_sum - 2 * w + 1
        if hi > lo:
            c = self._get("parity_sum", max(lo - 1, 0), hi + 2 * w - 1)
            if lo == 0:
                c = np.vstack([np.zeros(n), c])
            m = hi - lo
            d = (c[2 * w:2 * w + m] - 2 * c[w:w + m] + c[:m]) / w
            stat = np.divide(d**2, 2.0 / w * self.share, out=np.zeros_like(d), where=self.share > 1e-9)  # χ²₁
            worst = np.max(stat, axis=1)
            # One sensor's step explains d but for noise: what remains, |d|²/(2/W) less the best GLR, is χ² with one
            # degree of freedom fewer than the parity space has. A jolt the model does not fit (sample skew between
            # the sensors in a knock) moves many sensors' parity at once and leaves more.
            remaining = np.cumsum(d**2, axis=1)[:, -1] / (2.0 / w) - worst
            self._put("parity_d", lo, d)
            self._put("parity_worst", lo, worst)
            self._put("parity_best", lo, np.argmax(stat, axis=1))
            self._put("parity_single", lo, remaining <= self.single_limit)
            self.n_parity_d = hi
        lo, hi = self.n_parity, self.n_parity_d if end else self.n_parity_d - 2 * w
        if hi <= lo:
            return
        e0, e1 = max(lo - 2 * w, 0), min(hi + 2 * w, self.n_parity_d)
        worst = self._get("parity_worst", e0, e1)
        peak = (worst >= maximum_filter1d(worst, 2 * w + 1, mode="nearest"))[lo - e0:hi - e0]
        hits = peak & (worst[lo - e0:hi - e0] > self.parity_limit) & self._get("parity_single", lo, hi)
        sigma, proj, t = self.sigma, self.proj, self.rows["t"]
        for i in lo + np.flatnonzero(hits):
            d = self._get("parity_d", i, i + 1)[0]
            k, onset = int(self._get("parity_best", i, i + 1)[0]), int(i) + w
            alike = [int(j) for j in np.flatnonzero((np.abs(self.cos[k]) > 0.999) & (self.share > 1e-9)) if j != k]
            size = float(sigma[k] * d[k] / proj[k, k])
            self.parity.append(Fault(self.ids[k], "step", float(t[onset - self.first]),
                                     float(t[min(onset + w - 1, n_s - 1) - self.first]), size, "bias re-estimated",
                                     alike=tuple(self.ids[j] for j in alike)))
            for j in [k, *alike]:  # alike sensors: re-opened by the step each would be, for the filter to tell apart
                var = float(sigma[j] ** 2 * 2.0 / w / proj[j, j])
                jump_j = float(sigma[j] * d[j] / proj[j, j])
                self.parity_jumps.append(BiasJump(j, onset, size, var) if not alike
                                         else BiasJump(j, onset, 0.0, jump_j**2 + var))
        self.n_parity = hi

    # ---- stuck outputs
    def _stuck_windows(self) -> None:
        """The energy of every whole stuck window (kept for the decision at the end, :meth:`finish`), and each sensor's
        first window below the lower quantile (windows holding a saturated sample are not tested: at the range an
        output is constant for another reason)."""
        size, n = 2 * self.pairs, self.n
        lo, hi = self.n_windows, self.n_screened // size
        if hi <= lo:
            return
        y = self._get("screened", lo * size, hi * size)
        d = (y[1::2] - y[0::2]).reshape(hi - lo, self.pairs, n)  # the independent differences y₂ⱼ₊₁ − y₂ⱼ
        energy = np.cumsum(d**2, axis=1)[:, -1] / (2.0 * self.sigma**2)
        at_range = self._get("saturated", lo * size, hi * size).reshape(hi - lo, size, n).any(axis=1)
        self.energy.append(energy)
        for k in range(n):
            hit = np.flatnonzero((energy[:, k] < self.stuck_low) & ~at_range[:, k])
            if k not in self.stuck and len(hit):
                self.stuck[k] = self._stuck_onset(k, (lo + int(hit[0])) * size)
        self.n_windows = hi

    def _stuck_onset(self, k: int, start: int) -> tuple[int, float, float, float, float]:
        """Sensor k stuck from the window at sample ``start``: the onset (the first sample equal to its predecessor in
        the run of unchanged outputs that reaches the window, else the window's start), its time, the time of
        detection, the held value and the PSD of the exclusion."""
        y = self.rows["screened"][:, k]
        onset = start
        if start and y[start - self.first] == y[start - 1 - self.first]:
            changed = np.flatnonzero(y[1:start - self.first] != y[:start - 1 - self.first])
            last = self.first + int(changed[-1]) if len(changed) else self.last_change.get(k)
            onset = start if last is None else last + 2
        t = self.rows["t"]
        if max(0, onset - self.before) >= self.first:
            psd, t_onset = self._psd_before(k, onset), float(t[onset - self.first])
        else:
            held, psd, t_onset = self.held[k]
            assert held == onset, (k, held, onset)
        return (onset, t_onset, float(t[start + 2 * self.pairs - 1 - self.first]), float(y[start - self.first]), psd)

    def _psd_before(self, k: int, sample: int) -> float:
        """:func:`exclusion_psd` of sensor k excluded from ``sample``: from the 5 s of screened outputs before it."""
        y = self._get("screened", max(0, sample - self.before), sample)[:, k]
        return exclusion_psd(np.ascontiguousarray(y), self.h, self.sigma[k])

    def _remember_held_runs(self, keep: int) -> None:
        """Before the samples before ``keep`` are dropped: each sensor's last change, and for a run of unchanged outputs
        that began so long ago that its 5 s before are dropped, what the stuck test would take from them."""
        reach = self.n_windows * 2 * self.pairs - 1  # a future window's run reaches at least to here
        y = self._get("screened", self.first, reach + 1)
        changed = y[1:] != y[:-1]  # row r: screened[first + r + 1] ≠ screened[first + r]
        for k in range(self.n):
            if k in self.stuck:
                continue
            rows = np.flatnonzero(changed[:, k])
            dropped = rows[rows < keep - self.first]
            if len(dropped):
                self.last_change[k] = self.first + int(dropped[-1])
            last = self.first + int(rows[-1]) if len(rows) else self.last_change.get(k)
            if last is not None and last + 2 - self.before < keep and self.held.get(k, (None,))[0] != last + 2:
                self.held[k] = (last + 2, self._psd_before(k, last + 2), float(self.rows["t"][last + 2 - self.first]))

    # ---- saturation
    def _saturation(self, end: bool) -> None:
        """Saturation spans: runs of saturated samples with gaps of at most ``gap`` samples (a noisy output near its
        range flickers in and out) are one span; a span is closed by the next sample beyond the gap or the log's
        end."""
        lo, hi = self.n_saturation, self.n_screened
        saturated = self._get("saturated", lo, hi)
        for k in np.flatnonzero(saturated.any(axis=0)):
            at = lo + np.flatnonzero(saturated[:, k])
            previous = np.r_[self.saturated_last.get(k, at[0] - self.gap - 1), at[:-1]]
            starts = at - previous > self.gap
            for i0, last in zip(at[starts], previous[starts]):
                spans = self.spans.setdefault(int(k), [])
                if spans and spans[-1][1] is None:
                    spans[-1][1] = int(last) + 1
                spans.append([int(i0), None, float(self.rows["t"][i0 - self.first]),
                              float(self.rows["screened"][i0 - self.first, k]), self._psd_before(int(k), int(i0))])
            self.saturated_last[int(k)] = int(at[-1])
        self.n_saturation = hi
        if end:
            for k, spans in self.spans.items():
                if spans[-1][1] is None:
                    spans[-1][1] = self.saturated_last[k] + 1

    def _count_untested(self) -> None:
        """Count, per sensor, the samples without the spike test or the step test of their jump."""
        lo, hi = self.n_counted, min(self.n_screened, self.n_steps + 1)
        if hi <= lo:
            return
        untested = ~self._get("spike_tested", lo, hi)
        s0 = max(lo, 1)
        untested[s0 - lo:] |= ~self._get("step_tested", s0 - 1, hi - 1)
        self.untested += untested.sum(axis=0)
        self.n_counted = hi
