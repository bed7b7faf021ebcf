"""Hostile inputs and places (issue 11): each ends with exit 2 and the one line ``gfnav: error: FILE: WHERE: what``.

Every case fails at argument-check or reading time, so each test runs in well under a second.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gfnav.cli import main

SCENARIO = """duration = 0.2
sample_rate = 200.0
gravity = [0.0, 0.0, -9.81]
array = "paper10"
seed = 11

[initial]
position = [1.0, 2.0, 3.0]
velocity = [0.5, 0.0, 0.0]
attitude = [1.0, 0.0, 0.0, 0.0]

[motion]
type = "harmonic"

[motion.rate]
constant = [1.0, 2.0, 0.3]

[motion.specific_force]
constant = [5.0, 1.0, 9.81]

[errors.default]
bias = 0.002
noise_density = 1e-5
"""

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
