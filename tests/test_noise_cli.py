"""``gfnav noise`` end to end: a simulated static log, a log of poses and moves, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gfnav.cli import main
from gfnav.filter.config import load_filter_config
from gfnav.geometry import builtin_array

#: Simulated white-noise densities, (m/s²)/√Hz: m1 … m10.
DENSITIES = np.array([5e-4, 5e-4, 1e-3, 5e-4, 2e-3, 5e-4, 5e-4, 5e-4, 3e-4, 5e-4])


@pytest.fixture(scope="module")
def static_log(tmp_path_factory):
    """gfnav simulate of paper10 at rest for 60 s at 100 Hz, with per-sensor noise densities (DENSITIES)."""
    d = tmp_path_factory.mktemp("static")
    per_sensor = "".join(f"[errors.sensor.m{k}]\nnoise_density = {float(v)!r}\n" for k, v in enumerate(DENSITIES, 1))
    (d / "s.toml").write_text('duration = 60.0\nsample_rate = 100.0\ngravity = [0.0, 0.0, 9.80665]\nseed = 12\n'
                              '[motion]\ntype = "constant"\nspecific_force = [0.0, 0.0, -9.80665]\n'
                              'angular_rate = [0.0, 0.0, 0.0]\n[errors.default]\nbias = 0.02\n' + per_sensor)
    assert main(["simulate", str(d / "s.toml"), "--out", str(d / "log")]) == 0
    assert main(["noise", "--array", "paper10", "--accel", str(d / "log" / "accel.csv"), "--out", str(d / "n")]) == 0
    return d


def test_recovers_the_simulated_densities_within_10_percent(static_log):
    out = static_log / "n"
    result = json.loads((out / "noise.json").read_text())
    assert result["static_intervals"]["count"] == 1 and result["sample_rate_hz"] == pytest.approx(100.0)
    sensors = result["sensors"]
    assert list(sensors) == [f"m{k}" for k in range(1, 11)]
    white = np.array([s["white_density"] for s in sensors.values()])
    assert np.all(np.abs(white / DENSITIES - 1) < 0.10)
    inside = [s["white_interval"][0] < n < s["white_interval"][1] for s, n in zip(sensors.values(), DENSITIES)]
    assert sum(inside) >= 8  # 95 % intervals: 10 of 10 expected, 8 or more with probability 0.99
    # the fragment is a filter configuration with those densities, for this array
    cfg = load_filter_config(str(out / "filter_noise.toml"))
    used = cfg.noise_density(builtin_array("paper10", 0.1).ids)
    np.testing.assert_allclose(used, [s["filter_noise_density"] for s in sensors.values()], rtol=1e-15)
    assert np.all(np.abs(used / DENSITIES - 1) < 0.10)
    record = json.loads((out / "run.json").read_text())
    assert sorted(record["files"]) == ["allan.png", "filter_noise.toml", "noise.json"]


def test_the_fragment_of_another_array_is_refused_by_navigate(static_log, tmp_path, capsys):
    log = static_log / "log"
    code = main(["navigate", "--array", "triad12", "--accel", str(log / "accel.csv"), "--init",
                 str(log / "init.toml"), "--filter", str(static_log / "n" / "filter_noise.toml"), "--out",
                 str(tmp_path / "nav")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith(f"gfnav: error: {static_log / 'n' / 'filter_noise.toml'}: sensors.noise_density: unknown")
    assert not (tmp_path / "nav").exists()


def _poses_csv(path, rng, rate=50.0, density=2e-3):
    """Three 12 s rests (different gravity directions) joined by 3 s moves, three sensors without an array."""
    t = np.arange(0.0, 42.0, 1.0 / rate)
    level = np.select([t < 12, t < 15, t < 27, t < 30], [0.0, 1.0, 2.0, 3.0], 4.0)
    moving = (level % 2) == 1
    pose = np.floor(level / 2)
    base = np.column_stack([9.8 * np.cos(pose), 9.8 * np.sin(pose), 0.3 * pose])
    swing = np.where(moving, 3.0 * np.sin(2 * np.pi * 1.3 * t), 0.0)[:, None]
    y = base + swing + rng.standard_normal((len(t), 3)) * density * np.sqrt(rate)
    np.savetxt(path, np.column_stack([t, y]), delimiter=",", header="t,s1,s2,s3", comments="", fmt="%.12g")


def test_static_intervals_of_a_log_with_moves(tmp_path):
    _poses_csv(tmp_path / "accel.csv", np.random.default_rng(5))
    assert main(["noise", "--accel", str(tmp_path / "accel.csv"), "--out", str(tmp_path / "n")]) == 0
    result = json.loads((tmp_path / "n" / "noise.json").read_text())
    assert result["static_intervals"]["count"] == 3 and result["array"] is None
    assert 30.0 < result["static_intervals"]["rest_s"] <= 36.0  # 36 s at rest, less up to a window per end
    for s in result["sensors"].values():
        assert abs(s["white_density"] / 2e-3 - 1) < 0.10


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    t = np.arange(0.0, 1.5, 0.01)  # at rest, but shorter than the 2 s a static interval needs
    short = np.column_stack([t, 0.01 * np.random.default_rng(6).standard_normal((len(t), 2))])
    np.savetxt(tmp_path / "a.csv", short, delimiter=",", header="t,s1,s2", comments="", fmt="%.12g")
    assert main(["noise", "--accel", str(tmp_path / "a.csv"), "--out", str(tmp_path / "n")]) == 2
    assert capsys.readouterr().err.strip() == (f"gfnav: error: {tmp_path / 'a.csv'}: no static interval found (at "
                                               "least 2 s at rest on a regular sample grid)")
    assert main(["noise", "--array", "paper10", "--accel", str(tmp_path / "a.csv"), "--out", str(tmp_path / "n")]) == 2
    assert "line 1: unknown sensor id(s) s1, s2 for array paper10" in capsys.readouterr().err
    assert not (tmp_path / "n").exists()
