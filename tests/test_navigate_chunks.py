"""``gfnav navigate`` in small chunks writes what it writes in one chunk: per-sample tables byte for byte."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ekf_data import write_log

from gfnav import navigation
from gfnav.cli import main
from gfnav.streaming import ThinnedRows

TABLES = ("openloop", "ekf", "smoothed", "sensor_errors", "innovations")


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    d = tmp_path_factory.mktemp("log")
    write_log(d, "paper10", 6.0, np.random.default_rng(7))
    return d


def _run(d, out, fmt, chunk, monkeypatch):
    monkeypatch.setattr(navigation, "CHUNK_SAMPLES", chunk)
    argv = ["navigate", "--array", "paper10", "--accel", str(d / "accel.csv"), "--init", str(d / "init.toml"),
            "--position", str(d / "pos.csv"), "--truth", str(d / "truth.csv"), "--smooth", "--format", fmt,
            "--out", str(out)]
    assert main(argv) == 0
    return json.loads((out / "summary.json").read_text())


def _close(a, b, path=""):
    """Summaries equal; floats to 1e-12 relative (sums over chunks are added in another order)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{k}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-300), path
    else:
        assert a == b, path


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_small_chunks_write_the_same_outputs(logged, tmp_path, fmt, monkeypatch):
    whole = _run(logged, tmp_path / "whole", fmt, 1 << 20, monkeypatch)
    small = _run(logged, tmp_path / "small", fmt, 997, monkeypatch)
    for stem in TABLES:
        name = f"{stem}.{fmt}"
        if fmt == "csv":
            assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "small" / name).read_bytes(), name
        else:
            import pyarrow.parquet as pq

            assert pq.read_table(tmp_path / "whole" / name).equals(pq.read_table(tmp_path / "small" / name)), name
    _close(whole, small)
    assert not [p.name for p in (tmp_path / "small").iterdir() if p.name.startswith(".")]  # no scratch left


def test_thinned_rows_keep_every_kth_row_whatever_the_blocks():
    """The sensor-error figure's rows: every k-th of the table, k = ⌈n / points⌉, however the rows come in blocks."""
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(1003, 4))
    for _ in range(20):
        cuts = np.sort(rng.choice(np.arange(1, len(rows)), size=rng.integers(0, 30), replace=False))
        thinned = ThinnedRows(len(rows) + 5, 4, points=100)  # an upper bound on the rows, as navigate gives
        for start, block in zip(np.r_[0, cuts], np.split(rows, cuts)):
            thinned.add(int(start), block)
        assert thinned.every == 11
        np.testing.assert_array_equal(thinned.rows, rows[::11])
    assert ThinnedRows(10, 4).rows.shape == (0, 4)
