"""Table files in CSV and Parquet: exact float64 round trips, the same checks and one-line errors for both formats,
``--format`` and ``--output-rate``."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from ekf_data import write_log

from gfnav import io
from gfnav.cli import main
from gfnav.exceptions import InputError
from gfnav.geometry import builtin_array

ARRAY = builtin_array("paper10")
HEADER = ("t", *ARRAY.ids)


def hard_values(rng, rows: int, cols: int) -> np.ndarray:
    """Values whose 17th significant digit matters, over 200 decades, with -0, subnormals and 1e100; t increasing."""
    data = rng.uniform(-1, 1, (rows, cols)) * 10.0 ** rng.uniform(-100, 100, (rows, cols))
    data[0, 1:4] = -0.0, 5e-324, 1e100
    data[1, 1:4] = 0.1 + 0.2, 2.0**-1074 * 3, -np.nextafter(1.0, 2.0)
    data[:, 0] = 1234.5 + np.cumsum(rng.uniform(0.5e-3, 1.5e-3, rows))
    return data


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_is_bit_exact(tmp_path, rng, suffix):
    data = hard_values(rng, 2000, len(HEADER))
    path = tmp_path / f"accel{suffix}"
    io.write_csv(path, HEADER, data)
    header, back = io.read_numeric_csv(path)
    assert header == list(HEADER)
    assert back.dtype == np.float64 and back.shape == data.shape
    np.testing.assert_array_equal(back.view(np.int64), data.view(np.int64))  # bit for bit, -0 included


def test_csv_text_is_what_python_reads_back_exactly(tmp_path, rng):
    """Each CSV field, parsed by Python's float (the reference), is the value written; %.15g would not be."""
    data = hard_values(rng, 300, 4)
    io.write_csv(tmp_path / "x.csv", ("t", "a", "b", "c"), data)
    lines = (tmp_path / "x.csv").read_text().splitlines()
    assert lines[0] == "t,a,b,c"  # no quotes
    parsed = np.array([[float(f) for f in line.split(",")] for line in lines[1:]])
    np.testing.assert_array_equal(parsed.view(np.int64), data.view(np.int64))
    fifteen = np.array([[float(f"{v:.15g}") for v in row] for row in data])
    assert np.count_nonzero(fifteen != data) > data.size // 2  # the old format lost digits here


def parquet(path, columns: dict) -> str:
    pq.write_table(pa.table(columns), path)
    return str(path)


def good_columns(rows: int = 4) -> dict:
    columns = {"t": np.arange(rows) * 1e-3}
    columns.update({sid: np.full(rows, 1.0 + k) for k, sid in enumerate(ARRAY.ids)})
    return columns


def with_value(name: str, row: int, value: float) -> dict:
    columns = good_columns()
    columns[name] = columns[name].copy()
    columns[name][row] = value
    return columns


@pytest.mark.parametrize(("columns", "where", "message"), [
    ({k: v for k, v in good_columns().items() if k != "m7"}, "columns", "missing sensor column(s) m7"),
    ({**good_columns(), "m11": np.zeros(4)}, "columns", "unknown sensor id(s) m11"),
    ({"m1": np.zeros(4), **good_columns()}, "columns", "first column must be 't', found 'm1'"),
    ({**good_columns(), "m3": np.array(["1", "2", "3", "4"])}, "columns", "column 'm3' holds string values, not"),
    ({**good_columns(), "m3": np.array([True, False, True, False])}, "columns", "column 'm3' holds bool values"),
    ({**good_columns(), "m5": pa.array([1.0, None, 2.0, 3.0])}, "row 2", "column 'm5' has no value (null)"),
    (with_value("m4", 2, np.nan), "row 3", "column 'm4' is not a finite number (nan)"),
    (with_value("m4", 3, -np.inf), "row 4", "column 'm4' is not a finite number (infinite"),
    (with_value("m2", 1, 1e101), "row 2", "column 'm2': must be at most 1e+100 in magnitude"),
    (with_value("m2", 1, -2e6), "row 2", "sensor m2: -2e+06 is beyond the physical limit"),
    (with_value("t", 2, 0.001), "row 3", "time does not increase (0.001 then 0.001)"),
    ({k: v[:0] for k, v in good_columns().items()}, "row 1", "no data rows"),
])
def test_parquet_input_errors_name_file_and_place(tmp_path, columns, where, message):
    path = parquet(tmp_path / "accel.parquet", columns)
    with pytest.raises(InputError) as info:
        io.read_accel_csv(path, ARRAY)
    assert (info.value.source, info.value.where) == (path, where)
    assert info.value.message.startswith(message)


def test_parquet_integer_columns_read_as_float64(tmp_path):
    columns = {**good_columns(), "m1": np.array([1, -2, 3, 2**19], dtype=np.int64),
               "m2": np.array([0.5, 1.5, 2.5, 3.25], dtype=np.float32)}
    _, y = io.read_accel_csv(parquet(tmp_path / "a.parquet", columns), ARRAY)
    assert y.dtype == np.float64
    np.testing.assert_array_equal(y[:, 0], [1.0, -2.0, 3.0, 2.0**19])
    np.testing.assert_array_equal(y[:, 1], [0.5, 1.5, 2.5, 3.25])


def test_parquet_row_places_in_shared_checks(tmp_path):
    """The checks after reading (quaternions, gaps, σ) name Parquet rows too."""
    traj = {name: np.zeros(3) for name in io.TRAJECTORY_COLUMNS}
    traj["t"], traj["qw"] = np.arange(3.0), np.array([1.0, 1.0, 0.0])
    with pytest.raises(InputError) as info:
        io.read_trajectory_csv(parquet(tmp_path / "truth.parquet", traj))
    assert (info.value.where, info.value.message) == ("row 3", "zero quaternion")
    columns = good_columns(30)
    columns["t"] = np.r_[np.arange(20) * 1e-3, 1.0 + np.arange(10) * 1e-3]
    with pytest.raises(InputError) as info:
        io.read_accel_csv(parquet(tmp_path / "gap.parquet", columns), ARRAY)
    assert info.value.where == "row 21" and "split the log at this row" in info.value.message
    fixes = {"t": [1.0, 2.0], "px": [0.0, 0.0], "py": [0.0, 0.0], "pz": [0.0, 0.0], "sigma": [1.0, 0.0]}
    with pytest.raises(InputError) as info:
        io.read_aiding_csv(parquet(tmp_path / "pos.parquet", fixes), "position", 1.0)
    assert info.value.where == "row 2" and info.value.message.startswith("sigma must be positive")


def test_not_a_parquet_file_is_one_line(tmp_path, capsys):
    (tmp_path / "accel.parquet").write_text("t,m1\n0,1\n")
    (tmp_path / "init.toml").write_text("gravity = [0.0, 0.0, 0.0]\nposition = [0.0, 0.0, 0.0]\n"
                                        "velocity = [0.0, 0.0, 0.0]\nattitude = [1.0, 0.0, 0.0, 0.0]\n")
    code = main(["navigate", "--array", "paper10", "--accel", str(tmp_path / "accel.parquet"),
                 "--init", str(tmp_path / "init.toml"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert err.startswith(f"gfnav: error: {tmp_path / 'accel.parquet'}: not a Parquet file")
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 2 s simulated paper10 log (1 kHz) with position fixes and truth, in CSV and (converted) in Parquet."""
    d = tmp_path_factory.mktemp("log")
    write_log(d, "paper10", 2.0, np.random.default_rng(11))
    for stem in ("accel", "truth", "pos"):
        header, data = io.read_numeric_csv(d / f"{stem}.csv")
        io.write_csv(d / f"{stem}.parquet", header, data)
    return d


def navigate(d, out, suffix: str, *extra: str) -> list[str]:
    return ["navigate", "--array", "paper10", "--accel", str(d / f"accel{suffix}"), "--init", str(d / "init.toml"),
            "--position", str(d / f"pos{suffix}"), "--truth", str(d / f"truth{suffix}"), "--smooth", "--out",
            str(out), *extra]


TABLES = ("openloop", "ekf", "smoothed", "sensor_errors", "innovations")


def without_plots(patch: pytest.MonkeyPatch) -> None:
    """Plots as empty files: they take most of a short run's time here and are tested in test_plots."""
    import gfnav.plots.filter as plots

    for name in ("plot_errors", "plot_sensor_errors", "plot_tracks"):
        patch.setattr(plots, name, lambda path, *args, **kwargs: open(path, "wb").close())


@pytest.fixture
def no_plots(monkeypatch):
    without_plots(monkeypatch)


@pytest.fixture(scope="module")
def csv_run(logged, tmp_path_factory):
    """The outputs of the log navigated from CSV into CSV, every sample."""
    out = tmp_path_factory.mktemp("csv") / "out"
    with pytest.MonkeyPatch.context() as patch:
        without_plots(patch)
        assert main(navigate(logged, out, ".csv")) == 0
    return out


@pytest.mark.usefixtures("no_plots")
def test_csv_and_parquet_inputs_and_outputs_give_identical_results(logged, csv_run, tmp_path):
    """Navigated from Parquet into Parquet, in a folder a CSV run wrote: the same numbers, and the CSV files gone."""
    out = tmp_path / "out"
    shutil.copytree(csv_run, out)
    assert main(navigate(logged, out, ".parquet", "--format", "parquet")) == 0
    for stem in TABLES:
        header_csv, from_csv = io.read_numeric_csv(csv_run / f"{stem}.csv")
        header_pq, from_pq = io.read_numeric_csv(out / f"{stem}.parquet")
        assert header_csv == header_pq, stem
        np.testing.assert_array_equal(from_csv.view(np.int64), from_pq.view(np.int64), err_msg=stem)
        assert pq.read_schema(out / f"{stem}.parquet").types == [pa.float64()] * len(header_pq)
    files = json.loads((out / "run.json").read_text())["files"]
    assert {f"{stem}.parquet" for stem in TABLES} <= set(files)
    names = {p.name for p in out.iterdir()}
    assert not any(name.endswith(".csv") for name in names | set(files)) and not any(
        n.startswith(".gfnav") for n in names)
    summaries = [json.loads((place / "summary.json").read_text()) for place in (csv_run, out)]
    assert summaries[0]["truth"] == summaries[1]["truth"]


@pytest.mark.usefixtures("no_plots")
def test_output_rate_keeps_exactly_every_kth_row(logged, csv_run, tmp_path):
    assert main(navigate(logged, tmp_path / "some", ".csv", "--output-rate", "30")) == 0
    k = round(1000 / 30)  # 33
    for stem in ("openloop", "ekf", "smoothed"):
        _, full = io.read_numeric_csv(csv_run / f"{stem}.csv")
        _, kept = io.read_numeric_csv(tmp_path / "some" / f"{stem}.csv")
        assert len(kept) == -(-len(full) // k)
        np.testing.assert_array_equal(kept, full[::k])
    for stem in ("sensor_errors", "innovations"):  # not per-sample: all rows
        np.testing.assert_array_equal(io.read_numeric_csv(tmp_path / "some" / f"{stem}.csv")[1],
                                      io.read_numeric_csv(csv_run / f"{stem}.csv")[1])


@pytest.mark.parametrize(("rate", "message"), [
    ("1500", "--output-rate: 1500 Hz is above the log's sample rate, 1000 Hz"),
    ("0", "--output-rate: must be positive"),
    ("-5", "--output-rate: must be positive"),
    ("nan", "--output-rate: must be a finite number"),
])
def test_output_rate_out_of_range_is_one_line(logged, tmp_path, capsys, rate, message):
    capsys.readouterr()
    assert main(navigate(logged, tmp_path / "out", ".csv", "--output-rate", rate)) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert errors == [f"gfnav: error: {message}"]
    assert not (tmp_path / "out").exists()


@pytest.mark.usefixtures("no_plots")
def test_simulate_writes_parquet_that_navigate_reads(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text('duration = 2.0\nsample_rate = 200.0\ngravity = [0.0, 0.0, -9.8]\nseed = 3\n'
                        'array = "paper10"\n[motion]\ntype = "constant"\nspecific_force = [0.0, 0.0, 9.8]\n'
                        'angular_rate = [0.1, 0.2, 0.3]\n[aiding.position]\nrate = 1.0\nsigma = 0.1\n')
    for fmt in ("csv", "parquet"):
        assert main(["simulate", str(scenario), "--out", str(tmp_path / fmt), "--format", fmt]) == 0
    assert set(json.loads((tmp_path / "parquet" / "run.json").read_text())["files"]) == {
        "accel.parquet", "truth.parquet", "position.parquet", "init.toml", "sensor_errors.toml"}
    for stem in ("accel", "truth", "position"):
        a, b = (io.read_numeric_csv(tmp_path / fmt / f"{stem}.{fmt}") for fmt in ("csv", "parquet"))
        assert a[0] == b[0]
        np.testing.assert_array_equal(a[1], b[1])
    sim = tmp_path / "parquet"
    assert main(["navigate", "--array", "paper10", "--accel", str(sim / "accel.parquet"), "--init",
                 str(sim / "init.toml"), "--position", str(sim / "position.parquet"), "--truth",
                 str(sim / "truth.parquet"), "--out", str(sim)]) == 0
    assert (sim / "ekf.csv").is_file() and (sim / "accel.parquet").is_file()  # navigate keeps simulate's files
