"""The calibration file ``cal.json`` (a contract; written by ``gfnav calibrate``), numpy only.

Layout::

    {"format": "gfnav-calibration 2", "array": NAME, "d": m (built-in arrays), "layout_sha256": HEX,
     "sensors": {ID: {"bias": m/s², "bias_sigma": m/s², "scale": 1, "scale_sigma": 1,
                      "axis": [x, y, z], "axis_sigma": rad,
                      "position": [x, y, z], "position_sigma": [m, m, m]}, ...},
     ...residual statistics, schedule summary, solver report (free form)}

``axis`` is the estimated true sensitive axis (unit, body frame = table frame)
and ``axis_sigma`` the 1-σ tilt (rad, the larger principal σ of the two
misalignment angles); ``position``/``position_sigma`` (body frame, m) are
optional.  A σ of ``null`` means the parameter was not estimated (its prior
value is written); it reads as NaN.  The output model is
y = (1 + scale)·axis·a + bias, so ``correct(y) = (y − bias)/(1 + scale)``.

The file names the array it was made for: ``array`` (its name), ``d`` (the
sensor distance of a built-in array, m) and ``layout_sha256`` (a hash of the
nominal ids, positions and axes, :func:`layout_hash`); reading checks them, and
the ``format``, against the array, and refuses calibrated axes that cannot
observe what the nominal layout observes (a degenerate layout).

Navigate with the calibrated array through
``ArraySolver(calibrated, nominal=array)`` (see :class:`gfnav.solvers.ArraySolver`:
a calibrated layout is a perturbed one, whose nominally unobservable terms leak).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gfnav import validation as check
from gfnav.exceptions import InputError
from gfnav.geometry import BUILTIN_ARRAYS, KINEMATIC_TERMS, SensorArray, design_matrix, identifiable_terms
from gfnav.io import atomic_write, open_input

__all__ = [
    "FORMAT",
    "Calibration",
    "apply_calibration",
    "array_identity",
    "layout_hash",
    "read_calibration",
    "write_calibration",
]

FORMAT = "gfnav-calibration 2"
_OLD_FORMATS = ("gfnav-calibration 1",)
_UNIT_TOL = 1e-6
_D_TOL = 1e-9  # relative: a built-in array's d must match to this


@dataclass(frozen=True)
class Calibration:
    """Per-sensor calibration in array order (σ NaN: not estimated)."""

    ids: tuple[str, ...]
    bias: np.ndarray  # (N,) m/s²
    bias_sigma: np.ndarray
    scale: np.ndarray  # (N,)
    scale_sigma: np.ndarray
    axis: np.ndarray  # (N, 3) unit, body frame
    axis_sigma: np.ndarray  # (N,) rad
    position: np.ndarray | None = None  # (N, 3) m, body frame
    position_sigma: np.ndarray | None = None  # (N, 3) m
    extra: dict = field(default_factory=dict)  # everything else in the file


def _sigma_out(value: float) -> float | None:
    return None if math.isnan(value) else float(value)


def layout_hash(array: SensorArray) -> str:
    """SHA-256 (hex) of the nominal layout: ids, positions (m) and axes, rounded to 12 significant digits."""
    text = json.dumps([list(array.ids), [f"{v:.12g}" for v in array.positions.ravel()],
                       [f"{v:.12g}" for v in array.axes.ravel()]])
    return hashlib.sha256(text.encode()).hexdigest()


def array_identity(array: SensorArray) -> dict:
    """The keys of cal.json that name the array: format, array, d (built-in arrays) and layout_sha256."""
    identity: dict = {"format": FORMAT, "array": array.name}
    if array.name in BUILTIN_ARRAYS:
        identity["d"] = float(array.scale_length)
    identity["layout_sha256"] = layout_hash(array)
    return identity


def write_calibration(path: str | Path, cal: Calibration, array: SensorArray) -> None:
    """Write ``cal.json`` for ``array`` atomically (``cal.extra`` goes beside ``sensors``)."""
    if tuple(cal.ids) != tuple(array.ids):
        raise ValueError(f"the calibration is for sensors {', '.join(cal.ids)}, not array {array.name}")
    sensors = {}
    for k, sid in enumerate(cal.ids):
        entry = {"bias": float(cal.bias[k]), "bias_sigma": _sigma_out(cal.bias_sigma[k]),
                 "scale": float(cal.scale[k]), "scale_sigma": _sigma_out(cal.scale_sigma[k]),
                 "axis": [float(v) for v in cal.axis[k]], "axis_sigma": _sigma_out(cal.axis_sigma[k])}
        if cal.position is not None:
            entry["position"] = [float(v) for v in cal.position[k]]
            entry["position_sigma"] = [_sigma_out(v) for v in cal.position_sigma[k]]
        sensors[sid] = entry
    identity = array_identity(array)
    doc = {**identity, **{k: v for k, v in cal.extra.items() if k not in identity and k != "sensors"},
           "sensors": sensors}
    with atomic_write(path) as handle:
        json.dump(doc, handle, indent=1, allow_nan=False)
        handle.write("\n")


def read_calibration(path: str | Path, array: SensorArray) -> Calibration:
    """Read ``cal.json`` for ``array``; InputError naming the file and key on any problem."""
    path = str(path)
    try:
        with open_input(path) as handle:
            doc = json.load(handle, object_pairs_hook=_unique_keys, parse_constant=_not_a_number)
    except InputError:
        raise
    except ValueError as exc:  # JSONDecodeError, or an integer of more digits than Python converts
        raise InputError(f"not a valid JSON file ({exc})", source=path) from None
    try:
        return _from_doc(doc, array)
    except InputError as exc:
        raise exc.located(source=path) from None


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    """A JSON object whose keys are all different (json keeps the last of repeated keys silently)."""
    keys = [key for key, _ in pairs]
    repeated = next((key for key in keys if keys.count(key) > 1), None)
    if repeated is not None:
        raise ValueError(f"duplicate key {repeated!r}")
    return dict(pairs)


def _not_a_number(name: str) -> None:
    """``NaN``, ``Infinity`` and ``-Infinity``, which Python's json accepts, are not JSON."""
    raise ValueError(f"{name} is not a JSON number")


def _check_identity(doc: dict, array: SensorArray) -> None:
    """The file's format, array name, d and layout hash against ``array`` (InputError naming the key)."""
    fmt = check.get(doc, "format", check.string)
    if fmt in _OLD_FORMATS:
        raise InputError(f"{fmt!r} files do not name the array layout they were made for, and their σ of "
                         "parameters confounded with fixed ones can be too small: recalibrate with this gfnav "
                         f"(writes {FORMAT!r})", where="format")
    if fmt != FORMAT:
        raise InputError(f"unknown format {fmt!r} (expected {FORMAT!r})", where="format")
    name = check.get(doc, "array", check.string)
    if name != array.name:
        raise InputError(f"the calibration is for array {name!r}, not {array.name!r}", where="array")
    if array.name in BUILTIN_ARRAYS:
        d = check.get(doc, "d", check.number, positive=True)
        if abs(d - array.scale_length) > _D_TOL * array.scale_length:
            raise InputError(f"the calibration is for d = {d:g} m, not {array.scale_length:g} m (--d)", where="d")
    if check.get(doc, "layout_sha256", check.string) != layout_hash(array):
        raise InputError(f"the calibration is for another layout of array {array.name!r} (sensor positions or "
                         "axes differ)", where="layout_sha256")


def _check_observes(array: SensorArray, positions: np.ndarray, axes: np.ndarray) -> None:
    """The calibrated layout must still observe, on its own, every kinematic term the nominal layout
    observes (the calibrated solver's least squares on those terms needs full column rank)."""
    observed = np.flatnonzero(identifiable_terms(design_matrix(array.positions, array.axes)))
    kept = identifiable_terms(design_matrix(positions, axes)[:, observed])
    lost = [KINEMATIC_TERMS[j] for j in observed[~kept]]
    if lost:
        raise InputError(f"the calibrated axes and positions make a degenerate layout: it cannot observe "
                         f"{', '.join(lost)}, which array {array.name} observes", where="sensors")


def _from_doc(doc: object, array: SensorArray) -> Calibration:
    if not isinstance(doc, dict) or not isinstance(doc.get("sensors"), dict):
        raise InputError("expected an object with a 'sensors' object", where="sensors")
    _check_identity(doc, array)
    sensors = doc["sensors"]
    unknown = [sid for sid in sensors if sid not in array.ids]
    if unknown:
        raise InputError(f"unknown sensor id(s) {', '.join(unknown)} for array {array.name}", where="sensors")
    missing = [sid for sid in array.ids if sid not in sensors]
    if missing:
        raise InputError(f"missing sensor(s) {', '.join(missing)}", where="sensors")
    with_position = ["position" in sensors[sid] for sid in array.ids if isinstance(sensors[sid], dict)]
    if any(with_position) and not all(with_position):
        raise InputError("either every sensor or none has a position", where="sensors")
    rows = [_sensor_row(sensors[sid], f"sensors.{sid}", any(with_position)) for sid in array.ids]
    cols = list(zip(*rows))
    pos = (np.array(cols[6]), np.array(cols[7])) if any(with_position) else (None, None)
    _check_observes(array, array.positions if pos[0] is None else pos[0], np.array(cols[4]))
    extra = {k: v for k, v in doc.items() if k != "sensors"}
    return Calibration(tuple(array.ids), np.array(cols[0]), np.array(cols[1]), np.array(cols[2]),
                       np.array(cols[3]), np.array(cols[4]), np.array(cols[5]), *pos, extra=extra)


def _sensor_row(entry: object, where: str, with_position: bool) -> list:
    """bias, bias σ, scale, scale σ, axis, axis σ[, position, position σ] of one sensor entry (σ null → NaN)."""
    check.table(entry, where, what="an object")

    def number(key: str, sigma: bool = False, limit: tuple[float, str] | None = None) -> float:
        value = check.get(entry, key, check.number, where, nullable=sigma, nonnegative=sigma, limit=limit)
        return math.nan if value is None else value

    def vector(key: str, sigma: bool = False) -> np.ndarray:
        return check.get(entry, key, check.vector, where, nullable=sigma, nonnegative=sigma)

    axis = vector("axis")
    norm = float(np.linalg.norm(axis))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise InputError(f"axis is not a unit vector (norm {norm:.9g})", where=f"{where}.axis")
    scale = number("scale")
    if scale <= -1.0:
        raise InputError("must be greater than -1", where=f"{where}.scale")
    row = [number("bias", limit=check.ACCELERATION), number("bias_sigma", True, check.ACCELERATION), scale,
           number("scale_sigma", True), axis, number("axis_sigma", True)]
    if with_position:
        row += [vector("position"), vector("position_sigma", True)]
    return row


def apply_calibration(array: SensorArray, cal: Calibration
                      ) -> tuple[SensorArray, Callable[[np.ndarray], np.ndarray]]:
    """The calibrated array (estimated axes, and positions when given) and the output correction
    ``correct(y) = (y − bias)/(1 + scale)`` for outputs (T, N) in array order."""
    if tuple(cal.ids) != tuple(array.ids):
        raise InputError(f"the calibration is for sensors {', '.join(cal.ids)}, not array {array.name}")
    positions = array.positions if cal.position is None else cal.position
    calibrated = SensorArray(array.name, array.ids, positions, cal.axis, array.scale_length)
    bias, gain = cal.bias.copy(), 1.0 + cal.scale

    def correct(y: np.ndarray) -> np.ndarray:
        return (np.asarray(y, dtype=float) - bias) / gain

    return calibrated, correct
