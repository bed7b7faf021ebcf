"""``gfnav calibrate`` end to end, and its exit-2 cases (one line on standard error)."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from calibration_data import short_schedule

from gfnav.calibration.schedule import scenario_toml
from gfnav.cli import main
from gfnav.geometry import builtin_array
from gfnav.sensor_model import misaligned_axes


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A simulated short calibration run (20 Hz) with random true errors."""
    out = tmp_path_factory.mktemp("cal")
    (out / "scenario.toml").write_text(scenario_toml(short_schedule(), sample_rate=20.0, noise_density=2e-4,
                                                     random_errors={"bias": 0.05, "scale": 1e-3,
                                                                    "misalignment": 3.5e-3}, seed=3))
    assert main(["simulate", str(out / "scenario.toml"), "--out", str(out)]) == 0
    return out


def _calibrate(logs, *extra, accel="accel.csv", table="table.csv", out="cal.json") -> int:
    return main(["calibrate", "--array", "paper10", "--accel", str(logs / accel), "--table", str(logs / table),
                 "--gravity", "0,0,-9.80665", "--out", str(logs / out), *extra])


def test_calibrate_end_to_end(logs, capsys):
    assert _calibrate(logs) == 0
    report = capsys.readouterr().out
    assert "calibration of paper10" in report and "m10" in report
    cal = json.loads((logs / "cal.json").read_text())
    assert (logs / "cal_report.png").stat().st_size > 1000
    truth = tomllib.loads((logs / "sensor_errors.toml").read_text())["sensor"]
    array = builtin_array("paper10", 0.1)
    true_axes = misaligned_axes(array.axes, np.array([truth[sid]["misalignment"] for sid in array.ids]))
    for k, (sid, entry) in enumerate(cal["sensors"].items()):
        assert abs(entry["bias"] - truth[sid]["bias"]) < 5 * entry["bias_sigma"]
        assert abs(entry["scale"] - truth[sid]["scale"]) < 5 * entry["scale_sigma"]
        assert abs(np.linalg.norm(entry["axis"]) - 1) < 1e-12
        tilt = np.arccos(min(1.0, float(np.dot(entry["axis"], true_axes[k]))))  # the written axis against the truth
        assert tilt < 5 * entry["axis_sigma"]
        angles = cal["misalignment"][sid]
        for j, name in enumerate(("alpha", "beta")):
            assert abs(angles[name] - truth[sid]["misalignment"][j]) < 5 * angles[f"{name}_sigma"]
    assert cal["schedule"]["spin_rates_rad_s"] == [1.5, 3.0]
    assert (cal["format"], cal["array"], cal["d"]) == ("gfnav-calibration 2", "paper10", 0.1)
    assert cal["messages"] == []
    assert len(cal["residuals"]["per_segment"]) == cal["schedule"]["segments"]


def test_calibrate_counts_the_stretches_of_the_table_log_by_kind(logs, capsys):
    """The schedule's 23 segments (6 static, 12 spins, 5 moves) are 35 stretches of the log: every static pose and
    every spin's steady part, and one transition (moves, spin ramps) between each two of them, since the schedule
    starts and ends at rest."""
    kinds = [segment.kind for segment in short_schedule().segments]
    static, spins = kinds.count("static"), kinds.count("spin")
    assert (len(kinds), static, spins, kinds[0], kinds[-1]) == (23, 6, 12, "static", "static")
    assert _calibrate(logs, out="cal_count.json") == 0
    line = next(line for line in capsys.readouterr().err.splitlines() if "calibrating" in line)
    assert line.endswith(f"; {2 * (static + spins) - 1} stretches of the table log: {static} static, {spins} steady "
                         f"spins, {static + spins - 1} transitions (moves, spin ramps))")


def test_calibrate_positions(logs):
    assert _calibrate(logs, "--estimate", "bias,scale,axis,position", out="cal_pos.json") == 0
    cal = json.loads((logs / "cal_pos.json").read_text())
    assert all(len(e["position_sigma"]) == 3 for e in cal["sensors"].values())


def _rewrite(logs, name, edit) -> str:
    lines = (logs / name).read_text().splitlines()
    lines = edit(lines)
    bad = "bad_" + name
    (logs / bad).write_text("\n".join(lines) + "\n")
    return bad


def _shift_times(lines, dt):
    out = [lines[0]]
    for line in lines[1:]:
        t, rest = line.split(",", 1)
        out.append(f"{float(t) + dt!r},{rest}")
    return out


def _zero_m3(lines):
    assert lines[0].split(",")[3] == "m3"
    return lines[:1] + [",".join([*r.split(",")[:3], "0", *r.split(",")[4:]]) for r in lines[1:]]


def _nan_in_row_9(lines):
    fields = lines[9].split(",")
    return lines[:9] + [",".join([fields[0], "nan", *fields[2:]])] + lines[10:]


@pytest.mark.parametrize("case, message", [
    ("no overlap", "do not overlap"),
    ("times", "do not match"),
    ("nan", "not a finite number"),
    ("column", "missing column"),
    ("gravity", "--gravity"),
    ("unidentifiable", "cannot identify the requested"),
    ("gravity flipped", "--gravity: gravity sign flipped?"),
    ("gravity zero", "--gravity: wrong gravity magnitude"),
    ("gravity 9.0", "--gravity: wrong gravity magnitude"),
    ("dead column", "dead or stuck sensor(s): m3 (constant at 0 m/s²"),
])
def test_exit_2(logs, capsys, case, message):
    args = {}
    extra = []
    if case == "no overlap":
        args["table"] = _rewrite(logs, "table.csv", lambda lines: _shift_times(lines, 1e4))
    elif case == "times":
        args["table"] = _rewrite(logs, "table.csv", lambda lines: _shift_times(lines, 0.01))
    elif case == "nan":
        args["accel"] = _rewrite(logs, "accel.csv", _nan_in_row_9)
    elif case == "column":
        args["table"] = _rewrite(logs, "table.csv", lambda lines: [",".join(r.split(",")[:7]) for r in lines])
    elif case == "gravity":
        extra = ["--gravity", "0,0"]
    elif case.startswith("gravity "):
        extra = ["--gravity", {"flipped": "0,0,9.80665", "zero": "0,0,0", "9.0": "0,0,-9.0"}[case.split()[1]]]
    elif case == "dead column":
        args["accel"] = _rewrite(logs, "accel.csv", _zero_m3)
    else:  # the first 7 s: one static pose and part of one spin cannot give positions
        args["accel"] = _rewrite(logs, "accel.csv", lambda lines: lines[:141])
        extra = ["--estimate", "position"]
    code = main(["calibrate", "--array", "paper10", "--accel", str(logs / args.get("accel", "accel.csv")),
                 "--table", str(logs / args.get("table", "table.csv")), "--gravity", "0,0,-9.80665",
                 "--out", str(logs / "never.json"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert message in err[-1] and err[-1].startswith("gfnav: error:")
    assert not (logs / "never.json").exists()
