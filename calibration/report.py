"""From a calibration result to ``cal.json`` contents, a text report and a PNG figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gfnav.calibration.calfile import Calibration
from gfnav.calibration.model import CLASS_LABELS, CLASSES, PARAMS
from gfnav.calibration.solver import CalibrationResult
from gfnav.sensor_model import misaligned_axes

__all__ = ["GAUGES", "plot_report", "schedule_summary", "text_report", "to_calibration"]

GAUGES = ("body frame = the table frame of the log (a common rotation of the array relative to the table "
          "is not observable and not estimated); positions relative to the point whose motion the table log "
          "gives (an offset of the array origin from the table axes shows as a common position offset)")


def schedule_summary(t: np.ndarray, rate: np.ndarray, result: CalibrationResult) -> dict:
    """Duration, sample rate and time per segment kind of the calibration log."""
    kinds = {"static": 0.0, "spin": 0.0, "transition": 0.0}
    dt = float(np.median(np.diff(t)))
    counts = np.bincount(result.segment, minlength=len(result.segment_labels))
    for label, count in zip(result.segment_labels, counts):
        kind = label.split(": ", 1)[-1].split(" ", 1)[0]
        kinds[kind if kind in kinds else "transition"] += count * dt
    starts = np.searchsorted(result.segment, np.arange(len(result.segment_labels)))
    speeds = sorted({round(float(np.linalg.norm(rate[s])), 3)
                     for s, label in zip(starts, result.segment_labels) if ": spin" in label})
    return {"duration_s": float(t[-1] - t[0]), "samples": len(t), "sample_rate_hz": 1.0 / dt,
            "segments": len(result.segment_labels), "static_s": kinds["static"], "spin_s": kinds["spin"],
            "transition_s": kinds["transition"], "spin_rates_rad_s": speeds}


def to_calibration(result: CalibrationResult, schedule: dict) -> Calibration:
    """The calibration file contents of a result (not-estimated σ are NaN)."""
    array, th, cov = result.array, result.theta, result.covariance
    sig = np.where(result.estimated, result.sigma, np.nan)
    axis = misaligned_axes(array.axes, th[:, 2:4])
    axis_sigma = np.sqrt(np.linalg.eigvalsh(cov[:, 2:4, 2:4])[:, -1])
    axis_sigma = np.where(result.estimated[:, 2] & result.estimated[:, 3], axis_sigma, np.nan)
    with_pos = bool(result.estimated[:, 4:].any())
    rms, seg_rms, corr = result.residual_rms(), result.segment_rms(), result.correlations()
    counts = np.bincount(result.segment, minlength=len(result.segment_labels))
    extra = {
        "estimated": {sid: [PARAMS[j] for j in np.flatnonzero(result.estimated[k])] for k, sid in enumerate(array.ids)},
        "misalignment": {sid: {"alpha": float(th[k, 2]), "beta": float(th[k, 3]),
                               "alpha_sigma": _json(sig[k, 2]), "beta_sigma": _json(sig[k, 3])}
                         for k, sid in enumerate(array.ids)},
        "correlations": {sid: {"parameters": [PARAMS[j] for j in np.flatnonzero(result.estimated[k])],
                               "matrix": corr[k][np.ix_(result.estimated[k], result.estimated[k])].tolist()}
                         for k, sid in enumerate(array.ids)},
        "residuals": {
            "rms": dict(zip(array.ids, map(float, rms))),
            "noise_sigma": dict(zip(array.ids, map(float, result.noise_sigma))),
            "per_segment": [{"label": lab, "samples": int(c), "rms": dict(zip(array.ids, map(float, row)))}
                            for lab, c, row in zip(result.segment_labels, counts, seg_rms)]},
        "schedule": schedule,
        "solver": {"method": "CasADi Ipopt, Gauss-Newton Hessian", "iterations": result.iterations,
                   "condition_number": dict(zip(array.ids, map(float, result.condition))),
                   "timings_s": result.timings},
        "error_budget": result.budget,
        "gauges": GAUGES,
        "messages": result.messages,
    }
    return Calibration(array.ids, th[:, 0].copy(), sig[:, 0], th[:, 1].copy(), sig[:, 1], axis, axis_sigma,
                       array.positions + th[:, 4:] if with_pos else None, sig[:, 4:] if with_pos else None, extra)


def _json(value: float) -> float | None:
    return None if np.isnan(value) else float(value)


def text_report(result: CalibrationResult, cal: Calibration) -> str:
    """A short human-readable report."""
    lines = [f"calibration of {result.array.name}: {len(result.residuals)} samples fitted, {result.iterations} "
             f"Gauss-Newton iterations, condition number {result.condition.max():.3g} (worst sensor)"]
    lines += [f"note: {m}" for m in result.messages]
    both = result.estimated[:, :, None] & result.estimated[:, None, :]
    corr = np.where(both, np.abs(result.correlations()), 0.0) - np.eye(7)  # between estimated parameters
    k, i, j = np.unravel_index(int(np.argmax(corr)), corr.shape)
    if i != j:  # some sensor has two estimated parameters
        lines.append(f"largest |correlation| {corr[k, i, j]:.3f} ({result.array.ids[k]}: {PARAMS[i]}-{PARAMS[j]})")
    head = f"{'sensor':>7} {'bias mm/s²':>16} {'scale ppm':>16} {'tilt mrad':>13} {'resid mm/s²':>11}"
    lines.append(head)
    tilt = np.linalg.norm(result.theta[:, 2:4], axis=1) * 1e3
    for k, sid in enumerate(result.array.ids):
        lines.append(f"{sid:>7} {cal.bias[k] * 1e3:8.3f}±{_sigma_text(cal.bias_sigma[k] * 1e3, 7, 3)} "
                     f"{cal.scale[k] * 1e6:8.1f}±{_sigma_text(cal.scale_sigma[k] * 1e6, 7, 1)} "
                     f"{tilt[k]:6.3f}±{_sigma_text(cal.axis_sigma[k] * 1e3, 6, 3)} "
                     f"{result.residual_rms()[k] * 1e3:11.4f}")
    if cal.position is not None:
        lines.append("position offsets (mm): " + ", ".join(
            f"{sid} [{', '.join(f'{v * 1e3:+.3f}' for v in result.theta[k, 4:])}]±"
            f"{np.max(cal.position_sigma[k]) * 1e3:.3f}" for k, sid in enumerate(result.array.ids)))
    return "\n".join(lines)


def _sigma_text(sigma: float, width: int, digits: int) -> str:
    """A σ for the report table, "-" when not estimated (NaN)."""
    return f"{'-':<{width}}" if np.isnan(sigma) else f"{sigma:<{width}.{digits}f}"


def plot_report(result: CalibrationResult, path: str | Path) -> None:
    """PNG: RMS residual per segment and sensor, and every estimate with its ±1σ error bar."""
    from gfnav.plots import UNITS, new_figure, save_figure, side_legend

    classes = [c for c in CLASSES if result.estimated[:, list(CLASSES[c])].any()]
    fig, axes = new_figure(1 + len(classes), 1, (10.0, 3.2 + 2.6 * len(classes)),
                           f"Calibration of {result.array.name}: residuals and estimates")
    residual = UNITS["residual"]
    ax = axes[0, 0]
    rms = result.segment_rms().T * residual.factor
    # the colour scale from the bulk (5th–95th percentile): one bad sensor does not wash out the others
    image = ax.imshow(rms, aspect="auto", cmap="viridis", interpolation="nearest",
                      vmin=float(np.percentile(rms, 5)), vmax=float(np.percentile(rms, 95)))
    ax.set_yticks(range(result.array.n), result.array.ids, fontsize=max(5, min(9, 200 // result.array.n)))
    segments = rms.shape[1]
    ax.set_xticks(range(0, segments, max(1, segments // 20)))
    ax.set(title="RMS residual per segment (table schedule or pose) and sensor (should be the noise level "
                 "everywhere; colours clipped at the 5th and 95th percentiles)",
           xlabel="segment (in time order)", ylabel="sensor")
    ax.grid(False)
    fig.colorbar(image, ax=ax, label=residual.axis("RMS residual"), extend="both", pad=0.01)
    x = np.arange(result.array.n)
    for ax, name in zip(axes[1:, 0], classes):
        slots = CLASSES[name]
        unit = UNITS[PARAMS[slots[0]]]
        for j, slot in enumerate(slots):
            ax.errorbar(x + 0.12 * (j - (len(slots) - 1) / 2), result.theta[:, slot] * unit.factor,
                        yerr=result.sigma[:, slot] * unit.factor, fmt="o", capsize=3,
                        label=f"{UNITS[PARAMS[slot]].label} ±1σ")
        ax.set_xticks(x, result.array.ids)
        med = float(np.median(result.sigma[:, list(slots)])) * unit.factor
        ax.set(title=f"{CLASS_LABELS[name]}: estimates ±1σ (median σ {med:.3g} {unit.unit})", xlabel="sensor",
               ylabel=unit.axis(CLASS_LABELS[name]))
        side_legend(ax)
    save_figure(fig, path)
