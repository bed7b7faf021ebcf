"""Cramér–Rao bounds of a table schedule and experiment design (schedule comparison).

For white output noise of σ (m/s² per sample) the Fisher information of sensor
k is J_kᵀJ_k/σ² with J_k = R_k ∂g/∂θ (see :mod:`gfnav.calibration.model`) at the true
parameters (the prior, zero: the errors are small), so the CRB is
σ²(J_kᵀJ_k)⁻¹ — the covariance the solver reports when σ̂ = σ.  A parameter in a
null direction has an infinite bound.  Schedules are compared per minute of
table time: √CRB·√(duration/60 s), the σ one minute of that schedule would give
(the CRB of a schedule repeated n times is 1/n of it).  With a noise density
N_d ((m/s²)/√Hz), σ = N_d √f_s and the bound hardly depends on the sample rate
f_s, so the design search samples at ``design_rate``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gfnav.calibration.model import CLASS_LABELS, CLASSES, PARAMS, coefficient_functions, features, sensor_constants
from gfnav.calibration.schedule import AXES, default_plan, schedule_from_plan
from gfnav.calibration.solver import free_mask, identifiability
from gfnav.geometry import SensorArray
from gfnav.motion import TableSchedule
from gfnav.simulation import simulate_truth
from gfnav.state import InitialState

__all__ = ["compare_schedules", "crb_sigma", "optimise_schedule", "plot_comparison", "schedule_kinematics",
           "standard_schedules"]

GRAVITY = np.array([0.0, 0.0, -9.80665])  # z up, level start: the plans' default up = +z


def schedule_kinematics(schedule: TableSchedule, sample_rate: float, gravity: np.ndarray = GRAVITY) -> np.ndarray:
    """Model inputs (T, 9) of a schedule sampled at ``sample_rate`` Hz from a level start."""
    level = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), gravity)
    k = simulate_truth(schedule, level, schedule.duration, sample_rate)
    return np.hstack([k.specific_force, k.angular_accel, k.angular_rate])


def crb_sigma(array: SensorArray, kin: np.ndarray, noise_std: float,
              classes: tuple[str, ...] = tuple(CLASSES)) -> np.ndarray:
    """√CRB (N, 7) in the parameters' units; inf where not identifiable, NaN where not estimated."""
    n_features = 13 if "position" in classes else 4
    consts = sensor_constants(array)
    _, jac_g = coefficient_functions(n_features)
    jac = np.stack([np.linalg.qr(features(kin, array.positions[k], n_features), mode="r")
                    @ np.asarray(jac_g(np.zeros(7), consts[k])) for k in range(array.n)])
    mask = free_mask(array.n, classes)
    bad, _ = identifiability(jac, mask)
    out = np.full((array.n, 7), np.nan)
    for k in range(array.n):
        free = np.flatnonzero(mask[k])
        info = jac[k][:, free].T @ jac[k][:, free]
        out[k, free] = noise_std * np.sqrt(np.maximum(np.diag(np.linalg.pinv(info, rcond=1e-12)), 0.0))
    out[bad] = np.inf
    return out


def standard_schedules(rates: tuple[float, ...] = (1.5, 3.0), static_time: float = 40.0, spin_time: float = 52.5,
                       move_time: float = 6.0) -> dict[str, TableSchedule]:
    """Static poses only, spins only (about z, x, y from a level start), and both combined."""
    spins = [("spin", AXES[a], s * w) for a in ("+z", "+x", "+y") for w in rates for s in (1.0, -1.0)]
    return {
        "static only": schedule_from_plan(default_plan(rates, spin_axes=()), static_time=static_time,
                                          move_time=move_time),
        "spins only": schedule_from_plan(spins, spin_time=spin_time),
        "combined": schedule_from_plan(default_plan(rates), static_time=static_time, move_time=move_time,
                                       spin_time=spin_time),
    }


def _score(sigma: np.ndarray, duration: float) -> float:
    """Design criterion: mean log of the per-minute σ over the estimated parameters (D-optimal-like)."""
    finite = sigma[np.isfinite(sigma)]
    if len(finite) < np.sum(~np.isnan(sigma)):
        return np.inf
    return float(np.mean(np.log(finite * np.sqrt(duration / 60.0))))


def optimise_schedule(array: SensorArray, noise_density: float, total_time: float = 900.0,
                      max_rates: tuple[float, ...] = (3.0, 4.5, 6.0),
                      static_times: tuple[float, ...] = (10.0, 20.0, 40.0, 60.0), move_time: float = 6.0,
                      design_rate: float = 20.0, classes: tuple[str, ...] = tuple(CLASSES)
                      ) -> tuple[TableSchedule, dict]:
    """Grid search over the top spin rate (rates r/2 and r, rad/s) and the static time per pose,
    the total table time held at ``total_time`` s; criterion :func:`_score`."""
    best: tuple[float, TableSchedule | None, dict] = (np.inf, None, {})
    sigma_design = noise_density * np.sqrt(design_rate)
    for top in max_rates:
        for static in static_times:
            spin_time = (total_time - 6 * static - 5 * move_time) / 12
            if spin_time < 10.0:
                continue
            sched = schedule_from_plan(default_plan((top / 2, top)), static_time=static, move_time=move_time,
                                       spin_time=spin_time)
            score = _score(crb_sigma(array, schedule_kinematics(sched, design_rate), sigma_design, classes),
                           sched.duration)
            if score < best[0]:
                best = (score, sched, {"max_rate": top, "static_time": static, "spin_time": spin_time,
                                       "score": score})
    return best[1], best[2]


def compare_schedules(array: SensorArray, noise_density: float, schedules: dict[str, TableSchedule],
                      sample_rate: float = 100.0, classes: tuple[str, ...] = tuple(CLASSES)) -> dict:
    """Per schedule: duration (s) and √CRB per minute of table time (N, 7) at ``sample_rate``."""
    sigma = noise_density * np.sqrt(sample_rate)
    out = {}
    for name, sched in schedules.items():
        s = crb_sigma(array, schedule_kinematics(sched, sample_rate), sigma, classes)
        out[name] = {"duration_s": sched.duration, "sigma_per_minute": s * np.sqrt(sched.duration / 60.0)}
    return out


_SHORT = {"alpha": "α", "beta": "β", "dx": "x", "dy": "y", "dz": "z"}  # parameter names in tick labels


def plot_comparison(array: SensorArray, comparison: dict, path: str | Path) -> None:
    """PNG: √CRB per minute of every parameter, one panel per class, one marker per schedule
    (unidentifiable parameters drawn at the top edge as ×)."""
    from gfnav.plots import COLORS, UNITS, figure_legend, new_figure, plain_log_ticks, save_figure

    fig, axes = new_figure(len(CLASSES), 1, (12.0, 2.6 * len(CLASSES) + 1.0), "Which table schedule calibrates "
                           "best? The σ one minute of each schedule gives (Cramér–Rao bound; lower is better)")
    width = 0.8 / len(comparison)
    for ax, (cls, slots) in zip(axes[:, 0], CLASSES.items()):
        unit = UNITS[PARAMS[slots[0]]]
        labels = [f"{sid} {_SHORT.get(PARAMS[j], PARAMS[j])}" if len(slots) > 1 else sid
                  for sid in array.ids for j in slots]
        x = np.arange(len(labels))
        values = {name: r["sigma_per_minute"][:, slots].ravel() * unit.factor for name, r in comparison.items()}
        top = max((v[np.isfinite(v)].max() for v in values.values() if np.isfinite(v).any()), default=1.0) * 3
        for k, (name, v) in enumerate(values.items()):
            xk, ok = x + (k - (len(values) - 1) / 2) * width, np.isfinite(v)
            ax.semilogy(xk[ok], v[ok], "o", label=name)
            if not ok.all():
                ax.semilogy(xk[~ok], np.full((~ok).sum(), top), "x", color=COLORS["reference"],
                            label="× not identifiable by that schedule (no bound)")
        ax.set_xticks(x, labels, rotation=90 if len(labels) > 12 else 0)
        ax.set(title=CLASS_LABELS[cls], xlabel="sensor" + (" and parameter" if len(slots) > 1 else ""),
               ylabel=unit.axis("σ from 1 min of table time"))
        plain_log_ticks(ax)
    figure_legend(fig)
    save_figure(fig, path)
