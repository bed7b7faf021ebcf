"""``gfnav import openshoe``: a synthetic packet stream written here with struct (the data README's format, not the
decoder's code) and the real MIMU4444 logs exp_1 … exp_5 (never exp_6 … exp_9)."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import DEVELOPMENT_EXPERIMENTS

from gfnav import io
from gfnav.cli import main
from gfnav.importers import openshoe
from gfnav.importers.boards import BOARDS
from gfnav.importers.stream import assemble

BOARD = BOARDS["mimu4444-corners"]
G = 9.80665
ACCEL_SCALE = G / 2048            # m/s² per LSB (data README)
GYRO_SCALE = math.pi / 180 / 16.4  # rad/s per LSB
TICKS = 64_000_000                 # per second
INTERVAL = 1_024_000               # ticks in 16 ms
PACKET = 106
#: The experiments' first 4 bytes before the first packet (data README: a command acknowledgement).
PREAMBLE = 4
GRAVITY_STOCKHOLM = 9.818
#: Uncalibrated triads read gravity with errors up to about this, RMS over the poses (issue 12).
UNCALIBRATED_ERROR = 0.6


def packet(counter: int, ticks: int, values: np.ndarray) -> bytes:
    """One OpenShoe packet: 0xAA, counter, size 100, time stamp, 8 × (ax, ay, az, gx, gy, gz), checksum."""
    body = struct.pack(">BHBI48h", 0xAA, counter, 100, ticks, *(int(v) for v in values.ravel()))
    return body + struct.pack(">H", sum(body) % 65536)


def run_cli(capsys, *argv: str) -> tuple[int, list[str]]:
    """Exit code and the stderr lines of ``gfnav argv``."""
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err.splitlines()


@pytest.fixture
def synthetic(tmp_path, rng) -> tuple[Path, dict, list[int]]:
    """A stream with a preamble, a time-stamp wrap, a counter gap, a bad checksum, junk, a duplicate, an out-of-order
    packet, a packet whose time stamp does not advance and a truncated tail.  Returns the file, the values (8, 6) and
    time stamps (unwrapped) by counter, and the counters expected in the output, in order."""
    counters = [65533, 65534, 65535, 0, 1, 4, 5, 6, 7, 7, 9, 8, 10, 12, 11]
    sequence = {c: k for k, c in enumerate([65533, 65534, 65535, *range(13)])}
    start = 2**32 - int(2.5 * INTERVAL)  # wraps between the third and the fourth packet
    stamps = {c: start + sequence[c] * INTERVAL + int(rng.integers(-8, 9)) for c in sequence}
    stamps[12] = stamps[10]  # does not advance: dropped
    values = {c: rng.integers(-30000, 30001, size=(8, 6)) for c in sequence}
    values[0][2, 1], values[1][2, 1], values[4][7, 2] = 32767, -32768, -32768  # accelerometers a3y, a3y, a8z
    values[6][0, 3], values[9][4, 5] = 32767, -32768                            # gyroscopes g1x, g5z
    stream = bytearray(b"\xa0\x28\x00\xc8")
    for c in counters:
        raw = bytearray(packet(c, stamps[c] % 2**32, values[c]))
        if c == 5:
            raw[40] ^= 0x10  # a flipped bit: checksum failure
        if c == 11:
            raw = raw[:50]   # the tail of the file
        stream += raw
        if c == 6:
            stream += b"\xaa\x00\x01\x02\xff\xaa\x55"  # junk, no header followed by the payload size
    path = tmp_path / "data.bin"
    path.write_bytes(bytes(stream))
    return path, {"values": values, "stamps": stamps}, [65533, 65534, 65535, 0, 1, 4, 6, 7, 8, 9, 10]


def test_synthetic_stream_end_to_end(synthetic, tmp_path, capsys):
    path, known, expected = synthetic
    out = tmp_path / "imported"
    code, err = run_cli(capsys, "import", "openshoe", str(path), "--board", "mimu4444-corners", "--out", str(out))
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["accel.csv", "array.toml", "gyro.csv", "import.json", "run.json"]
    report = json.loads((out / "import.json").read_text())
    assert {k: report[k] for k in ("packets_decoded", "samples", "bytes", "bytes_skipped", "bytes_before_first_packet",
                                   "bytes_after_last_packet", "checksum_failures", "truncated_packets",
                                   "duplicate_packets", "out_of_order_packets", "time_not_increasing_packets",
                                   "counter_gaps", "time_stamp_wraps")} == {
        "packets_decoded": 13, "samples": 11, "bytes": 4 + 14 * PACKET + 7 + 50, "bytes_skipped": 4 + PACKET + 7 + 50,
        "bytes_before_first_packet": 4, "bytes_after_last_packet": 50, "checksum_failures": 1, "truncated_packets": 1,
        "duplicate_packets": 1, "out_of_order_packets": 1, "time_not_increasing_packets": 1,
        "counter_gaps": {"count": 2, "missing_packets": 3}, "time_stamp_wraps": 1}
    assert report["first_time_stamp_ticks"] == known["stamps"][65533]
    assert report["accel_at_range"]["total"] == 3
    assert {k: v for k, v in report["accel_at_range"]["per_sensor"].items() if v} == {"a3y": 2, "a8z": 1}
    assert report["accel_at_range"]["range_m_s2"] == pytest.approx(32767 * ACCEL_SCALE, rel=1e-15)
    assert {k: v for k, v in report["gyro_at_range"]["per_sensor"].items() if v} == {"g1x": 1, "g5z": 1}

    stamps = np.array([known["stamps"][c] for c in expected])
    consecutive = [(a, b) for a, b in zip(expected, expected[1:]) if (b - a) % 65536 == 1]
    intervals = np.array([known["stamps"][b] - known["stamps"][a] for a, b in consecutive]) / TICKS
    stats = report["sample_interval"]
    assert stats["intervals"] == len(consecutive) == 8
    assert stats["median_s"] == pytest.approx(np.median(intervals), rel=1e-15)
    assert (stats["min_s"], stats["max_s"]) == pytest.approx((intervals.min(), intervals.max()), rel=1e-15)
    assert stats["jitter_rms_s"] == pytest.approx(np.sqrt(np.mean((intervals - np.median(intervals)) ** 2)),
                                                  rel=1e-12)

    array = io.load_array(str(out / "array.toml"))
    t, accel = io.read_accel_csv(str(out / "accel.csv"), array)
    np.testing.assert_allclose(t, (stamps - stamps[0]) / TICKS, rtol=1e-14, atol=0)
    counts = np.array([known["values"][c] for c in expected])  # (11, 8, 6)
    np.testing.assert_allclose(accel, counts[:, :, 0:3].reshape(11, 24) * ACCEL_SCALE, rtol=1e-14)
    header, gyro = io.read_numeric_csv(str(out / "gyro.csv"), first="t")
    assert header == ["t"] + [f"g{k}{a}" for k in range(1, 9) for a in "xyz"]
    np.testing.assert_allclose(gyro[:, 1:], counts[:, :, 3:6].reshape(11, 24) * GYRO_SCALE, rtol=1e-14)
    np.testing.assert_array_equal(gyro[:, 0], t)


def test_import_writes_parquet_with_the_csv_numbers(synthetic, tmp_path, capsys):
    path = synthetic[0]
    for fmt in ("csv", "parquet"):
        assert run_cli(capsys, "import", "openshoe", str(path), "--board", "mimu4444-corners", "--out",
                       str(tmp_path / fmt), "--format", fmt)[0] == 0
    assert sorted(json.loads((tmp_path / "parquet" / "run.json").read_text())["files"]) == [
        "accel.parquet", "array.toml", "gyro.parquet", "import.json"]
    for stem in ("accel", "gyro"):
        (header_csv, csv), (header_pq, pq) = (io.read_numeric_csv(tmp_path / fmt / f"{stem}.{fmt}")
                                              for fmt in ("csv", "parquet"))
        assert header_csv == header_pq
        np.testing.assert_array_equal(csv, pq)


def test_array_toml_is_the_board_of_the_data_readme(tmp_path, synthetic, capsys):
    """Positions of IMU_positions.csv; top IMUs (odd) on the array axes, bottom ones x → −y, y → −x, z → −z."""
    out = tmp_path / "imported"
    assert run_cli(capsys, "import", "openshoe", str(synthetic[0]), "--board", "mimu4444-corners",
                   "--out", str(out))[0] == 0
    array = io.load_array(str(out / "array.toml"))
    assert array.ids == tuple(f"a{k}{a}" for k in range(1, 9) for a in "xyz")
    readme_positions = np.array([[-0.00945, -0.00945, -0.00945, -0.00945, 0.00945, 0.00945, 0.00945, 0.00945],
                                 [0.00945, 0.00945, -0.00945, -0.00945, 0.00945, 0.00945, -0.00945, -0.00945],
                                 [0.001, -0.001, 0.001, -0.001, 0.001, -0.001, 0.001, -0.001]]).T
    np.testing.assert_array_equal(array.positions, np.repeat(readme_positions, 3, axis=0))
    top = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    bottom = {"x": [0, -1, 0], "y": [-1, 0, 0], "z": [0, 0, -1]}
    for k in range(1, 9):
        for a in "xyz":
            np.testing.assert_array_equal(array.axes[array.index(f"a{k}{a}")], (top if k % 2 else bottom)[a])


def test_junk_file_is_bad_input(tmp_path, rng, capsys):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes() + b"\xaa\x00\x01\x64" + bytes(102))
    out = tmp_path / "out"
    code, err = run_cli(capsys, "import", "openshoe", str(junk), "--board", "mimu4444-corners", "--out", str(out))
    assert code == 2
    assert err == [f"gfnav: error: {junk}: no valid openshoe packet for board mimu4444-corners (8 IMUs) in its "
                   "5106 bytes"]
    assert not out.exists()


def test_out_that_is_a_file_is_refused_before_decoding(tmp_path, capsys):
    out = tmp_path / "a_file"
    out.write_text("keep me")
    code, err = run_cli(capsys, "import", "openshoe", str(tmp_path / "missing.bin"), "--board", "mimu4444-corners",
                        "--out", str(out))
    assert code == 2
    assert err == [f"gfnav: error: {out}: --out: exists and is not a directory"]  # not the missing input
    assert out.read_text() == "keep me"


# --------------------------------------------------------------------------- the real logs


@pytest.fixture(scope="session")
def exp1_bytes(mimu4444_data) -> bytes:
    return (mimu4444_data / "exp_1" / "data.bin").read_bytes()


@pytest.fixture(scope="session")
def exp1_imported(mimu4444_data, tmp_path_factory) -> Path:
    """exp_1 imported once through the command line."""
    out = tmp_path_factory.mktemp("exp_1") / "imported"
    assert main(["import", "openshoe", str(mimu4444_data / "exp_1" / "data.bin"), "--board", "mimu4444-corners",
                 "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("name", DEVELOPMENT_EXPERIMENTS)
def test_real_logs_decode_as_the_data_readme_says(mimu4444_data, name):
    """Packets back to back after a 4-byte acknowledgement: the file size gives their number and the cut tail."""
    size = (mimu4444_data / name / "data.bin").stat().st_size
    decoded = openshoe.decode((mimu4444_data / name / "data.bin").read_bytes(), 8)
    report = assemble(decoded, BOARD).report
    packets, tail = divmod(size - PREAMBLE, PACKET)
    assert 37257 <= packets <= 39301
    assert (report["packets_decoded"], report["samples"]) == (packets, packets)
    assert (report["bytes_before_first_packet"], report["bytes_after_last_packet"]) == (PREAMBLE, tail)
    assert report["truncated_packets"] == (tail > 0)
    assert (report["checksum_failures"], report["duplicate_packets"], report["out_of_order_packets"],
            report["time_not_increasing_packets"]) == (0, 0, 0, 0)
    assert report["counter_gaps"] == {"count": 0, "missing_packets": 0}
    stats = report["sample_interval"]
    assert stats["median_s"] == pytest.approx(0.016, abs=1e-7)
    assert stats["max_s"] == pytest.approx(0.016, abs=1e-6)
    assert stats["min_s"] == pytest.approx(0.016, abs=0.4e-3)  # the first interval is 0.35 ms short in every file
    assert report["time_stamp_wraps"] == np.sum(np.diff(decoded.ticks) < 0) == 9  # 600 s at 67.1 s per wrap
    assert report["duration_s"] == pytest.approx((packets - 1) * 0.016, rel=1e-4)


def test_real_log_with_a_cut_tail_and_flipped_bytes(exp1_bytes):
    """Bad packets are skipped and counted, the others decode as in the intact file."""
    whole = openshoe.decode(exp1_bytes, 8)
    cut = openshoe.decode(exp1_bytes[:-83 - 30], 8)  # the last complete packet loses its last 30 bytes
    assert (len(cut.counter), cut.truncated_packets, cut.checksum_failures) == (len(whole.counter) - 1, 1, 0)
    np.testing.assert_array_equal(cut.accel, whole.accel[:-1])

    damaged = bytearray(exp1_bytes)
    bad = {100: 40, 200: 0, 300: PACKET - 1}  # packet → byte flipped: in the payload, the header, the checksum
    for k, offset in bad.items():
        damaged[PREAMBLE + k * PACKET + offset] ^= 0xFF
    packets = openshoe.decode(bytes(damaged), 8)
    report = assemble(packets, BOARD).report
    assert report["packets_decoded"] == len(whole.counter) - 3
    assert report["checksum_failures"] == 2  # the packet without a header is skipped as junk
    assert report["bytes_skipped"] == PREAMBLE + 83 + 3 * PACKET
    assert report["counter_gaps"] == {"count": 3, "missing_packets": 3}
    keep = np.setdiff1d(np.arange(len(whole.counter)), list(bad))
    for field in ("counter", "ticks", "accel", "gyro"):
        np.testing.assert_array_equal(getattr(packets, field), getattr(whole, field)[keep])


def test_real_log_at_rest_reads_one_gravity_in_the_array_frame(exp1_imported):
    """At rest (gyroscope outputs steady over 1 s windows) every triad's |f| is near the local g, and after the axis
    mapping of array.toml the eight triads agree on the direction of gravity: a wrong flip of the bottom IMUs
    would put them ~1 rad or more apart."""
    array = io.load_array(str(exp1_imported / "array.toml"))
    _, accel = io.read_accel_csv(str(exp1_imported / "accel.csv"), array)
    gyro = io.read_numeric_csv(str(exp1_imported / "gyro.csv"), first="t")[1][:, 1:]
    window = 62  # samples, about 1 s
    windows = len(accel) // window
    steady = gyro[:windows * window].reshape(windows, window, 24).std(axis=1).max(axis=1) < 0.02  # rad/s
    assert steady.sum() > 300  # most of the static phase (about 20 poses of about 20 s)
    mean = accel[:windows * window].reshape(windows, window, 24)[steady].mean(axis=1)
    force = (mean[:, :, None] * array.axes).reshape(-1, 8, 3, 3).sum(axis=2)  # Σ_j y_j s_j per triad (W, 8, 3)
    magnitude = np.linalg.norm(force, axis=2)
    assert np.sqrt(np.mean((magnitude - GRAVITY_STOCKHOLM) ** 2, axis=0)).max() < UNCALIBRATED_ERROR
    direction = force / magnitude[..., None]
    common = direction.mean(axis=1)
    common /= np.linalg.norm(common, axis=1)[:, None]
    top = direction[:, 0]  # IMU 1 defines the array frame: its poses spread gravity in 3-D
    assert np.linalg.svd(top, compute_uv=False).min() / np.sqrt(len(top)) > 0.4
    angle = np.arccos(np.clip(np.einsum("wki,wi->wk", direction, common), -1, 1))
    # each triad within its error of the truth, the mean of the eight within theirs
    assert np.sqrt(np.mean(angle**2, axis=0)).max() < 2 * UNCALIBRATED_ERROR / GRAVITY_STOCKHOLM
