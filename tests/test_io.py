"""gfnav.io: the file contracts, every malformed input named by file and line or key, atomic writes."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from gfnav.exceptions import InputError
from gfnav.geometry import builtin_array
from gfnav.io import (
    TRAJECTORY_COLUMNS,
    atomic_write,
    read_accel_csv,
    read_init_toml,
    read_toml,
    read_trajectory_csv,
    to_toml,
    write_accel_csv,
    write_init_toml,
    write_trajectory_csv,
)
from gfnav.state import InitialState, Trajectory

ARRAY = builtin_array("paper10")


def accel_text(columns: list[str], rows: list[list[float]]) -> str:
    return ",".join(columns) + "\n" + "".join(",".join(repr(v) for v in row) + "\n" for row in rows)


def error_of(call, *args) -> InputError:
    with pytest.raises(InputError) as info:
        call(*args)
    return info.value


def test_accel_columns_in_any_order(tmp_path, rng):
    y = rng.standard_normal((5, 10))
    t = np.arange(5) * 0.001
    order = [3, 9, 0, 1, 7, 2, 8, 4, 6, 5]
    path = tmp_path / "accel.csv"
    path.write_text(accel_text(["t"] + [ARRAY.ids[k] for k in order],
                               np.column_stack([t, y[:, order]]).tolist()))
    t_read, y_read = read_accel_csv(path, ARRAY)
    np.testing.assert_array_equal(t_read, t)
    np.testing.assert_array_equal(y_read, y)


def test_accel_round_trip_is_exact(tmp_path, rng):
    t, y = np.arange(100) * 1e-3 + 1234.5, rng.standard_normal((100, 10)) * 300
    write_accel_csv(tmp_path / "a.csv", ARRAY, t, y)
    t2, y2 = read_accel_csv(tmp_path / "a.csv", ARRAY)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(y2, y)


HEADER = ["t"] + list(ARRAY.ids)
GOOD = [[0.0] + [1.0] * 10, [0.001] + [2.0] * 10, [0.002] + [3.0] * 10]


@pytest.mark.parametrize(("text", "where", "msg"), [
    (accel_text(HEADER[:-1], [r[:-1] for r in GOOD]), "line 1", "missing sensor column(s) m10"),
    (accel_text(HEADER + ["m11"], [r + [0.0] for r in GOOD]), "line 1", "unknown sensor id(s) m11"),
    (accel_text(HEADER[1:] + ["t"], GOOD), "line 1", "first column must be 't'"),
    (accel_text(HEADER[:2] + HEADER[1:], [r[:2] + r[1:] for r in GOOD]), "line 1", "duplicate column 'm1'"),
    (accel_text(HEADER, GOOD) + "0.003,1,2\n", "line 5", "expected 11 fields, found 3"),
    (accel_text(HEADER, GOOD).replace("2.0", "two", 1), "line 3", "not a number: 'two'"),
    (accel_text(HEADER, GOOD).replace("3.0", "nan", 1), "line 4", "is not a finite number"),
    (accel_text(HEADER, GOOD).replace("3.0", "inf", 1), "line 4", "is not a finite number"),
    (accel_text(HEADER, [GOOD[0], GOOD[2], GOOD[1]]), "line 4", "time does not increase"),
    (accel_text(HEADER, [GOOD[0], GOOD[0]]), "line 3", "time does not increase"),
    (accel_text(HEADER, []), "line 2", "no data rows"),
    ("", "line 1", "empty file"),
])
def test_accel_errors_name_file_and_line(tmp_path, text, where, msg):
    path = tmp_path / "accel.csv"
    path.write_text(text)
    err = error_of(read_accel_csv, path, ARRAY)
    assert (err.source, err.where) == (str(path), where)
    assert msg in err.message


def test_missing_or_binary_files(tmp_path):
    assert error_of(read_accel_csv, tmp_path / "none.csv", ARRAY).message == "file not found"
    assert "directory" in error_of(read_accel_csv, tmp_path, ARRAY).message
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00\x81")
    assert error_of(read_accel_csv, tmp_path / "bin.csv", ARRAY).message == "not a text file"
    assert error_of(read_toml, tmp_path / "none.toml").message == "file not found"


def test_trajectory_round_trip_and_extra_columns(tmp_path, rng):
    q = rng.standard_normal((20, 4))
    traj = Trajectory(np.arange(20) * 0.1, rng.standard_normal((20, 3)), rng.standard_normal((20, 3)),
                      q / np.linalg.norm(q, axis=1, keepdims=True), rng.standard_normal((20, 3)))
    path = tmp_path / "traj.csv"
    write_trajectory_csv(path, traj, extra={"sigma": np.ones(20)})
    assert path.read_text().splitlines()[0] == ",".join(TRAJECTORY_COLUMNS) + ",sigma"
    back = read_trajectory_csv(path)
    for name in ("t", "position", "velocity", "attitude", "angular_rate"):
        np.testing.assert_allclose(getattr(back, name), getattr(traj, name), rtol=1e-14, atol=1e-15)


def test_trajectory_with_a_zero_quaternion(tmp_path):
    path = tmp_path / "traj.csv"
    rows = [[0.0] * 7 + [1.0, 0, 0, 0] + [0.0] * 3, [0.1] + [0.0] * 13]
    path.write_text(accel_text(list(TRAJECTORY_COLUMNS), rows))
    err = error_of(read_trajectory_csv, path)
    assert (err.where, err.message) == ("line 3", "zero quaternion")
    path.write_text(accel_text(list(TRAJECTORY_COLUMNS[:-1]), [r[:-1] for r in rows]))
    assert "missing column(s) wz" in error_of(read_trajectory_csv, path).message


INIT = """t0 = 0.5
position = [1.0, 2.0, 3.0]
velocity = [0.0, 0.0, 0.0]
attitude = [1.0, 0.0, 0.0, 0.0]
angular_rate = [1.0, 2.0, 3.0]
gravity = [0.0, 0.0, 0.0]
"""


def test_init_round_trip(tmp_path):
    init = InitialState(np.array([1.0, -2.0, 3.5]), np.array([0.1, 0.2, 0.3]), np.array([0.5, 0.5, 0.5, 0.5]),
                        np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 9.81]), 12.25)
    write_init_toml(tmp_path / "init.toml", init)
    back = read_init_toml(tmp_path / "init.toml")
    for name in ("position", "velocity", "attitude", "angular_rate", "gravity"):
        np.testing.assert_array_equal(getattr(back, name), getattr(init, name))
    assert back.t0 == 12.25


def test_init_without_angular_rate_parses_and_round_trips(tmp_path):
    (tmp_path / "init.toml").write_text(INIT.replace("angular_rate = [1.0, 2.0, 3.0]\n", ""))
    init = read_init_toml(tmp_path / "init.toml")
    assert init.angular_rate is None
    np.testing.assert_array_equal(init.position, [1.0, 2.0, 3.0])
    write_init_toml(tmp_path / "back.toml", init)
    assert "angular_rate" not in (tmp_path / "back.toml").read_text()
    assert read_init_toml(tmp_path / "back.toml").angular_rate is None


def test_init_quaternion_is_normalised(tmp_path):
    (tmp_path / "init.toml").write_text(INIT.replace("[1.0, 0.0, 0.0, 0.0]", "[0.0, 0.6, 0.0, 0.8000001]"))
    np.testing.assert_allclose(np.linalg.norm(read_init_toml(tmp_path / "init.toml").attitude), 1.0, rtol=1e-15)


@pytest.mark.parametrize(("edit", "where", "msg"), [
    (("attitude = [1.0, 0.0, 0.0, 0.0]", "attitude = [0.0, 0.0, 0.0, 0.0]"), "attitude", "zero quaternion"),
    (("attitude = [1.0, 0.0, 0.0, 0.0]", "attitude = [2.0, 0.0, 0.0, 0.0]"), "attitude", "not unit length"),
    (("gravity = [0.0, 0.0, 0.0]\n", ""), "gravity", "missing key"),
    (("position = [1.0, 2.0, 3.0]", "position = [1.0, 2.0]"), "position", "list of 3 numbers"),
    (("velocity = [0.0, 0.0, 0.0]", 'velocity = [0.0, "a", 0.0]'), "velocity", "list of 3 numbers"),
    (("velocity = [0.0, 0.0, 0.0]", "velocity = [0.0, nan, 0.0]"), "velocity", "finite"),
    (("t0 = 0.5", 't0 = "soon"'), "t0", "finite number"),
    (("t0 = 0.5", "t0 = 0.5\nspeed = 3"), "speed", "unknown key"),
    (("gravity = [0.0, 0.0, 0.0]", "gravity = [0.0, 0.0, 0.0"), "end of file", "invalid TOML: Unclosed array"),
    (("t0 = 0.5", "t0 = = 0.5"), "line 1", "invalid TOML"),
])
def test_init_errors_name_file_and_key(tmp_path, edit, where, msg):
    path = tmp_path / "init.toml"
    path.write_text(INIT.replace(*edit))
    err = error_of(read_init_toml, path)
    assert (err.source, err.where) == (str(path), where)
    assert msg in err.message
    assert str(err) == f"{path}: {where}: {err.message}"


def test_toml_writer_round_trips_through_tomllib():
    data = {"name": 'a "quoted" \\ name', "n": 3, "x": 0.1, "big": float("inf"), "flag": True,
            "v": [1.0, 2.5e-17, -3.0], "sensor": {"m1": {"bias": 1e-3, "misalignment": [0.001, -0.002]},
                                                   "m2": {"bias": -2.0}}}
    assert tomllib.loads(to_toml(data)) == data


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "sub" / "out.csv"
    with pytest.raises(RuntimeError), atomic_write(target) as handle:
        handle.write("half a file")
        raise RuntimeError("disk on fire")
    assert list((tmp_path / "sub").iterdir()) == []
    with atomic_write(target) as handle:
        handle.write("whole\n")
    assert target.read_text() == "whole\n"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["out.csv"]


def test_atomic_write_replaces_an_existing_file_only_on_success(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(ValueError), atomic_write(target) as handle:
        handle.write("new")
        raise ValueError
    assert target.read_text() == "old"
    assert not list(tmp_path.glob("*.part"))
