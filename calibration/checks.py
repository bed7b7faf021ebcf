"""Set-up and model checks of a calibration run (numpy only).

Before the fit, against the nominal layout and the sensor error budget
(``gfnav.calibration.model.ERROR_BUDGET``, 1σ per parameter class):

* :func:`check_columns` — a sensor whose output is constant (a zero or stuck
  column) while the nominal model says the schedule moves it;
* :func:`check_rest` — in every static segment the mean output of sensor k must
  match the nominal prediction s_k·f (f = Cᵀ(a − g) from the table log and
  ``--gravity``) within ``GROSS`` budget σ,
  σ² = σ_b² + (s·f)² σ_c² + (|f|² − (s·f)²) σ_m² + σ_noise²/n.
  Where it does not, the sensors that do match decide the cause: if they alone
  span the three axes they confirm f, and the others are named (dead, saturated
  or miswired); otherwise the specific force the whole array senses, f̂ (weighted
  least squares), is compared with f: its magnitude with |f| = |g| (gravity
  magnitude), its direction (opposite: gravity sign; otherwise the table log is
  in another frame).

After the fit, :func:`check_fit` compares every sensor's residual RMS with its
noise at rest (the scatter about the mean in the static segments): a ratio above
``RESIDUAL_LIMIT`` means the outputs do not follow the model, and the fit is
refused with the likely cause (one sensor; else the motion: positions, --d or the
table rate, since the outputs at rest were checked first).  Every refusal is an
InputError (exit 2), one line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfnav.calibration.model import features
from gfnav.calibration.schedule import REST_ACCEL, REST_RATE
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray

__all__ = ["GROSS", "RESIDUAL_LIMIT", "Rest", "check_columns", "check_fit", "check_rest", "rest_poses",
           "sensed_magnitude"]

#: A deviation beyond this many budget σ is a gross error (2·10⁻⁹ two-sided for a Gaussian budget).
GROSS = 6.0
#: A fit whose residual RMS exceeds the noise at rest by more than this factor (an unmodelled part of
#: 2.8× the noise) does not match the model and is refused.  A tolerance on the model, not a test at a
#: false-alarm rate: with 10⁴–10⁵ samples any such test would refuse misfits far below the noise.
RESIDUAL_LIMIT = 3.0
_RESOLUTION = 1e-10  # relative to the largest output: the noise floor of noise-free (simulated) outputs


@dataclass(frozen=True)
class Rest:
    """The static segments of a log: sample rows and label per pose, mean outputs (P, N) m/s², the model
    specific force (P, 3) m/s² (body frame) and the noise σ at rest per sensor (N,), NaN without one."""

    rows: list[np.ndarray]
    labels: list[str]
    mean: np.ndarray
    force: np.ndarray
    noise: np.ndarray


def rest_poses(kin: np.ndarray, outputs: np.ndarray, segment: np.ndarray, labels: list[str]) -> Rest:
    """The segments (of ``segment``, ``labels``) whose samples are all at rest, from model inputs ``kin``
    (T, 9) and outputs (T, N)."""
    at_rest = (np.linalg.norm(kin[:, 6:9], axis=1) < REST_RATE) & (np.linalg.norm(kin[:, 3:6], axis=1) < REST_ACCEL)
    poses = [(np.flatnonzero(segment == j), lab) for j, lab in enumerate(labels)]
    poses = [(r, lab) for r, lab in poses if len(r) >= 2 and at_rest[r].all()]
    n = outputs.shape[1]
    mean = np.array([outputs[r].mean(axis=0) for r, _ in poses]).reshape(-1, n)
    force = np.array([kin[r, 0:3].mean(axis=0) for r, _ in poses]).reshape(-1, 3)
    dof = sum(len(r) - 1 for r, _ in poses)
    scatter = sum(np.sum((outputs[r] - m) ** 2, axis=0) for (r, _), m in zip(poses, mean))
    noise = np.sqrt(scatter / dof) if dof else np.full(n, np.nan)
    return Rest([r for r, _ in poses], [lab for _, lab in poses], mean, force, noise)


def check_columns(array: SensorArray, kin: np.ndarray, outputs: np.ndarray, budget: np.ndarray) -> None:
    """Refuse a constant output column (peak to peak below the output resolution) of a sensor that the
    nominal model moves by more than its tilt budget (``GROSS``·σ_m times the range of the specific force
    across its axis) could hide.  ``budget`` (7,) in θ order."""
    size = np.max(np.abs(outputs)) if outputs.size else 0.0
    dead = []
    for k in range(array.n):
        if np.ptp(outputs[:, k]) > _RESOLUTION * max(size, 1.0):
            continue
        force = features(kin, array.positions[k], 4)[:, 1:]  # f + A r0 at the sensor (T, 3)
        change = force - force[0]
        along = change @ array.axes[k]
        across = np.linalg.norm(change - along[:, None] * array.axes[k], axis=1)
        if np.ptp(along) > GROSS * budget[2] * np.max(across) + GROSS * budget[1] * np.max(np.abs(along)):
            dead.append(f"{array.ids[k]} (constant at {outputs[0, k]:.6g} m/s², the schedule should move it by "
                        f"{np.ptp(along):.3g} m/s²)")
    if dead:
        raise InputError(f"dead or stuck sensor(s): {'; '.join(dead)}")


def _rest_sigma(axes: np.ndarray, rest: Rest, budget: np.ndarray) -> np.ndarray:
    """Budget σ (P, N) of each sensor's mean output at rest about its nominal prediction s·f."""
    along = rest.force @ axes.T
    across2 = np.maximum(np.sum(rest.force**2, axis=1)[:, None] - along**2, 0.0)
    counts = np.array([len(r) for r in rest.rows])[:, None]
    noise = np.nan_to_num(rest.noise)
    return np.sqrt(budget[0] ** 2 + along**2 * budget[1] ** 2 + across2 * budget[2] ** 2 + noise**2 / counts)


def check_rest(array: SensorArray, rest: Rest, budget: np.ndarray) -> None:
    """Refuse outputs at rest that the nominal layout, the table log and --gravity do not explain (see
    module doc); ``budget`` (7,) in θ order."""
    if not rest.rows:
        return
    pred = rest.force @ array.axes.T
    sigma = _rest_sigma(array.axes, rest, budget)
    z = np.abs(rest.mean - pred) / sigma
    bad = np.max(z, axis=0) > GROSS
    if not bad.any():
        return
    if np.linalg.matrix_rank(array.axes[~bad]) == 3:
        names = []
        for k in np.flatnonzero(bad):
            j = int(np.argmax(z[:, k]))
            names.append(f"{array.ids[k]} ({rest.mean[j, k]:.4g} m/s² instead of {pred[j, k]:.4g} ± "
                         f"{sigma[j, k]:.2g} in segment '{rest.labels[j]}')")
        raise InputError("at rest these sensors disagree with the others and the nominal model (a dead, saturated "
                         f"or miswired sensor): {'; '.join(names)}")
    if np.linalg.matrix_rank(array.axes) < 3:
        raise InputError("at rest the outputs do not match the nominal model: check the gravity vector and the "
                         "table log's frame", where="--gravity")
    sensed, size_sigma = _sensed_force(array.axes, rest.mean, sigma)
    size, expected = np.linalg.norm(sensed, axis=1), np.linalg.norm(rest.force, axis=1)
    off = np.abs(size - expected) / size_sigma
    if np.max(off) > GROSS:
        j = int(np.argmax(off))
        raise InputError(f"wrong gravity magnitude: at rest the array senses |f| = {size[j]:.4f} m/s² but the table "
                         f"log with --gravity gives {expected[j]:.4f} m/s² (segment '{rest.labels[j]}'; the sensor "
                         f"error budget allows ±{GROSS * size_sigma[j]:.2g})", where="--gravity")
    cos = np.sum(sensed * rest.force, axis=1) / np.maximum(size * expected, 1e-300)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    j = int(np.argmax(angle))
    if np.min(angle) > 90.0:
        raise InputError(f"gravity sign flipped? at rest the array senses the specific force opposite to the one "
                         f"the table log with --gravity gives ({angle[j]:.0f}° in segment '{rest.labels[j]}'); "
                         "gravity points down (z up: 0,0,-9.80665)", where="--gravity")
    raise InputError(f"table log in another frame? at rest the array senses the specific force up to "
                     f"{angle[j]:.1f}° from the one the table attitude (body to navigation) and --gravity give "
                     f"(segment '{rest.labels[j]}')", where="--table")


def _sensed_force(axes: np.ndarray, mean: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pose the specific force (P, 3) the whole array senses (least squares weighted by the budget σ
    (P, N)) and the σ (P,) of its magnitude."""
    sensed, size_sigma = np.zeros((len(mean), 3)), np.zeros(len(mean))
    for j, (m, s) in enumerate(zip(mean, sigma)):
        weighted = axes / s[:, None]
        sensed[j] = np.linalg.lstsq(weighted, m / s, rcond=None)[0]
        unit = sensed[j] / max(float(np.linalg.norm(sensed[j])), 1e-300)
        size_sigma[j] = np.sqrt(unit @ np.linalg.inv(weighted.T @ weighted) @ unit)
    return sensed, size_sigma


def sensed_magnitude(axes: np.ndarray, rest: Rest, budget: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pose the magnitude (P,) m/s² of the specific force the whole array senses through its nominal ``axes``
    (least squares weighted by the budget σ of each mean output) and its budget σ (P,); ``budget`` (7,) θ order."""
    sensed, size_sigma = _sensed_force(axes, rest.mean, _rest_sigma(axes, rest, budget))
    return np.linalg.norm(sensed, axis=1), size_sigma


def check_fit(array: SensorArray, residuals: np.ndarray, rest: Rest, positions_estimated: bool) -> str | None:
    """Refuse a fit whose residual RMS exceeds the noise at rest by ``RESIDUAL_LIMIT`` (see module doc);
    a note when there is no static segment to estimate the noise from, else None.

    It runs after :func:`check_rest` has passed, so the outputs at rest match --gravity and the table
    frame: the misfit is in one sensor, or in the motion.
    """
    if np.isnan(rest.noise).any():
        return "no static segment: the fit residual was not compared with the noise at rest"
    floor = _RESOLUTION * max(float(np.max(np.abs(rest.mean))), 1.0)
    noise = np.maximum(rest.noise, floor)
    rms = np.sqrt(np.mean(residuals**2, axis=0))
    bad = rms > RESIDUAL_LIMIT * noise
    if not bad.any():
        return None
    worst = int(np.argmax(rms / noise))
    names = ", ".join(array.ids[k] for k in np.flatnonzero(bad))
    head = (f"the fit does not match the model for sensor(s) {names} ({array.ids[worst]}: residual RMS "
            f"{rms[worst] * 1e3:.3g} mm/s² against {noise[worst] * 1e3:.3g} mm/s² of noise at rest)")
    if bad.sum() == 1:
        raise InputError(f"{head}: a dead, saturated or faulty sensor")
    causes = "" if positions_estimated else "position offsets not estimated (add position to --estimate), "
    raise InputError(f"{head}, the outputs at rest fit: the motion does not, {causes}a wrong --d, a table rate log "
                     "in another frame or out of time, or faulty sensors")
