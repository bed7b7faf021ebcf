"""Hostile inputs and places (issue 11): each ends with exit 2 and the one line ``gfnav: error: FILE: WHERE: what``.

Every case fails at argument-check or reading time, so each test runs in well under a second.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gfnav.cli import main
from gfnav.experiments.cli_fuzz import BASE_SCENARIO as SCENARIO  # 0.2 s at 500 Hz

TOO_LONG = "a" * 300  # longer than any file system's NAME_MAX (255)


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    """A 0.2 s simulated paper10 log: accel.csv, init.toml, truth.csv in the returned directory."""
    root = tmp_path_factory.mktemp("hardening")
    (root / "scenario.toml").write_text(SCENARIO)
    assert main(["simulate", str(root / "scenario.toml"), "--out", str(root / "sim")]) == 0
    return root / "sim"


def refused(capsys, *argv: str) -> str:
    """The one stderr line of a ``gfnav argv`` run that must end with exit code 2 and no traceback."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("gfnav: ") or "error" in line]
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("gfnav: error: "), err
    return lines[0]


def navigate(sim: Path, *extra: str, out: str | None = None) -> list[str]:
    return ["navigate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--init", str(sim / "init.toml"),
            "--out", out or str(sim.parent / "nav"), *extra]


# ---------------------------------------------------------------- 1. opening input files

def test_input_file_name_too_long(sim, capsys):
    line = refused(capsys, *navigate(sim, "--position", str(sim / TOO_LONG)))
    assert line == f"gfnav: error: {sim / TOO_LONG}: file name too long"


def test_input_that_is_a_directory(sim, capsys):
    assert refused(capsys, *navigate(sim, "--calibration", "/tmp")) == "gfnav: error: /tmp: is a directory, not a file"
    line = refused(capsys, *navigate(sim, "--filter", str(sim)))
    assert line == f"gfnav: error: {sim}: is a directory, not a file"


def test_input_path_through_a_file(sim, capsys):
    path = sim / "accel.csv" / "cal.json"
    line = refused(capsys, *navigate(sim, "--calibration", str(path)))
    assert line == f"gfnav: error: {path}: a part of the path is not a directory"


def test_toml_integer_beyond_python_conversion(sim, capsys, tmp_path):
    path = tmp_path / "init.toml"
    path.write_text("t0 = " + "1" * 5000 + "\n")
    line = refused(capsys, "navigate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--init", str(path),
                   "--out", str(tmp_path / "nav"))
    assert line == f"gfnav: error: {path}: invalid TOML: an integer of more than 4300 digits"


# ---------------------------------------------------------------- 2. output paths, checked before computing

@pytest.mark.parametrize("out, message", [
    ("/dev/null", "exists and is not a directory"),
    ("accel.csv", "exists and is not a directory"),
    (TOO_LONG, "file name too long"),
])
def test_navigate_out_refused(sim, capsys, out, message):
    out = out if out.startswith("/") else str(sim / out)
    assert refused(capsys, *navigate(sim, out=out)) == f"gfnav: error: {out}: --out: {message}"


def test_out_inside_a_file(sim, capsys):
    out = str(sim / "accel.csv" / "nav")
    line = refused(capsys, *navigate(sim, out=out))
    assert line == f"gfnav: error: {out}: --out: cannot create it: {sim / 'accel.csv'} is not a directory"


def test_out_where_nothing_can_be_created(sim, capsys):
    """/proc refuses new entries even for root (the tests run as root, so a chmod'ed directory would not do)."""
    line = refused(capsys, *navigate(sim, out="/proc/gfnav-out"))
    assert line.startswith("gfnav: error: /proc/gfnav-out: --out: cannot create files in /proc (")


def test_out_checked_before_reading_inputs(sim, capsys, tmp_path):
    """An unwritable --out is reported even when an input is bad too: the check comes first (argument time)."""
    line = refused(capsys, "simulate", str(tmp_path / "missing.toml"), "--out", "/dev/null")
    assert line == "gfnav: error: /dev/null: --out: exists and is not a directory"


def test_experiment_out_refused(capsys):
    line = refused(capsys, "experiment", "faults", "--fast", "--out", "/dev/null")
    assert line == "gfnav: error: /dev/null: --out: exists and is not a directory"


@pytest.mark.parametrize("out, message", [
    ("sim", "--out: is a directory, not a file"),
    ("/dev/null", "--out: exists and is not a regular file"),
])
def test_calibrate_out_refused(sim, capsys, out, message):
    out = str(sim) if out == "sim" else out
    line = refused(capsys, "calibrate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--table",
                   str(sim / "table.csv"), "--gravity", "0,0,-9.81", "--out", out)
    assert line == f"gfnav: error: {out}: {message}"


def test_calibrate_report_name_too_long(sim, capsys):
    out = sim.parent / ("c" * 250 + ".json")  # the name fits, its report c…c_report.png does not
    line = refused(capsys, "calibrate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--table",
                   str(sim / "table.csv"), "--gravity", "0,0,-9.81", "--out", str(out))
    report = out.with_name(out.stem + "_report.png")
    assert line == f"gfnav: error: {report}: --out (its report beside it): file name too long"


def test_simulate_negative_seed(sim, capsys):
    line = refused(capsys, "simulate", str(sim.parent / "scenario.toml"), "--out", str(sim.parent / "s2"),
                   "--seed", "-1")
    assert line == "gfnav: error: --seed: must be a non-negative integer"
    assert not (sim.parent / "s2").exists()


# ---------------------------------------------------------------- 3. numbers too large, extreme values, seeds

BIG = "1" * 401  # an integer literal no float can hold

INIT = """t0 = {t0}
position = [{position}, 0.0, 0.0]
velocity = [{velocity}, 0.0, 0.0]
attitude = [1.0, 0.0, 0.0, 0.0]
gravity = [0.0, 0.0, -9.81]
"""


def init_file(tmp_path: Path, t0="0.0", position="0.0", velocity="0.0") -> str:
    path = tmp_path / "init.toml"
    path.write_text(INIT.format(t0=t0, position=position, velocity=velocity))
    return str(path)


def navigate_with(sim: Path, tmp_path: Path, **files: str) -> list[str]:
    """navigate of the simulated log with some files replaced (``init``, ``accel``) or added (``filter``, ...)."""
    paths = {"accel": str(sim / "accel.csv"), "init": str(sim / "init.toml"), **files}
    argv = ["navigate", "--array", paths.pop("array", "paper10"), "--out", str(tmp_path / "nav")]
    for key, value in paths.items():
        argv += [f"--{key}", value]
    return argv


@pytest.mark.parametrize("field, where", [("t0", "t0"), ("position", "position")])
def test_init_integer_too_large(sim, capsys, tmp_path, field, where):
    path = init_file(tmp_path, **{field: BIG})
    line = refused(capsys, *navigate_with(sim, tmp_path, init=path))
    assert line == f"gfnav: error: {path}: {where}: must be at most 1e+100 in magnitude"


@pytest.mark.parametrize("key, value", [("bias_sigma", BIG), ("noise_density", "1e308")])  # an integer too large
def test_filter_value_too_large(sim, capsys, tmp_path, key, value):                       # for a float; a square
    path = tmp_path / "filter.toml"                                                        # that overflows
    path.write_text(f"[sensors]\n{key} = {value}\n")
    line = refused(capsys, *navigate_with(sim, tmp_path, filter=str(path)))
    assert line == f"gfnav: error: {path}: sensors.{key}: must be at most 1e+100 in magnitude"


def test_array_axis_integer_too_large(capsys, tmp_path):
    path = tmp_path / "array.toml"
    path.write_text(f'[[sensor]]\nid = "m1"\nposition = [0.1, 0.0, 0.0]\naxis = [{BIG}, 0.0, 0.0]\n')
    assert refused(capsys, "geometry", str(path)) == (f"gfnav: error: {path}: sensor[0].axis: must be at most "
                                                       "1e+100 in magnitude")


@pytest.mark.parametrize("given, value, message", [
    ("duration = 0.2", f"duration = {BIG}", "duration: must be at most 1e+100 in magnitude"),
    ("seed = 11", "seed = -1", "seed: must be a non-negative integer"),
    ("attitude = [1.0, 0.0, 0.0, 0.0]", "attitude = [2.0, 0.0, 0.0, 0.0]",
     "initial.attitude: quaternion is not unit length (norm 2)"),  # before, silently normalised
])
def test_scenario_refused(capsys, tmp_path, given, value, message):
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO.replace(given, value))
    line = refused(capsys, "simulate", str(path), "--out", str(tmp_path / "sim"))
    assert line == f"gfnav: error: {path}: {message}"


def test_velocity_fix_sigma_whose_square_overflows(sim, capsys, tmp_path):
    path = tmp_path / "velocity.csv"
    path.write_text("t,vx,vy,vz,sigma\n0.05,0.5,0.0,0.0,0.01\n0.1,0.5,0.0,0.0,1e308\n")
    line = refused(capsys, *navigate_with(sim, tmp_path, velocity=str(path)))
    assert line == f"gfnav: error: {path}: line 3: column 'sigma': must be at most 1e+100 in magnitude (1e+308)"


@pytest.mark.parametrize("gravity, message", [
    ("0,0,1e308", "must be at most 1e+100 in magnitude, got '0,0,1e308'"),
    ("0,0,1e7", "beyond the physical limit 1e+06 m/s²"),
])
def test_calibrate_gravity_refused(sim, capsys, tmp_path, gravity, message):
    line = refused(capsys, "calibrate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--table",
                   str(sim / "table.csv"), "--gravity", gravity, "--out", str(tmp_path / "cal.json"))
    assert line == f"gfnav: error: --gravity: {message}"


def _calibration_file(tmp_path: Path, bias: str) -> str:
    """A valid cal.json for paper10 (zero errors) with sensor m1's bias written as the literal ``bias``."""
    import numpy as np

    from gfnav.calibration.calfile import Calibration, write_calibration
    from gfnav.geometry import builtin_array

    array = builtin_array("paper10", 0.1)
    zero, sigma = np.zeros(array.n), np.full(array.n, 1e-3)
    path = tmp_path / "cal.json"
    write_calibration(path, Calibration(array.ids, zero + 0.125, sigma, zero, sigma, array.axes, sigma), array)
    text = path.read_text()
    path.write_text(text.replace('"bias": 0.125', f'"bias": {bias}', 1))
    assert path.read_text() != text
    return str(path)


@pytest.mark.parametrize("bias, message", [
    (BIG, "must be at most 1e+100 in magnitude"),
    ("1e308", "must be at most 1e+100 in magnitude"),
    ("2e6", "beyond the physical limit 1e+06 m/s²"),
])
def test_calibration_bias_refused(sim, capsys, tmp_path, bias, message):
    path = _calibration_file(tmp_path, bias)
    line = refused(capsys, *navigate_with(sim, tmp_path, calibration=path))
    assert line == f"gfnav: error: {path}: sensors.m1.bias: {message}"


# ---------------------------------------------------------------- 4. no silent acceptance

@pytest.mark.parametrize("velocity, message", [
    ("1e308", "must be at most 1e+100 in magnitude"),
    ("2e5", "beyond the physical limit 100000 m/s"),
])
def test_init_velocity_beyond_physical(sim, capsys, tmp_path, velocity, message):
    path = init_file(tmp_path, velocity=velocity)
    line = refused(capsys, *navigate_with(sim, tmp_path, init=path))
    assert line == f"gfnav: error: {path}: velocity: {message}"


def _edited_accel(sim: Path, tmp_path: Path, line_number: int, field: int, text: str) -> str:
    """The simulated accel CSV with field ``field`` of line ``line_number`` (1 = header) replaced by ``text``."""
    lines = (sim / "accel.csv").read_text().splitlines()
    fields = lines[line_number - 1].split(",")
    fields[field] = text
    lines[line_number - 1] = ",".join(fields)
    path = tmp_path / "accel.csv"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.mark.parametrize("line_number, field, text, message", [
    (3, 1, "2e6", "line 3: sensor m1: 2e+06 is beyond the physical limit 1e+06 m/s²"),
    (4, 0, "#0.01", "line 4: not a number: '#0.01'"),
    (5, 2, "1_0", "line 5: not a number: '1_0'"),
    (1, 0, "m1", "line 1: duplicate column 'm1'"),
])
def test_accel_values_refused(sim, capsys, tmp_path, line_number, field, text, message):
    path = _edited_accel(sim, tmp_path, line_number, field, text)
    assert refused(capsys, *navigate_with(sim, tmp_path, accel=path)) == f"gfnav: error: {path}: {message}"


def test_array_unknown_key(capsys, tmp_path):
    path = tmp_path / "array.toml"
    path.write_text('[[sensor]]\nid = "m1"\nposition = [0.1, 0.0, 0.0]\naxiss = [1.0, 0.0, 0.0]\n')
    assert refused(capsys, "geometry", str(path)) == (f"gfnav: error: {path}: sensor[0].axiss: unknown key "
                                                       "(expected id, position, axis)")
    path.write_text('nam = "x"\n[[sensor]]\nid = "m1"\nposition = [0.1, 0.0, 0.0]\naxis = [1.0, 0.0, 0.0]\n')
    assert refused(capsys, "geometry", str(path)) == f"gfnav: error: {path}: nam: unknown key (expected name, sensor)"


def test_gate_probability_above_one(sim, capsys, tmp_path):
    path = tmp_path / "filter.toml"
    path.write_text("[aiding]\ngate_probability = 2.0\n")
    line = refused(capsys, *navigate_with(sim, tmp_path, filter=str(path)))
    assert line == f"gfnav: error: {path}: aiding.gate_probability: must be a probability, at most 1"


# ---------------------------------------------------------------- 5. messages

def test_time_must_be_the_first_accel_column(sim, capsys, tmp_path):
    lines = (sim / "accel.csv").read_text().splitlines()
    swapped = [",".join([f[1], f[0], *f[2:]]) for f in (line.split(",") for line in lines)]
    path = tmp_path / "accel.csv"
    path.write_text("\n".join(swapped) + "\n")
    line = refused(capsys, *navigate_with(sim, tmp_path, accel=str(path)))
    assert line == f"gfnav: error: {path}: line 1: first column must be 't', found 'm1'"


def test_unknown_experiment_has_the_prefix(capsys):
    line = refused(capsys, "experiment", "paper-section7", "--out", "x")
    assert line.startswith("gfnav: error: experiment: argument name: invalid choice: 'paper-section7' (choose from ")
    assert line.endswith("(see gfnav experiment --help)")


def test_no_numpy_reprs(sim, capsys, tmp_path):
    path = init_file(tmp_path, t0="1.5")
    line = refused(capsys, *navigate_with(sim, tmp_path, init=path))
    assert line == (f"gfnav: error: {path}: t0: the first accel sample is at t = 0.0 but the initial state is at "
                    "t0 = 1.5")


def test_numba_cache_falls_back_when_the_package_is_read_only(tmp_path, monkeypatch):
    """A package directory that cannot be written and no NUMBA_CACHE_DIR: the cache goes to ~/.cache/gfnav, or
    without a home to a per-user temporary directory; a user's own NUMBA_CACHE_DIR is kept."""
    from gfnav import compile_cache

    read_only = tmp_path / "pkg"
    read_only.mkdir()
    monkeypatch.setattr(compile_cache.os, "access", lambda p, mode: str(p) != str(read_only) and os.path.isdir(p))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compile_cache.ensure_cache_dir(read_only) == str(tmp_path / "home" / ".cache" / "gfnav")
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.delenv("HOME")
    monkeypatch.setattr(compile_cache.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    assert compile_cache.ensure_cache_dir(read_only) == str(tmp_path / "tmp" / f"gfnav-numba-{os.getuid()}")
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "tmp" / f"gfnav-numba-{os.getuid()}")
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/mine")
    assert compile_cache.ensure_cache_dir(read_only) is None and os.environ["NUMBA_CACHE_DIR"] == "/mine"


def test_a_simulation_larger_than_the_disk_is_refused(capsys, tmp_path):
    """10⁹ s at the scenario's 500 Hz: tens of values a sample of at least 8 bytes each, more than any disk."""
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO.replace("duration = 0.2", "duration = 1e9"))
    line = refused(capsys, "simulate", str(path), "--out", str(tmp_path / "sim"))
    assert line.startswith(f"gfnav: error: {path}: duration: 1e+09 s at ") and "GiB, more than the" in line
    assert f"GiB free in {tmp_path} (shorten" in line
    assert not (tmp_path / "sim").exists()


def test_zupt_samples_equal_the_plain_schedule_and_stay_bounded():
    """The ZUPT update samples equal the plain rule's (every ``interval`` from t0, each on its nearest sample inside
    [t0 − h/2, t1 + h/2]) on random cases, whole and in random chunks, while an interval of 10⁹ s or a step of
    10⁻⁹ s allocates no more than the log has samples."""
    from gfnav.filter.config import load_filter_config
    from gfnav.filter.schedule import ScheduleBuilder

    def plain(t, t0, t1, interval, h):
        times = t0 + np.arange(int(np.floor((t1 + 1e-12 - t0) / interval)) + 1) * interval
        idx = np.unique(np.clip(np.round(np.interp(times, t, np.arange(len(t)))).astype(int), 0, len(t) - 1))
        return idx[(t[idx] >= t0 - h / 2) & (t[idx] <= t1 + h / 2)]

    def zupt_samples(t, t0, t1, interval, cuts=()):
        builder = ScheduleBuilder(replace(load_filter_config(None), aiding_zupt_interval=interval,
                                          aiding_zero_rate=False), zupts=np.array([[t0, t1]]))
        for part in np.split(t, cuts):
            builder.add(part)
        return np.array(sorted(builder.finish().updates), dtype=int)

    rng = np.random.default_rng(3)
    for _ in range(400):
        h = float(rng.choice([1e-3, 0.016]))
        t = rng.uniform(-5, 5) + np.arange(int(rng.integers(2, 2000))) * h
        t0 = rng.uniform(t[0] - 2, t[-1] + 1)
        t1, interval = t0 + rng.uniform(0, 3), float(rng.choice([0.1, 0.5, h, 1.5 * h, 0.003, 1e-4]))
        cuts = np.sort(rng.integers(0, len(t), int(rng.integers(0, 5))))
        assert np.array_equal(zupt_samples(t, t0, t1, interval, cuts), plain(t, t0, t1, interval, h))
    t = np.arange(600001) / 1000.0
    assert len(zupt_samples(t, 4.5, 1e9, 0.1)) == 5956  # the ZUPT row 4.5,1e9 of a 600 s log
    assert len(zupt_samples(t, 10.0, 11.0, 1e-9)) == 1001
    assert len(zupt_samples(t, 700.0, 800.0, 0.1)) == 0  # outside the log: counted as unused aiding


def test_aiding_outside_the_log_is_reported(sim, capsys, tmp_path):
    """Fixes after the log's end and a ZUPT interval before it are not used, and the run says so."""
    (tmp_path / "pos.csv").write_text("t,px,py,pz,sigma\n0.1,0,0,0,1.0\n50.0,0,0,0,1.0\n60.0,0,0,0,1.0\n")
    (tmp_path / "zupt.csv").write_text("t_start,t_end\n-9.0,-8.0\n")
    code = main(navigate_with(sim, tmp_path, position=str(tmp_path / "pos.csv"), zupt=str(tmp_path / "zupt.csv")))
    err = capsys.readouterr().err
    assert code in (0, 3) and "3 aiding value(s) (fixes, ZUPT intervals) lie outside the log's time span" in err
