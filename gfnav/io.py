"""File formats (contracts; see README "File formats") and safe writing.

* accel CSV: ``t,<id>,<id>,...`` — t in s, strictly increasing; one column per
  sensor (m/s², specific force along its sensitive axis), matched by id in any
  order; a missing or unknown id is an error.
* trajectory CSV: ``t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz``.
* init TOML: ``position``, ``velocity``, ``attitude`` (wxyz), ``gravity`` (required),
  optional ``angular_rate`` (None when absent) and ``t0``.
* aiding CSVs: position ``t,px,py,pz[,sigma]`` (navigation frame, m), velocity
  ``t,vx,vy,vz[,sigma]`` (m/s), attitude ``t,qw,qx,qy,qz[,sigma]`` (rad); zero-velocity
  intervals ``t_start,t_end`` (s).

Every table (accel, trajectory, aiding, ZUPT, table log, results) is a CSV file or,
when its name ends in ``.parquet``, a Parquet file with the same columns
(:func:`read_numeric_csv`, :func:`write_csv`: float64, exact in both formats).

Every reader raises :class:`gfnav.exceptions.InputError` naming the file, the
line (a Parquet file: the row or ``columns``) or key and what is wrong.  Writers
write to a temporary file beside the target and rename it, so no half-written
file is ever left behind.
"""

from __future__ import annotations

import contextlib
import functools
import io
import itertools
import os
import sys
import tempfile
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from gfnav import validation as check
from gfnav.exceptions import InputError
from gfnav.filter.measurements import AidingSeries
from gfnav.geometry import BUILTIN_ARRAYS, SensorArray, array_from_dict, builtin_array
from gfnav.state import InitialState, Trajectory

__all__ = [
    "AIDING_COLUMNS",
    "CHUNK_ROWS",
    "RUN_MANIFEST",
    "TABLE_FORMATS",
    "TRAJECTORY_COLUMNS",
    "AccelLog",
    "StagedRun",
    "TableLog",
    "TableWriter",
    "TrajectoryLog",
    "atomic_write",
    "check_output",
    "file_outputs",
    "file_record",
    "init_from_dict",
    "load_array",
    "open_accel",
    "open_input",
    "open_table",
    "open_trajectory",
    "read_accel_csv",
    "read_aiding_csv",
    "read_init_toml",
    "read_numeric_csv",
    "read_toml",
    "read_trajectory_csv",
    "read_zupt_csv",
    "run_outputs",
    "table_files",
    "to_toml",
    "trajectory_columns",
    "trajectory_table",
    "write_accel_csv",
    "write_csv",
    "write_init_toml",
    "write_json",
    "write_toml",
    "write_trajectory_csv",
]

TRAJECTORY_COLUMNS = ("t", "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
AIDING_COLUMNS = {
    "position": ("t", "px", "py", "pz"),
    "velocity": ("t", "vx", "vy", "vz"),
    "attitude": ("t", "qw", "qx", "qy", "qz"),
}


def _os_problem(exc: OSError) -> str:
    """An OSError of opening or creating a path as a short predicate (``file name too long``, ...)."""
    if isinstance(exc, FileNotFoundError):
        return "file not found"
    if isinstance(exc, IsADirectoryError):
        return "is a directory, not a file"
    if isinstance(exc, NotADirectoryError):
        return "a part of the path is not a directory"
    if isinstance(exc, PermissionError):
        return "permission denied"
    return (exc.strerror or type(exc).__name__).lower()


# --------------------------------------------------------------------------- writing

@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w") -> Iterator[io.TextIOBase]:
    """Open a temporary file beside ``path``; rename it onto ``path`` only on success.  An existing ``path`` that is
    not a regular file (a directory, a device such as /dev/null) is an InputError: it is never replaced."""
    path = Path(path)
    if os.path.lexists(path) and not os.path.isfile(path):
        raise InputError("exists and is not a regular file", source=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes the file 0600; the output honours the umask like open() does
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


#: The record of the run that wrote an ``--out`` directory (:func:`run_outputs`).
RUN_MANIFEST = "run.json"


@dataclass
class StagedRun:
    """Where a run writes its files (``dir``, hidden beside its outputs) and its record (``run.json``): the caller sets
    ``record["exit_status"]`` (and may add entries)."""

    dir: Path
    record: dict


def run_outputs(out: str | os.PathLike, writer: str, previous: Sequence[str] = (), inputs: Sequence[str] = (),
                command_line: Sequence[str] | None = None) -> contextlib.AbstractContextManager[StagedRun]:
    """A run's output directory ``out`` (created if needed) whose files appear together or not at all.

    Yields a :class:`StagedRun` whose hidden staging directory ``out/.gfnav-stage-XXXX`` takes every file (inside
    ``out``: the renames stay on one file system, and the parent need not be writable).  While the block runs, the
    lock ``out/.gfnav-lock`` refuses a second gfnav run on the same ``out`` (InputError, exit 2).  When the block ends
    normally the staged files replace the previous run's, with SIGINT and SIGTERM held: the files the
    :data:`RUN_MANIFEST` of an earlier run of the same ``writer`` (e.g. ``"navigate"``) lists, else those of
    ``previous`` (the names the command writes) that exist, are removed unless written anew or one of ``inputs``.
    ``run.json`` records the run: ``writer``, ``command`` (``command_line``, default ``gfnav`` and ``sys.argv[1:]``),
    gfnav version, SHA-256 of each of ``inputs`` (paths), start and end time (UTC, ISO 8601), exit status and the
    files it wrote.  Files of other origin in ``out`` are left alone.  On any exception (an interrupt included) the
    staging directory is removed and ``out`` is as it was (removed again if the run created it).
    """
    place = Path(os.path.realpath(out))
    return _staged(place, ".gfnav", RUN_MANIFEST, str(out), writer, previous, inputs, command_line)


def file_outputs(path: str | os.PathLike, companions: Sequence[str], writer: str, inputs: Sequence[str] = (),
                 command_line: Sequence[str] | None = None) -> contextlib.AbstractContextManager[StagedRun]:
    """:func:`run_outputs` for a file-valued ``--out``: the file ``path`` and its ``companions`` (names in the same
    directory, e.g. a report) appear together or not at all.

    They are staged in ``.<name>.gfnav-stage-XXXX`` beside ``path``, the lock is ``.<name>.gfnav-lock`` beside it (a
    second run on the same ``path`` is refused) and the record is :func:`file_record` beside it, so several such
    files (and a directory's ``run.json``) can share a directory: nothing else in it is touched.
    """
    path = Path(path)
    place = Path(os.path.realpath(path.parent if str(path.parent) else "."))
    return _staged(place, f".{path.name}.gfnav", file_record(path).name, str(path), writer, (path.name, *companions),
                   inputs, command_line)


def file_record(path: str | os.PathLike) -> Path:
    """The run record of a file-valued output ``path`` (:func:`file_outputs`): ``<stem>_run.json`` beside it."""
    path = Path(path)
    return path.with_name(f"{path.stem}_run.json")


@contextlib.contextmanager
def _staged(out: Path, hidden: str, manifest: str, source: str, writer: str, previous: Sequence[str],
            inputs: Sequence[str], command_line: Sequence[str] | None) -> Iterator[StagedRun]:
    """Files staged in ``out/<hidden>-stage-XXXX``, put in place in ``out`` under the lock ``out/<hidden>-lock``;
    ``source`` names the output in messages."""
    import fcntl
    import shutil
    import signal

    created = [p for p in (out, *out.parents) if not os.path.lexists(p)]  # deepest first: removed on failure
    out.mkdir(parents=True, exist_ok=True)
    lock_path = out / f"{hidden}-lock"
    lock = open(lock_path, "w")  # noqa: SIM115 (held for the whole block)
    try:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if os.fstat(lock.fileno()).st_ino != os.stat(lock_path).st_ino:  # removed by its holder meanwhile
                raise BlockingIOError
        except (BlockingIOError, FileNotFoundError):
            lock.close()
            raise InputError(f"another gfnav run is writing this {'file' if hidden != '.gfnav' else 'directory'}; "
                             "wait for it or choose another --out", source=source, where="--out") from None
        try:
            record = _run_record(writer, inputs, command_line)  # reads the inputs: may fail before a stage exists
            stage = Path(tempfile.mkdtemp(prefix=f"{hidden}-stage-", dir=out))
            run = StagedRun(stage, record)
            try:
                yield run
                run.record["end"] = _now()
                held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
                try:
                    _put_in_place(run, out, manifest, previous, inputs, source)
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, held)
            finally:
                shutil.rmtree(stage, ignore_errors=True)
        finally:
            with contextlib.suppress(OSError):
                lock_path.unlink()  # while held: a run that opened it meanwhile sees it gone and refuses
            lock.close()
    except BaseException:
        for directory in created:
            with contextlib.suppress(OSError):
                directory.rmdir()
        raise


def _now() -> str:
    """The time now, UTC, ISO 8601 to the second."""
    import datetime

    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _run_record(writer: str, inputs: Sequence[str], command_line: Sequence[str] | None) -> dict:
    """The start of a run's record: writer, command line, version, input hashes, start time."""
    import hashlib

    from gfnav import __version__

    hashes = {}
    for path in inputs:
        digest = hashlib.sha256()
        with open_input(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        hashes[str(path)] = digest.hexdigest()
    command = list(command_line) if command_line is not None else ["gfnav", *sys.argv[1:]]
    return {"writer": writer, "command": command, "gfnav_version": __version__, "inputs_sha256": hashes,
            "start": _now(), "exit_status": None}


def _put_in_place(run: StagedRun, out: Path, manifest: str, previous: Sequence[str], inputs: Sequence[str],
                  source: str) -> None:
    """Move the staged files into ``out``, removing the previous run's files this one does not write (never an
    input of this run).  A target that is not a regular file (a directory, a device) is an InputError before
    anything changes."""
    import json

    stage = run.dir
    new = sorted(p.name for p in stage.iterdir() if not p.name.startswith("."))
    for name in (*new, manifest):
        target = out / name
        if os.path.lexists(target) and not os.path.isfile(target):
            raise InputError(f"{target} exists and is not a regular file", source=source, where="--out")
    old = _recorded_files(out / manifest, run.record["writer"])
    if old is None:
        old = [name for name in previous if (out / name).is_file()]
    kept = {os.path.realpath(path) for path in inputs}
    for name in set(old) - set(new) - {manifest}:
        if os.path.realpath(out / name) not in kept:
            with contextlib.suppress(OSError):
                (out / name).unlink()
    for name in new:
        os.replace(stage / name, out / name)
    with atomic_write(out / manifest) as handle:
        json.dump({**run.record, "files": new}, handle, indent=1)


def _recorded_files(record: Path, writer: str) -> list[str] | None:
    """The files a run record lists when ``writer`` wrote it, else (no record, another writer's, or not a record:
    a list of plain file names) None."""
    import json

    try:
        data = json.loads(record.read_text("utf-8"))
        files = data["files"] if data["writer"] == writer else None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(files, list) or not all(isinstance(n, str) and n not in ("", ".", "..") and n == Path(n).name
                                              for n in files):
        return None
    return files


def _umask() -> int:
    """The process's file-creation mask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_output(path: str | os.PathLike, where: str = "--out", directory: bool = True,
                 files: Sequence[str] = ()) -> None:
    """Refuse an output ``path`` (a directory, or with ``directory=False`` a file) that cannot be written, before
    any computation: names too long, an existing non-directory (a directory or a non-regular file such as
    /dev/null for a file), a place where nothing can be created, and in a directory any of ``files`` (the names the
    run will write) that exists and is not a regular file.  Probes by creating and removing a temporary directory in
    ``path`` (or its nearest existing ancestor); nothing is left behind.
    """
    source = str(path)
    full = Path(os.path.abspath(path))
    existing = next(p for p in (full, *full.parents) if os.path.lexists(p))
    base = existing if os.path.isdir(existing) else existing.parent
    if (any(len(os.fsencode(part)) > os.pathconf(base, "PC_NAME_MAX") for part in full.parts)
            or len(os.fsencode(str(full))) >= os.pathconf(base, "PC_PATH_MAX")):
        raise InputError("file name too long", source=source, where=where)
    if existing == full:
        if directory and not os.path.isdir(full):
            raise InputError("exists and is not a directory", source=source, where=where)
        if not directory and os.path.isdir(full):
            raise InputError("is a directory, not a file", source=source, where=where)
        if not directory and not os.path.isfile(full):
            raise InputError("exists and is not a regular file", source=source, where=where)
        probe_in = full if directory else full.parent
        blocked = next((name for name in files if os.path.lexists(full / name) and not os.path.isfile(full / name)),
                       None)
        if directory and blocked is not None:
            raise InputError(f"{full / blocked} exists and is not a regular file", source=source, where=where)
    elif not os.path.isdir(existing):
        raise InputError(f"cannot create it: {existing} is not a directory", source=source, where=where)
    else:
        probe_in = existing
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".gfnav-probe-", dir=probe_in))
    except OSError as exc:
        raise InputError(f"cannot create files in {probe_in} ({(exc.strerror or type(exc).__name__).lower()})",
                         source=source, where=where) from None


#: Most threads that format a CSV block's rows at once, each a part of the rows (pyarrow formats without the GIL:
#: 1.4× faster on the 2-core machine for a trajectory table, measured).
CSV_THREADS = 4


def _usable_cores() -> int:
    """The cores this process may run on (its CPU affinity)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@functools.cache
def _csv_pool():
    """The :data:`CSV_THREADS` formatting threads (made on first use, kept for the process)."""
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(CSV_THREADS, thread_name_prefix="gfnav-csv")


class TableWriter:
    """A numeric table written block by block (a context manager): CSV with a header line, or Parquet when the name
    ends in ``.parquet`` (:func:`gfnav.validation.is_parquet`); float64, exact in both.

    :meth:`write` appends the rows of a block whose first row has the global index ``first_index``; with
    ``every = k`` only the rows whose global index is a multiple of k are kept, so the way a table is cut into blocks
    never changes the file (the same bytes for CSV, the same row groups for Parquet: rows are gathered into groups
    of :data:`CHUNK_ROWS`).  The CSV holds the shortest decimal text of each value that reads back to the same
    float64 (pyarrow's CSV writer); Parquet without dictionary encoding (measurements rarely repeat: 2.5 times
    faster to write 600 000 × 14 values, and smaller).  The file is written beside ``path`` and renamed onto it
    when the block ends without an exception (:func:`atomic_write`); memory O(CHUNK_ROWS).
    """

    def __init__(self, path: str | os.PathLike, columns: Sequence[str], every: int = 1):
        if every < 1:
            raise ValueError("every must be a positive integer")
        self.path, self.columns, self.every = path, list(columns), int(every)
        self.rows = 0  # rows written
        self._pending: list[np.ndarray] = []
        self._held = 0

    def __enter__(self) -> TableWriter:
        self._file = atomic_write(self.path, "wb")
        self._handle = self._file.__enter__()
        if check.is_parquet(self.path):
            import pyarrow as pa
            import pyarrow.parquet as pq

            schema = pa.schema([(name, pa.float64()) for name in self.columns])
            self._parquet = pq.ParquetWriter(self._handle, schema, use_dictionary=False)
        else:
            self._parquet = None
            self._handle.write((",".join(self.columns) + "\n").encode())
        return self

    def write(self, first_index: int, block: np.ndarray) -> None:
        """Append the kept rows of ``block`` (n, columns), float64, whose first row has the global index
        ``first_index``."""
        block = np.asarray(block, dtype=float).reshape(-1, len(self.columns))
        kept = block[(-first_index) % self.every::self.every]
        while len(kept):
            take = min(CHUNK_ROWS - self._held, len(kept))
            self._pending.append(kept[:take])
            self._held += take
            kept = kept[take:]
            if self._held == CHUNK_ROWS:
                self._flush()

    def _flush(self) -> None:
        """Write the gathered rows (one Parquet row group)."""

        if not self._held:
            return
        data = _concatenate(self._pending, (0, len(self.columns)))
        if self._parquet is not None:
            self._parquet.write_table(self._table(data), row_group_size=CHUNK_ROWS)
        else:  # the text of the rows made in parts at once (pyarrow formats without the GIL), written in order
            threads = min(CSV_THREADS, _usable_cores(), max(1, len(data) // 4096))
            parts = np.array_split(data, threads) if threads > 1 else [data]
            for text in _csv_pool().map(self._csv_text, parts):
                self._handle.write(text)
        self.rows += self._held
        self._pending, self._held = [], 0

    def _table(self, data: np.ndarray):
        import pyarrow as pa

        return pa.Table.from_arrays([pa.array(data[:, k]) for k in range(len(self.columns))], names=self.columns)

    def _csv_text(self, data: np.ndarray) -> bytes:
        """The CSV lines of the rows ``data`` (no header)."""
        import pyarrow as pa
        import pyarrow.csv as pcsv

        sink = pa.BufferOutputStream()
        pcsv.write_csv(self._table(data), sink, pcsv.WriteOptions(include_header=False, quoting_style="none"))
        return sink.getvalue().to_pybytes()

    def __exit__(self, kind, value, traceback) -> bool:
        try:
            if kind is None:
                self._flush()
        finally:
            if self._parquet is not None:
                self._parquet.close()
        return self._file.__exit__(kind, value, traceback)


def write_csv(path: str | os.PathLike, columns: Sequence[str], data: np.ndarray, every: int = 1) -> None:
    """Write a numeric table ``data`` (rows, len(columns)) at once: :class:`TableWriter` (CSV, or Parquet for a
    ``.parquet`` name; float64, exact; atomic), only the rows whose index is a multiple of ``every``."""
    with TableWriter(path, columns, every) as writer:
        writer.write(0, data)


#: The table file formats a command writes (``--format``), by the name ending of their files.
TABLE_FORMATS = {"csv": ".csv", "parquet": ".parquet"}


def table_files(stems: Sequence[str]) -> tuple[str, ...]:
    """The file names of table outputs ``stems`` (``"openloop"``) in every :data:`TABLE_FORMATS`."""
    return tuple(stem + suffix for stem in stems for suffix in TABLE_FORMATS.values())


def _plain(value: object) -> object:
    """numpy arrays and scalars (also inside dicts, lists and tuples) as Python lists, floats, ints and bools."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def to_toml(data: dict) -> str:
    """TOML text (tomli-w) of nested dicts of numbers, strings, booleans and lists (numpy values allowed)."""
    return tomli_w.dumps(_plain(data))


def write_toml(path: str | os.PathLike, data: dict, comment: str = "") -> None:
    """Write :func:`to_toml` of ``data`` (atomic), after a ``# comment`` line when given."""
    with atomic_write(path) as handle:
        if comment:
            handle.write(f"# {comment}\n")
        handle.write(to_toml(data))


# --------------------------------------------------------------------------- reading

@contextlib.contextmanager
def open_input(path: str, mode: str = "r") -> Iterator:
    """Open an input file for reading (text as UTF-8, a byte order mark ignored); any OSError (missing, a directory,
    unreadable, a name too long, ...), a file that is not a regular one (a device, a pipe: /dev/zero would be read
    forever) or a binary file becomes an InputError naming the file."""
    try:
        if os.path.exists(path) and not os.path.isdir(path) and not os.path.isfile(path):
            raise InputError("not a regular file (a device, a pipe or a socket)", source=path)
        with open(path, mode, **({} if "b" in mode else {"encoding": "utf-8-sig"})) as handle:
            yield handle
    except OSError as exc:
        raise InputError(_os_problem(exc), source=path) from None
    except UnicodeDecodeError:
        raise InputError("not a text file", source=path) from None


def read_toml(path: str | os.PathLike) -> dict:
    """Parse a TOML file; syntax errors become InputError with the line."""
    path = str(path)
    try:
        with open_input(path, "r") as handle:
            return tomllib.loads(handle.read())
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        where = None
        if " (at " in msg:  # "(at line 3, column 5)" or "(at end of document)"
            msg, _, loc = msg.partition(" (at ")
            where = loc.rstrip(")").split(",")[0] if loc.startswith("line") else "end of file"
        raise InputError(f"invalid TOML: {msg}", source=path, where=where) from None
    except InputError:
        raise
    except ValueError:  # Python refuses to convert integer literals of more than sys.get_int_max_str_digits()
        raise InputError(f"invalid TOML: an integer of more than {sys.get_int_max_str_digits()} digits",
                         source=path) from None


#: Rows per chunk of the chunked readers and :class:`TableWriter` (memory O(chunk)).
CHUNK_ROWS = 65536
_CSV_BLOCK_BYTES = 1 << 22  # pyarrow's streaming CSV reader: bytes per block (a block is parsed at once)


class TableLog:
    """A numeric table file (CSV, or Parquet for a ``.parquet`` name) read in chunks: :func:`open_table`.

    ``header`` the column names; ``n_rows`` the number of data rows, exact for Parquet (its metadata), for CSV an
    estimate from the file size and the first lines (``n_rows_exact`` False: for a progress ETA only).
    """

    def __init__(self, path: str | os.PathLike, required: Sequence[str] | None = None, optional: Sequence[str] = (),
                 first: str | None = None):
        self.path = str(path)
        if check.is_parquet(self.path):
            self.header, self.n_rows, self._kinds = _parquet_schema(self.path)
            self.n_rows_exact = True
        else:
            self.header, self.n_rows = _csv_header_and_estimate(self.path)
            self.n_rows_exact = False
        _check_header(self.header, self.path, required, optional, first)
        if self.n_rows_exact:
            _check_parquet_kinds(self.header, self._kinds, self.path)

    def chunks(self, rows: int = CHUNK_ROWS) -> Iterator[tuple[int, np.ndarray]]:
        """``(start, data)`` per chunk: the index of its first data row and its float64 values (n, columns), n =
        ``rows`` but for the last chunk.  Every check of :func:`read_numeric_csv` holds across chunk joins (an
        error is raised when the chunk holding it is read, naming the line or row)."""
        blocks = _parquet_blocks(self.path, rows) if self.n_rows_exact else _csv_blocks(self.path, len(self.header))
        start, last = 0, None
        for data in _rechunk(blocks, rows):
            last = _check_values(self.header, data, self.path, start, last)
            yield start, data
            start += len(data)
        if start == 0:
            raise InputError("no data rows", source=self.path, where=check.row_place(self.path, 0))

    def read(self) -> np.ndarray:
        """All the data rows (T, columns): the concatenation of :meth:`chunks`."""
        return _concatenate([data for _, data in self.chunks()], (0, len(self.header)))


def open_table(path: str | os.PathLike, required: Sequence[str] | None = None, optional: Sequence[str] = (),
               first: str | None = None) -> TableLog:
    """A numeric table file for reading in chunks (:class:`TableLog`; the checks of :func:`read_numeric_csv`, the
    column names checked at once)."""
    return TableLog(path, required, optional, first)


def read_numeric_csv(path: str | os.PathLike, required: Sequence[str] | None = None,
                     optional: Sequence[str] = (), first: str | None = None) -> tuple[list[str], np.ndarray]:
    """Column names and float64 data (rows, cols) of a numeric table file: a comma-separated CSV with a header line,
    or Parquet when the name ends in ``.parquet`` (:func:`gfnav.validation.is_parquet`).

    Checks, the same for both formats (errors name the CSV line or the Parquet row, :func:`gfnav.validation.row_place`):
    unique column names, the first one named ``first`` when given; ``required``/``optional`` check the names; numbers
    only (CSV: every row with the header's number of fields, Python's float syntax without ``#`` comments or ``1_0``
    digit separators; Parquet: integer or floating-point columns without nulls); no NaN or infinity; magnitudes at
    most :data:`gfnav.validation.MAX_MAGNITUDE`; at least one data row; a strictly increasing first column (time).
    The concatenation of :meth:`TableLog.chunks`.
    """
    table = open_table(path, required, optional, first)
    return table.header, table.read()


def _concatenate(parts: list[np.ndarray], empty: tuple[int, ...]) -> np.ndarray:
    """The arrays ``parts`` one after the other (no copy for one part); an empty array of shape ``empty`` for none."""
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.empty(empty)


def _rechunk(blocks: Iterator[np.ndarray], rows: int) -> Iterator[np.ndarray]:
    """The rows of ``blocks`` (each (n, C)) as arrays of exactly ``rows`` rows (the last one shorter, none empty)."""
    if rows < 1:
        raise ValueError("rows must be positive")
    pending: list[np.ndarray] = []
    held = 0
    for block in blocks:
        while len(block):
            take = min(rows - held, len(block))
            pending.append(block[:take])
            held += take
            block = block[take:]
            if held == rows:
                yield _concatenate(pending, (0, 0))
                pending, held = [], 0
    if held:
        yield _concatenate(pending, (0, 0))


def _check_header(header: list[str], path: str, required: Sequence[str] | None, optional: Sequence[str],
                  first: str | None) -> None:
    """The column names of a table file: unique, ``first`` first, exactly the ``required`` and ``optional`` ones."""
    where = check.header_place(path)
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"duplicate column {dup!r}", source=path, where=where)
    if first is not None and header[0] != first:
        raise InputError(f"first column must be {first!r}, found {header[0]!r}", source=path, where=where)
    if required is not None:
        missing = [c for c in required if c not in header]
        if missing:
            raise InputError(f"missing column(s) {', '.join(missing)}", source=path, where=where)
        unknown = [c for c in header if c not in required and c not in optional]
        if unknown:
            raise InputError(f"unknown column(s) {', '.join(unknown)}", source=path, where=where)


def _check_values(header: list[str], data: np.ndarray, path: str, start: int = 0,
                  previous: float | None = None) -> float:
    """The values (rows, cols) of a chunk of a table file whose first row is data row ``start``: finite, at most
    MAX_MAGNITUDE, first column increasing (also from ``previous``, the previous chunk's last one, when given).
    Returns the chunk's last first-column value."""
    if not (np.abs(data) <= check.MAX_MAGNITUDE).all():  # one pass: NaN, infinities and large values fail it
        bad = ~np.isfinite(data)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            why = "nan" if np.isnan(data[row, col]) else f"infinite, or beyond the largest float; {check.TOO_LARGE}"
            raise InputError(f"column {header[col]!r} is not a finite number ({why})", source=path,
                             where=check.row_place(path, start + row))
        row, col = np.argwhere(np.abs(data) > check.MAX_MAGNITUDE)[0]
        raise InputError(f"column {header[col]!r}: {check.TOO_LARGE} ({data[row, col]:g})",
                         source=path, where=check.row_place(path, start + row))
    t = data[:, 0] if previous is None else np.r_[previous, data[:, 0]]
    steps = np.diff(t)
    if not (steps > 0).all():
        row = int(np.argmax(steps <= 0)) + 1
        raise InputError(f"time does not increase ({float(t[row - 1])!r} then {float(t[row])!r})",
                         source=path, where=check.row_place(path, start + row - (previous is not None)))
    return float(data[-1, 0])


def _csv_header_and_estimate(path: str) -> tuple[list[str], int]:
    """The column names on the first line of a CSV file and an estimate of its number of data rows (from the file
    size and the length of its first lines)."""
    with open_input(path, "r") as handle:
        header_line = handle.readline()
        sample = handle.read(1 << 16)
    header = [h.strip() for h in header_line.strip().split(",")]
    if header == [""]:
        raise InputError("empty file: expected a header line", source=path, where="line 1")
    lines = sample.count("\n")
    size = os.path.getsize(path) - len(header_line.encode())
    return header, (round(size * lines / len(sample.encode())) if lines else int(bool(sample.strip())))


def _csv_blocks(path: str, ncol: int) -> Iterator[np.ndarray]:
    """The data rows of a CSV file as float64 blocks (n, ncol): pyarrow's streaming parser, strict (no quotes, no
    nulls, float64 columns); from the first irregular block on (a malformed row, a number syntax pyarrow does not
    take) line by line with Python's float (:func:`_parse_slow`), which names the first bad line."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    names = [f"c{k}" for k in range(ncol)]
    done = 0
    try:
        with open_input(path, "rb") as handle:
            reader = pcsv.open_csv(handle, read_options=pcsv.ReadOptions(skip_rows=1, column_names=names,
                                                                          block_size=_CSV_BLOCK_BYTES),
                                   parse_options=pcsv.ParseOptions(quote_char=False),
                                   convert_options=pcsv.ConvertOptions(column_types=dict.fromkeys(names, pa.float64()),
                                                                       null_values=[], strings_can_be_null=False))
            for batch in reader:
                block = np.empty((batch.num_rows, ncol))
                for k, column in enumerate(batch.columns):
                    block[:, k] = column.to_numpy()
                done += len(block)
                yield block
        return
    except (pa.ArrowException, UnicodeDecodeError):
        pass
    yield from _parse_slow(path, ncol, skip=done)


def _parse_slow(path: str, ncol: int, skip: int = 0) -> Iterator[np.ndarray]:
    """Data rows after the first ``skip`` ones, line by line with Python's float, in blocks of :data:`CHUNK_ROWS`
    rows, naming the first line that is not ``ncol`` numbers."""
    rows = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        handle.readline()
        for number, line in enumerate(handle, start=2):
            if not line.strip():
                continue
            if skip:
                skip -= 1
                continue
            fields = line.split(",")
            if len(fields) != ncol:
                raise InputError(f"expected {ncol} fields, found {len(fields)} (truncated or malformed row)",
                                 source=path, where=f"line {number}")
            bad = next((f for f in fields if not _is_float(f)), None)
            if bad is not None:
                raise InputError(f"not a number: {bad.strip()!r}", source=path, where=f"line {number}")
            rows.append([float(f) for f in fields])
            if len(rows) == CHUNK_ROWS:
                yield np.array(rows, dtype=float)
                rows = []
    if rows:
        yield np.array(rows, dtype=float)


def _is_float(text: str) -> bool:
    """A number as a CSV field: Python's float syntax without its digit separators (``1_0`` is not 10)."""
    if "_" in text:
        return False
    try:
        float(text)
    except ValueError:
        return False
    return True


def _damaged_parquet(exc: Exception, path: str) -> InputError:
    """A file pyarrow cannot read as Parquet: one InputError with pyarrow's first line."""
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return InputError(f"not a Parquet file, or a damaged one ({reason})", source=path)


def _parquet_schema(path: str) -> tuple[list[str], int, list]:
    """The column names, the number of rows (metadata) and the column types of a Parquet file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    with open_input(path, "rb") as handle:
        try:
            meta = pq.ParquetFile(handle)
            schema, n_rows = meta.schema_arrow, meta.metadata.num_rows
        except pa.ArrowException as exc:
            raise _damaged_parquet(exc, path) from None
    if len(schema) == 0:
        raise InputError("no columns", source=path, where="columns")
    return list(schema.names), int(n_rows), list(schema.types)


def _check_parquet_kinds(header: list[str], kinds: list, path: str) -> None:
    """Integer or floating-point columns only."""
    import pyarrow as pa

    for name, kind in zip(header, kinds):
        if not (pa.types.is_floating(kind) or pa.types.is_integer(kind)):
            raise InputError(f"column {name!r} holds {kind} values, not numbers", source=path, where="columns")


def _parquet_blocks(path: str, rows: int) -> Iterator[np.ndarray]:
    """The rows of a Parquet file as float64 blocks (n, columns) of about ``rows`` rows; a null is an InputError
    naming its row."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    start = 0
    with open_input(path, "rb") as handle:
        try:
            for batch in pq.ParquetFile(handle, pre_buffer=False).iter_batches(batch_size=rows):
                block = np.empty((batch.num_rows, batch.num_columns))
                for k, (name, column) in enumerate(zip(batch.schema.names, batch.columns)):
                    if column.null_count:
                        row = start + int(np.argmax(pc.is_null(column).to_numpy(zero_copy_only=False)))
                        raise InputError(f"column {name!r} has no value (null)", source=path,
                                         where=check.row_place(path, row))
                    block[:, k] = column.to_numpy()
                start += len(block)
                yield block
        except pa.ArrowException as exc:
            raise _damaged_parquet(exc, path) from None


def _check_accelerations(ids: Sequence[str], y: np.ndarray, path: str, start: int) -> None:
    """Sensor outputs (n, N) of a chunk starting at data row ``start`` within the physical limit."""
    big = np.abs(y) > check.MAX_ACCELERATION
    if big.any():
        row, col = np.argwhere(big)[0]
        raise InputError(f"sensor {ids[col]}: {y[row, col]:g} is {check.beyond(*check.ACCELERATION)}",
                         source=path, where=check.row_place(path, start + row))


def read_accel_table(path: str | os.PathLike) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Sensor ids (N) as in the header, times (T,) and outputs (T, N) of an accel CSV read without an array (no gap
    check)."""
    table = open_table(path, first="t")
    ids, parts = table.header[1:], []
    for start, data in table.chunks():
        _check_accelerations(ids, data[:, 1:], table.path, start)
        parts.append(data)
    data = _concatenate(parts, (0, len(table.header)))
    return ids, data[:, 0], data[:, 1:]


class AccelLog:
    """An accel log (:func:`open_accel`) read in chunks, outputs in the array's sensor order.

    ``h`` the sample interval (:func:`gfnav.validation.sample_interval`, from the first
    ``SAMPLE_INTERVAL_SPAN + 1`` samples, read when opened); ``n_rows``, ``n_rows_exact`` as in :class:`TableLog`.
    """

    def __init__(self, path: str | os.PathLike, array: SensorArray):
        self.table = open_table(path, first="t")
        self.path, self.ids = self.table.path, self.table.header[1:]
        unknown = [c for c in self.ids if c not in array.ids]
        if unknown:
            raise InputError(f"unknown sensor id(s) {', '.join(unknown)} for array {array.name}",
                             source=self.path, where=check.header_place(self.path))
        missing = [c for c in array.ids if c not in self.ids]
        if missing:
            raise InputError(f"missing sensor column(s) {', '.join(missing)}", source=self.path,
                             where=check.header_place(self.path))
        self.order = [self.ids.index(sid) + 1 for sid in array.ids]  # data columns in the array's order
        self.n_rows, self.n_rows_exact = self.table.n_rows, self.table.n_rows_exact
        self._stream = self.table.chunks(check.SAMPLE_INTERVAL_SPAN + 1)
        self._head = next(self._stream)  # a file without data rows raises here
        self.h = check.sample_interval(self._head[1][:, 0])

    def chunks(self, rows: int = CHUNK_ROWS) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """``(start, t (n,), y (n, N))`` per chunk of ``rows`` samples (the last one shorter): the index of its first
        sample, times (s) and outputs (m/s², the array's order).  The checks of :func:`read_accel_csv` hold across
        chunk joins; the gaps' one warning line is printed after the last chunk."""
        if self._stream is not None:  # the first pass goes on from the chunk read when opened
            stream, self._stream = itertools.chain([self._head], self._stream), None
        else:
            stream = self.table.chunks(check.SAMPLE_INTERVAL_SPAN + 1)
        gaps, longest, previous = 0, 0.0, np.empty(0)
        start = 0
        for data in _rechunk((data for _, data in stream), rows):
            _check_accelerations(self.ids, data[:, 1:], self.path, start)
            count, step = check.gap_steps(np.r_[previous, data[:, 0]], self.h, self.path, start - len(previous))
            gaps, longest, previous = gaps + count, max(longest, step), data[-1:, 0]
            yield start, data[:, 0].copy(), data[:, self.order]
            start += len(data)
        if gaps:
            print(f"gfnav: warning: {self.path}: {gaps} gap(s) in the log, the longest {longest:.6g} s "
                  f"({longest / self.h:.3g} median sample intervals): integrated across", file=sys.stderr)


def open_accel(path: str | os.PathLike, array: SensorArray) -> AccelLog:
    """An accel log (CSV, or Parquet for a ``.parquet`` name) for reading in chunks (:class:`AccelLog`): the column
    names checked against the array and the first chunk read (errors as :func:`read_accel_csv`)."""
    return AccelLog(path, array)


def read_accel_csv(path: str | os.PathLike, array: SensorArray) -> tuple[np.ndarray, np.ndarray]:
    """Times (T,) and outputs (T, N) in the array's sensor order: the concatenation of :meth:`AccelLog.chunks`.

    Gaps (:func:`gfnav.validation.gap_steps`): up to ``MAX_GAP`` sample intervals they are integrated across, with
    one warning line giving their count and the longest; a longer one is an InputError (split the log).
    """
    parts = list(open_accel(path, array).chunks())
    return (_concatenate([t for _, t, _ in parts], (0,)),
            _concatenate([y for _, _, y in parts], (0, array.n)))


def write_accel_csv(path: str | os.PathLike, array: SensorArray, t: np.ndarray, outputs: np.ndarray) -> None:
    """Write an accel CSV in the array's sensor order."""
    write_csv(path, ("t",) + array.ids, np.column_stack([t, outputs]))


def trajectory_table(traj: Trajectory) -> np.ndarray:
    """The trajectory CSV columns as one (T, 14) array."""
    return np.column_stack([traj.t, traj.position, traj.velocity, traj.attitude, traj.angular_rate])


def trajectory_columns(extra: Sequence[str] = ()) -> list[str]:
    """The columns of a trajectory table with ``extra`` columns after the standard ones."""
    return [*TRAJECTORY_COLUMNS, *extra]


def write_trajectory_csv(path: str | os.PathLike, traj: Trajectory, extra: dict[str, np.ndarray] | None = None,
                         every: int = 1) -> None:
    """Trajectory table (:func:`write_csv`: CSV, or Parquet for a ``.parquet`` path), optionally with extra columns
    after the standard ones; only every ``every``-th sample (the first, then every ``every``-th after it)."""
    extra = extra or {}
    table = [trajectory_table(traj), *(np.asarray(v, dtype=float).reshape(len(traj.t), -1) for v in extra.values())]
    write_csv(path, trajectory_columns(extra), np.hstack(table), every)


class TrajectoryLog:
    """A trajectory table (:func:`open_trajectory`) read in chunks; ``n_rows``, ``n_rows_exact`` as in
    :class:`TableLog`."""

    def __init__(self, path: str | os.PathLike):
        self.table = open_table(path, first="t")
        self.path = self.table.path
        missing = [c for c in TRAJECTORY_COLUMNS if c not in self.table.header]
        if missing:
            raise InputError(f"missing column(s) {', '.join(missing)}", source=self.path,
                             where=check.header_place(self.path))
        self.columns = {name: self.table.header.index(name) for name in TRAJECTORY_COLUMNS}
        self.n_rows, self.n_rows_exact = self.table.n_rows, self.table.n_rows_exact

    def chunks(self, rows: int = CHUNK_ROWS) -> Iterator[Trajectory]:
        """The trajectory in pieces of ``rows`` samples (the last one shorter), quaternions normalised; the checks of
        :func:`read_trajectory_csv` hold across chunk joins."""
        place = {name: [self.columns[n] for n in names] for name, names in
                 (("p", ("px", "py", "pz")), ("v", ("vx", "vy", "vz")), ("q", ("qw", "qx", "qy", "qz")),
                  ("w", ("wx", "wy", "wz")))}
        for start, data in self.table.chunks(rows):
            q = check.unit_quaternion_rows(data[:, place["q"]], self.path, tol=None, first_row=start)
            yield Trajectory(data[:, 0].copy(), data[:, place["p"]], data[:, place["v"]], q, data[:, place["w"]])


def open_trajectory(path: str | os.PathLike) -> TrajectoryLog:
    """A trajectory table (CSV, or Parquet for a ``.parquet`` name; extra columns after the standard ones are
    ignored) for reading in chunks (:class:`TrajectoryLog`)."""
    return TrajectoryLog(path)


def read_trajectory_csv(path: str | os.PathLike) -> Trajectory:
    """Read a trajectory table (extra columns after the standard ones are ignored): the concatenation of
    :meth:`TrajectoryLog.chunks`."""
    return Trajectory.concatenate(list(open_trajectory(path).chunks()))


def read_aiding_csv(path: str | os.PathLike, kind: str, default_sigma: float) -> AidingSeries:
    """Read a position, velocity or attitude file (see module doc); σ column optional.

    Rejects (InputError, naming the line) NaN, time not increasing, missing or
    unknown columns, text in numbers, σ ≤ 0 and zero or non-unit quaternions.
    """
    columns = AIDING_COLUMNS[kind]
    header, data = read_numeric_csv(path, required=columns, optional=("sigma",), first="t")
    path = str(path)
    values = data[:, [header.index(c) for c in columns[1:]]]
    if "sigma" in header:
        sigma = data[:, header.index("sigma")]
        bad = sigma < check.MIN_MAGNITUDE  # a smaller σ squares to 0: a singular innovation covariance
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(f"sigma must be positive, at least {check.MIN_MAGNITUDE:g}, found {float(sigma[row])!r}",
                             source=path, where=check.row_place(path, row))
    else:
        sigma = np.full(len(data), float(default_sigma))
    if kind == "attitude":
        values = check.unit_quaternion_rows(values, path)
    return AidingSeries(kind, data[:, 0], values, sigma)


def read_zupt_csv(path: str | os.PathLike) -> np.ndarray:
    """Zero-velocity intervals (K, 2) ``t_start,t_end`` in s: each t_end > t_start, no overlaps."""
    header, data = read_numeric_csv(path, required=("t_start", "t_end"))
    path = str(path)
    iv = data[:, [header.index("t_start"), header.index("t_end")]]
    bad = iv[:, 1] <= iv[:, 0]
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError("t_end must be after t_start", source=path, where=check.row_place(path, row))
    overlap = iv[1:, 0] < iv[:-1, 1]
    if overlap.any():
        row = int(np.argmax(overlap)) + 1
        raise InputError("interval overlaps the previous one", source=path, where=check.row_place(path, row))
    return iv


def init_from_dict(data: dict, source: str = "init") -> InitialState:
    """Initial state from a parsed init TOML document (see module doc)."""
    check.known_keys(data, ("angular_rate", "attitude", "gravity", "position", "t0", "velocity"), source=source)

    def vector(key: str, limit: tuple[float, str] | None = None) -> np.ndarray:
        return check.get(data, key, check.vector, source=source, limit=limit)

    position, velocity = vector("position"), vector("velocity", check.SPEED)
    attitude = check.get(data, "attitude", check.unit_quaternion, source=source)
    rate = check.get(data, "angular_rate", check.vector, source=source, default=None)
    gravity = vector("gravity", check.ACCELERATION)
    return InitialState(position, velocity, attitude, rate, gravity,
                        check.get(data, "t0", check.number, source=source, default=0.0))


def read_init_toml(path: str | os.PathLike) -> InitialState:
    """Read an init TOML file."""
    return init_from_dict(read_toml(path), str(path))


def write_init_toml(path: str | os.PathLike, init: InitialState) -> None:
    """Write an init TOML file (atomic); ``angular_rate`` only when known."""
    rate = {} if init.angular_rate is None else {"angular_rate": list(init.angular_rate)}
    data = {"t0": init.t0, "position": list(init.position), "velocity": list(init.velocity),
            "attitude": list(init.attitude), **rate, "gravity": list(init.gravity)}
    write_toml(path, data, "gfnav initial state: SI units; attitude body->navigation, scalar first")


def load_array(spec: str, d: float = 0.1, d_where: str = "--d") -> SensorArray:
    """A built-in array name (with the sensor distance ``d``, m, given at ``d_where``) or the path of an array TOML
    file."""
    if spec in BUILTIN_ARRAYS:
        try:
            return builtin_array(spec, d)
        except InputError as exc:
            raise exc.located(where=d_where) from None
    if not os.path.exists(spec):
        raise InputError(f"unknown array {spec!r}: neither a built-in array ({', '.join(BUILTIN_ARRAYS)}) "
                         "nor an existing TOML file")
    data = read_toml(spec)
    try:
        return array_from_dict(data)
    except InputError as exc:
        raise exc.located(source=spec) from None


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write a JSON document (atomic); numpy scalars and arrays become numbers and lists."""
    import json

    def default(value: object) -> object:
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.generic):
            return value.item()
        raise TypeError(f"cannot write {type(value).__name__} to JSON")

    with atomic_write(path) as handle:
        json.dump(data, handle, indent=2, default=default)
        handle.write("\n")
