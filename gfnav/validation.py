"""The input checks: parsed TOML/JSON values and command-line options → checked Python values.

Every check raises :class:`gfnav.exceptions.InputError` with ``source`` (the
file, when known; a reader fills it in later with ``InputError.located``) and
``where`` (the dotted key ``motion.segment[2].axis``, a line ``line 7`` or an
option ``--rates``), so the CLI prints ``FILE: WHERE: what is wrong``.

API:

* value checks ``check(value, where, source=None, **constraints)`` — one per kind:
  :func:`number` (``positive``, ``nonnegative``, ``integer``, ``finite``,
  ``nullable``), :func:`boolean`, :func:`string`, :func:`table`, :func:`vector`
  (``size``, ``nullable``, ``nonnegative``), :func:`number_or_pair`,
  :func:`unit_quaternion` and, for command-line text, :func:`numbers`;
* :func:`get` ``(table, key, check, where, source=None, default=REQUIRED, **constraints)``
  looks a key up (``missing key`` at ``where.key`` unless a default is given;
  a default of None returns None) and runs the check at ``where.key``;
* :func:`known_keys` refuses keys outside a list (a misspelt key would
  otherwise be silently ignored); :func:`sensor_ids` wants exactly an array's ids;
* :func:`unit_quaternion_rows` checks the quaternion rows (T, 4) of a table file (CSV or Parquet);
* :func:`row_place` and :func:`header_place` name a table file's row (``line 7`` in a CSV, ``row 6`` in a
  Parquet file) and its column names (``line 1``, ``columns``);
* :func:`sample_interval` is THE sample interval of a log (the median of its first :data:`SAMPLE_INTERVAL_SPAN`
  intervals: a chunked reader knows it from its first chunk); :func:`gap_steps` counts the gaps of a log's time
  column and refuses one longer than :data:`MAX_GAP` intervals.

Messages are short predicates ("must be positive", "missing key", "cannot be
negative"); the place is in ``where``, never repeated in the message.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable

import numpy as np

from gfnav.exceptions import InputError

__all__ = [
    "ACCELERATION",
    "MAX_ACCELERATION",
    "MAX_GAP",
    "MAX_MAGNITUDE",
    "MAX_SPEED",
    "MIN_MAGNITUDE",
    "REQUIRED",
    "SAMPLE_INTERVAL_SPAN",
    "SPEED",
    "TOO_LARGE",
    "TOO_SMALL",
    "beyond",
    "boolean",
    "gap_steps",
    "get",
    "header_place",
    "is_parquet",
    "known_keys",
    "number",
    "number_or_pair",
    "numbers",
    "row_place",
    "sample_interval",
    "sensor_ids",
    "string",
    "table",
    "tables",
    "unit_quaternion",
    "unit_quaternion_rows",
    "vector",
]

#: Default of :func:`get` for a key that must be present.
REQUIRED = object()
#: The largest magnitude of any number in an input: larger ones overflow (to inf, then NaN) once squared and
#: multiplied, e.g. a σ in a covariance (1.8e308 is the largest float).
MAX_MAGNITUDE = 1e100
TOO_LARGE = f"must be at most {MAX_MAGNITUDE:g} in magnitude"
#: The smallest magnitude of a non-zero number in an input file's key or option: smaller ones vanish once squared
#: (a noise density of 1e-200 gives a zero variance, a singular covariance).
MIN_MAGNITUDE = 1 / MAX_MAGNITUDE
TOO_SMALL = f"must be 0 or at least {MIN_MAGNITUDE:g} in magnitude"
#: Physical bounds (the ``limit`` of :func:`number` and :func:`vector`): an input beyond them is a mistake, never a
#: motion to integrate.  Accelerations (sensor outputs, biases, gravity) in m/s²: 10⁵ g, beyond shock-rated
#: accelerometers; speeds in m/s: about 9 times the Earth's escape velocity.
MAX_ACCELERATION = 1e6
MAX_SPEED = 1e5
ACCELERATION = (MAX_ACCELERATION, "m/s²")  # the ``limit`` arguments
SPEED = (MAX_SPEED, "m/s")


def beyond(limit: float, unit: str) -> str:
    """The message for a value beyond a physical ``limit``: ``beyond the physical limit 1e+06 m/s²``."""
    return f"beyond the physical limit {limit:g} {unit}"
_ZERO_NORM = 1e-9  # a quaternion shorter than this is "zero"


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _too_large(value: int | float) -> bool:
    """Beyond :data:`MAX_MAGNITUDE` (compared exactly: an integer literal of 400 digits is no float)."""
    return abs(value) > MAX_MAGNITUDE and not (isinstance(value, float) and math.isinf(value))


def get(data: dict, key: str, check: Callable, where: str = "", source: str | None = None,
        default: object = REQUIRED, **constraints):
    """``data[key]`` through ``check`` at the place ``where.key`` (``key`` at the top level).

    A missing key is an error when ``default`` is REQUIRED; otherwise the default
    is checked instead (None is returned as is).
    """
    place = f"{where}.{key}" if where else key
    if key in data:
        value = data[key]
    elif default is REQUIRED:
        raise InputError("missing key", source=source, where=place)
    elif default is None:
        return None
    else:
        value = default
    return check(value, place, source, **constraints)


def known_keys(data: dict, keys: Iterable[str], where: str = "", source: str | None = None,
               what: str = "key") -> None:
    """Refuse keys of ``data`` outside ``keys``: ``unknown <what> (expected a, b, ...)`` at ``where.key``."""
    keys = tuple(keys)
    for key in data:
        if key not in keys:
            raise InputError(f"unknown {what} (expected {', '.join(keys)})", source=source,
                             where=f"{where}.{key}" if where else key)


def sensor_ids(given: Iterable[str], ids: Iterable[str], where: str, source: str | None = None) -> None:
    """Refuse ``given`` unless it holds every id of ``ids`` and no other: ``unknown sensor id(s) …`` or
    ``no value for sensor(s) …`` at ``where``."""
    given, ids = list(given), list(ids)
    unknown = [g for g in given if g not in ids]
    if unknown:
        raise InputError(f"unknown sensor id(s) {', '.join(unknown)} (the array's ids: {', '.join(ids)})",
                         source=source, where=where)
    missing = [i for i in ids if i not in given]
    if missing:
        raise InputError(f"no value for sensor(s) {', '.join(missing)} (give every sensor one, or one number)",
                         source=source, where=where)


def number(value: object, where: str, source: str | None = None, *, positive: bool = False,
           nonnegative: bool = False, integer: bool = False, finite: bool = True,
           nullable: bool = False, limit: tuple[float, str] | None = None) -> float | int | None:
    """A number: float, or int with ``integer``; None stays None with ``nullable`` (for a σ "not estimated").

    ``finite=False`` admits ±inf (never NaN); a float's magnitude is at most :data:`MAX_MAGNITUDE`, or with
    ``limit = (bound, unit)`` at most that physical bound.
    """
    if nullable and value is None:
        return None
    if integer:
        if (not isinstance(value, int) or isinstance(value, bool) or (positive and value <= 0)
                or (nonnegative and value < 0)):
            kind = "a positive integer" if positive else "a non-negative integer" if nonnegative else "an integer"
            raise InputError(f"must be {kind}", source=source, where=where)
        return value
    if _is_number(value) and _too_large(value):
        raise InputError(TOO_LARGE, source=source, where=where)
    if not _is_number(value) or (finite and not math.isfinite(value)):
        what = "a finite number" if finite else "a number"
        raise InputError(f"must be {what}" + (" or null" if nullable else ""), source=source, where=where)
    if math.isnan(value):
        raise InputError("must not be NaN", source=source, where=where)
    if positive and value <= 0:
        raise InputError("must be positive", source=source, where=where)
    if nonnegative and value < 0:
        raise InputError("cannot be negative", source=source, where=where)
    if limit is not None and abs(value) > limit[0]:
        raise InputError(beyond(*limit), source=source, where=where)
    if value != 0 and abs(value) < MIN_MAGNITUDE:
        raise InputError(TOO_SMALL, source=source, where=where)
    return float(value)


def boolean(value: object, where: str, source: str | None = None) -> bool:
    """``true`` or ``false``."""
    if not isinstance(value, bool):
        raise InputError("must be true or false", source=source, where=where)
    return value


def string(value: object, where: str, source: str | None = None) -> str:
    """A string."""
    if not isinstance(value, str):
        raise InputError("must be a string", source=source, where=where)
    return value


def choice(value: object, options: Iterable[str], where: str, source: str | None = None) -> str:
    """One of the strings ``options``."""
    options = tuple(options)
    if value not in options:
        raise InputError(f"must be one of {', '.join(repr(o) for o in options)}", source=source, where=where)
    return value


def table(value: object, where: str, source: str | None = None, what: str = "a table") -> dict:
    """A TOML table (JSON object); the message says ``must be <what>``."""
    if not isinstance(value, dict):
        raise InputError(f"must be {what}", source=source, where=where)
    return value


def tables(value: object, where: str, source: str | None = None, what: str = "an array of tables") -> list[dict]:
    """A TOML array of tables (``[[name]]``, a JSON list of objects); the message says ``must be <what>``."""
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise InputError(f"must be {what}", source=source, where=where)
    return value


def vector(value: object, where: str, source: str | None = None, *, size: int = 3, nullable: bool = False,
           nonnegative: bool = False, limit: tuple[float, str] | None = None) -> np.ndarray:
    """A list of ``size`` finite numbers as a float array (null elements NaN with ``nullable``); each of
    magnitude at most :data:`MAX_MAGNITUDE`, with ``limit = (bound, unit)`` its length at most that bound."""
    if (not isinstance(value, list) or len(value) != size
            or not all(_is_number(v) or (nullable and v is None) for v in value)):
        raise InputError(f"must be a list of {size} numbers" + (" or nulls" if nullable else ""),
                         source=source, where=where)
    if any(v is not None and _too_large(v) for v in value):
        raise InputError(TOO_LARGE, source=source, where=where)
    out = np.array([math.nan if v is None else v for v in value], dtype=float)
    given = ~np.isnan(out) if nullable else np.ones(size, dtype=bool)
    if not np.isfinite(out[given]).all():
        raise InputError("must be finite numbers", source=source, where=where)
    if nonnegative and np.any(out[given] < 0):
        raise InputError("cannot be negative", source=source, where=where)
    if limit is not None and np.linalg.norm(out[given]) > limit[0]:
        raise InputError(beyond(*limit), source=source, where=where)
    return out


def number_or_pair(value: object, where: str, source: str | None = None, what: str = "two numbers") -> np.ndarray:
    """A pair (2,) from ``[a, b]`` or from one number for both; ±inf allowed, NaN not."""
    pair = value if isinstance(value, list) else [value, value]
    if len(pair) != 2 or not all(_is_number(v) for v in pair):
        raise InputError(f"must be {what} (or one number for both)", source=source, where=where)
    if any(_too_large(v) for v in pair):
        raise InputError(TOO_LARGE, source=source, where=where)
    out = np.array(pair, dtype=float)
    if np.isnan(out).any():
        raise InputError("must not be NaN", source=source, where=where)
    return out


def unit_quaternion(value: object, where: str, source: str | None = None, tol: float | None = 1e-3) -> np.ndarray:
    """A quaternion [w, x, y, z] normalised to unit length; its norm must be 1 within ``tol`` (None: any non-zero)."""
    q = vector(value, where, source, size=4)
    norm = float(np.linalg.norm(q))
    if norm < _ZERO_NORM:
        raise InputError("zero quaternion", source=source, where=where)
    if tol is not None and abs(norm - 1.0) > tol:
        raise InputError(f"quaternion is not unit length (norm {norm:.6g})", source=source, where=where)
    return q / norm


def is_parquet(path: str | os.PathLike) -> bool:
    """A table file is Parquet when its name ends in ``.parquet`` (any case), else CSV."""
    return os.fspath(path).lower().endswith(".parquet")


def row_place(source: str | os.PathLike, row: int) -> str:
    """Where data row ``row`` (0-based) of the table file ``source`` is: ``line row+2`` of a CSV (after its header
    line), ``row row+1`` of a Parquet file."""
    return f"row {row + 1}" if is_parquet(source) else f"line {row + 2}"


def header_place(source: str | os.PathLike) -> str:
    """Where the column names of the table file ``source`` are: ``line 1`` of a CSV, ``columns`` of a Parquet file."""
    return "columns" if is_parquet(source) else "line 1"


def unit_quaternion_rows(q: np.ndarray, source: str, tol: float | None = 1e-3, first_row: int = 0) -> np.ndarray:
    """Quaternion rows (T, 4) of a table file normalised, ``q[0]`` its data row ``first_row``; errors name the row
    (:func:`row_place`)."""
    norms = np.linalg.norm(q, axis=1)
    bad = norms < _ZERO_NORM
    if bad.any():
        raise InputError("zero quaternion", source=source, where=row_place(source, first_row + int(np.argmax(bad))))
    if tol is not None:
        bad = np.abs(norms - 1.0) > tol
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(f"quaternion is not unit length (norm {norms[row]:.6g})", source=source,
                             where=row_place(source, first_row + row))
    return q / norms[:, None]


def numbers(text: str, where: str, source: str | None = None, *, size: int | None = None,
            positive: bool = False, what: str = "") -> list[float]:
    """Comma-separated finite numbers ``A,B,...`` (a command-line option): ``size`` of them, or any number ≥ 1.

    ``what`` (e.g. ``"GX,GY,GZ in m/s²"``) is added to the message.
    """
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if (not values or (size is not None and len(values) != size) or not all(math.isfinite(v) for v in values)
            or (positive and min(values) <= 0)):
        count = f"{size} " if size is not None else ""
        kind = "positive numbers" if positive else "numbers"
        raise InputError(f"must be {count}comma-separated {kind}" + (f" {what}" if what else "") + f", got {text!r}",
                         source=source, where=where)
    if any(_too_large(v) for v in values):
        raise InputError(f"{TOO_LARGE}, got {text!r}", source=source, where=where)
    if any(v != 0 and abs(v) < MIN_MAGNITUDE for v in values):
        raise InputError(f"{TOO_SMALL}, got {text!r}", source=source, where=where)
    return values


#: Log gaps (:func:`gap_steps`), in median sample intervals: a step longer than ``GAP`` is a gap (one or more
#: samples lost: a step of 2 or more; clock jitter stays below), one longer than ``MAX_GAP`` (9 or more samples
#: lost) is refused — the motion in it is unknown and the integration across it would be a guess.
GAP = 1.5
MAX_GAP = 10.0


#: How many of a log's first sample intervals :func:`sample_interval` takes the median of.
SAMPLE_INTERVAL_SPAN = 65536


def sample_interval(t: np.ndarray) -> float:
    """THE sample interval h (s) of a log with sample times ``t`` (T,), s: the median of its first
    :data:`SAMPLE_INTERVAL_SPAN` intervals (1.0 for fewer than 2 samples).  One definition for the whole-log and the
    chunked paths: a chunk of at least ``SAMPLE_INTERVAL_SPAN + 1`` samples, or the whole log, gives it."""
    if len(t) < 2:
        return 1.0
    return float(np.median(np.diff(t[:SAMPLE_INTERVAL_SPAN + 1])))


def gap_steps(t: np.ndarray, h: float, source: str, first_row: int = 0) -> tuple[int, float]:
    """The gaps of increasing sample times ``t`` (T,) in s, against the sample interval ``h`` (s): their count (steps
    longer than :data:`GAP` h) and the longest step (0 for fewer than 2 samples).  ``t[0]`` is data row ``first_row``
    of ``source`` (a chunk of a log: prepend the previous chunk's last time to check the join).

    A step longer than :data:`MAX_GAP` h is an InputError naming the row after it (:func:`row_place`) and what to do
    (split the log there).
    """
    if len(t) < 2:
        return 0, 0.0
    steps = np.diff(t)
    longest = int(np.argmax(steps))
    if steps[longest] > MAX_GAP * h:
        raise InputError(f"a gap of {steps[longest]:.6g} s after t = {t[longest]:.6g} s, more than {MAX_GAP:g} times "
                         f"the median sample interval {h:.6g} s: the motion in it is unknown (split the log at "
                         f"this {'row' if is_parquet(source) else 'line'} into logs without such gaps)", source=source,
                         where=row_place(source, first_row + longest + 1))
    return int(np.count_nonzero(steps > GAP * h)), float(steps[longest])
