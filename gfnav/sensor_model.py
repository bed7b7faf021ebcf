"""Sensor error model and the array measurement model.

For sensor k with nominal axis s_k (body frame) the output is

    y_k = (1 + scale_k) · s'_k · (f + ω̇ × r_k + ω × (ω × r_k)) + bias_k(t) + noise_k,

then quantised and clipped to the saturation range.  The bracket is evaluated
through :func:`gfnav.geometry.design_matrix` (the one definition of the
kinematic model, shared by simulation, solvers, filter and calibration).

**Misalignment parametrisation.**  Each sensitive axis carries two small angles
(α, β) in the tangent plane of its nominal axis s:

    s' = (s + α u1 + β u2) / sqrt(1 + α² + β²),

with u1, u2 a fixed orthonormal basis of the plane normal to s: e is the body
axis least aligned with s (lowest index on ties), u1 = e − (e·s)s normalised,
u2 = s × u1.  So α tilts s towards u1 and β towards u2; for small angles they
are the tilt angles in radians (exactly, tan of the tilt).  For s = b1 the
basis is u1 = b2, u2 = b3; for s = b3 it is u1 = b1, u2 = b2.

Units: bias and quantisation m/s²; scale dimensionless; angles rad; white-noise
density (m/s²)/√Hz (discrete σ = density·√(sample rate)); bias random walk
(m/s²)/√s; saturation m/s² (absolute output limit).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields, replace

import numpy as np

from gfnav import validation as check
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray, cross, design_matrix

__all__ = [
    "SensorErrors",
    "SensorOutputs",
    "errors_from_dict",
    "errors_to_dict",
    "ideal_outputs",
    "misaligned_axes",
    "sensor_outputs",
    "specific_force_at_sensors",
    "tangent_basis",
]

_SCALAR_FIELDS = ("bias", "scale", "noise_density", "bias_random_walk", "quantization", "saturation")


@dataclass(frozen=True)
class SensorErrors:
    """Per-sensor errors of an array, each an array over the N sensors (misalignment N×2)."""

    bias: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray
    noise_density: np.ndarray
    bias_random_walk: np.ndarray
    quantization: np.ndarray
    saturation: np.ndarray

    @classmethod
    def none(cls, n: int) -> SensorErrors:
        """Perfect sensors."""
        z = np.zeros(n)
        return cls(z, z, np.zeros((n, 2)), z, z, z, np.full(n, np.inf))

    @property
    def n(self) -> int:
        return len(self.bias)

    def noise_std(self, sample_rate: float) -> np.ndarray:
        """Discrete white-noise σ per sample (m/s²) at ``sample_rate`` Hz."""
        return self.noise_density * np.sqrt(sample_rate)

    def with_values(self, **values: np.ndarray) -> SensorErrors:
        """A copy with some fields replaced."""
        return replace(self, **{k: np.asarray(v, dtype=float) for k, v in values.items()})


def tangent_basis(axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal basis (u1, u2), each (N, 3), of the planes normal to unit ``axes`` (N, 3)."""
    axes = np.asarray(axes, dtype=float)
    pick = np.argmin(np.abs(axes) + 1e-12 * np.arange(3), axis=-1)
    e = np.eye(3)[pick]
    u1 = e - np.sum(e * axes, axis=-1, keepdims=True) * axes
    u1 /= np.linalg.norm(u1, axis=-1, keepdims=True)
    return u1, cross(axes, u1)


def misaligned_axes(axes: np.ndarray, misalignment: np.ndarray,
                    basis: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Sensitive axes tilted by the (α, β) angles of ``misalignment`` (N, 2), see module doc; ``basis`` the
    :func:`tangent_basis` of ``axes`` when already at hand (computed here otherwise)."""
    axes = np.asarray(axes, dtype=float)
    m = np.asarray(misalignment, dtype=float)
    u1, u2 = tangent_basis(axes) if basis is None else basis
    tilted = axes + m[..., :1] * u1 + m[..., 1:2] * u2
    return tilted / np.sqrt(1.0 + np.sum(m**2, axis=-1, keepdims=True))


def ideal_outputs(array: SensorArray, kinematics: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
    """Error-free outputs (T, N) for kinematic vectors (T, 12) (see ``geometry.kinematic_vector``)."""
    m = design_matrix(array.positions, array.axes if axes is None else axes)
    return np.asarray(kinematics) @ m.T


def sensor_outputs(
    array: SensorArray,
    errors: SensorErrors,
    kinematics: np.ndarray,
    dt: float,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Outputs (T, N) of a real array and the saturation mask (T, N): the one-piece case of :class:`SensorOutputs`.

    ``kinematics`` (T, 12) on a uniform grid of step ``dt`` seconds.  Noise and
    the bias random walk need ``rng`` when their densities are non-zero.
    """
    kinematics = np.atleast_2d(kinematics)
    return SensorOutputs(array, errors, dt, rng, len(kinematics))(kinematics)


class SensorOutputs:
    """The outputs of a real array along ``total`` samples whose kinematics come piece by piece (in sample order).

    The same numbers to the last bit however the samples are cut: the bias random walk goes on from the previous
    piece, and the random draws are those of one piece, all the walk's steps (T, N) and then all the white noise
    (T, N) from ``rng``.  With both and several pieces, the walk draws from a copy of ``rng`` while ``rng`` itself
    first skips the walk's draws (drawn again, ``total`` · N normals, in bounded memory); ``rng`` then ends where one
    piece leaves it.
    """

    def __init__(self, array: SensorArray, errors: SensorErrors, dt: float, rng: np.random.Generator | None,
                 total: int):
        self.array, self.errors, self.dt, self.total = array, errors, dt, total
        self.axes = misaligned_axes(array.axes, errors.misalignment)
        self.walk, self.white = np.any(errors.bias_random_walk > 0), np.any(errors.noise_density > 0)
        if (self.walk or self.white) and rng is None:
            raise ValueError("sensor noise or bias random walk needs a random generator")
        self.rng = self.walk_rng = rng
        self.walked = None  # the bias random walk at the last sample so far (N,)
        self.done = 0  # samples so far

    def __call__(self, kinematics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (T, N) m/s² and saturation mask (T, N) at the next T samples' kinematic vectors (T, 12)."""
        errors = self.errors
        y = ideal_outputs(self.array, kinematics, self.axes) * (1.0 + errors.scale) + errors.bias
        if self.done == 0 and self.walk and self.white and len(y) < self.total:
            self.walk_rng = copy.deepcopy(self.rng)
            for start in range(0, self.total, SKIP_ROWS):
                self.rng.standard_normal((min(SKIP_ROWS, self.total - start), errors.n))
        self.done += len(y)
        if self.walk:
            steps = self.walk_rng.standard_normal(y.shape) * (errors.bias_random_walk * np.sqrt(self.dt))
            if self.walked is not None and len(steps):
                steps[0] += self.walked  # one np.cumsum over all samples adds one step at a time
            walk = np.cumsum(steps, axis=0)
            self.walked = walk[-1] if len(walk) else self.walked
            y += walk
        if self.white:
            y += self.rng.standard_normal(y.shape) * errors.noise_std(1.0 / self.dt)
        q = errors.quantization
        if np.any(q > 0):
            step = np.where(q > 0, q, 1.0)
            y = np.where(q > 0, np.round(y / step) * step, y)
        saturated = np.abs(y) > errors.saturation
        y = np.clip(y, -errors.saturation, errors.saturation)
        return y, saturated


#: Rows of normals drawn at a time when :class:`SensorOutputs` skips the walk's draws.
SKIP_ROWS = 65536


# --------------------------------------------------------------------------- TOML form

def errors_from_dict(data: dict, array: SensorArray, rng: np.random.Generator | None = None) -> SensorErrors:
    """Errors from a parsed TOML document.

    ``[default]`` sets every sensor, ``[sensor.<id>]`` overrides one sensor, and
    ``[random]`` (standard deviations ``bias``, ``scale``, ``misalignment``, and an
    optional ``seed``) adds zero-mean Gaussian draws on top.  Missing keys are zero
    (saturation: none).
    """
    known = tuple(sorted((*_SCALAR_FIELDS, "misalignment")))
    check.known_keys(data, ("default", "sensor", "random"), what="table")
    values = {f.name: np.array(getattr(SensorErrors.none(array.n), f.name), dtype=float)
              for f in fields(SensorErrors)}

    def apply(table: object, where: str, rows: slice | int) -> None:
        check.known_keys(check.table(table, where), known, where)
        for key in table:
            value = _value(table, key, where)
            if key in ("noise_density", "bias_random_walk", "quantization") and np.any(value < 0):
                raise InputError("cannot be negative", where=f"{where}.{key}")
            if key == "saturation" and np.any(value <= 0):
                raise InputError("must be positive", where=f"{where}.{key}")
            values[key][rows] = value

    apply(data.get("default", {}), "default", slice(None))
    sensors = check.get(data, "sensor", check.table, default={}, what="a table of [sensor.<id>] tables")
    for sid, table in sensors.items():
        if sid not in array.ids:
            raise InputError(f"unknown sensor id {sid!r} for array {array.name}", where=f"sensor.{sid}")
        apply(table, f"sensor.{sid}", array.index(sid))
    random = check.get(data, "random", check.table, default=None)
    if random is not None:
        check.known_keys(random, ("bias", "scale", "misalignment", "seed"), "random")
        seed = check.get(random, "seed", check.number, "random", default=None, integer=True, nonnegative=True)
        gen = np.random.default_rng(seed) if seed is not None else rng
        if gen is None:
            raise InputError("random draws need a seed", where="random.seed")
        for key in random:
            if key == "seed":
                continue
            s = _value(random, key, "random")
            if np.any(s < 0):
                raise InputError("a standard deviation cannot be negative", where=f"random.{key}")
            values[key] = values[key] + gen.standard_normal(values[key].shape) * s
    return SensorErrors(**values)


def _value(table: dict, key: str, where: str) -> np.ndarray:
    """A scalar error (any number but NaN; saturation may be inf), or the misalignment pair (α, β) rad."""
    if key == "misalignment":
        return check.get(table, key, check.number_or_pair, where, what="two angles [alpha, beta] in rad")
    return np.array(check.get(table, key, check.number, where, finite=False))


def errors_to_dict(errors: SensorErrors, array: SensorArray) -> dict:
    """Per-sensor TOML-ready form (the true errors written beside simulated logs)."""
    out: dict = {"sensor": {}}
    for k, sid in enumerate(array.ids):
        entry = {key: float(getattr(errors, key)[k]) for key in _SCALAR_FIELDS}
        entry["misalignment"] = [float(v) for v in errors.misalignment[k]]
        out["sensor"][sid] = entry
    return out


def specific_force_at_sensors(array: SensorArray, specific_force: np.ndarray, angular_accel: np.ndarray,
                              angular_rate: np.ndarray) -> np.ndarray:
    """Specific force vectors (T, N, 3), body frame, at each sensor: f + ω̇ × r + ω × (ω × r).

    The vector form of the model; ``tests`` prove it equal to the design-matrix form.
    """
    r = array.positions[None, :, :]
    f = np.asarray(specific_force, dtype=float)[..., None, :]
    dw = np.asarray(angular_accel, dtype=float)[..., None, :]
    w = np.asarray(angular_rate, dtype=float)[..., None, :]
    return f + np.cross(dw, r) + np.cross(w, np.cross(w, r))
