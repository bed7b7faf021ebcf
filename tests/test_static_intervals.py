"""Static intervals from the accelerometers alone: noise estimate, boundaries, false alarms."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav.static_intervals import find_static_intervals


def _poses_and_moves(rng, rate=100.0, sigma=0.03, sensors=6):
    """Six 20 s rests joined by 1 s moves (a raised-cosine change of every output by about 1 m/s²)."""
    pieces, t_end, moves = [], 0.0, []
    level = rng.normal(0.0, 5.0, sensors)
    for pose in range(6):
        rest = np.arange(int(20 * rate)) / rate
        pieces.append(np.broadcast_to(level, (len(rest), sensors)))
        t_end += 20.0
        if pose < 5:
            target = level + rng.normal(0.0, 1.0, sensors)
            s = np.arange(int(rate)) / rate
            pieces.append(level + np.outer(0.5 - 0.5 * np.cos(np.pi * s), target - level))
            moves.append((t_end, t_end + 1.0))
            t_end += 1.0
            level = target
    clean = np.concatenate(pieces)
    t = np.arange(len(clean)) / rate
    return t, clean + sigma * rng.standard_normal(clean.shape), moves


def test_rests_are_found_between_the_moves(rng):
    t, y, moves = _poses_and_moves(rng)
    static = find_static_intervals(t, y)
    assert static.count == 6
    # No static sample lies in a move, and every rest is found but for at most 1.25 windows (1 s) at each end.
    inside = static.mask(len(t))
    for a, b in moves:
        assert not inside[(t >= a) & (t <= b)].any()
    rest_starts, rest_ends = np.r_[0.0, [b for _, b in moves]], np.r_[[a for a, _ in moves], t[-1]]
    assert np.all(t[static.start] - rest_starts <= 1.25)
    assert np.all(rest_ends - t[static.stop - 1] <= 1.25)
    # The noise taken from the quiet windows is the simulated σ (3000 windows of 99 dof: within 2 %).
    assert static.noise_sigma == pytest.approx(0.03, rel=0.02)


def test_pure_noise_is_one_rest_as_often_as_the_false_alarm_rate_allows(rng):
    """10 h of white noise: the breaks are Poisson with mean ≤ rate × 10 h = 1; 5 or more has probability 0.4 %."""
    rate, sensors = 62.5, 3
    t = np.arange(0, 36000, 1 / rate)
    y = 0.05 * rng.standard_normal((len(t), sensors))
    static = find_static_intervals(t, y, false_alarm_rate=0.1)
    assert static.count - 1 <= 4
    assert static.mask(len(t)).mean() > 0.999


def test_a_given_noise_sigma_replaces_the_estimate(rng):
    t, y, _ = _poses_and_moves(rng)
    static = find_static_intervals(t, y, noise_sigma=0.03)
    assert static.count == 6 and np.all(static.noise_sigma == 0.03)
    # Told a σ three times too small, every window looks moving: no rest.
    assert find_static_intervals(t, y, noise_sigma=0.01).count == 0


def test_means_and_slices_agree(rng):
    t, y, _ = _poses_and_moves(rng)
    static = find_static_intervals(t, y)
    means = static.means(y)
    assert means.shape == (6, 6)
    assert means[2] == pytest.approx(y[static.slices()[2]].mean(axis=0))


def test_the_poses_of_the_real_logs(mimu4444_data):
    """exp_1 … exp_5: about 20 poses held ~20 s each, then ~100 s of hand-spun motion (data README).

    Each rest found lies in the pose phase, and its triads read gravity: |mean| within 0.8 m/s² of 9.818 (the
    uncalibrated triads are off by 0.06–0.58 m/s² RMS over the poses, issue 12; the largest single pose here is
    0.77) — a window of hand motion taken for rest would be off by more.
    """
    from conftest import DEVELOPMENT_EXPERIMENTS

    from gfnav.importers import openshoe
    from gfnav.importers.boards import BOARDS
    from gfnav.importers.stream import assemble

    board = BOARDS["mimu4444-corners"]
    for name in DEVELOPMENT_EXPERIMENTS:
        log = assemble(openshoe.decode((mimu4444_data / name / "data.bin").read_bytes(), board.imus), board)
        static = find_static_intervals(log.t, log.accel)
        durations = log.t[static.stop - 1] - log.t[static.start]
        assert 19 <= static.count <= 22, name
        assert np.median(durations) > 20.0 and durations.sum() > 400.0, name
        assert log.t[static.stop[-1] - 1] < log.t[-1] - 80.0, name  # none in the hand-spun phase
        triads = np.linalg.norm(static.means(log.accel).reshape(static.count, board.imus, 3), axis=2)
        assert np.all(np.abs(triads - 9.818) < 0.8), name
        # The noise at rest, per sample at 62.5 Hz: 35–120 mm/s² as the issue says (a few noisier sensors).
        assert np.all((static.noise_sigma > 0.025) & (static.noise_sigma < 0.15)), name
