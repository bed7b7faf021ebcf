"""cal.json round trip and errors, the table log reader, the schedule generator."""

from __future__ import annotations

import json

import numpy as np
import pytest
from calibration_data import GRAVITY, paper10_case, short_schedule

from gfnav.calibration.calfile import Calibration, apply_calibration, read_calibration, write_calibration
from gfnav.calibration.model import CLASSES
from gfnav.calibration.report import to_calibration
from gfnav.calibration.schedule import (
    align_logs,
    default_plan,
    plan_directions,
    read_table_csv,
    scenario_toml,
    segment_log,
)
from gfnav.calibration.solver import calibrate
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray, builtin_array
from gfnav.io import write_csv
from gfnav.motion import ConstantMotion
from gfnav.rotation import quat_rotate
from gfnav.sensor_model import SensorErrors, misaligned_axes
from gfnav.simulation import read_scenario, scenario_from_dict, simulate
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState

ARRAY = builtin_array("paper10", 0.1)


def _calibration(with_position: bool = True) -> Calibration:
    rng = np.random.default_rng(0)
    n = ARRAY.n
    axis = ARRAY.axes + rng.normal(0, 1e-3, (n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    sig = np.full(n, 1e-5)
    sig[3] = np.nan  # not estimated
    pos = (ARRAY.positions + 1e-3, np.full((n, 3), 2e-5)) if with_position else (None, None)
    return Calibration(ARRAY.ids, rng.normal(0, 0.05, n), sig, rng.normal(0, 1e-3, n), sig, axis, sig, *pos,
                       extra={"residuals": {"rms": 1e-3}})


@pytest.mark.parametrize("with_position", [True, False])
def test_round_trip(tmp_path, with_position):
    cal = _calibration(with_position)
    write_calibration(tmp_path / "cal.json", cal, ARRAY)
    back = read_calibration(tmp_path / "cal.json", ARRAY)
    for name in ("bias", "bias_sigma", "scale", "scale_sigma", "axis", "axis_sigma", "position", "position_sigma"):
        a, b = getattr(cal, name), getattr(back, name)
        assert (a is None and b is None) or np.array_equal(a, b, equal_nan=True)
    assert back.extra["residuals"] == {"rms": 1e-3}
    assert json.loads((tmp_path / "cal.json").read_text())["sensors"]["m4"]["bias_sigma"] is None


def test_apply_calibration():
    cal = _calibration()
    arr, correct = apply_calibration(ARRAY, cal)
    assert np.allclose(arr.axes, cal.axis, rtol=0, atol=1e-15) and np.array_equal(arr.positions, cal.position)
    # The correction inverts the output model y = (1 + scale)·x + bias to round-off.
    x = np.random.default_rng(3).normal(0, 10.0, (50, ARRAY.n))
    y = (1 + cal.scale) * x + cal.bias
    np.testing.assert_allclose(correct(y), x, rtol=0, atol=1e-13 * np.max(np.abs(x)))


def _edit(tmp_path, change) -> str:
    write_calibration(tmp_path / "cal.json", _calibration(), ARRAY)
    doc = json.loads((tmp_path / "cal.json").read_text())
    change(doc)
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    return str(tmp_path / "bad.json")


@pytest.mark.parametrize("change, message", [
    (lambda d: d["sensors"].pop("m3"), "missing sensor"),
    (lambda d: d["sensors"].update(x9=d["sensors"]["m1"]), "unknown sensor id"),
    (lambda d: d["sensors"]["m2"].update(axis=[1.0, 0.1, 0.0]), "not a unit vector"),
    (lambda d: d["sensors"]["m2"].update(bias="0.1"), "bias: must be a finite number"),
    (lambda d: d["sensors"]["m2"].update(scale_sigma=-1.0), "cannot be negative"),
    (lambda d: d["sensors"]["m2"].pop("position"), "every sensor or none"),
    (lambda d: d.pop("sensors"), "'sensors' object"),
    (lambda d: d.pop("format"), "format: missing key"),
    (lambda d: d.update(format="gfnav-calibration 1"), "format: 'gfnav-calibration 1' files .* recalibrate"),
    (lambda d: d.update(format="gfnav-calibration 9"), "format: unknown format 'gfnav-calibration 9'"),
    (lambda d: d.update(array="triad12"), "array: the calibration is for array 'triad12', not 'paper10'"),
    (lambda d: d.pop("array"), "array: missing key"),
    (lambda d: d.update(d=0.2), r"d: the calibration is for d = 0.2 m, not 0.1 m \(--d\)"),
    (lambda d: d.update(layout_sha256="0" * 64), "layout_sha256: the calibration is for another layout"),
    (lambda d: [e.update(axis=[1.0, 0.0, 0.0]) for e in d["sensors"].values()],
     "sensors: the calibrated axes and positions make a degenerate layout: it cannot observe dwy, dwz, fy, fz, "),
])
def test_bad_files(tmp_path, change, message):
    with pytest.raises(InputError, match=message) as info:
        read_calibration(_edit(tmp_path, change), ARRAY)
    assert "bad.json" in str(info.value)


def test_a_user_layout_is_checked_by_its_hash(tmp_path):
    moved = SensorArray("custom", ARRAY.ids, ARRAY.positions, ARRAY.axes)
    write_calibration(tmp_path / "cal.json", _calibration(), moved)
    assert "d" not in json.loads((tmp_path / "cal.json").read_text())
    assert read_calibration(tmp_path / "cal.json", moved).ids == ARRAY.ids
    other = SensorArray("custom", ARRAY.ids, ARRAY.positions + [0.0, 0.0, 1e-3], ARRAY.axes)
    with pytest.raises(InputError, match="layout_sha256: the calibration is for another layout of array 'custom'"):
        read_calibration(tmp_path / "cal.json", other)


def test_written_calibration_matches_the_truth_within_sigma(tmp_path):
    """cal.json from a simulated run with every class estimated: axis, bias, scale and positions read back
    against the simulated truth within 5σ."""
    array, kin, theta, y = paper10_case(seed=12, noise_density=1e-4)
    result = calibrate(array, kin, y, tuple(CLASSES), explicit=True)
    write_calibration(tmp_path / "cal.json", to_calibration(result, {}), array)
    cal = read_calibration(tmp_path / "cal.json", array)
    assert np.all(np.abs(cal.bias - theta[:, 0]) < 5 * cal.bias_sigma)
    assert np.all(np.abs(cal.scale - theta[:, 1]) < 5 * cal.scale_sigma)
    tilt = np.arccos(np.minimum(1.0, np.sum(cal.axis * misaligned_axes(array.axes, theta[:, 2:4]), axis=1)))
    assert np.all(tilt < 5 * cal.axis_sigma)
    assert np.all(np.abs(cal.position - (array.positions + theta[:, 4:])) < 5 * cal.position_sigma)
    assert np.max(np.abs(theta[:, 4:]) / cal.position_sigma) > 20  # the offsets are well resolved: a sign shows


def test_not_json(tmp_path):
    (tmp_path / "cal.json").write_text("{sensors: ")
    with pytest.raises(InputError, match="not a valid JSON"):
        read_calibration(tmp_path / "cal.json", ARRAY)


def test_calibrated_solver_on_nominal_geometry_is_the_array_solver():
    rng = np.random.default_rng(1)
    y = rng.normal(0, 1, (20, ARRAY.n))
    a, b = ArraySolver(ARRAY, method="least-squares"), ArraySolver(ARRAY, nominal=ARRAY)
    assert np.allclose(a.terms(y), b.terms(y), equal_nan=True, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- table logs and schedules

def test_schedule_poses_and_spins():
    sched = short_schedule()
    t = np.arange(0, sched.duration, 0.05)
    k = sched.kinematics(t, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), GRAVITY)
    index = sched.segment_index(t)
    ups = set()
    for i, seg in enumerate(sched.segments):
        rows = index == i
        if seg.kind == "static":
            f = k.specific_force[rows]
            assert np.allclose(f, f[0], atol=1e-9) and np.allclose(k.angular_rate[rows], 0)
            ups.add(tuple(np.round(f[0] / 9.80665, 9)))
    assert len(ups) == 6 == len(plan_directions(default_plan()))
    spins = [(s.axis, s.rate) for s in sched.segments if s.kind == "spin"]
    assert len({abs(r) for _, r in spins}) >= 2 and {np.sign(r) for _, r in spins} == {1.0, -1.0}
    assert len({a for a, _ in spins}) == 3


def _table(tmp_path, **drop):
    sched = short_schedule()
    t = np.arange(0, 40, 0.02)
    k = sched.kinematics(t, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), GRAVITY)
    cols = ["t", "qw", "qx", "qy", "qz", "wx", "wy", "wz", "dwx", "dwy", "dwz"]
    data = np.column_stack([t, k.attitude, k.angular_rate, k.angular_accel])
    keep = [i for i, c in enumerate(cols) if c not in drop]
    write_csv(tmp_path / "table.csv", [cols[i] for i in keep], data[:, keep])
    return tmp_path / "table.csv", k


def test_table_reader_and_segments(tmp_path):
    path, k = _table(tmp_path)
    table = read_table_csv(path)
    assert np.allclose(table.specific_force(GRAVITY), k.specific_force, atol=1e-12)
    index, labels = segment_log(table, table.specific_force(GRAVITY))
    assert labels[0] == "0: static up +z" and any("spin 1.5 rad/s about +z" in lab for lab in labels)
    assert index[0] == 0 and np.all(np.diff(index) >= 0)


def test_table_reader_differentiates_the_rate(tmp_path):
    path, k = _table(tmp_path, dwx=1, dwy=1, dwz=1)
    table = read_table_csv(path)
    err = table.angular_accel - k.angular_accel
    assert np.sqrt(np.mean(err**2)) < 1e-3 * np.max(np.abs(k.angular_accel))


def test_table_reader_errors(tmp_path):
    path, _ = _table(tmp_path, wz=1)
    with pytest.raises(InputError, match=r"missing column.*wz"):
        read_table_csv(path)
    path, _ = _table(tmp_path, dwz=1)
    with pytest.raises(InputError, match=r"missing column.*dwz"):
        read_table_csv(path)
    text = path.read_text().splitlines()
    text[5] = text[5].replace(text[5].split(",")[2], "nan", 1)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match="line 6"):
        read_table_csv(path)


def test_align_logs(tmp_path):
    path, _ = _table(tmp_path)
    table = read_table_csv(path)
    y = np.zeros((len(table.t), 2))
    out, sub = align_logs(table.t[10:], y[10:], table)
    assert len(out) == len(sub.t) == len(table.t) - 10
    with pytest.raises(InputError, match="do not overlap"):
        align_logs(table.t + 100.0, y, table)
    with pytest.raises(InputError, match="do not match"):
        align_logs(table.t + 0.03, y, table)


def test_scenario_toml_parses():
    import tomllib

    text = scenario_toml(short_schedule(), random_errors={"bias": 0.05})
    scenario = scenario_from_dict(tomllib.loads(text))
    assert scenario.motion == short_schedule()
    assert scenario.errors.bias.std() > 0


@pytest.mark.parametrize("passes, tol", [(0, None), (1, 1e-5), (2, 1e-8)])
def test_calibrated_solver_removes_the_leak_of_unobservable_terms(passes, tol):
    rng = np.random.default_rng(2)
    errors = SensorErrors.none(ARRAY.n).with_values(misalignment=rng.normal(0, 3.5e-3, (ARRAY.n, 2)))
    init = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.array([1.0, 2.0, 3.0]), np.zeros(3))
    sim = simulate(ARRAY, errors, ConstantMotion(np.array([50.0, 10, 10]), np.array([1.0, 2, 3])), init, 1.0, 1000.0)
    true = ARRAY.with_axes(misaligned_axes(ARRAY.axes, errors.misalignment))
    solution = ArraySolver(true, nominal=ARRAY, leak_passes=passes).solve(sim.truth.t, sim.outputs, init.angular_rate)
    err = np.max(np.abs(solution.angular_rate - sim.truth.angular_rate))
    if tol is None:
        assert err > 1e-3  # q·r = 6 rad²/s² leaks through the misalignment
    else:
        assert err < tol


def test_gfnav_does_not_import_casadi():
    import subprocess
    import sys

    code = ("import sys, gfnav, gfnav.cli, gfnav.calibration.calfile, gfnav.calibration.schedule; "
            "assert 'casadi' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_table_reader_origin_acceleration(tmp_path):
    path, k = _table(tmp_path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0] + ",ax,ay,az"] + [row + ",1,2,3" for row in lines[1:]]) + "\n")
    table = read_table_csv(path)
    conj = k.attitude * np.array([1.0, -1, -1, -1])
    assert np.allclose(table.specific_force(GRAVITY), quat_rotate(conj, np.array([1.0, 2, 3]) - GRAVITY), atol=1e-9)


def test_schedule_command_writes_a_scenario(tmp_path, capsys):
    from gfnav.cli import main

    assert main(["schedule", str(tmp_path / "s.toml"), "--random-errors", "--rates", "2,4", "--static-time", "5",
                 "--spin-time", "8"]) == 0
    assert "segments" in capsys.readouterr().out
    scenario = read_scenario(str(tmp_path / "s.toml"))
    assert {abs(s.rate) for s in scenario.motion.segments if s.kind == "spin"} == {2.0, 4.0}
    assert scenario.duration == scenario.motion.duration and scenario.errors.scale.std() > 0


@pytest.mark.parametrize(("option", "expected"), [
    (["--array", "paper11"], "unknown array 'paper11'"),
    (["--rates", "1.5,x"], "--rates: must be comma-separated positive numbers in rad/s, got '1.5,x'"),
    (["--rates", "0,2"], "--rates: must be comma-separated positive numbers"),
    (["--spin-time", "3"], "--spin-time: must be at least 4 s"),
    (["--sample-rate", "0"], "--sample-rate: must be positive"),
    (["--d", "-0.1"], "positive number of metres"),
])
def test_schedule_command_refuses_bad_options(tmp_path, capsys, option, expected):
    from gfnav.cli import main

    assert main(["schedule", str(tmp_path / "s.toml"), *option]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("gfnav: error: ") and expected in err[0]
    assert not list(tmp_path.iterdir())


def test_schedule_command_names_an_array_file_relative_to_the_scenario(tmp_path, capsys):
    from gfnav.cli import main

    (tmp_path / "arrays").mkdir()
    (tmp_path / "arrays" / "a.toml").write_text(
        "".join(f'[[sensor]]\nid = "m{k}"\nposition = {list(p)}\naxis = {list(a)}\n'
                for k, (p, a) in enumerate(zip(ARRAY.positions.tolist(), ARRAY.axes.tolist()), start=1)))
    assert main(["schedule", str(tmp_path / "out" / "s.toml"), "--array", str(tmp_path / "arrays" / "a.toml")]) == 0
    scenario = read_scenario(str(tmp_path / "out" / "s.toml"))
    assert scenario.array.ids == ARRAY.ids and np.array_equal(scenario.array.positions, ARRAY.positions)


@pytest.mark.parametrize("change, message", [
    (lambda d: [e.update(axis=[1.0, 0.0, 0.0]) for e in d["sensors"].values()], "sensors: the calibrated axes"),
    (lambda d: d.update(array="triad12"), "array: the calibration is for array 'triad12'"),
])
def test_navigate_refuses_a_mismatched_calibration_in_one_line(tmp_path, capsys, change, message):
    from gfnav.cli import main
    from gfnav.io import write_accel_csv, write_init_toml

    init = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.array([1.0, 2.0, 3.0]), GRAVITY)
    write_init_toml(tmp_path / "init.toml", init)
    write_accel_csv(tmp_path / "accel.csv", ARRAY, np.arange(5) * 0.01, np.zeros((5, ARRAY.n)))
    code = main(["navigate", "--array", "paper10", "--accel", str(tmp_path / "accel.csv"), "--init",
                 str(tmp_path / "init.toml"), "--calibration", _edit(tmp_path, change), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("gfnav: error: ") and message in err[0]
    assert "bad.json" in err[0] and not (tmp_path / "o").exists()
