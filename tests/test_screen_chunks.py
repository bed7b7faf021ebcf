"""Fault screening in chunks: for logs with each kind of fault and event, every chunking (sizes 1, 7, 1000, random
ones, boundaries at the faults) gives exactly the whole-log screening (:func:`gfnav.faults.screen_outputs`, the
definition), and the screened outputs and those without jumps, chunk by chunk, are the whole log's bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav.faults import PARITY_WINDOW, Fault, inject_fault, screen_chunks, screen_outputs
from gfnav.geometry import design_matrix
from gfnav.importers.boards import BOARDS
from gfnav.validation import sample_interval

SIGMA, H = 0.0158, 1e-3
IDS = tuple(f"s{k}" for k in range(1, 11))
FIELDS = ("faults", "jumps", "exclusions", "untested", "untested_s", "noise_ratio", "replacements")


def _slow_signal(t: np.ndarray, n: int, rng, amplitude: float | np.ndarray = 0.3) -> np.ndarray:
    """White noise σ on a slow 0.2 Hz sine per sensor (its change per sample far below the noise)."""
    return amplitude * np.sin(2 * np.pi * 0.2 * t + np.arange(n)[:, None]).T + rng.normal(0, SIGMA, (len(t), n))


def _every_fault_log(seconds: float, seed: int = 1):
    """10 sensors at 1 kHz: a spike (s2), a step (s3), a stuck output (s5), saturation of s4 (the only sensor that
    reaches the range), a two-sample jolt of every sensor and a fast move of s7 (the tests invalid there), at
    fractions of the log; the times, outputs, range and the fault samples."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / H)) * H
    y = _slow_signal(t, 10, rng, np.where(np.arange(10) == 3, 4.1, 0.3))
    at = {kind: int(f * len(t)) for kind, f in (("spike", 0.1), ("step", 0.25), ("jolt", 0.4), ("move", 0.55),
                                                 ("stuck", 0.7))}
    y = inject_fault(t, y, Fault("s2", "spike", t[at["spike"]], size=30 * SIGMA), IDS)
    y = inject_fault(t, y, Fault("s3", "step", t[at["step"]], size=0.4), IDS)
    y[at["jolt"]:at["jolt"] + 2] += rng.choice([-1.0, 1.0], 10) * 40 * SIGMA
    move = np.arange(at["move"], at["move"] + 300)
    y[move, 6] += 3.0 * np.sin(2 * np.pi * 40.0 * t[move])
    y = inject_fault(t, y, Fault("s5", "stuck", t[at["stuck"]]), IDS)
    return t, y, 4.0, sorted(at.values())


def _chunks(t: np.ndarray, y: np.ndarray, sizes):
    """(start, t, y) chunks of the given sizes (cycled)."""
    start, k = 0, 0
    while start < len(t):
        stop = min(start + sizes[k % len(sizes)], len(t))
        yield start, t[start:stop], y[start:stop]
        start, k = stop, k + 1


def _cut_at(n_s: int, samples) -> list[int]:
    """Chunk sizes whose boundaries fall at each of ``samples`` and one sample either side."""
    cuts = sorted({c for s in samples for c in (s - 1, s, s + 1) if 0 < c < n_s} | {n_s})
    return list(np.diff([0, *cuts]))


def _random_sizes(rng, n_s: int) -> list[int]:
    """Chunk sizes drawn from 1–20 and 100–5000 samples, covering the log."""
    sizes = []
    while sum(sizes) < n_s:
        sizes.append(int(rng.integers(1, 21) if rng.random() < 0.3 else rng.integers(100, 5001)))
    return sizes


def _assert_chunked_is_whole(t, y, sizes, **settings):
    """The screening of y in chunks of ``sizes`` is the whole log's, field by field, and its screened outputs and
    those without jumps, chunk by chunk, are the whole log's bit for bit; the whole-log screening."""
    whole = screen_outputs(t, y, **settings)
    chunked = screen_chunks(_chunks(t, y, sizes), sample_interval(t), **settings)
    for name in FIELDS:
        assert getattr(chunked, name) == getattr(whole, name), (name, sizes[:10])
    pieces = list(_chunks(t, y, sizes))
    assert np.array_equal(np.concatenate([chunked.screened(s, yc) for s, _tc, yc in pieces]), whole.outputs)
    assert np.array_equal(np.concatenate([chunked.without_jumps(s, chunked.screened(s, yc)) for s, _tc, yc in pieces]),
                          whole.without_jumps(0, whole.outputs))
    return whole


@pytest.mark.parametrize("with_range", [True, False])
def test_every_fault_kind_is_found_alike_in_any_chunks(with_range):
    """A 12 s log with a spike, a step, a stuck output, saturation (when there is a range), a jolt and a fast move:
    the whole log finds each fault (and neither the jolt nor the move), and chunks of 7, 250 (a validity block and
    its neighbour decided in different chunks) and 1000 samples, random ones and boundaries at every fault find the
    same."""
    t, y, output_range, at = _every_fault_log(12.0)
    settings = dict(sigma=np.full(10, SIGMA), ids=IDS, false_alarm_rate=0.1,
                    output_range=output_range if with_range else 0.0)
    whole = _assert_chunked_is_whole(t, y, [1000], **settings)
    assert {(f.sensor, f.kind) for f in whole.faults} == {("s2", "spike"), ("s3", "step"), ("s5", "stuck")} | (
        {("s4", "saturation")} if with_range else set())
    assert whole.untested_s["s7"] >= 0.3 and len(whole.replacements) == 1 and len(whole.jumps) == 1
    rng = np.random.default_rng(3)
    for sizes in ([7], [250], _random_sizes(rng, len(t)), _random_sizes(rng, len(t)), _cut_at(len(t), at)):
        _assert_chunked_is_whole(t, y, sizes, **settings)


def test_single_samples_are_chunks_too():
    """Chunks of one sample, on a 2.5 s log with every fault."""
    t, y, output_range, _at = _every_fault_log(2.5, seed=4)
    whole = _assert_chunked_is_whole(t, y, [1], sigma=np.full(10, SIGMA), ids=IDS, false_alarm_rate=0.1,
                                     output_range=output_range)
    assert {f.kind for f in whole.faults} >= {"spike", "step", "stuck"}


def test_the_parity_test_takes_only_what_one_sensor_explains_in_any_chunks():
    """The MIMU4444 layout at rest (24 sensors for 12 terms): a 3-sample jolt in every sensor that the rigid-body
    model does not fit (IMUs sampled at slightly different times in a knock) is no step; a 0.1 m/s² step of one
    sensor, too small for one sample (6σ/√2), is found and named.  The same in chunks of 7, random ones and
    boundaries at the step and the jolt."""
    array = BOARDS["mimu4444-corners"].array()
    rng = np.random.default_rng(8)
    t = np.arange(6000) * H
    y = rng.normal(0, SIGMA, (len(t), array.n))
    y[2000:2003] += rng.normal(0, 10 * SIGMA, array.n)
    y[4000:, 6] += 0.1
    settings = dict(sigma=np.full(array.n, SIGMA), ids=array.ids, false_alarm_rate=0.1,
                    design=design_matrix(array.positions, array.axes))
    whole = _assert_chunked_is_whole(t, y, [7], **settings)
    assert [(f.sensor, f.kind) for f in whole.faults] == [(array.ids[6], "step")]
    assert whole.faults[0].t_onset == pytest.approx(4.0, abs=PARITY_WINDOW)
    for sizes in (_random_sizes(rng, len(t)), _cut_at(len(t), [2000, 2003, 4000, 4000 - 25, 4000 + 25])):
        _assert_chunked_is_whole(t, y, sizes, **settings)


@pytest.mark.parametrize("redundant", [True, False])
def test_parity_and_steps_at_a_low_sample_rate(redundant):
    """10 Hz (the 20-sample step trend, the validity blocks and the parity test's 2W now reach further back than the
    stuck test's 5 s), the MIMU4444 layout: from 40 to 80 s a fast move the rigid-body model explains (3 m/s² at
    2 Hz along the design's fourth column, a specific force: no one-sample test there) with a 0.2 m/s² step the
    parity test finds (given the design, ``redundant``); a 0.5 m/s² step and a spike at rest.  The same in chunks of
    1, 7 and random ones."""
    array = BOARDS["mimu4444-corners"].array()
    design = design_matrix(array.positions, array.axes)
    rng = np.random.default_rng(9)
    t = np.arange(1500) * 0.1
    y = rng.normal(0, SIGMA, (len(t), array.n))
    move = (t >= 40.0) & (t < 80.0)
    y[move] += np.outer(3.0 * np.sin(2 * np.pi * 2.0 * t[move] + 0.3), design[:, 3])
    y[600:, 6] += 0.2
    y[1000:, 11] += 0.5
    y[1200, 3] += 30 * SIGMA
    settings = dict(sigma=np.full(array.n, SIGMA), ids=array.ids, false_alarm_rate=0.1,
                    design=design if redundant else None)
    whole = _assert_chunked_is_whole(t, y, [1], **settings)
    assert [(f.sensor, f.kind, f.t_onset) for f in whole.faults] == [(array.ids[6], "step", 60.0)] * redundant + [
        (array.ids[11], "step", 100.0), (array.ids[3], "spike", 120.0)]
    assert whole.faults[0].t_detect == pytest.approx(60.1 if redundant else 101.0)  # parity's 2W, the trend's 10
    assert min(whole.untested_s.values()) >= 40.0
    for sizes in ([7], _random_sizes(rng, len(t))):
        _assert_chunked_is_whole(t, y, sizes, **settings)


@pytest.mark.parametrize("quiet", [5, 6])
def test_the_noise_ratio_decision_at_the_end_of_the_log(quiet):
    """``quiet`` of 10 sensors 20× quieter than configured: 5 are not more than half (each is reported stuck), 6 are
    (the configured noise is wrong: no stuck test, the ratio reported) — decided on the whole log's median window
    energies, in any chunks."""
    rng = np.random.default_rng(6)
    t = np.arange(4000) * H
    y = _slow_signal(t, 10, rng)
    y[:, :quiet] = 0.05 * (y[:, :quiet] - 0.3 * np.sin(2 * np.pi * 0.2 * t + np.arange(quiet)[:, None]).T)
    settings = dict(sigma=np.full(10, SIGMA), ids=IDS, false_alarm_rate=0.1)
    whole = _assert_chunked_is_whole(t, y, [1000], **settings)
    if quiet == 5:
        assert whole.noise_ratio is None and [f.kind for f in whole.faults] == ["stuck"] * 5
    else:
        assert whole.faults == [] and whole.noise_ratio == pytest.approx(np.sqrt(0.05**2 * 1.0), rel=0.5)
    _assert_chunked_is_whole(t, y, _random_sizes(rng, len(t)), **settings)
    _assert_chunked_is_whole(t, y, [200], **settings)  # a boundary at every stuck window


def test_fast_moves_at_a_low_sample_rate_in_single_samples():
    """62.5 Hz (validity blocks of 32 samples, stuck windows of 12): rests joined by fast moves of every output, a
    spike and a step at rest; untested seconds and faults the same in chunks of one sample."""
    rate = 62.5
    t = np.arange(int(30 * rate)) / rate
    rng = np.random.default_rng(5)
    y = rng.normal(0, SIGMA, (len(t), 4))
    for start in (8.0, 20.0):
        inside = (t >= start) & (t < start + 0.5)
        y[inside] += (5.0 * (0.5 - 0.5 * np.cos(2 * np.pi * (t[inside] - start) / 0.5)))[:, None]
    y[int(14 * rate), 1] += 20 * SIGMA
    y[int(25 * rate):, 2] += 0.5
    whole = _assert_chunked_is_whole(t, y, [1], sigma=np.full(4, SIGMA), ids=("a", "b", "c", "d"),
                                     false_alarm_rate=0.1)
    assert [(f.sensor, f.kind) for f in whole.faults] == [("b", "spike"), ("c", "step")] and whole.untested


def test_a_stuck_output_whose_run_began_long_before_it_is_tested():
    """s3 stuck at 1 s while a glitch to its range every 0.1 s (replaced as spikes) keeps each stuck window from the
    test until 8 s: the stuck fault's onset is 1 s, and the 5 s before it, long dropped from the chunks, give the
    same exclusion PSD in any chunks."""
    rng = np.random.default_rng(2)
    t = np.arange(10000) * H
    y = _slow_signal(t, 10, rng)
    y = inject_fault(t, y, Fault("s3", "stuck", 1.0), IDS)
    glitches = np.arange(1050, 8000, 100)
    y[glitches, 2] = 0.9
    settings = dict(sigma=np.full(10, SIGMA), ids=IDS, false_alarm_rate=0.1, output_range=0.9)
    whole = _assert_chunked_is_whole(t, y, [1000], **settings)
    stuck = [f for f in whole.faults if f.kind == "stuck"]
    assert [(f.sensor, f.t_onset) for f in stuck] == [("s3", 1.0)] and stuck[0].t_detect > 8.0
    assert len(whole.replacements) == len(glitches)
    for sizes in ([7], _random_sizes(rng, len(t)), _cut_at(len(t), [1000, 8000])):
        _assert_chunked_is_whole(t, y, sizes, **settings)


@pytest.mark.parametrize("n_s", [1, 2, 3, 21, 22, 101, 250])
def test_logs_shorter_than_the_tests_in_single_samples(n_s):
    """Logs around the tests' own lengths (a spike needs 3 samples, a step 22, the parity test 2W + 1 = 101, a
    stuck window 200), with a spike at the middle sample, in chunks of one sample and of 7."""
    array = BOARDS["mimu4444-corners"].array()
    t = np.arange(n_s) * H
    y = np.random.default_rng(n_s).normal(0, SIGMA, (n_s, array.n))
    y[n_s // 2, 5] += 40 * SIGMA
    settings = dict(sigma=np.full(array.n, SIGMA), ids=array.ids, false_alarm_rate=0.1, output_range=1.0,
                    design=design_matrix(array.positions, array.axes))
    whole = _assert_chunked_is_whole(t, y, [1], **settings)
    _assert_chunked_is_whole(t, y, [7], **settings)
    if n_s < 22:  # no step test; the spike test's one short block holds the spike: not made (or too short)
        assert whole.faults == [] and len(whole.untested) == (array.n if n_s >= 3 else 0)
    if n_s >= 101:
        assert [(f.kind, f.sensor) for f in whole.faults] == [("spike", array.ids[5])]


def test_chunks_must_come_in_order():
    t = np.arange(100) * H
    y = np.zeros((100, 2))
    with pytest.raises(ValueError, match="expected sample 50"):
        screen_chunks([(0, t[:50], y[:50]), (60, t[60:], y[60:])], H, np.full(2, SIGMA), ("a", "b"), 0.1)
