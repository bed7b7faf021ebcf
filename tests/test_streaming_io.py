"""Chunked reading, writing and open-loop navigation (issue 13): any chunking gives the same numbers, bit for bit,
and the whole-log checks hold across chunk joins, naming the right line or row."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow.parquet as pq
import pytest

from gfnav import io
from gfnav import validation as check
from gfnav.exceptions import InputError
from gfnav.geometry import builtin_array
from gfnav.motion import ConstantMotion
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState, Trajectory
from gfnav.strapdown import OpenLoop, navigate_open_loop

ARRAY = builtin_array("paper10")
FORMATS = (".csv", ".parquet")


def log(rng, n: int = 40, h: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) and outputs (n, 10) with values that need all 17 digits."""
    return 12.5 + np.arange(n) * h, rng.standard_normal((n, 10)) * 30


def cuts(rng, n: int) -> list[tuple[int, int]]:
    """A random cutting of 0..n into pieces (1 to 12 of them, some of a single sample)."""
    ends = np.sort(rng.choice(np.arange(1, n), size=rng.integers(1, 12), replace=False))
    return list(zip(np.r_[0, ends], np.r_[ends, n]))


@pytest.mark.parametrize("suffix", FORMATS)
@pytest.mark.parametrize("rows", [1, 7, 40, 1000])
def test_accel_chunks_are_the_log_cut_in_pieces(tmp_path, rng, suffix, rows):
    t, y = log(rng)
    path = tmp_path / f"accel{suffix}"
    io.write_accel_csv(path, ARRAY, t, y)
    pieces = list(io.open_accel(path, ARRAY).chunks(rows))
    assert [start for start, _, _ in pieces] == list(range(0, len(t), rows))
    assert all(len(piece) == min(rows, len(t) - start) for start, piece, _ in pieces)
    np.testing.assert_array_equal(np.concatenate([piece for _, piece, _ in pieces]), t)
    np.testing.assert_array_equal(np.concatenate([piece for _, _, piece in pieces]), y)
    whole_t, whole_y = io.read_accel_csv(path, ARRAY)
    np.testing.assert_array_equal(whole_t, t)
    np.testing.assert_array_equal(whole_y, y)


def test_row_count_exact_for_parquet_estimated_for_csv(tmp_path, rng):
    t, y = log(rng, 3000)
    for suffix in FORMATS:
        io.write_accel_csv(tmp_path / f"a{suffix}", ARRAY, t, y)
    parquet, csv = io.open_accel(tmp_path / "a.parquet", ARRAY), io.open_accel(tmp_path / "a.csv", ARRAY)
    assert (parquet.n_rows, parquet.n_rows_exact) == (3000, True)
    assert not csv.n_rows_exact and abs(csv.n_rows - 3000) < 30  # rows of about the same length


def test_sample_interval_is_the_median_of_the_first_span_intervals():
    span = check.SAMPLE_INTERVAL_SPAN
    steps = np.r_[np.full(span // 2 + 1, 1e-3), np.full(span // 2 - 1, 3e-3), np.full(span, 2e-3)]
    t = np.r_[0.0, np.cumsum(steps)]
    assert check.sample_interval(t) == pytest.approx(1e-3, rel=1e-9)  # over the whole log the median is 2e-3
    assert float(np.median(np.diff(t))) == pytest.approx(2e-3, rel=1e-9)
    assert check.sample_interval(t[:1]) == 1.0 and check.sample_interval(t[:3]) == pytest.approx(1e-3, rel=1e-9)


def test_the_sample_interval_is_known_when_opened(tmp_path, rng):
    t, y = log(rng, 50)
    t[1:] += 2e-4 * rng.random(49)  # jitter, steps 1e-3 … 1.2e-3
    t = np.sort(t)
    io.write_accel_csv(tmp_path / "a.parquet", ARRAY, t, y)
    assert io.open_accel(tmp_path / "a.parquet", ARRAY).h == float(np.median(np.diff(t)))


def place(suffix: str, row: int) -> str:
    return f"row {row + 1}" if suffix == ".parquet" else f"line {row + 2}"


def bad_log(tmp_path, rng, suffix: str, row: int, column: int, value: float):
    t, y = log(rng)
    data = np.column_stack([t, y])
    data[row, column] = value
    path = tmp_path / f"accel{suffix}"
    io.write_csv(path, ("t", *ARRAY.ids), data)
    return str(path)


@pytest.mark.parametrize("suffix", FORMATS)
def test_time_not_increasing_at_a_chunk_join(tmp_path, rng, suffix):
    path = bad_log(tmp_path, rng, suffix, 8, 0, 12.5 + 7e-3)  # rows of 4: row 8 starts the third chunk
    with pytest.raises(InputError) as info:
        for _ in io.open_accel(path, ARRAY).chunks(4):
            pass
    assert (info.value.source, info.value.where) == (path, place(suffix, 8))
    assert info.value.message == f"time does not increase ({12.5 + 7e-3!r} then {12.5 + 7e-3!r})"


@pytest.mark.parametrize("suffix", FORMATS)
def test_gap_at_a_chunk_join(tmp_path, rng, suffix):
    t, y = log(rng)
    t[12:] += 0.5  # rows of 4: the gap is between the third and the fourth chunk
    path = tmp_path / f"accel{suffix}"
    io.write_accel_csv(path, ARRAY, t, y)
    with pytest.raises(InputError) as info:
        list(io.open_accel(path, ARRAY).chunks(4))
    assert info.value.where == place(suffix, 12)
    assert info.value.message.startswith(f"a gap of {0.501:.6g} s after t = {t[11]:.6g} s, more than 10 times")


@pytest.mark.parametrize("suffix", FORMATS)
def test_nan_in_the_third_chunk(tmp_path, rng, suffix):
    path = bad_log(tmp_path, rng, suffix, 10, 4, np.nan)
    pieces = io.open_table(path, first="t").chunks(4)
    next(pieces), next(pieces)  # the first two chunks are fine
    with pytest.raises(InputError) as info:
        next(pieces)
    assert info.value.where == place(suffix, 10)
    assert info.value.message == "column 'm4' is not a finite number (nan)"
    with pytest.raises(InputError) as info:  # an accel log's first chunks are read when it is opened
        list(io.open_accel(path, ARRAY).chunks(4))
    assert info.value.where == place(suffix, 10)


@pytest.mark.parametrize("suffix", FORMATS)
def test_gaps_warned_once_after_the_last_chunk(tmp_path, rng, capsys, suffix):
    t, y = log(rng)
    t[5:] += 2e-3  # 3 samples lost after row 4 (first chunk)
    t[21:] += 4e-3  # 5 lost at the join of chunks 3 and 4 (rows of 7): the longest
    path = tmp_path / f"accel{suffix}"
    io.write_accel_csv(path, ARRAY, t, y)
    pieces = io.open_accel(path, ARRAY).chunks(7)
    for _ in range(6):
        next(pieces)
        assert capsys.readouterr().err == ""
    assert next(pieces, None) is None
    assert capsys.readouterr().err == (f"gfnav: warning: {path}: 2 gap(s) in the log, the longest {5e-3:.6g} s "
                                       "(5 median sample intervals): integrated across\n")


def test_csv_rows_pyarrow_refuses_are_read_by_python_in_any_chunk(tmp_path, rng):
    """A field with spaces (Python's float takes it, pyarrow's parser does not) deep in the file: the rows before
    it come from pyarrow, the rest from the line-by-line reader, the same numbers."""
    t, y = log(rng, 30)
    path = tmp_path / "accel.csv"
    io.write_accel_csv(path, ARRAY, t, y)
    lines = path.read_text().splitlines()
    lines[25] = lines[25].replace(",", " , ", 1)
    path.write_text("\n".join(lines) + "\n")
    for rows in (4, 100):
        pieces = list(io.open_accel(path, ARRAY).chunks(rows))
        np.testing.assert_array_equal(np.concatenate([p for _, _, p in pieces]), y)
    lines[27] = lines[27].replace(",", ",x", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as info:
        list(io.open_accel(path, ARRAY).chunks(4))
    assert (info.value.where, info.value.message) == ("line 28", "not a number: 'x" + lines[27].split(",x")[1]
                                                      .split(",")[0] + "'")


def trajectory(rng, n: int) -> Trajectory:
    q = rng.standard_normal((n, 4))
    return Trajectory(np.arange(n) * 0.01, rng.standard_normal((n, 3)), rng.standard_normal((n, 3)),
                      q / np.linalg.norm(q, axis=1)[:, None], rng.standard_normal((n, 3)))


@pytest.mark.parametrize("suffix", FORMATS)
def test_trajectory_chunks(tmp_path, rng, suffix):
    traj = trajectory(rng, 23)
    path = tmp_path / f"truth{suffix}"
    io.write_trajectory_csv(path, traj, {"extra": np.arange(23.0)})
    pieces = list(io.open_trajectory(path).chunks(5))
    assert [len(p.t) for p in pieces] == [5, 5, 5, 5, 3]
    whole = io.read_trajectory_csv(path)
    for name in ("t", "position", "velocity", "attitude", "angular_rate"):
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in pieces]), getattr(whole, name))
        np.testing.assert_allclose(getattr(whole, name), getattr(traj, name), rtol=1e-15, atol=1e-16)
    table = io.trajectory_table(traj)
    table[17, 7:11] = 0.0  # a zero quaternion in the fourth chunk
    io.write_csv(path, io.TRAJECTORY_COLUMNS, table)
    with pytest.raises(InputError) as info:
        list(io.open_trajectory(path).chunks(5))
    assert (info.value.where, info.value.message) == (place(suffix, 17), "zero quaternion")


@pytest.mark.parametrize("every", [1, 3])
def test_writer_gives_the_same_file_whatever_the_blocks(tmp_path, rng, every):
    data = rng.standard_normal((300, 5)) * 10.0 ** rng.integers(-90, 90, (300, 5))
    data[:, 0] = np.arange(300.0)
    columns = ("t", "a", "b", "c", "d")
    for suffix in FORMATS:
        io.write_csv(tmp_path / f"whole{suffix}", columns, data, every)
        with io.TableWriter(tmp_path / f"cut{suffix}", columns, every) as writer:
            for a, b in cuts(rng, len(data)):
                writer.write(int(a), data[a:b])
        assert writer.rows == len(data[::every])
    assert (tmp_path / "cut.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    cut, whole = pq.read_table(tmp_path / "cut.parquet"), pq.read_table(tmp_path / "whole.parquet")
    assert cut.equals(whole) and cut.column_names == list(columns)
    _, back = io.read_numeric_csv(tmp_path / "cut.csv")
    np.testing.assert_array_equal(back.view(np.int64), data[::every].view(np.int64))  # exact, -0 included


def test_writer_leaves_nothing_when_the_block_fails(tmp_path):
    with pytest.raises(RuntimeError), io.TableWriter(tmp_path / "x.parquet", ("t",)) as writer:
        writer.write(0, np.zeros((3, 1)))
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


def simulated(array, n: int = 1500):
    start = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0]),
                         np.array([0.0, 0.0, -9.81]))
    motion = ConstantMotion(np.array([5.0, 1.0, 10.0]), np.array([1.0, 2.0, 3.0]))
    errors = SensorErrors.none(10).with_values(noise_density=np.full(10, 1e-4))
    return simulate(array, errors, motion, start, (n - 1) / 1000.0, 1000.0, np.random.default_rng(5))


def perturbed(rng):
    return dataclasses.replace(ARRAY, positions=ARRAY.positions + 1e-3 * rng.standard_normal(ARRAY.positions.shape))


@pytest.mark.parametrize("kind", ["closed form", "least squares", "calibrated (leak pass)"])
def test_open_loop_in_chunks_is_bit_identical(rng, kind):
    array = perturbed(rng) if kind.startswith("calibrated") else ARRAY  # the sensors' true places
    sim = simulated(array)
    solver = {"closed form": lambda: ArraySolver(ARRAY),
              "least squares": lambda: ArraySolver(ARRAY, method="least-squares"),
              "calibrated (leak pass)": lambda: ArraySolver(array, nominal=ARRAY)}[kind]()
    t, y = sim.truth.t, sim.outputs
    whole = navigate_open_loop(solver, t, y, sim.init)
    error = np.sqrt(np.mean((whole.angular_rate - sim.truth.angular_rate) ** 2, axis=0))
    assert np.all(error < 0.02)  # it navigates: σ_sq/(2|ω|) ≈ 0.002-0.005 rad/s (gfnav.solvers) at σ = 0.003 m/s²
    for _ in range(3):
        navigator = OpenLoop(solver, sim.init)
        parts = [navigator.advance(t[a:b], y[a:b]) for a, b in cuts(rng, len(t))] + [navigator.finish()]
        assert sum(len(p.t) for p in parts[:-1]) == len(t) - navigator.lag
        got = Trajectory.concatenate(parts)
        for name in ("t", "position", "velocity", "attitude", "angular_rate"):
            np.testing.assert_array_equal(getattr(got, name), getattr(whole, name))
