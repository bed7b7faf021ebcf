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

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

__all__ = [
    "DETECTORS",
    "FAULT_KINDS",
    "BiasJump",
    "Exclusion",
    "Fault",
    "FaultInjection",
    "Screening",
    "exclusion_psd",
    "inject_fault",
    "per_test_probability",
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


@dataclass
class Screening:
    """What :func:`screen_outputs` found: the outputs with spikes replaced, the faults, and what the filter does
    about them (bias jumps, exclusions)."""

    outputs: np.ndarray
    faults: list[Fault] = field(default_factory=list)
    jumps: list[BiasJump] = field(default_factory=list)
    exclusions: list[Exclusion] = field(default_factory=list)
    untested: list[str] = field(default_factory=list)  # sensors whose spike and step tests did not apply somewhere
    untested_s: dict[str, float] = field(default_factory=dict)  # for those, the seconds of log without the tests
    noise_ratio: float | None = None  # set when the stuck test was not made: the array's noise / the configured

    def without_jumps(self) -> np.ndarray:
        """The outputs with spikes replaced and every step's jump taken out from its sample on (what the open loop,
        which has no bias states, navigates with)."""
        out = self.outputs.copy()
        for jump in self.jumps:
            out[jump.sample:, jump.sensor] -= jump.size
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
    """Spikes, steps, stuck outputs and saturation of outputs y (T, N) at times t (T,) with noise σ (N,) per sample.

    ``false_alarm_rate`` per hour of log (all detectors); ``output_range`` m/s² (0: none); ``stuck_window`` s,
    also the longest gap inside one saturation span.  An exclusion's PSD comes from the 5 s of outputs before
    it (:func:`exclusion_psd`).  ``design`` (N, m) holds the design-matrix columns of the terms the array solves
    for; its spare sensors (N less its rank) give the parity test for steps (which then shares the step test's
    part of the false-alarm rate with the one-sample test), and the filter takes one excluded sensor's share
    from its rate state (measured), so an exclusion that overlaps exclusions of more other sensors than there
    are spare is a fault not handled.  Without ``design`` no sensor is spare.
    """
    t, y = np.asarray(t, float), np.array(y, dtype=float)
    h = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    found = Screening(y)
    saturated = np.abs(y) >= output_range if output_range > 0 else np.zeros(y.shape, dtype=bool)
    untested = np.zeros(y.shape, dtype=bool)
    block = max(VALIDITY_SAMPLES, int(round(VALIDITY_BLOCK / h)))
    spare = design.shape[0] - int(np.linalg.matrix_rank(design)) if design is not None else 0
    untested |= ~_spikes(found, t, sigma, ids, false_alarm_rate, h, block)
    untested[1:] |= ~_steps(found, t, sigma, ids, false_alarm_rate / (2 if spare else 1), h, block)
    if spare:
        _parity_steps(found, t, sigma, ids, false_alarm_rate / 2, h, design)
    untested_s = untested.sum(axis=0) * h
    found.untested = [sid for sid, s in zip(ids, untested_s) if s > 0]
    found.untested_s = {sid: float(s) for sid, s in zip(ids, untested_s) if s > 0}
    _stuck(found, t, sigma, ids, false_alarm_rate, h, stuck_window, saturated)
    _saturation(found, t, sigma, ids, h, saturated, max(1, int(round(stuck_window / h))))
    _too_many_at_once(found, spare)
    found.faults.sort(key=lambda f: (f.t_onset, f.sensor))
    return found


def _too_many_at_once(found: Screening, spare: int) -> None:
    """Mark not handled every exclusion's fault that overlaps exclusions of more than ``spare`` other sensors (the
    faults of the exclusions are, in order, the stuck and saturation faults)."""
    excluding = [k for k, f in enumerate(found.faults) if f.kind in ("stuck", "saturation")]
    for k, ex in zip(excluding, found.exclusions):
        others = {o.sensor for o in found.exclusions
                  if o.sensor != ex.sensor and o.start < ex.stop and ex.start < o.stop}
        if len(others) > spare:
            found.faults[k] = replace(found.faults[k], handled=False)


def _where_valid(z: np.ndarray, block: int) -> np.ndarray:
    """(T, N) where a per-sample test statistic z (T, N), standard normal for noise alone, means what it says: in
    blocks of ``block`` samples, the 90th percentile of |z| at most twice its noise-only value 1.645 for every
    sensor, in the block and in both its neighbours (module doc)."""
    a, n = np.abs(z), z.shape[1]
    whole = len(a) // block * block
    quantiles = [np.quantile(a[:whole].reshape(-1, block, n), 0.9, axis=1)] if whole else []
    if whole < len(a):
        quantiles.append(np.quantile(a[whole:], 0.9, axis=0, keepdims=True))
    ok = np.concatenate(quantiles) <= 2.0 * 1.645  # (blocks, N)
    fine = ok.all(axis=1)  # the motion is the body's: where one sensor shows it, every sensor's test is off
    fine[1:] &= ok.all(axis=1)[:-1]
    fine[:-1] &= ok.all(axis=1)[1:]
    return np.repeat(np.broadcast_to(fine[:, None], ok.shape), block, axis=0)[: len(a)]


def _alone(exceeds: np.ndarray) -> np.ndarray:
    """(T, N) False where at least :data:`JOLT_SENSORS` − 1 other sensors' statistics also exceed their thresholds
    within ±1 sample: a jolt of the body (the knock when the array is set down), not a fault of one sensor —
    independent faults of that many sensors at one sample are improbable."""
    e = exceeds.astype(np.int32)
    near = e.copy()
    near[1:] += e[:-1]
    near[:-1] += e[1:]
    others = (near > 0).sum(axis=1, keepdims=True) - (near > 0)
    return others < JOLT_SENSORS - 1


def _spikes(found: Screening, t, sigma, ids, rate: float, h: float, block: int) -> np.ndarray:
    """Replace and report the spikes of ``found.outputs`` (in place); (T, N) where the test was made."""
    from scipy.special import ndtri

    y = found.outputs.copy()
    n_s, n = y.shape
    if n_s < 3:
        return np.ones(y.shape, dtype=bool)
    z = np.zeros((n_s, n))
    z[1:-1] = (y[1:-1] - 0.5 * (y[:-2] + y[2:])) / (sigma * math.sqrt(1.5))
    limit = -ndtri(0.5 * per_test_probability(rate, n / h))
    testable = _where_valid(z, block) & _alone(np.abs(z) > limit)
    a = np.abs(z)
    peak = (a > limit) & (a >= np.roll(a, 1, axis=0)) & (a >= np.roll(a, -1, axis=0))
    peak[1:-1] &= np.abs(y[2:] - y[:-2]) < limit * sigma * math.sqrt(2.0)
    peak &= testable
    for i, k in zip(*np.nonzero(peak)):
        found.outputs[i, k] = 0.5 * (y[i - 1, k] + y[i + 1, k])
        found.faults.append(Fault(ids[k], "spike", float(t[i]), float(t[i + 1]), float(y[i, k] - found.outputs[i, k]),
                                  "flagged"))
    return testable


def _steps(found: Screening, t, sigma, ids, rate: float, h: float, block: int) -> np.ndarray:
    """Report the steps of ``found.outputs`` (spikes already replaced) and the bias jumps they call for; (T − 1, N)
    where the test was made (per jump yᵢ − yᵢ₋₁)."""
    from scipy.ndimage import maximum_filter1d
    from scipy.special import ndtri

    y = found.outputs
    n_s, n = y.shape
    if n_s < 22:
        return np.ones((max(n_s - 1, 0), n), dtype=bool)
    jump = np.diff(y, axis=0)  # jump[i − 1] = y[i] − y[i − 1]
    padded = np.pad(y, ((10, 10), (0, 0)), mode="edge")
    trend = (padded[21:] - padded[:-21] - jump) / 20.0  # the 20 neighbouring differences telescope
    z = np.abs(jump - trend) / (sigma * math.sqrt(2.0))
    # a step's own z is the largest within ±10 samples (its jump enters its neighbours' trends by 1/20)
    peak = z >= maximum_filter1d(z, 21, axis=0, mode="nearest")
    limit = -ndtri(0.5 * per_test_probability(rate, n / h))
    testable = _where_valid(z, block) & _alone(z > limit)
    for j, k in zip(*np.nonzero((z > limit) & peak & testable)):
        size = float(jump[j, k] - trend[j, k])
        found.faults.append(Fault(ids[k], "step", float(t[j + 1]), float(t[min(j + 11, n_s - 1)]), size,
                                  "bias re-estimated"))
        found.jumps.append(BiasJump(int(k), int(j + 1), size, 4.0 * sigma[k] ** 2))
    return testable


def _parity_steps(found: Screening, t, sigma, ids, rate: float, h: float, design: np.ndarray) -> None:
    """Steps too small for one sample, in the parity space of an array with spare sensors (see module doc)."""
    from scipy.ndimage import maximum_filter1d
    from scipy.special import chdtri

    n_s, n = found.outputs.shape
    w = max(2, int(round(PARITY_WINDOW / h)))
    if n_s < 2 * w + 1:
        return
    basis, _ = np.linalg.qr(design / sigma[:, None])
    proj = np.eye(n) - basis @ basis.T  # Π: whitened outputs → parity residual
    c = np.zeros((n_s + 1, n))
    np.cumsum((found.without_jumps() / sigma) @ proj, axis=0, out=c[1:])
    d = (c[2 * w:] - 2 * c[w:-w] + c[:-2 * w]) / w  # mean of the w samples from i less the w before, i = w … T − w
    share = np.diag(proj)  # 0 for a sensor the solution needs whole: no parity test for it
    stat = np.divide(d**2, 2.0 / w * share, out=np.zeros_like(d), where=share > 1e-9)  # χ²₁ without a step
    best, worst = np.argmax(stat, axis=1), np.max(stat, axis=1)
    peak = (worst >= maximum_filter1d(worst, 2 * w + 1, mode="nearest"))
    limit = chdtri(1, per_test_probability(rate, n / h))
    # One sensor's step explains d but for noise: what remains, |d|²/(2/W) less the best GLR, is χ² with one degree
    # of freedom fewer than the parity space has. A jolt the model does not fit (sample skew between the sensors in
    # a knock) moves many sensors' parity at once and leaves more.
    spare = n - int(np.linalg.matrix_rank(design))
    remaining = np.sum(d**2, axis=1) / (2.0 / w) - worst
    single = remaining <= chdtri(spare - 1, SINGLE_FAULT_PROBABILITY) if spare > 1 else np.ones(len(d), dtype=bool)
    cos = proj / np.sqrt(np.maximum(np.outer(share, share), 1e-300))
    for i in np.flatnonzero(peak & (worst > limit) & single):
        k, onset = int(best[i]), int(i) + w
        alike = [j for j in np.flatnonzero((np.abs(cos[k]) > 0.999) & (share > 1e-9)) if j != k]
        size = float(sigma[k] * d[i, k] / proj[k, k])
        found.faults.append(Fault(ids[k], "step", float(t[onset]), float(t[min(onset + w - 1, n_s - 1)]), size,
                                  "bias re-estimated", alike=tuple(ids[j] for j in alike)))
        for j in [k, *alike]:  # alike sensors: re-opened by the step each would be, for the filter to tell apart
            var = float(sigma[j] ** 2 * 2.0 / w / proj[j, j])
            jump_j = float(sigma[j] * d[i, j] / proj[j, j])
            found.jumps.append(BiasJump(j, onset, size, var) if not alike else BiasJump(j, onset, 0.0, jump_j**2 + var))


def _stuck(found: Screening, t, sigma, ids, rate: float, h: float, window: float, saturated: np.ndarray) -> None:
    """Report and exclude the stuck outputs (windows holding a saturated sample are not tested: at the range an
    output is constant for another reason)."""
    from scipy.special import chdtri

    y = found.outputs
    n_s, n = y.shape
    pairs = max(2, int(round(window / h / 2)))
    windows = n_s // (2 * pairs)
    if not windows:
        return
    d = y[1:2 * pairs * windows:2] - y[0:2 * pairs * windows:2]
    energy = (d.reshape(windows, pairs, n) ** 2).sum(axis=1) / (2.0 * sigma**2)
    at_range = saturated[:2 * pairs * windows].reshape(windows, 2 * pairs, n).any(axis=1)
    low = chdtri(pairs, 1.0 - per_test_probability(rate, n / (2 * pairs * h)))
    ratio = np.median(energy, axis=0) / pairs  # each sensor's typical noise variance over the configured one
    if np.count_nonzero(ratio < low / pairs) > n // 2:  # most sensors "stuck" at once: the configuration is wrong
        found.noise_ratio = float(np.sqrt(np.median(ratio)))
        return
    for k in range(n):
        hit = np.flatnonzero((energy[:, k] < low) & ~at_range[:, k])
        if len(hit):
            start = int(hit[0]) * 2 * pairs
            same = np.flatnonzero(y[1:start + 1, k] != y[:start, k])
            onset = int(same[-1]) + 2 if start and len(same) and y[start, k] == y[start - 1, k] else start
            found.faults.append(Fault(ids[k], "stuck", float(t[onset]), float(t[start + 2 * pairs - 1]),
                                      float(y[start, k]), "excluded"))
            found.exclusions.append(Exclusion(k, onset, n_s, exclusion_psd(y[max(0, onset - int(5.0 / h)):onset, k],
                                                                           h, sigma[k])))


def _saturation(found: Screening, t, sigma, ids, h: float, saturated: np.ndarray, gap: int) -> None:
    """Report and exclude the saturation spans: runs of saturated samples with gaps shorter than ``gap`` samples
    (a noisy output near its range flickers in and out) are one span."""
    y = found.outputs
    for k in np.flatnonzero(saturated.any(axis=0)):
        at = np.flatnonzero(saturated[:, k])
        breaks = np.flatnonzero(np.diff(at) > gap)
        for i0, i1 in zip(at[np.r_[0, breaks + 1]], at[np.r_[breaks, len(at) - 1]] + 1):
            found.faults.append(Fault(ids[k], "saturation", float(t[i0]), float(t[i0]), float(y[i0, k]), "excluded"))
            found.exclusions.append(Exclusion(int(k), int(i0), int(i1),
                                              exclusion_psd(y[max(0, i0 - int(5.0 / h)):i0, k], h, sigma[k])))
