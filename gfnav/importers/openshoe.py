"""OpenShoe raw packets (MIMU boards): bytes → :class:`gfnav.importers.stream.Packets`, vectorised with numpy.

A packet of a board with K IMUs is ``6 + 4 + 12 K`` bytes, all integers big-endian: header ``0xAA``; packet
counter, uint16; payload size, one byte (``4 + 12 K``); the payload — time stamp, uint32 in ticks of a 64 MHz
clock (it wraps every 2³²/64 MHz = 67.1 s), then for IMU 1 … K the int16 accelerometer x, y, z and gyroscope
x, y, z in the IMU's own axes — and the checksum, uint16, the sum of all preceding bytes of the packet modulo 2¹⁶.

Packets are found anywhere in the bytes (a file may start with command acknowledgements): a *valid packet* is a
header byte followed by the right payload size whose checksum checks out.  Reading from the start, the first valid
packet at or after the current place is taken and the place moves past it; valid packets overlapping a taken one
(a header-like byte pattern inside a packet whose checksum happens to match, about 2⁻³² per byte) are not.  In the
bytes between taken packets a header followed by the payload size starts a *frame*: a frame that fits before the
next taken packet is a checksum failure (the search goes on after it), one that does not is a truncated packet.
"""

from __future__ import annotations

import numpy as np

from gfnav.importers.stream import Packets

__all__ = ["DESCRIPTION", "HEADER", "TICK_RATE", "decode", "packet_size"]

DESCRIPTION = "OpenShoe raw packets (0xAA, counter, size, time stamp, K × int16 accel and gyro xyz, checksum)"
HEADER = 0xAA
#: Time-stamp ticks per second.
TICK_RATE = 64e6
_PREFIX = 4       # header, counter (2), payload size
_SIZE_AT = 3      # offset of the payload size
_STAMP = 4        # the payload's time stamp
_CHECKSUM = 2


def packet_size(imus: int) -> int:
    """Bytes of a packet of ``imus`` IMUs."""
    return _PREFIX + _STAMP + 12 * imus + _CHECKSUM


def _frames(headers: np.ndarray, start: int, end: int, size: int) -> tuple[int, int]:
    """Checksum failures and truncated packets among the frames that start at ``headers`` in bytes [start, end)."""
    failures = truncated = 0
    k = int(np.searchsorted(headers, start))
    while k < len(headers) and headers[k] < end:
        if headers[k] + size > end:
            return failures, truncated + 1
        failures += 1
        k = int(np.searchsorted(headers, headers[k] + size))
    return failures, truncated


def decode(data: bytes, imus: int) -> Packets:
    """The valid packets of ``data`` (the bytes of a file) for a board of ``imus`` IMUs, in file order."""
    raw = np.frombuffer(data, dtype=np.uint8)
    n, size = len(raw), packet_size(imus)
    payload = size - _PREFIX - _CHECKSUM
    headers = np.flatnonzero(raw == HEADER)
    sized = headers[headers + _SIZE_AT < n]
    headers = np.concatenate([sized[raw[sized + _SIZE_AT] == payload], headers[headers + _SIZE_AT >= n]])
    whole = headers[headers + size <= n]
    running = np.concatenate([np.zeros(1, np.uint32), np.cumsum(raw, dtype=np.uint32)])  # wraps mod 2³², 2¹⁶ | 2³²
    total = (running[whole + size - _CHECKSUM] - running[whole]) % 65536
    end = whole + size - _CHECKSUM
    valid = whole[total == (raw[end].astype(np.uint32) << 8) | raw[end + 1]]
    taken, place, failures, truncated = [], 0, 0, 0
    for start in valid.tolist():
        if start < place:
            continue
        if start > place:
            f, t = _frames(headers, place, start, size)
            failures, truncated = failures + f, truncated + t
        taken.append(start)
        place = start + size
    f, t = _frames(headers, place, n, size)
    failures, truncated = failures + f, truncated + t
    start = np.array(taken, dtype=np.int64)
    packets = raw[start[:, None] + np.arange(size)]
    values = packets[:, _PREFIX + _STAMP:size - _CHECKSUM].copy().view(">i2").reshape(len(start), imus, 6)
    values = values.astype(np.int16)  # native byte order
    return Packets(
        counter=(packets[:, 1].astype(np.int64) << 8) | packets[:, 2],
        ticks=packets[:, _PREFIX:_PREFIX + _STAMP].copy().view(">u4")[:, 0].astype(np.int64),
        accel=values[:, :, 0:3], gyro=values[:, :, 3:6],
        counter_modulus=1 << 16, tick_modulus=1 << 32, tick_rate=TICK_RATE,
        bytes_total=n, bytes_before=int(start[0]) if len(start) else n,
        bytes_after=n - int(start[-1]) - size if len(start) else 0,
        bytes_skipped=n - size * len(start), checksum_failures=failures, truncated_packets=truncated)
