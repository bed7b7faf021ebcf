"""Truth simulation: array + sensor errors + motion → true trajectory and array outputs.

Two steps, both public: :func:`simulate_truth` (motion + initial state →
:class:`gfnav.state.Kinematics` on a uniform grid) and :func:`simulate_outputs`
(truth + array + errors → outputs and saturation flags); :func:`simulate` runs
both.  A Monte Carlo draws new errors for one truth by calling the second step
alone.  :func:`simulate_pieces` gives the same numbers, bit for bit, in consecutive
pieces of samples (``gfnav simulate`` of an hour in bounded memory); :func:`simulate`
is its one-piece case, and :class:`FixSampler` gathers the aiding fixes from the pieces.

A *scenario* (TOML, see README) names the array, the sensor errors, the motion,
the initial state, the gravity vector, the duration and the sample rate.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from gfnav import validation as check
from gfnav.exceptions import InputError
from gfnav.faults import FAULT_KINDS, Fault
from gfnav.geometry import SensorArray, kinematic_vector
from gfnav.io import load_array, read_toml
from gfnav.motion import ConstantMotion, Harmonic, HarmonicMotion, Segment, TableSchedule
from gfnav.rotation import quat_from_rotvec, quat_multiply, quat_normalize
from gfnav.sensor_model import SensorErrors, SensorOutputs, errors_from_dict
from gfnav.state import InitialState, Kinematics, Trajectory

__all__ = [
    "AIDING_KINDS",
    "PIECE_SAMPLES",
    "FixSampler",
    "SampleTimes",
    "Scenario",
    "Simulation",
    "fault_from_dict",
    "motion_from_dict",
    "read_scenario",
    "scenario_from_dict",
    "segment_from_dict",
    "simulate",
    "simulate_outputs",
    "simulate_pieces",
    "simulate_truth",
    "simulated_fixes",
]

#: Samples per piece of :func:`simulate_pieces` by default (a harmonic motion rounds it up to whole blocks of its
#: attitude chain): about 0.3 GB of temporaries for the harmonic motion's 8 sub-steps.
PIECE_SAMPLES = 131072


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
    faults: tuple[Fault, ...] = ()  # injected into the outputs (gfnav.faults.inject_fault)


@dataclass(frozen=True)
class SampleTimes:
    """The sample times t0 + k/rate (s), k = 0..n−1, as a sequence that makes only the slices asked for."""

    t0: float
    rate: float
    n: int

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int | slice) -> float | np.ndarray:
        if isinstance(index, slice):
            return self.t0 + np.arange(*index.indices(self.n)) / self.rate
        return self.t0 + range(self.n)[index] / self.rate

    @classmethod
    def of(cls, init: InitialState, duration: float, sample_rate: float) -> SampleTimes:
        """The grid of a simulation: from ``init.t0``, k = 0..round(duration·sample_rate)."""
        return cls(float(init.t0), float(sample_rate), int(round(duration * sample_rate)) + 1)


def simulate_truth(motion, init: InitialState, duration: float, sample_rate: float) -> Kinematics:
    """The motion from ``init`` sampled on t0 + k/sample_rate (s), k = 0..round(duration·sample_rate)."""
    t = SampleTimes.of(init, duration, sample_rate)[:]
    return motion.kinematics(t, init.position, init.velocity, init.attitude, init.gravity)


def simulate_outputs(array: SensorArray, errors: SensorErrors, truth: Kinematics, sample_rate: float,
                     rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Outputs (T, N) m/s² in array order and saturation flags (T, N) of the array along ``truth``.

    ``truth`` is sampled uniformly at ``sample_rate`` Hz; noise and bias random walk need ``rng``.
    """
    return SensorOutputs(array, errors, 1.0 / sample_rate, rng, len(truth.t))(_kinematic_vectors(truth))


def _kinematic_vectors(truth: Kinematics) -> np.ndarray:
    return kinematic_vector(truth.specific_force, truth.angular_accel, truth.angular_rate)


def simulate(array: SensorArray, errors: SensorErrors, motion, init: InitialState, duration: float,
             sample_rate: float, rng: np.random.Generator | None = None) -> Simulation:
    """Both steps: the truth (:func:`simulate_truth`) and the outputs along it (:func:`simulate_outputs`); the
    one-piece case of :func:`simulate_pieces`."""
    size = len(SampleTimes.of(init, duration, sample_rate))
    return next(simulate_pieces(array, errors, motion, init, duration, sample_rate, rng, size))


def simulate_pieces(array: SensorArray, errors: SensorErrors, motion, init: InitialState, duration: float,
                    sample_rate: float, rng: np.random.Generator | None = None,
                    size: int | None = None) -> Iterator[Simulation]:
    """:func:`simulate` in consecutive pieces of about ``size`` samples (default :data:`PIECE_SAMPLES`), each a
    :class:`Simulation` of its samples (``init``: the whole run's initial state): the numbers and the random draws
    of one piece, bit for bit."""
    times = SampleTimes.of(init, duration, sample_rate)
    outputs = SensorOutputs(array, errors, 1.0 / sample_rate, rng, len(times))
    start = None
    for truth in motion.kinematics_pieces(times, init.position, init.velocity, init.attitude, init.gravity,
                                          size or PIECE_SAMPLES):
        start = start or truth.initial_state(init.gravity)
        y, saturated = outputs(_kinematic_vectors(truth))
        yield Simulation(array, errors, truth, y, saturated, start)


# --------------------------------------------------------------------------- scenario files

def _harmonic(table: object, where: str) -> Harmonic:
    check.table(table, where, what="a table with constant, amplitude, frequency, phase")
    keys = ("constant", "amplitude", "frequency", "phase")
    check.known_keys(table, keys, where)
    return Harmonic(*(check.get(table, k, check.vector, where, default=[0.0, 0.0, 0.0]) for k in keys))


def motion_from_dict(table: dict):
    """A motion profile from the ``[motion]`` table of a scenario."""
    kind = table.get("type")
    allowed = {"constant": ("type", "specific_force", "angular_rate"),
               "harmonic": ("type", "rate", "specific_force", "nav_acceleration", "substeps"),
               "table": ("type", "segment")}
    if kind in allowed:
        check.known_keys(table, allowed[kind], "motion")
    if kind == "constant":
        return ConstantMotion(check.get(table, "specific_force", check.vector, "motion"),
                              check.get(table, "angular_rate", check.vector, "motion"))
    if kind == "harmonic":
        has_f, has_a = "specific_force" in table, "nav_acceleration" in table
        if has_f == has_a:
            raise InputError("give exactly one of specific_force and nav_acceleration", where="motion")
        return HarmonicMotion(
            _harmonic(table.get("rate", {}), "motion.rate"),
            specific_force=_harmonic(table["specific_force"], "motion.specific_force") if has_f else None,
            nav_acceleration=_harmonic(table["nav_acceleration"], "motion.nav_acceleration") if has_a else None,
            substeps=check.get(table, "substeps", check.number, "motion", default=8, integer=True, positive=True),
        )
    if kind == "table":
        segments = table.get("segment")
        if not isinstance(segments, list) or not segments:
            raise InputError("needs at least one [[motion.segment]]", where="motion.segment")
        return TableSchedule(tuple(segment_from_dict(s, f"motion.segment[{k}]") for k, s in enumerate(segments)))
    raise InputError(f"unknown motion type {kind!r} (expected constant, harmonic, table)", where="motion.type")


def segment_from_dict(entry: object, where: str) -> Segment:
    """One rotation-table segment from its TOML table."""
    check.table(entry, where)
    check.known_keys(entry, ("kind", "duration", "axis", "angle", "rate", "ramp", "label"), where)
    kind = entry.get("kind")
    if kind not in ("static", "move", "spin"):
        raise InputError(f"unknown kind {kind!r} (expected static, move, spin)", where=f"{where}.kind")
    duration = check.get(entry, "duration", check.number, where, positive=True)
    axis = check.get(entry, "axis", check.vector, where, default=[0.0, 0.0, 1.0])
    if np.linalg.norm(axis) < 1e-12:
        raise InputError("zero axis", where=f"{where}.axis")
    ramp = check.get(entry, "ramp", check.number, where, default=1.0, positive=True)
    if kind == "spin" and 2 * ramp > duration:
        raise InputError("a spin needs duration >= 2 * ramp", where=f"{where}.ramp")
    return Segment(kind, duration, tuple(axis), check.get(entry, "angle", check.number, where, default=0.0),
                   check.get(entry, "rate", check.number, where, default=0.0), ramp,
                   check.get(entry, "label", check.string, where, default=""))


def scenario_from_dict(data: dict, base_dir: str = ".") -> Scenario:
    """Parse a scenario document; relative paths are taken from ``base_dir``."""
    check.known_keys(data, sorted(("duration", "sample_rate", "seed", "gravity", "array", "initial", "motion",
                                   "errors", "aiding", "faults")))
    arr = data.get("array", {"name": "paper10"})
    if isinstance(arr, str):
        arr = {"name": arr}
    if not isinstance(arr, dict) or "name" not in arr:
        raise InputError("must be a built-in name, a path, or a table with name and d", where="array")
    spec = check.get(arr, "name", check.string, "array")
    if spec.endswith(".toml") and not os.path.isabs(spec):
        spec = os.path.join(base_dir, spec)
    array = load_array(spec, check.get(arr, "d", check.number, "array", default=0.1, positive=True), "array.d")
    seed = check.get(data, "seed", check.number, default=None, integer=True, nonnegative=True)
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
    initial = check.get(data, "initial", check.table, default={})
    check.known_keys(initial, ("position", "velocity", "attitude", "t0"), "initial")
    zero = [0.0, 0.0, 0.0]
    init = InitialState(check.get(initial, "position", check.vector, "initial", default=zero),
                        check.get(initial, "velocity", check.vector, "initial", default=zero, limit=check.SPEED),
                        check.get(initial, "attitude", check.unit_quaternion, "initial",
                                  default=[1.0, 0.0, 0.0, 0.0]),
                        np.zeros(3), check.get(data, "gravity", check.vector, limit=check.ACCELERATION),
                        check.get(initial, "t0", check.number, "initial", default=0.0))
    aiding = check.get(data, "aiding", check.table, default={}, what="a table of [aiding.<kind>] tables")
    check.known_keys(aiding, AIDING_KINDS, "aiding")
    fixes = {}
    for kind, table in aiding.items():
        where = f"aiding.{kind}"
        check.table(table, where, what="a table with rate and sigma")
        check.known_keys(table, ("rate", "sigma"), where)
        fixes[kind] = (check.get(table, "rate", check.number, where, positive=True),
                       check.get(table, "sigma", check.number, where, positive=True))
    faults = check.get(data, "faults", check.tables, default=[], what="an array of [[faults]] tables")
    return Scenario(array, errors, motion, init, check.get(data, "duration", check.number, positive=True),
                    check.get(data, "sample_rate", check.number, positive=True), seed, fixes,
                    tuple(fault_from_dict(entry, f"faults[{k}]", array) for k, entry in enumerate(faults)))


def fault_from_dict(entry: dict, where: str, array: SensorArray) -> Fault:
    """One ``[[faults]]`` entry of a scenario: ``sensor`` (id), ``kind`` (:data:`gfnav.faults.FAULT_KINDS`),
    ``t`` (onset, s) and ``size`` (a step's or a spike's m/s², saturation's range m/s²; not for stuck)."""
    check.known_keys(entry, ("sensor", "kind", "t", "size"), where)
    sensor = check.get(entry, "sensor", check.string, where)
    if sensor not in array.ids:
        raise InputError(f"unknown sensor {sensor!r}; the array's ids are {', '.join(array.ids)}",
                         where=f"{where}.sensor")
    kind = check.get(entry, "kind", check.string, where)
    if kind not in FAULT_KINDS:
        raise InputError(f"unknown fault kind {kind!r}; known: {', '.join(FAULT_KINDS)}", where=f"{where}.kind")
    size = check.get(entry, "size", check.number, where, default=0.0, positive=kind == "saturation")
    return Fault(sensor, kind, check.get(entry, "t", check.number, where), size=size)


#: Aiding kinds a scenario can simulate, with their CSV value columns.
AIDING_KINDS = {"position": ("px", "py", "pz"), "velocity": ("vx", "vy", "vz"), "attitude": ("qw", "qx", "qy", "qz")}


def simulated_fixes(truth: Kinematics, kind: str, rate: float, sigma: float,
                    rng: np.random.Generator) -> np.ndarray:
    """Noisy fixes (rows ``t, values..., sigma``) of the truth every 1/rate s, on the nearest samples: the one-piece
    case of :class:`FixSampler`.

    Position (m) and velocity (m/s) get white noise σ per axis; attitude is
    perturbed by a navigation-frame rotation vector with σ rad per axis.
    """
    sampler = FixSampler(truth.t[0], truth.t[-1], rate)
    sampler.add(truth)
    return sampler.fixes(kind, sigma, rng)


_TRAJECTORY_FIELDS = ("t", "position", "velocity", "attitude", "angular_rate")


class FixSampler:
    """The truth at the samples of fixes every 1/rate s after ``t_first`` up to ``t_last`` (s), gathered from
    consecutive pieces of a trajectory: each fix on the first sample at or after its time (the last sample for a
    time past it), one fix a sample."""

    def __init__(self, t_first: float, t_last: float, rate: float):
        self.times = np.arange(t_first + 1.0 / rate, t_last + 1e-12, 1.0 / rate)
        self.placed = 0  # fix times placed on a sample so far
        self.rows: list[Trajectory] = []  # the truth at those samples, piece by piece
        self.last: Trajectory | None = None  # the last sample so far

    def add(self, truth: Trajectory) -> None:
        """Take the fixes of the next piece of the trajectory (after the samples of every earlier piece)."""
        if not len(truth.t):
            return
        end = int(np.searchsorted(self.times, truth.t[-1], side="right"))
        idx = np.unique(np.searchsorted(truth.t, self.times[self.placed:end]))
        self.rows.append(Trajectory(*(np.asarray(getattr(truth, name))[idx] for name in _TRAJECTORY_FIELDS)))
        self.placed, self.last = end, truth.slice(len(truth.t) - 1)

    def truth(self) -> Trajectory:
        """The truth at the fix samples (F rows)."""
        rows = list(self.rows)
        past_the_end = self.placed < len(self.times) and self.last is not None
        if past_the_end and not any(len(r.t) and r.t[-1] == self.last.t[0] for r in rows[-1:]):
            rows.append(self.last)  # the fix times past the last sample, on it (once)
        return Trajectory(*(np.concatenate([getattr(r, name) for r in rows]) for name in _TRAJECTORY_FIELDS))

    def fixes(self, kind: str, sigma: float, rng: np.random.Generator) -> np.ndarray:
        """Rows ``t, values..., sigma`` of noisy fixes of ``kind`` (:data:`AIDING_KINDS`) with σ (m, m/s or rad per
        axis), the noise drawn from ``rng``."""
        truth = self.truth()
        noise = rng.standard_normal((len(truth.t), 3)) * sigma
        if kind == "position":
            values = truth.position + noise
        elif kind == "velocity":
            values = truth.velocity + noise
        else:
            values = quat_normalize(quat_multiply(quat_from_rotvec(noise), truth.attitude))
        return np.column_stack([truth.t, values, np.full(len(truth.t), sigma)])


def read_scenario(path: str) -> Scenario:
    """Read and parse a scenario TOML file."""
    try:
        return scenario_from_dict(read_toml(path), os.path.dirname(os.path.abspath(path)))
    except InputError as exc:
        raise exc.located(source=path) from None
