"""The filter's schedule built chunk by chunk (gfnav.filter.schedule) against its rules written plainly over the
whole log: aiding values on their nearest sample, ZUPT times on the interpolated sample, epochs and stretch ends."""

from dataclasses import replace

import numpy as np
import pytest

from gfnav.filter import schedule as schedule_module
from gfnav.filter.config import load_filter_config
from gfnav.filter.measurements import AidingSeries
from gfnav.filter.schedule import ScheduleBuilder


def plain_nearest(t, s):
    """Nearest sample of each time s, the earlier one on a tie (brute force)."""
    d = np.abs(s[:, None] - t[None, :])
    return np.argmin(d, axis=1)  # argmin takes the first of equal distances: the earlier sample


def plain_zupt(t, t0, t1, interval, h):
    times = t0 + np.arange(int(np.floor((t1 + 1e-12 - t0) / interval)) + 1) * interval
    idx = np.unique(np.clip(np.round(np.interp(times, t, np.arange(len(t)))).astype(int), 0, len(t) - 1))
    return idx[(t[idx] >= t0 - h / 2) & (t[idx] <= t1 + h / 2)]


def random_case(rng):
    h = float(rng.choice([1e-3, 0.016]))
    n = int(rng.integers(2, 2500))
    steps = np.full(n - 1, h)
    if rng.random() < 0.5:  # a few gaps
        steps[rng.integers(0, n - 1, size=3)] *= rng.uniform(1, 20, size=3)
    t = rng.uniform(-5, 5) + np.concatenate([[0.0], np.cumsum(steps)])
    aiding = []
    for kind in ("position", "velocity")[:int(rng.integers(0, 3))]:
        m = int(rng.integers(0, 30))
        times = np.sort(rng.uniform(t[0] - 1, t[-1] + 1, m))
        if m > 1 and rng.random() < 0.5:  # some on samples and half-way between them (ties)
            k = rng.integers(0, n - 1, m // 2)
            times[:m // 2] = np.where(rng.random(m // 2) < 0.5, t[k], (t[k] + t[k + 1]) / 2)
            times.sort()
        aiding.append(AidingSeries(kind, times, rng.normal(size=(m, 3)), rng.uniform(0.5, 2, m)))
    zupts = np.sort(rng.uniform(t[0] - 2, t[-1] + 1, 2 * int(rng.integers(0, 4)))).reshape(-1, 2)
    return t, h, aiding, zupts


def built(cfg, t, aiding, zupts, cuts):
    builder = ScheduleBuilder(cfg, aiding, zupts)
    for part in np.split(t, cuts):
        builder.add(part)
    return builder.finish()


@pytest.mark.parametrize("span", [65536, 7])  # the sample interval from the first chunk / from several
def test_the_schedule_in_chunks_follows_its_rules(monkeypatch, span):
    monkeypatch.setattr(schedule_module, "SAMPLE_INTERVAL_SPAN", span)
    monkeypatch.setattr("gfnav.validation.SAMPLE_INTERVAL_SPAN", span)
    rng = np.random.default_rng(11)
    base = load_filter_config(None)
    for _ in range(250):
        t, _h, aiding, zupts = random_case(rng)
        cfg = replace(base, aiding_zupt_interval=float(rng.choice([0.1, 0.5, 1.5e-3, 0.02, 1e-4])),
                      aiding_zero_rate=bool(rng.random() < 0.5))
        whole = built(cfg, t, aiding, zupts, [])
        h = float(np.median(np.diff(t[:span + 1])))
        assert whole.h == h and whole.n == len(t)
        expected: dict[int, list] = {}
        unused = 0
        for series in aiding:
            inside = (series.t >= t[0] - h / 2) & (series.t <= t[-1] + h / 2)
            unused += int(np.sum(~inside))
            for k, j in zip(np.flatnonzero(inside), plain_nearest(t, series.t[inside])):
                expected.setdefault(int(j), []).append((series.kind, float(series.t[k] - t[j])))
        for t0, t1 in zupts:
            samples = plain_zupt(t, t0, t1, cfg.aiding_zupt_interval, h)
            unused += int(len(samples) == 0)
            for j in samples:
                expected.setdefault(int(j), []).append(("zero_velocity", 0.0))
                if cfg.aiding_zero_rate:
                    expected[int(j)].append(("zero_rate", 0.0))
        assert {k: [(u[0], u[3]) for u in v] for k, v in whole.updates.items()} == expected
        assert whole.unused == unused
        step = max(1, round(cfg.numerics_covariance_interval / h))
        reset = max(step, round(cfg.numerics_reset_interval / h))
        ends = np.union1d(np.arange(reset, len(t) - 1, reset), [k for k in expected if k > 0] + [len(t) - 1])
        assert np.array_equal(whole.ends, ends)
        assert np.array_equal(whole.epochs, np.union1d(np.arange(0, len(t), step), ends))
        parts = built(cfg, t, aiding, zupts, np.sort(rng.integers(0, len(t), int(rng.integers(1, 8)))))
        assert (parts.n, parts.h, parts.unused) == (whole.n, whole.h, whole.unused)
        assert np.array_equal(parts.epochs, whole.epochs) and np.array_equal(parts.ends, whole.ends)
        assert sorted(parts.updates) == sorted(whole.updates)
        for k, values in whole.updates.items():
            assert [(u[0], u[2], u[3]) for u in parts.updates[k]] == [(u[0], u[2], u[3]) for u in values]
            assert all(np.array_equal(a[1], b[1]) for a, b in zip(parts.updates[k], values))


def test_a_zupt_sample_on_both_sides_of_a_chunk_join_is_one_update(monkeypatch):
    """ZUPT times on either side of a chunk's last sample that both round to it (a gap after it) make one update."""
    monkeypatch.setattr(schedule_module, "SAMPLE_INTERVAL_SPAN", 7)  # chunks placed as they come
    monkeypatch.setattr("gfnav.validation.SAMPLE_INTERVAL_SPAN", 7)
    t = np.concatenate([np.arange(11) * 1e-3, 0.020 + np.arange(200) * 1e-3])  # a 10 ms gap after sample 10
    cfg = replace(load_filter_config(None), aiding_zupt_interval=0.003, aiding_zero_rate=False)
    zupts = np.array([[0.0098, 0.1]])  # times 0.0098 (sample 10, first chunk) and 0.0128 (sample 10, second chunk)
    expected = plain_zupt(t, 0.0098, 0.1, 0.003, 1e-3)
    assert 10 in expected
    for cuts in ([], [11]):
        schedule = built(cfg, t, [], zupts, cuts)
        assert sorted(schedule.updates) == list(expected)
        assert all(len(v) == 1 for v in schedule.updates.values())
