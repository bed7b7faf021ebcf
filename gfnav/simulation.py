"""Truth simulation: array + sensor errors + motion → true trajectory and array outputs.

A *scenario* (TOML, see README) names the array, the sensor errors, the motion,
the initial state, the gravity vector, the duration and the sample rate.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from gfnav.exceptions import InputError, check_vector
from gfnav.geometry import SensorArray, kinematic_vector
from gfnav.io import load_array, read_toml
from gfnav.motion import ConstantMotion, Harmonic, HarmonicMotion, Segment, TableSchedule
from gfnav.rotation import quat_from_rotvec, quat_multiply, quat_normalize
from gfnav.sensor_model import SensorErrors, errors_from_dict, sensor_outputs
from gfnav.state import InitialState, Kinematics

__all__ = ["AIDING_KINDS", "Scenario", "Simulation", "motion_from_dict", "read_scenario", "scenario_from_dict",
           "simulate", "simulated_fixes"]


@dataclass(frozen=True)
class Simulation:
    """What a simulation produces: the truth, the outputs and the true errors."""

    array: SensorArray
    errors: SensorErrors
    truth: Kinematics
    outputs: np.ndarray  # (T, N) m/s², array order
    saturated: np.ndarray  # (T, N) bool
    init: InitialState


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file."""

    array: SensorArray
    errors: SensorErrors
    motion: object
    init: InitialState
    duration: float
    sample_rate: float
    seed: int | None
    aiding: dict[str, tuple[float, float]] = field(default_factory=dict)  # kind → (rate Hz, σ)


def simulate(array: SensorArray, errors: SensorErrors, motion, init: InitialState, duration: float,
             sample_rate: float, rng: np.random.Generator | None = None) -> Simulation:
    """Sample the motion on t0 + k/sample_rate, k = 0..duration·rate, and produce the outputs."""
    n = int(round(duration * sample_rate)) + 1
    t = init.t0 + np.arange(n) / sample_rate
    truth = motion.kinematics(t, init.position, init.velocity, init.attitude, init.gravity)
    x = kinematic_vector(truth.specific_force, truth.angular_accel, truth.angular_rate)
    outputs, saturated = sensor_outputs(array, errors, x, 1.0 / sample_rate, rng)
    start = InitialState(truth.position[0], truth.velocity[0], truth.attitude[0], truth.angular_rate[0],
                         np.asarray(init.gravity, dtype=float), float(t[0]))
    return Simulation(array, errors, truth, outputs, saturated, start)


# --------------------------------------------------------------------------- scenario files

def _vec(table: dict, key: str, where: str, default=None, size: int = 3) -> np.ndarray:
    value = table.get(key, default)
    name = f"{where}.{key}" if where else key
    if value is None:
        raise InputError("missing key", where=name)
    return check_vector(value, size, name)


def _known(table: dict, keys: tuple[str, ...], where: str) -> None:
    """Refuse keys outside ``keys`` (a misspelt key would otherwise be silently ignored)."""
    for key in table:
        if key not in keys:
            raise InputError(f"unknown key (expected {', '.join(keys)})", where=f"{where}.{key}")


def _num(table: dict, key: str, where: str, default=None, positive: bool = False) -> float:
    value = table.get(key, default)
    name = f"{where}.{key}" if where else key
    if value is None:
        raise InputError("missing key", where=name)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
        raise InputError("must be a finite number", where=name)
    if positive and value <= 0:
        raise InputError("must be positive", where=name)
    return float(value)


def _harmonic(table: object, where: str) -> Harmonic:
    if not isinstance(table, dict):
        raise InputError("must be a table with constant, amplitude, frequency, phase", where=where)
    _known(table, ("constant", "amplitude", "frequency", "phase"), where)
    zero = [0.0, 0.0, 0.0]
    return Harmonic(*(_vec(table, k, where, zero) for k in ("constant", "amplitude", "frequency", "phase")))


def motion_from_dict(table: dict):
    """A motion profile from the ``[motion]`` table of a scenario."""
    kind = table.get("type")
    allowed = {"constant": ("type", "specific_force", "angular_rate"),
               "harmonic": ("type", "rate", "specific_force", "nav_acceleration", "substeps"),
               "table": ("type", "segment")}
    if kind in allowed:
        _known(table, allowed[kind], "motion")
    if kind == "constant":
        return ConstantMotion(_vec(table, "specific_force", "motion"), _vec(table, "angular_rate", "motion"))
    if kind == "harmonic":
        has_f, has_a = "specific_force" in table, "nav_acceleration" in table
        if has_f == has_a:
            raise InputError("give exactly one of specific_force and nav_acceleration", where="motion")
        substeps = table.get("substeps", 8)
        if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
            raise InputError("must be a positive integer", where="motion.substeps")
        return HarmonicMotion(
            _harmonic(table.get("rate", {}), "motion.rate"),
            specific_force=_harmonic(table["specific_force"], "motion.specific_force") if has_f else None,
            nav_acceleration=_harmonic(table["nav_acceleration"], "motion.nav_acceleration") if has_a else None,
            substeps=substeps,
        )
    if kind == "table":
        segments = table.get("segment")
        if not isinstance(segments, list) or not segments:
            raise InputError("needs at least one [[motion.segment]]", where="motion.segment")
        return TableSchedule(tuple(segment_from_dict(s, f"motion.segment[{k}]") for k, s in enumerate(segments)))
    raise InputError(f"unknown motion type {kind!r} (expected constant, harmonic, table)", where="motion.type")


def segment_from_dict(entry: object, where: str) -> Segment:
    """One rotation-table segment from its TOML table."""
    if not isinstance(entry, dict):
        raise InputError("must be a table", where=where)
    _known(entry, ("kind", "duration", "axis", "angle", "rate", "ramp", "label"), where)
    kind = entry.get("kind")
    if kind not in ("static", "move", "spin"):
        raise InputError(f"unknown kind {kind!r} (expected static, move, spin)", where=f"{where}.kind")
    duration = _num(entry, "duration", where, positive=True)
    axis = _vec(entry, "axis", where, [0.0, 0.0, 1.0])
    if np.linalg.norm(axis) < 1e-12:
        raise InputError("zero axis", where=f"{where}.axis")
    ramp = _num(entry, "ramp", where, 1.0, positive=True)
    if kind == "spin" and 2 * ramp > duration:
        raise InputError("a spin needs duration >= 2 * ramp", where=f"{where}.ramp")
    label = entry.get("label", "")
    if not isinstance(label, str):
        raise InputError("must be a string", where=f"{where}.label")
    return Segment(kind, duration, tuple(axis), _num(entry, "angle", where, 0.0), _num(entry, "rate", where, 0.0),
                   ramp, label)


def scenario_from_dict(data: dict, base_dir: str = ".") -> Scenario:
    """Parse a scenario document; relative paths are taken from ``base_dir``."""
    known = {"duration", "sample_rate", "seed", "gravity", "array", "initial", "motion", "errors", "aiding"}
    for key in data:
        if key not in known:
            raise InputError(f"unknown key (expected {', '.join(sorted(known))})", where=key)
    arr = data.get("array", {"name": "paper10"})
    if isinstance(arr, str):
        arr = {"name": arr}
    if not isinstance(arr, dict) or "name" not in arr:
        raise InputError("must be a built-in name, a path, or a table with name and d", where="array")
    spec = arr["name"]
    if not isinstance(spec, str):
        raise InputError("must be a string", where="array.name")
    if spec.endswith(".toml") and not os.path.isabs(spec):
        spec = os.path.join(base_dir, spec)
    array = load_array(spec, _num(arr, "d", "array", 0.1, positive=True))
    seed = data.get("seed")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
        raise InputError("must be an integer", where="seed")
    errors_table = data.get("errors", {})
    if isinstance(errors_table, str):
        path = errors_table if os.path.isabs(errors_table) else os.path.join(base_dir, errors_table)
        try:
            errors = errors_from_dict(read_toml(path), array, np.random.default_rng(seed))
        except InputError as exc:
            raise exc.located(source=path) from None
    elif isinstance(errors_table, dict):
        try:
            errors = errors_from_dict(errors_table, array, np.random.default_rng(seed))
        except InputError as exc:
            raise InputError(exc.message, where=f"errors.{exc.where}" if exc.where else "errors") from None
    else:
        raise InputError("must be a table or the path of an error-model TOML file", where="errors")
    motion_table = data.get("motion")
    if not isinstance(motion_table, dict):
        raise InputError("missing [motion] table", where="motion")
    motion = motion_from_dict(motion_table)
    initial = data.get("initial", {})
    if not isinstance(initial, dict):
        raise InputError("must be a table", where="initial")
    _known(initial, ("position", "velocity", "attitude", "t0"), "initial")
    q = _vec(initial, "attitude", "initial", [1.0, 0.0, 0.0, 0.0], size=4)
    if np.linalg.norm(q) < 1e-9:
        raise InputError("must be a non-zero quaternion [w, x, y, z]", where="initial.attitude")
    init = InitialState(_vec(initial, "position", "initial", [0.0, 0.0, 0.0]),
                        _vec(initial, "velocity", "initial", [0.0, 0.0, 0.0]), q / np.linalg.norm(q),
                        np.zeros(3), _vec(data, "gravity", ""), _num(initial, "t0", "initial", 0.0))
    aiding = data.get("aiding", {})
    if not isinstance(aiding, dict):
        raise InputError("must be a table of [aiding.<kind>] tables", where="aiding")
    _known(aiding, AIDING_KINDS, "aiding")
    fixes = {}
    for kind, table in aiding.items():
        if not isinstance(table, dict):
            raise InputError("must be a table with rate and sigma", where=f"aiding.{kind}")
        _known(table, ("rate", "sigma"), f"aiding.{kind}")
        fixes[kind] = (_num(table, "rate", f"aiding.{kind}", positive=True),
                       _num(table, "sigma", f"aiding.{kind}", positive=True))
    return Scenario(array, errors, motion, init, _num(data, "duration", "", positive=True),
                    _num(data, "sample_rate", "", positive=True), seed, fixes)


#: Aiding kinds a scenario can simulate, with their CSV value columns.
AIDING_KINDS = {"position": ("px", "py", "pz"), "velocity": ("vx", "vy", "vz"), "attitude": ("qw", "qx", "qy", "qz")}


def simulated_fixes(truth: Kinematics, kind: str, rate: float, sigma: float,
                    rng: np.random.Generator) -> np.ndarray:
    """Noisy fixes (rows ``t, values..., sigma``) of the truth every 1/rate s, on the nearest samples.

    Position (m) and velocity (m/s) get white noise σ per axis; attitude is
    perturbed by a navigation-frame rotation vector with σ rad per axis.
    """
    times = np.arange(truth.t[0] + 1.0 / rate, truth.t[-1] + 1e-12, 1.0 / rate)
    idx = np.unique(np.clip(np.searchsorted(truth.t, times), 0, len(truth.t) - 1))
    noise = rng.standard_normal((len(idx), 3)) * sigma
    if kind == "position":
        values = truth.position[idx] + noise
    elif kind == "velocity":
        values = truth.velocity[idx] + noise
    else:
        values = quat_normalize(quat_multiply(quat_from_rotvec(noise), truth.attitude[idx]))
    return np.column_stack([truth.t[idx], values, np.full(len(idx), sigma)])


def read_scenario(path: str) -> Scenario:
    """Read and parse a scenario TOML file."""
    try:
        return scenario_from_dict(read_toml(path), os.path.dirname(os.path.abspath(path)))
    except InputError as exc:
        raise exc.located(source=path) from None
