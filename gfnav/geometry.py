"""Accelerometer-array geometry: sensor ids, positions, sensitive axes, design matrix.

Frames and units: positions in metres in the body frame, from the body reference
point (the point whose specific force f the array measures); sensitive axes are
unit vectors in the body frame.

The *design matrix* M (N×12) maps the kinematic vector
``x = [ω̇ (3), f (3), W11, W22, W33, W12, W13, W23]`` with ``W = ω ωᵀ`` to the ideal
outputs ``y = M x``.  This is the single definition of the measurement model
(see :mod:`gfnav.sensor_model`): for sensor k at r with axis s,

    y = s·(f + ω̇ × r + ω × (ω × r)) = (r × s)·ω̇ + s·f + sᵀ W r − tr(W) sᵀ r.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gfnav import validation as check
from gfnav.exceptions import InputError

__all__ = [
    "BUILTIN_ARRAYS",
    "KINEMATIC_TERMS",
    "SensorArray",
    "array_from_dict",
    "array_to_dict",
    "builtin_array",
    "cross",
    "design_matrix",
    "identifiable_terms",
    "kinematic_vector",
]

#: Names of the 12 columns of the design matrix, in order.
KINEMATIC_TERMS = (
    "dwx", "dwy", "dwz", "fx", "fy", "fz", "wx*wx", "wy*wy", "wz*wz", "wx*wy", "wx*wz", "wy*wz",
)
_PAIRS = ((0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class SensorArray:
    """N single-axis accelerometers: ids, positions (N, 3) m and unit axes (N, 3), body frame."""

    name: str
    ids: tuple[str, ...]
    positions: np.ndarray
    axes: np.ndarray
    scale_length: float = field(default=0.0)

    def __post_init__(self) -> None:
        positions = np.asarray(self.positions, dtype=float).reshape(-1, 3)
        axes = np.asarray(self.axes, dtype=float).reshape(-1, 3)
        n = len(self.ids)
        if n == 0:
            raise InputError("the array has no sensors")
        if positions.shape != (n, 3) or axes.shape != (n, 3):
            raise InputError("positions and axes must be one 3-vector per sensor")
        if not (np.isfinite(positions).all() and np.isfinite(axes).all()):
            raise InputError("positions and axes must be finite numbers")
        seen: set[str] = set()
        for sid in self.ids:
            if not sid or sid == "t" or "," in sid:
                raise InputError(f"sensor id {sid!r} is not usable as a CSV column name")
            if sid in seen:
                raise InputError(f"duplicate sensor id {sid!r}")
            seen.add(sid)
        norms = np.linalg.norm(axes, axis=1)
        for sid, norm in zip(self.ids, norms):
            if norm < 1e-9:
                raise InputError(f"sensor {sid!r} has a zero sensitive axis")
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "axes", axes / norms[:, None])
        object.__setattr__(self, "ids", tuple(self.ids))
        if not self.scale_length:
            object.__setattr__(self, "scale_length", float(np.max(np.linalg.norm(positions, axis=1))))

    @property
    def n(self) -> int:
        """Number of sensors."""
        return len(self.ids)

    def index(self, sensor_id: str) -> int:
        """Position of a sensor id in the array order."""
        return self.ids.index(sensor_id)

    def with_axes(self, axes: np.ndarray) -> SensorArray:
        """The same array with other sensitive axes (e.g. misaligned or calibrated ones)."""
        return SensorArray(self.name, self.ids, self.positions, axes, self.scale_length)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (..., 3), the same floating-point operations as ``np.cross`` without its
    per-call overhead (≈ 25 µs, which the filter pays twice per stretch)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def design_matrix(positions: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Design matrix (..., N, 12) of sensors at ``positions`` with ``axes`` (see module doc)."""
    r = np.asarray(positions, dtype=float)
    s = np.asarray(axes, dtype=float)
    r, s = np.broadcast_arrays(r, s)
    m = np.empty(r.shape[:-1] + (12,))
    m[..., 0:3] = cross(r, s)
    m[..., 3:6] = s
    sr = np.sum(s * r, axis=-1)
    for i in range(3):
        m[..., 6 + i] = s[..., i] * r[..., i] - sr
    for col, (i, j) in enumerate(_PAIRS):
        m[..., 9 + col] = s[..., i] * r[..., j] + s[..., j] * r[..., i]
    return m


def kinematic_vector(specific_force: np.ndarray, angular_accel: np.ndarray, angular_rate: np.ndarray) -> np.ndarray:
    """Stack ``[ω̇, f, W11, W22, W33, W12, W13, W23]`` (..., 12) from f (m/s²), ω̇ (rad/s²), ω (rad/s)."""
    f = np.asarray(specific_force, dtype=float)
    dw = np.asarray(angular_accel, dtype=float)
    w = np.asarray(angular_rate, dtype=float)
    f, dw, w = np.broadcast_arrays(f, dw, w)
    x = np.empty(w.shape[:-1] + (12,))
    x[..., 0:3] = dw
    x[..., 3:6] = f
    x[..., 6:9] = w * w
    for col, (i, j) in enumerate(_PAIRS):
        x[..., 9 + col] = w[..., i] * w[..., j]
    return x


# --------------------------------------------------------------------------- built-in layouts

def _paper10(d: float) -> SensorArray:
    e = np.eye(3)
    spec = [
        (d * e[0], e[0]), (-d * e[0], e[0]),
        (d * e[1], e[1]), (-d * e[1], e[1]),
        (d * e[2], e[2]), (-d * e[2], e[2]),
        (d * e[0], e[2]),  # m7: on b1, senses b3
        (d * e[2], e[0]),  # m8: on b3, senses b1
        (d * e[0], e[1]),  # m9: on b1, senses b2
        (d * e[1], e[0]),  # m10: on b2, senses b1
    ]
    ids = tuple(f"m{k}" for k in range(1, 11))
    return SensorArray("paper10", ids, [p for p, _ in spec], [a for _, a in spec], d)


def _chen6(d: float) -> SensorArray:
    # Face centres of a cube of half-side d; each axis along a diagonal of its face,
    # the diagonals of opposite faces crossed (Chen, Lee & DeBra 1994).
    h = 1.0 / np.sqrt(2.0)
    positions = [[d, 0, 0], [-d, 0, 0], [0, d, 0], [0, -d, 0], [0, 0, d], [0, 0, -d]]
    axes = [[0, h, h], [0, h, -h], [h, 0, h], [-h, 0, h], [h, h, 0], [h, -h, 0]]
    return SensorArray("chen6", tuple(f"c{k}" for k in range(1, 7)), positions, axes, d)


def _padgaonkar9(d: float) -> SensorArray:
    # Central triad plus two crossed sensors at +d on each axis (the 3-2-2-2 layout).
    e = np.eye(3)
    spec = [(0 * e[0], e[0]), (0 * e[0], e[1]), (0 * e[0], e[2]),
            (d * e[0], e[1]), (d * e[0], e[2]),
            (d * e[1], e[0]), (d * e[1], e[2]),
            (d * e[2], e[0]), (d * e[2], e[1])]
    return SensorArray("padgaonkar9", tuple(f"n{k}" for k in range(1, 10)),
                       [p for p, _ in spec], [a for _, a in spec], d)


def _triad12(d: float) -> SensorArray:
    # Central triad plus a full triad at +d on each body axis: rank 12.
    e = np.eye(3)
    spec = [(0 * e[0], e[j]) for j in range(3)]
    spec += [(d * e[i], e[j]) for i in range(3) for j in range(3)]
    return SensorArray("triad12", tuple(f"t{k}" for k in range(1, 13)),
                       [p for p, _ in spec], [a for _, a in spec], d)


BUILTIN_ARRAYS = {
    "paper10": (_paper10, "the reference paper's ten accelerometers (three radial pairs plus m7..m10)"),
    "chen6": (_chen6, "six accelerometers at cube face centres, axes on face diagonals (Chen et al. 1994)"),
    "padgaonkar9": (_padgaonkar9, "nine accelerometers, central triad plus crossed pairs (3-2-2-2)"),
    "triad12": (_triad12, "twelve accelerometers, central triad plus a triad at +d on each axis"),
}


def builtin_array(name: str, d: float = 0.1) -> SensorArray:
    """A built-in layout by name (see ``BUILTIN_ARRAYS``), sensor distance ``d`` in metres."""
    if name not in BUILTIN_ARRAYS:
        raise InputError(f"unknown array {name!r}; built-in arrays are {', '.join(BUILTIN_ARRAYS)}")
    if not check.MIN_MAGNITUDE <= d <= check.MAX_MAGNITUDE:
        raise InputError(f"the sensor distance d must be a positive number of metres between "
                         f"{check.MIN_MAGNITUDE:g} and {check.MAX_MAGNITUDE:g}, got {float(d)!r}")
    return BUILTIN_ARRAYS[name][0](float(d))


def array_from_dict(data: dict) -> SensorArray:
    """Array from a parsed TOML document ``{name, sensor = [{id, position, axis}, ...]}``."""
    check.known_keys(data, ("name", "sensor"))
    sensors = data.get("sensor")
    if not isinstance(sensors, list) or not sensors:
        raise InputError("needs at least one [[sensor]] table", where="sensor")
    ids, positions, axes = [], [], []
    for k, entry in enumerate(sensors):
        where = f"sensor[{k}]"
        check.table(entry, where, what="a table with id, position and axis")
        check.known_keys(entry, ("id", "position", "axis"), where)
        sid = check.get(entry, "id", check.string, where)
        if sid in ids:
            raise InputError(f"duplicate sensor id {sid!r}", where=f"{where}.id")
        ids.append(sid)
        positions.append(check.get(entry, "position", check.vector, where))
        axes.append(check.get(entry, "axis", check.vector, where))
        if np.linalg.norm(axes[-1]) < 1e-9:
            raise InputError("zero sensitive axis", where=f"{where}.axis")
    name = check.get(data, "name", check.string, default="custom")
    return SensorArray(name, tuple(ids), positions, axes)


def array_to_dict(array: SensorArray) -> dict:
    """The array TOML document of ``array`` (read back by :func:`array_from_dict`)."""
    return {"name": array.name,
            "sensor": [{"id": sid, "position": position.tolist(), "axis": axis.tolist()}
                       for sid, position, axis in zip(array.ids, array.positions, array.axes)]}


# --------------------------------------------------------------------------- observability

def identifiable_terms(matrix: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Boolean mask over the 12 kinematic terms: which ones lie in the row space of ``matrix``."""
    _, sv, vt = np.linalg.svd(matrix)
    rank = int(np.sum(sv > tol * max(sv[0], 1e-300)))
    basis = vt[:rank]
    residual = 1.0 - np.sum(basis**2, axis=0)
    return residual < 1e-8

