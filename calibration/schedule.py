"""Rotation-table calibration schedules, the table log format and its segmentation (numpy only);
the ``gfnav schedule`` command.

**Schedules.**  A *plan* is a list of steps: ``("static", d)`` — a pose with the
specific force along the body unit direction d (gravity along −d), reached from
the previous pose by one smooth move about a fixed body axis — and
``("spin", a, rate)`` — a constant-rate spin (rad/s, sign = direction) about the
body axis a, with smooth ramps.  :func:`schedule_from_plan` turns a plan into a
:class:`gfnav.motion.TableSchedule`; :func:`default_plan` is the standard plan:
six poses (±x, ±y, ±z up), and at the +x, +y, +z poses spins at several rates
in both directions about the vertical body axis (a single-axis rate table).

**Table log** (a contract): CSV ``t,qw,qx,qy,qz,wx,wy,wz[,dwx,dwy,dwz][,ax,ay,az]``
— t (s, strictly increasing), attitude body→navigation (scalar first, unit),
body angular rate (rad/s) and angular acceleration (rad/s², differentiated from
the rate when absent), and the navigation-frame acceleration (m/s²) of the array
origin (zero when absent: the origin lies on the table axes).  The accel log
must be sampled at the table log's times (within 1 µs) on their overlap.

**Segments** of a log are found from the table kinematics alone: static (no
rate), spin (constant non-zero rate) and transition (moves and ramps).

``gfnav schedule OUT.toml`` writes the standard plan as a ``gfnav simulate``
scenario (:func:`scenario_toml`).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gfnav import validation as check
from gfnav.calibration.model import ERROR_BUDGET
from gfnav.exceptions import InputError
from gfnav.io import atomic_write, read_numeric_csv, to_toml
from gfnav.motion import Segment, TableSchedule
from gfnav.rotation import quat_from_rotvec, quat_rotate

__all__ = [
    "AXES",
    "TableLog",
    "add_arguments",
    "align_logs",
    "default_plan",
    "plan_directions",
    "read_table_csv",
    "run",
    "scenario_toml",
    "schedule_from_plan",
    "segment_kinematics",
    "segment_log",
]

TABLE_COLUMNS = ("t", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
TABLE_OPTIONAL = ("dwx", "dwy", "dwz", "ax", "ay", "az")
#: Body unit axes by name.
AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
        "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}
_TIME_TOL = 1e-6  # s, accel and table sample times must agree to this
_RAMP = 2.0  # s, default ramp of a spin
REST_RATE = 1e-3  # rad/s: a table slower than this (and with |ω̇| below REST_ACCEL rad/s²) is at rest
REST_ACCEL = 1e-3


# --------------------------------------------------------------------------- schedules

def default_plan(rates: Sequence[float] = (1.5, 3.0), spin_axes: Sequence[str] = ("+z", "+x", "+y"),
                 poses: Sequence[str] = ("+z", "+x", "+y", "-z", "-x", "-y")) -> list[tuple]:
    """The standard plan: static poses ``poses`` (up directions); at each pose in ``spin_axes``
    spins about that vertical body axis at every rate (rad/s) in both directions."""
    plan: list[tuple] = []
    for name in poses:
        plan.append(("static", AXES[name]))
        if name in spin_axes:
            plan += [("spin", AXES[name], sign * w) for w in rates for sign in (1.0, -1.0)]
    return plan


def plan_directions(plan: Sequence[tuple]) -> list[tuple[float, float, float]]:
    """The static up directions of a plan, in order."""
    return [step[1] for step in plan if step[0] == "static"]


def _turn(d_from: np.ndarray, d_to: np.ndarray) -> tuple[np.ndarray, float]:
    """Body axis and angle of the move that brings the up direction from ``d_from`` to ``d_to``.

    The attitude becomes q ⊗ exp(angle·axis); the body up direction u = Cᵀ·up
    changes to R(axis, angle)ᵀ u, so the rotation must take ``d_to`` onto ``d_from``.
    """
    cross = np.cross(d_to, d_from)
    s, c = np.linalg.norm(cross), float(np.dot(d_to, d_from))
    if s > 1e-12:
        return cross / s, float(np.arctan2(s, c))
    if c > 0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    perp = np.eye(3)[int(np.argmin(np.abs(d_to)))]
    perp = perp - np.dot(perp, d_to) * d_to
    return perp / np.linalg.norm(perp), float(np.pi)


def schedule_from_plan(plan: Sequence[tuple], up: Sequence[float] = (0.0, 0.0, 1.0), static_time: float = 40.0,
                       move_time: float = 6.0, spin_time: float = 52.5, ramp: float = _RAMP) -> TableSchedule:
    """A table schedule from a plan (see module doc); times in s.

    ``up`` is the body direction of the specific force at the start (−g in body
    axes; (0, 0, 1) for a level start with z up).  Static steps become a move
    (skipped when already there) and a static segment; spin steps a spin
    segment (ramps included in ``spin_time``).
    """
    u = np.asarray(up, dtype=float) / np.linalg.norm(up)
    segments: list[Segment] = []
    for step in plan:
        if step[0] == "static":
            d = np.asarray(step[1], dtype=float) / np.linalg.norm(step[1])
            axis, angle = _turn(u, d)
            if angle > 1e-12:
                segments.append(Segment("move", move_time, tuple(axis), angle=angle, label="move"))
            u = d
            segments.append(Segment("static", static_time, label="static up " + _name(d)))
        elif step[0] == "spin":
            a = np.asarray(step[1], dtype=float) / np.linalg.norm(step[1])
            seg = Segment("spin", spin_time, tuple(a), rate=float(step[2]), ramp=ramp,
                          label=f"spin {step[2]:+g} rad/s about {_name(a)}")
            segments.append(seg)
            turned = seg.profile(np.array([spin_time]))[0][0]
            u = quat_rotate(quat_from_rotvec(-turned * a), u)  # body up after the spin: R(a, φ)ᵀ u
        else:
            raise ValueError(f"unknown plan step {step[0]!r}")
    return TableSchedule(tuple(segments))


def _name(d: np.ndarray) -> str:
    for name, axis in AXES.items():
        if np.allclose(d, axis):
            return name
    return "[" + ",".join(f"{v:.3g}" for v in d) + "]"


def scenario_toml(schedule: TableSchedule, array: str = "paper10", d: float = 0.1, sample_rate: float = 100.0,
                  gravity: Sequence[float] = (0.0, 0.0, -9.80665), noise_density: float = 1e-4,
                  random_errors: dict | None = None, seed: int = 1) -> str:
    """A ``gfnav simulate`` scenario (TOML text) for a table schedule.

    ``random_errors``: standard deviations ``{"bias": .., "scale": .., "misalignment": ..}``
    of the simulated true errors (none when None); noise density in (m/s²)/√Hz.
    """
    doc: dict = {"duration": schedule.duration, "sample_rate": float(sample_rate), "seed": int(seed),
                 "gravity": [float(g) for g in gravity], "array": {"name": array, "d": float(d)},
                 "errors": {"default": {"noise_density": float(noise_density)}}}
    if random_errors:
        doc["errors"]["random"] = {k: float(v) for k, v in random_errors.items()}
    doc["motion"] = {"type": "table", "segment": [
        {"kind": seg.kind, "duration": float(seg.duration), "axis": [float(a) for a in seg.axis],
         "angle": float(seg.angle), "rate": float(seg.rate), "ramp": float(seg.ramp), "label": seg.label}
        for seg in schedule.segments]}
    return to_toml(doc)


# --------------------------------------------------------------------------- table log

@dataclass(frozen=True)
class TableLog:
    """A table log: t (T,), attitude (T, 4), body rate and angular acceleration (T, 3), origin
    acceleration (T, 3) navigation frame."""

    t: np.ndarray
    attitude: np.ndarray
    angular_rate: np.ndarray
    angular_accel: np.ndarray
    nav_accel: np.ndarray

    def specific_force(self, gravity: np.ndarray) -> np.ndarray:
        """Body-frame specific force (T, 3) of the array origin: Cᵀ(a − g)."""
        conj = self.attitude * np.array([1.0, -1.0, -1.0, -1.0])
        return quat_rotate(conj, self.nav_accel - np.asarray(gravity, dtype=float))

    def take(self, rows: np.ndarray) -> TableLog:
        """The log restricted to some rows."""
        return TableLog(self.t[rows], self.attitude[rows], self.angular_rate[rows], self.angular_accel[rows],
                        self.nav_accel[rows])


def read_table_csv(path: str | Path) -> TableLog:
    """Read a table log (see module doc); InputError on a bad file."""
    path = str(path)
    header, data = read_numeric_csv(path, TABLE_COLUMNS, TABLE_OPTIONAL, first="t")
    col = {name: k for k, name in enumerate(header)}
    for group in (("dwx", "dwy", "dwz"), ("ax", "ay", "az")):
        present = [c for c in group if c in col]
        if present and len(present) < 3:
            missing = [c for c in group if c not in col]
            raise InputError(f"missing column(s) {', '.join(missing)}", source=path, where=check.header_place(path))

    def cols(*names: str) -> np.ndarray:
        return data[:, [col[n] for n in names]]

    q = check.unit_quaternion_rows(cols("qw", "qx", "qy", "qz"), path)
    t = data[:, 0]
    rate = cols("wx", "wy", "wz")
    if "dwx" in col:
        accel = cols("dwx", "dwy", "dwz")
    elif len(t) >= 3:
        accel = np.gradient(rate, t, axis=0, edge_order=2)
    else:
        raise InputError("needs dwx,dwy,dwz or at least 3 rows to differentiate the rate", source=path)
    nav = cols("ax", "ay", "az") if "ax" in col else np.zeros_like(rate)
    return TableLog(t, q, rate, accel, nav)


def align_logs(t_accel: np.ndarray, outputs: np.ndarray, table: TableLog, accel_source: str = "accel",
               table_source: str = "table") -> tuple[np.ndarray, TableLog]:
    """Accel outputs and table log on their common samples; InputError if they do not overlap or
    their times do not match (every sample of the overlap must be in both logs, within 1 µs)."""
    start, stop = max(t_accel[0], table.t[0]), min(t_accel[-1], table.t[-1])
    if stop < start:
        raise InputError(f"accel log ({t_accel[0]:g}..{t_accel[-1]:g} s) and table log "
                         f"({table.t[0]:g}..{table.t[-1]:g} s) do not overlap in time", source=accel_source)
    in_a = np.flatnonzero((t_accel >= start - _TIME_TOL) & (t_accel <= stop + _TIME_TOL))
    in_t = np.flatnonzero((table.t >= start - _TIME_TOL) & (table.t <= stop + _TIME_TOL))
    if len(in_a) != len(in_t) or np.any(np.abs(t_accel[in_a] - table.t[in_t]) > _TIME_TOL):
        k = _first_mismatch(t_accel[in_a], table.t[in_t])
        raise InputError(f"accel and table sample times do not match (accel sample {in_a[0] + k + 1}: "
                         f"t = {float(t_accel[in_a][min(k, len(in_a) - 1)])!r}, table "
                         f"t = {float(table.t[in_t][min(k, len(in_t) - 1)])!r}); resample the logs to common times",
                         source=table_source)
    if len(in_a) < 2:
        raise InputError("accel and table logs share fewer than 2 samples", source=table_source)
    return outputs[in_a], table.take(in_t)


def _first_mismatch(a: np.ndarray, b: np.ndarray) -> int:
    n = min(len(a), len(b))
    bad = np.flatnonzero(np.abs(a[:n] - b[:n]) > _TIME_TOL)
    return int(bad[0]) if len(bad) else n


def _runs(kind: np.ndarray, w: np.ndarray, rate_tol: float) -> np.ndarray:
    """Start indices of runs of equal kind (spins also split where the rate vector changes)."""
    change = np.flatnonzero((kind[1:] != kind[:-1])
                            | ((kind[1:] == 1) & (np.linalg.norm(w[1:] - w[:-1], axis=1) > rate_tol)))
    return np.concatenate([[0], change + 1])


def segment_log(table: TableLog, specific_force: np.ndarray, rate_tol: float = REST_RATE,
                accel_tol: float = REST_ACCEL, min_samples: int = 10) -> tuple[np.ndarray, list[str]]:
    """Segment index per sample (T,) and a label per segment, from the table kinematics.

    Static: |ω| < ``rate_tol`` rad/s and |ω̇| < ``accel_tol`` rad/s²; spin: |ω̇| small
    and ω constant; anything else — and static or spin runs shorter than
    ``min_samples`` — is a transition (moves, ramps).
    """
    return segment_kinematics(table.angular_rate, table.angular_accel, specific_force, rate_tol, accel_tol,
                              min_samples)


def segment_kinematics(w: np.ndarray, dw: np.ndarray, specific_force: np.ndarray, rate_tol: float = REST_RATE,
                       accel_tol: float = REST_ACCEL, min_samples: int = 10) -> tuple[np.ndarray, list[str]]:
    """:func:`segment_log` from body rate ω (T, 3) rad/s, angular acceleration ω̇ (T, 3) rad/s² and specific
    force (T, 3) m/s²."""
    speed = np.linalg.norm(w, axis=1)
    steady = np.linalg.norm(dw, axis=1) < accel_tol
    kind = np.where(steady & (speed < rate_tol), 0, np.where(steady, 1, 2))
    starts = _runs(kind, w, rate_tol)
    lengths = np.diff(np.concatenate([starts, [len(kind)]]))
    kind[np.repeat(lengths < min_samples, lengths)] = 2
    starts = _runs(kind, w, rate_tol)
    index = np.repeat(np.arange(len(starts)), np.diff(np.concatenate([starts, [len(kind)]])))
    labels = []
    for k, s in enumerate(starts):
        if kind[s] == 0:
            f = specific_force[s]
            up = _name(np.round(f / np.linalg.norm(f), 3)) if np.linalg.norm(f) > 0 else "(no gravity)"
            labels.append(f"{k}: static up {up}")
        elif kind[s] == 1:
            labels.append(f"{k}: spin {speed[s]:.3g} rad/s about {_name(np.round(w[s] / speed[s], 3))}")
        else:
            labels.append(f"{k}: transition")
    return index, labels


def segments_found(labels: list[str]) -> str:
    """What :func:`segment_log` found, in words: its stretches by kind.  A schedule's spin is three stretches
    (its ramps are transitions) and a move one, so there are more stretches than the schedule has segments."""
    kinds = [label.split(": ", 1)[1].split()[0] for label in labels]
    return (f"{len(labels)} stretches of the table log: {kinds.count('static')} static, {kinds.count('spin')} "
            f"steady spins, {kinds.count('transition')} transitions (moves, spin ramps)")


# --------------------------------------------------------------------------- command line

def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``gfnav schedule`` (the array options come from ``gfnav.cli``)."""
    p.add_argument("out", help="scenario TOML to write")
    p.add_argument("--sample-rate", type=float, default=100.0, help="sample rate of the logs, Hz (default 100)")
    p.add_argument("--noise-density", type=float, default=1e-4, help="white noise, (m/s²)/√Hz (default 1e-4)")
    p.add_argument("--rates", default="1.5,3", help="spin rates R1,R2,... in rad/s (default 1.5,3)")
    p.add_argument("--static-time", type=float, default=40.0, help="s per pose (default 40)")
    p.add_argument("--spin-time", type=float, default=52.5, help="s per spin, two 2 s ramps included (default 52.5)")
    p.add_argument("--seed", type=int, default=1, help="seed of the simulated errors and noise (default 1)")
    p.add_argument("--random-errors", action="store_true",
                   help="draw true errors: bias σ 0.05 m/s², scale σ 1e-3, misalignment σ 0.2°")


def run(args: argparse.Namespace) -> None:
    """Run ``gfnav schedule``: write the standard plan as a scenario for ``gfnav simulate``."""
    from gfnav.io import check_output, load_array

    check_output(args.out, "OUT", directory=False)
    load_array(args.array, args.d)  # refuse an unknown array now, not when simulating
    rates = check.numbers(args.rates, "--rates", positive=True, what="in rad/s")
    check.number(args.sample_rate, "--sample-rate", positive=True)
    check.number(args.noise_density, "--noise-density", nonnegative=True)
    check.number(args.static_time, "--static-time", positive=True)
    if check.number(args.spin_time, "--spin-time") < 2 * _RAMP:
        raise InputError(f"must be at least {2 * _RAMP:g} s (two ramps)", where="--spin-time")
    array = args.array
    if os.path.exists(array):  # an array TOML file: the scenario names it relative to itself
        array = os.path.relpath(os.path.abspath(array), os.path.dirname(os.path.abspath(args.out)))
    schedule = schedule_from_plan(default_plan(rates), static_time=args.static_time, spin_time=args.spin_time)
    errors = None
    if args.random_errors:
        errors = {"bias": ERROR_BUDGET["bias"], "scale": ERROR_BUDGET["scale"], "misalignment": ERROR_BUDGET["axis"]}
    text = scenario_toml(schedule, array, args.d, args.sample_rate, noise_density=args.noise_density,
                         random_errors=errors, seed=args.seed)
    with atomic_write(args.out) as handle:
        handle.write(text)
    print(f"wrote {args.out}: {len(schedule.segments)} segments, {schedule.duration / 60:.1f} min")
