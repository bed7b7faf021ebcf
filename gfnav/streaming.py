"""A log navigated in chunks: the pieces that let ``gfnav navigate`` run in memory bounded by the chunk size.

``navigate`` reads its log twice (:mod:`gfnav.navigation`): the first pass collects the sample times (for the
filter's :class:`~gfnav.filter.runner.Schedule`) and screens the outputs for faults
(:func:`gfnav.faults.screen_chunks`); the second runs the open loop and the filter chunk by chunk and writes
their rows as they come.  The smoother runs after it, last batch first
(:func:`gfnav.filter.smoother.smooth_batches`), into :class:`Pieces` put back in time order.  What the summary
and the plots need of the per-sample outputs is reduced on the way: :class:`TruthErrors` (RMSE and RMS of
error/σ against ``--truth``, read alongside by :class:`AlignedTruth`) and :class:`Thinned` (every k-th sample for
the figures, at most :data:`PLOT_POINTS`); the sensor-error estimates after each reset are written as they come and
thinned for their figure (:class:`ThinnedRows`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from gfnav.exceptions import InputError
from gfnav.state import Trajectory

__all__ = ["CHUNK_SAMPLES", "PLOT_POINTS", "SMOOTHER_BATCH_SAMPLES", "AlignedTruth", "Pieces", "Thinned", "ThinnedRows",
           "TruthErrors", "pieces_of"]

#: Samples read, solved and filtered at a time (about 6 MB of a 10-sensor log).
CHUNK_SAMPLES = 65536
#: Samples per batch of the filter when it is kept for the smoother: the smoother holds three covariances per 10 ms
#: epoch of one batch (about 22 kB each for paper10, 0.2 GB for 8192 samples at 1 kHz).
SMOOTHER_BATCH_SAMPLES = 8192
#: Most samples a figure draws of a per-sample series (every k-th sample of longer logs).
PLOT_POINTS = 20000


class Thinned:
    """Every k-th sample of a per-sample series given in chunks, k = ⌈n / :data:`PLOT_POINTS`⌉ for a log of n
    samples (global sample indices, so chunking does not change which are kept)."""

    def __init__(self, n: int, points: int = PLOT_POINTS):
        self.every = max(1, -(-n // points))
        self.parts: list[Trajectory] = []
        self.sigmas: list[np.ndarray] = []

    def add(self, start: int, trajectory: Trajectory, sigma: np.ndarray | None = None) -> None:
        """Keep the samples of ``trajectory`` (samples start … start + S − 1) and ``sigma`` (S, 9) at multiples of k."""
        keep = np.flatnonzero((start + np.arange(len(trajectory.t))) % self.every == 0)
        self.parts.append(Trajectory(*(getattr(trajectory, name)[keep] for name in
                                       ("t", "position", "velocity", "attitude", "angular_rate"))))
        if sigma is not None:
            self.sigmas.append(sigma[keep])

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory.concatenate(self.parts)

    @property
    def sigma(self) -> np.ndarray | None:
        return np.concatenate(self.sigmas) if self.sigmas else None


class ThinnedRows:
    """Every k-th row of a table given in blocks, k = ⌈n / ``points``⌉ for a table of at most n rows (global row
    indices, so the blocks do not change which are kept): e.g. the sensor-error estimates after each reset, for
    their figure."""

    def __init__(self, n: int, width: int, points: int = PLOT_POINTS):
        self.every, self.width = max(1, -(-n // points)), width
        self.parts: list[np.ndarray] = []

    def add(self, start: int, rows: np.ndarray) -> None:
        """Keep the rows (R, width), whose first has the global index ``start``, at multiples of k."""
        self.parts.append(np.asarray(rows, dtype=float)[(-start) % self.every::self.every])

    @property
    def rows(self) -> np.ndarray:
        """The rows kept, (R', width)."""
        return np.concatenate(self.parts) if self.parts else np.zeros((0, self.width))


class AlignedTruth:
    """The truth trajectory read in chunks alongside the log, once for several ``readers`` (the outputs checked
    against it, each asking for its samples in order): :meth:`take` returns the rows of samples
    start … start + S − 1, checked against the log's times there.  Rows that no reader can ask for again are
    dropped, so what is held is the span between the readers (:meth:`release` one that asks no more)."""

    def __init__(self, chunks: Iterable[Trajectory], source: str, readers: tuple[str, ...] = ("output",)):
        self.chunks: Iterator[Trajectory] = iter(chunks)
        self.source = source
        self.buffer: Trajectory | None = None
        self.first = 0  # sample index of the buffer's first row
        self.position = dict.fromkeys(readers, 0)  # per reader: the first sample it may still ask for

    def take(self, start: int, t: np.ndarray, reader: str = "output") -> Trajectory:
        """The truth at the samples start … start + len(t) − 1, whose times are t (s), for ``reader``."""
        need = start + len(t)
        while self.buffer is None or self.first + len(self.buffer.t) < need:
            try:
                part = next(self.chunks)
            except StopIteration:
                raise InputError("truth times must equal the accel times (same samples): the truth has fewer "
                                 "samples", source=self.source) from None
            self.buffer = part if self.buffer is None else Trajectory.concatenate([self.buffer, part])
        rows = self.buffer.slice(start - self.first, need - self.first)
        if len(t) and np.max(np.abs(rows.t - t)) > 1e-6:
            raise InputError("truth times must equal the accel times (same samples)", source=self.source)
        self.position[reader] = start
        self._drop()
        return rows

    def release(self, reader: str) -> None:
        """``reader`` asks for no more rows."""
        self.position.pop(reader, None)
        self._drop()

    def _drop(self) -> None:
        keep = min(self.position.values(), default=self.first + (0 if self.buffer is None else len(self.buffer.t)))
        if self.buffer is not None and keep > self.first:
            self.buffer, self.first = self.buffer.slice(keep - self.first), keep

    def finish(self, n: int) -> None:
        """Check that the truth has no sample beyond the log's ``n``."""
        extra = (self.first + len(self.buffer.t) if self.buffer is not None else 0) - n
        extra += sum(len(part.t) for part in self.chunks)
        if extra > 0:
            raise InputError(f"truth times must equal the accel times (same samples): the truth has {extra} more",
                             source=self.source)


class TruthErrors:
    """RMSE of position, velocity and attitude (3-D norms) and the RMS of error/σ per component of an estimate
    against the truth, added chunk by chunk (the summary's ``truth`` entries)."""

    def __init__(self):
        self.n = 0
        self.squares = np.zeros(3)  # Σ |error|² of position, velocity, attitude
        self.scaled: np.ndarray | None = None  # Σ (error/σ)² per component

    def add(self, estimate: Trajectory, truth: Trajectory, sigma: np.ndarray | None = None) -> None:
        """Add the samples of ``estimate`` against ``truth`` (the same samples), with σ (S, 9) if any."""
        from gfnav.filter.report import navigation_errors

        err = navigation_errors(estimate, truth)
        self.n += len(err)
        self.squares += [np.sum(err[:, b:b + 3] ** 2) for b in (0, 3, 6)]
        if sigma is not None:
            part = np.sum((err / sigma) ** 2, axis=0)
            self.scaled = part if self.scaled is None else self.scaled + part

    def as_dict(self) -> dict:
        root = np.sqrt(self.squares / max(self.n, 1))
        entry = {"rmse_position_m": float(root[0]), "rmse_velocity_mps": float(root[1]),
                 "rmse_attitude_rad": float(root[2])}
        if self.scaled is not None:
            entry["rms_error_over_sigma"] = [float(v) for v in np.sqrt(self.scaled / max(self.n, 1))]
        return entry


class Pieces:
    """Pieces (first sample, trajectory, σ) of a per-sample output made out of time order (the smoother's, last
    first), kept on disk in ``directory`` and read back in time order (:meth:`in_order`)."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.files: list[tuple[int, Path]] = []

    def add(self, start: int, trajectory: Trajectory, sigma: np.ndarray) -> None:
        path = self.directory / f"{start:012d}.npz"
        np.savez(path, t=trajectory.t, p=trajectory.position, v=trajectory.velocity, q=trajectory.attitude,
                 w=trajectory.angular_rate, sigma=sigma)
        self.files.append((start, path))

    def in_order(self) -> Iterator[tuple[int, Trajectory, np.ndarray]]:
        for start, path in sorted(self.files):
            with np.load(path) as d:
                yield start, Trajectory(d["t"], d["p"], d["v"], d["q"], d["w"]), d["sigma"]


def pieces_of(chunks: Iterable[tuple], rows: int) -> Iterator[tuple]:
    """The chunks (start, arrays of one row per sample…) cut into pieces of at most ``rows`` samples."""
    for start, *arrays in chunks:
        for a in range(0, len(arrays[0]), rows):
            yield (start + a, *(x[a:a + rows] for x in arrays))
