"""From the decoded packets of any log format to a time-ordered log in SI units, with its import report.

A format module (e.g. :mod:`gfnav.importers.openshoe`) finds the packets in the bytes and returns :class:`Packets`
in file order.  :func:`assemble` then

* unwraps the packet counter (modulo ``counter_modulus``; a step read as the signed difference, so a packet up to
  half the modulus late is recognised as late) and puts the packets in counter order: a packet that arrives after
  one with a larger counter is *out of order* (put back in place, counted); a second packet with a counter already
  seen is a *duplicate* (dropped, the first kept, counted); missing counters are *counter gaps*;
* unwraps the time stamp (modulo ``tick_modulus``): across a step of n counters it takes the number of wraps that
  brings the elapsed ticks nearest n median intervals, so a gap longer than a wrap period is unwrapped right;
* drops packets whose time stamp does not come after the previous kept one (counted): the accel CSV's time must
  increase strictly;
* scales the counts with the board and counts the outputs at the sensors' range.

``t = 0`` is the time stamp of the first kept packet (in counter order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfnav.importers.boards import Board

__all__ = ["ImportedLog", "Packets", "assemble"]


@dataclass(frozen=True)
class Packets:
    """The valid packets of a file in file order, and how the bytes around them were accounted for.

    ``counter`` (P,) and ``ticks`` (P,) are the raw packet counter and time stamp (integers below their moduli;
    ``tick_rate`` ticks per second); ``accel`` and ``gyro`` (P, K, 3) the raw integer outputs of the K IMUs in their
    own axes.  ``bytes_before`` and ``bytes_after`` are the bytes before the first and after the last valid packet;
    ``bytes_skipped`` all bytes outside valid packets (those included); ``checksum_failures`` the complete
    packet-shaped frames whose checksum failed; ``truncated_packets`` packet headers cut short by the next valid
    packet or the end of the file.
    """

    counter: np.ndarray
    ticks: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    counter_modulus: int
    tick_modulus: int
    tick_rate: float
    bytes_total: int
    bytes_before: int
    bytes_after: int
    bytes_skipped: int
    checksum_failures: int
    truncated_packets: int


@dataclass(frozen=True)
class ImportedLog:
    """Times (T,) s, accelerometer outputs (T, 3K) m/s² and gyroscope outputs (T, 3K) rad/s, each along its own
    IMU axis, in the board's id order; ``report`` the counts and statistics of the import (import.json)."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    report: dict


def _signed_steps(values: np.ndarray, modulus: int) -> np.ndarray:
    """Steps between consecutive values (P − 1,) modulo ``modulus``, read as signed (−modulus/2 … modulus/2 − 1)."""
    return (np.diff(values) + modulus // 2) % modulus - modulus // 2


def _counter_order(packets: Packets) -> tuple[np.ndarray, np.ndarray, dict]:
    """Indices of the kept packets in counter order, their unwrapped counters, and the counts of what was done."""
    sequence = np.concatenate([[0], np.cumsum(_signed_steps(packets.counter.astype(np.int64),
                                                            packets.counter_modulus))])
    order = np.argsort(sequence, kind="stable")  # equal counters keep their file order: the first arrival first
    first = np.concatenate([[True], np.diff(sequence[order]) != 0])
    duplicate = np.zeros(len(sequence), dtype=bool)
    duplicate[order[~first]] = True
    late = np.concatenate([[False], sequence[1:] < np.maximum.accumulate(sequence)[:-1]])
    counts = {"duplicate_packets": int(duplicate.sum()), "out_of_order_packets": int((late & ~duplicate).sum())}
    return order[first], sequence[order[first]], counts


def _unwrapped_ticks(ticks: np.ndarray, counter_steps: np.ndarray, modulus: int) -> np.ndarray:
    """Time stamps (P,) without wrap-arounds: each step (P − 1,) takes the number of wraps that brings it nearest
    its counter step times the median tick interval."""
    if len(ticks) < 2:
        return ticks.astype(np.int64)
    steps = np.diff(ticks.astype(np.int64)) % modulus
    nominal = np.median(steps / counter_steps)
    wraps = np.rint((counter_steps * nominal - steps) / modulus).astype(np.int64)
    return np.concatenate([ticks[:1].astype(np.int64), ticks[0] + np.cumsum(steps + wraps * modulus)])


def _interval_statistics(stamps: np.ndarray, tick_rate: float, counter_steps: np.ndarray) -> dict:
    """Median, min, max and RMS jitter (about the median) of the intervals between consecutive packets, s."""
    intervals = np.diff(stamps)[counter_steps == 1] / tick_rate
    if not len(intervals):
        return {"intervals": 0, "median_s": None, "min_s": None, "max_s": None, "jitter_rms_s": None}
    median = float(np.median(intervals))
    return {"intervals": len(intervals), "median_s": median, "min_s": float(intervals.min()),
            "max_s": float(intervals.max()), "jitter_rms_s": float(np.sqrt(np.mean((intervals - median) ** 2)))}


def _at_range(counts: np.ndarray, range_counts: float, ids: tuple[str, ...], scale: float, unit: str) -> dict:
    """Outputs at the range: |count| ≥ the range in counts, or the largest count the integer type holds."""
    limit = min(range_counts, np.iinfo(counts.dtype).max)
    per_sensor = (np.abs(counts.reshape(len(counts), -1).astype(np.int64)) >= limit).sum(axis=0)
    return {f"range_{unit}": limit * scale, "total": int(per_sensor.sum()),
            "per_sensor": dict(zip(ids, per_sensor.tolist()))}


def assemble(packets: Packets, board: Board) -> ImportedLog:
    """The log of ``packets`` in counter order, with increasing time, in SI units (see the module doc)."""
    if packets.accel.shape[1:] != (board.imus, 3):
        raise ValueError(f"packets of {packets.accel.shape[1]} IMUs for a board of {board.imus}")
    kept, sequence, counts = _counter_order(packets)
    stamps = _unwrapped_ticks(packets.ticks[kept], np.diff(sequence), packets.tick_modulus)
    increasing = np.concatenate([[True], stamps[1:] > np.maximum.accumulate(stamps)[:-1]])
    kept, sequence, stamps = kept[increasing], sequence[increasing], stamps[increasing]
    counter_steps = np.diff(sequence)
    gaps = counter_steps[counter_steps > 1] - 1
    t = (stamps - stamps[0]) / packets.tick_rate
    accel, gyro = packets.accel[kept], packets.gyro[kept]
    report = {
        "packets_decoded": len(packets.counter),
        "samples": len(t),
        "bytes": packets.bytes_total,
        "bytes_skipped": packets.bytes_skipped,
        "bytes_before_first_packet": packets.bytes_before,
        "bytes_after_last_packet": packets.bytes_after,
        "checksum_failures": packets.checksum_failures,
        "truncated_packets": packets.truncated_packets,
        **counts,
        "time_not_increasing_packets": int((~increasing).sum()),
        "counter_gaps": {"count": len(gaps), "missing_packets": int(gaps.sum())},
        "time_stamp_wraps": int(stamps[-1] // packets.tick_modulus),
        "first_time_stamp_ticks": int(stamps[0]),
        "tick_rate_hz": packets.tick_rate,
        "duration_s": float(t[-1]),
        "sample_interval": _interval_statistics(stamps, packets.tick_rate, counter_steps),
        "accel_at_range": _at_range(accel, board.accel_range_g * board.accel_lsb_per_g, board.accel_ids,
                                    board.accel_scale, "m_s2"),
        "gyro_at_range": _at_range(gyro, board.gyro_range_dps * board.gyro_lsb_per_dps, board.gyro_ids,
                                   board.gyro_scale, "rad_s"),
    }
    return ImportedLog(t, accel.reshape(len(t), -1) * board.accel_scale, gyro.reshape(len(t), -1) * board.gyro_scale,
                       report)
