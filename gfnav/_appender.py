"""A numeric table written block by block: a private stand-in for the stream writer ``io.TableWriter`` (issue 13,
not on main yet; same interface), for ``gfnav simulate``.

The file is the one :func:`gfnav.io.write_csv` writes for the whole table, byte for byte: CSV (the same header and
pyarrow's shortest exact text, row by row), or Parquet (a ``.parquet`` path) in the same row groups of
:data:`PARQUET_ROW_GROUP` rows, so that up to one row group is held.  Atomic like ``write_csv``: the file appears
when the ``with`` block ends without an error.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence

import numpy as np

from gfnav import validation as check
from gfnav.io import atomic_write

#: Rows of a Parquet row group: pyarrow's default, the groups of ``pq.write_table`` of a whole table.
PARQUET_ROW_GROUP = 1024 * 1024


class TableWriter:
    """``with TableWriter(path, columns) as w: w.write(first_index, block)`` for consecutive blocks (rows,
    len(columns)) of a float64 table whose first row has index ``first_index``; only the rows whose index is a
    multiple of ``every`` are kept."""

    def __init__(self, path: str | os.PathLike, columns: Sequence[str], every: int = 1):
        self.path, self.columns, self.every = path, list(columns), every
        self.parquet = check.is_parquet(path)
        self.pending: list[np.ndarray] = []  # Parquet rows not yet in a row group
        self.stack = contextlib.ExitStack()

    def __enter__(self) -> TableWriter:
        import pyarrow.parquet as pq

        self.handle = self.stack.enter_context(atomic_write(self.path, "wb"))
        if self.parquet:
            self.parquet_writer = pq.ParquetWriter(self.handle, self._table(np.empty((0, len(self.columns)))).schema,
                                                   use_dictionary=False)
        else:
            self.handle.write((",".join(self.columns) + "\n").encode())
        return self

    def write(self, first_index: int, block: np.ndarray) -> None:
        """Append the rows ``block`` (rows, len(columns)), the first of index ``first_index``."""
        import pyarrow.csv as pcsv

        block = np.asarray(block, dtype=float).reshape(-1, len(self.columns))
        block = block[-first_index % self.every::self.every]
        if not self.parquet:
            pcsv.write_csv(self._table(block), self.handle,
                           pcsv.WriteOptions(include_header=False, quoting_style="none"))
            return
        self.pending.append(block)
        if sum(len(b) for b in self.pending) >= PARQUET_ROW_GROUP:
            rows = np.concatenate(self.pending)
            whole = len(rows) // PARQUET_ROW_GROUP * PARQUET_ROW_GROUP
            self.parquet_writer.write_table(self._table(rows[:whole]), PARQUET_ROW_GROUP)
            self.pending = [rows[whole:]]

    def __exit__(self, kind, value, traceback) -> bool:
        try:
            if self.parquet:
                if kind is None and sum(len(b) for b in self.pending):
                    self.parquet_writer.write_table(self._table(np.concatenate(self.pending)), PARQUET_ROW_GROUP)
                self.parquet_writer.close()
        except BaseException:
            self.stack.__exit__(*sys.exc_info())  # the partial file is removed
            raise
        return self.stack.__exit__(kind, value, traceback)  # the file in place, or removed after an error

    def _table(self, rows: np.ndarray):
        import pyarrow as pa

        return pa.Table.from_arrays([pa.array(rows[:, k]) for k in range(len(self.columns))], names=self.columns)
