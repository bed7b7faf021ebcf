"""Reports of a filter run: innovation/NIS statistics, observability of the sensor errors, navigation errors.

* :func:`filter_summary` — the ``summary.json`` of ``gfnav navigate``: NIS per kind with its 95 % band
  (:func:`gfnav.filter.kalman.nis_band`), gate counts, recoveries, sensor faults, final sensor errors with σ,
  observability;
* :func:`observability_report` — eigen-analysis of the final sensor-error covariance in prior-σ units;
* :func:`navigation_errors` — estimate minus truth of position, velocity and attitude.
"""

from __future__ import annotations

import numpy as np

from gfnav.filter.kalman import nis_band
from gfnav.filter.measurements import KIND_CODES
from gfnav.filter.runner import FilterResult
from gfnav.rotation import quat_conjugate, quat_multiply, quat_to_rotvec
from gfnav.state import Trajectory

__all__ = ["filter_summary", "navigation_errors", "observability_report"]


def navigation_errors(est: Trajectory, truth: Trajectory) -> np.ndarray:
    """Errors (T, 9), estimate minus truth: position (m), velocity (m/s), attitude φ (rad, navigation frame)."""
    phi = quat_to_rotvec(quat_multiply(est.attitude, quat_conjugate(truth.attitude)))
    return np.column_stack([est.position - truth.position, est.velocity - truth.velocity, phi])


def observability_report(result: FilterResult, ids: tuple[str, ...]) -> dict:
    """Which sensor-error combinations the data observed: eigen-analysis of P_post in prior-σ units.

    With D the prior σ, the eigenvalues λ of D⁻¹ P_post D⁻¹ are posterior/prior variance ratios
    along orthogonal combinations: √λ < 0.5 observed, 0.5–0.9 weakly observed, > 0.9 kept at the
    prior.  For the weakest directions the dominant components are listed.
    """
    state = result.state
    prior_sd = np.sqrt(np.diag(result.prior_sensor_cov))
    post = result.final_cov[state.sensors, state.sensors]
    lam, vec = np.linalg.eigh(post / np.outer(prior_sd, prior_sd))
    ratio = np.sqrt(np.clip(lam, 0.0, None))
    names = state.names(ids)[state.sensors]
    weakest = []
    for i in np.argsort(ratio)[::-1][:5]:
        order = np.argsort(np.abs(vec[:, i]))[::-1][:4]
        weakest.append({"sigma_ratio": float(ratio[i]),
                        "components": {names[c]: round(float(vec[c, i]), 3) for c in order}})
    return {
        "n_states": len(ratio),
        "observed": int(np.sum(ratio < 0.5)),
        "weakly_observed": int(np.sum((ratio >= 0.5) & (ratio <= 0.9))),
        "at_prior": int(np.sum(ratio > 0.9)),
        "sigma_ratios_sorted": [round(float(r), 4) for r in np.sort(ratio)],
        "weakest_directions": weakest,
        "per_state_sigma_ratio": {nm: float(np.sqrt(post[i, i]) / prior_sd[i]) for i, nm in enumerate(names)},
    }


def filter_summary(result: FilterResult, ids: tuple[str, ...], centripetal=None) -> dict:
    """Innovation and NIS statistics, gate counts, final sensor errors with σ, observability; the centripetal
    statistics from ``centripetal`` (:class:`gfnav.filter.health.CentripetalTally`, a run in chunks) when given."""
    kinds = {code: kind for kind, code in KIND_CODES.items()}
    updates = result.innovations  # rows of INNOVATION_COLUMNS
    stats = {}
    for code in dict.fromkeys(updates[:, 1].astype(int).tolist()):  # the kinds in the order of their first update
        rows = updates[updates[:, 1] == code]
        dim, accepted = int(rows[0, 2]), rows[rows[:, 4] == 1]
        n = len(accepted)
        stats[kinds[code]] = {"accepted": n, "rejected": len(rows) - n, "dim": dim}
        if n:
            stats[kinds[code]].update({
                "mean_nis": float(np.mean(accepted[:, 3])), "nis_band_95": nis_band(n, dim),
                "standardised_innovation_rms": float(np.sqrt(np.mean(np.square(accepted[:, 8:8 + dim])))),
            })
    n_c = centripetal.n if centripetal is not None else len(result.centripetal_nis)
    if n_c:
        c = result.gate_counts.get("centripetal", {"accepted": n_c, "rejected": 0})
        mean = centripetal.mean if centripetal is not None else float(np.mean(result.centripetal_nis))
        stats["centripetal"] = {"accepted": c["accepted"], "rejected": c["rejected"], "dim": result.centripetal_dim,
                                "mean_nis": mean, "nis_band_95": nis_band(n_c, result.centripetal_dim)}
    state = result.state
    est, sig = state.unpack_sensors(result.sensor_estimates[-1]), state.unpack_sensors(result.sensor_sigma[-1])
    sensors = {sid: {key: float(value) for b in state.blocks
                     for key, value in ((b, est[b][k]), (f"{b}_sigma", sig[b][k]))} for k, sid in enumerate(ids)}
    eig = np.linalg.eigvalsh(result.final_cov)
    return {"innovations": stats, "gated_outliers": {k: v["rejected"] for k, v in result.gate_counts.items()},
            "unused_aiding_outside_time_span": result.log.unused_aiding,
            "recoveries": [{"t": float(t), "kind": kind, "nis": float(nis)} for t, kind, nis in result.log.recoveries],
            "faults": [f.as_dict() for f in result.log.faults],
            "final_sensor_errors": sensors, "observability": observability_report(result, ids),
            "covariance": {"min_eigenvalue": float(eig[0]), "max_eigenvalue": float(eig[-1])}}
