"""Experiment ``slow-motion``: why the EKF is overconfident in slow motion with calibrated sensors (issue 9, a study).

The slow calibrated cases of ``consistency`` (:data:`~gfnav.experiments.consistency.CALIBRATED_ARRAYS`, the same
filter, seeds and per-run streams: run k of array a draws from ``run_rng(CALIBRATED_SEED + a, k)``), each run's log,
fixes and initial state through four filters (:data:`FILTERS`): the EKF (compiled kernel); the truth-linearised
oracle (:class:`~gfnav.filter.reference.Linearisation`); and each of the two with the second-order velocity term
−½ [φ]×² Ĉf evaluated at the nominal's *true* attitude error instead of its mean over P_φφ
(``ReferencePropagator(actual_second_order=truth)``): what the filter would do if it knew the term's zero-mean part,
which no Gaussian error state can carry.  If the oracle is consistent, the EKF's linearisation point is the cause;
if the filters with the actual term are, the neglected fluctuation of that term is.

Reported per case (``results.json`` → ``cases`` → ``"<array> d=<d>"``) and filter: the time-mean ANEES of
position, velocity, attitude and rate (epochs after 1 s) and the mean squared error/σ along the smallest-σ
eigen-direction of P_pp and P_vv (the vertical channel).  For the EKF, the term's zero-mean part on the vertical
axis, f = −½ [φ]×² Ĉf − E[·] with φ the estimate's actual attitude error: its σ predicted from P_φφ (½ tr(M P M P)
for Gaussian φ, :func:`second_order_covariance`) against the actual one, each run's time mean of it (RMS over runs;
T·mean² is the PSD of a white vertical acceleration with the same effect over T), the correlation over runs of its
|time mean| with the run's vertical velocity error²/σ², and for scale the PSD of the vertical specific-force noise the
filter models (per body axis).  Figure ``slow_motion.png``.  ``fast``: 2 runs of 5 s of paper10.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.experiments.consistency import (
    BLOCKS,
    CALIBRATED,
    CALIBRATED_ARRAYS,
    CALIBRATED_SEED,
    MOTIONS,
    RunContext,
    case_config,
    draw_run,
    epoch_errors,
)
from gfnav.experiments.ekf_vs_openloop import RATE, block_nees
from gfnav.experiments.manoeuvres import START
from gfnav.filter.kalman import nis_band
from gfnav.filter.model import attitude_mean_drift, compensation, term_noise
from gfnav.filter.reference import Linearisation, ReferencePropagator
from gfnav.filter.runner import run_filter
from gfnav.geometry import builtin_array
from gfnav.io import write_json
from gfnav.progress import step
from gfnav.rotation import quat_rotate
from gfnav.simulation import simulate_truth
from gfnav.solvers import ArraySolver

#: The filters: the EKF, the oracle, and each with the second-order velocity term at the actual attitude error.
FILTERS = ("ekf", "oracle", "ekf_actual_second_order", "oracle_actual_second_order")
#: Epochs before this time (s) are left out of the time means, as in ``consistency``.
SETTLE = 1.0


@dataclass(frozen=True)
class Setup:
    """Sizes: runs per case, duration (s) and the arrays (name, d)."""

    runs: int
    duration: float
    arrays: tuple


def second_order_covariance(p_att: np.ndarray, cf: np.ndarray) -> np.ndarray:
    """Covariance (..., 3, 3) of −½ [φ]×² Ĉf for φ ~ N(0, P_φφ): ½ tr(M_i P M_j P).

    Component i is −½ φᵀ M_i φ with M_i = ½ (e_i wᵀ + w e_iᵀ) − w_i I, w = Ĉf (the navigation-frame specific
    force, ``cf`` (..., 3) m/s²), ``p_att`` (..., 3, 3) rad²; for Gaussian φ, Cov(φᵀAφ, φᵀBφ) = 2 tr(APBP).
    """
    eye = np.eye(3)
    outer = eye[:, :, None] * cf[..., None, None, :]  # (..., i, a, b) = δ_ia w_b
    m = 0.5 * (outer + np.swapaxes(outer, -1, -2)) - cf[..., :, None, None] * eye
    mp = m @ p_att[..., None, :, :]
    return 0.5 * np.einsum("...iab,...jba->...ij", mp, mp)


def second_order_term(phi: np.ndarray, cf: np.ndarray) -> np.ndarray:
    """−½ [φ]×² Ĉf = −½ (φ (φ·w) − |φ|² w) (..., 3) m/s² for attitude errors ``phi`` (..., 3) rad, w = ``cf``."""
    return -0.5 * (phi * np.sum(phi * cf, axis=-1, keepdims=True) - np.sum(phi * phi, axis=-1, keepdims=True) * cf)


def _smallest_direction_z_sq(err: np.ndarray, cov: np.ndarray) -> float:
    """Time mean of (uᵀe)²/λ along the eigenvector u of the smallest eigenvalue λ of ``cov`` (K, 3, 3); err (K, 3)."""
    lam, vec = np.linalg.eigh(cov)
    return float(np.mean(np.einsum("ki,ki->k", vec[:, :, 0], err) ** 2 / lam[:, 0]))


def _run_task(ctx: RunContext, k: int) -> dict:
    """Run ``k`` of a case (a Dask task)."""
    return _one_run(ctx, run_rng(ctx.seed, k))


def _one_run(ctx: RunContext, rng: np.random.Generator) -> dict:
    """One log through the four filters: per filter the NEES series (K, 4) and the vertical error²/σ² of position
    and velocity; for the EKF the vertical second-order fluctuation (its time mean, actual and predicted RMS)."""
    arr, truth, cfg = ctx.arr, ctx.truth, ctx.cfg
    draws = draw_run(arr, truth, cfg, rng, ctx.duration)
    solver = ArraySolver(arr)
    oracle = Linearisation.at_truth(solver, cfg.error_state(arr.n), truth, draws.errors,
                                    np.full(arr.n, cfg.sensors_noise_density * math.sqrt(RATE)))
    propagators = {"ekf": None, "oracle": ReferencePropagator(oracle),
                   "ekf_actual_second_order": ReferencePropagator(actual_second_order=truth),
                   "oracle_actual_second_order": ReferencePropagator(oracle, actual_second_order=truth)}
    out: dict = {}
    for name, propagator in propagators.items():
        res = run_filter(solver, truth.t, draws.outputs, draws.init, cfg, [draws.fixes], propagator=propagator)
        err, cov = epoch_errors(res, truth), res.epoch_cov
        use = truth.t[res.epoch_index] >= SETTLE
        out[name] = {"nees": block_nees(err, cov), "vertical_z_sq": [
            _smallest_direction_z_sq(err[use, s], cov[use, s, s]) for s in (slice(0, 3), slice(3, 6))]}
        if name == "ekf":
            out["t"], out["fluctuation"] = truth.t[res.epoch_index], _fluctuation(err[use], cov[use],
                                                                                   truth, res.epoch_index[use])
    return out


def _fluctuation(err: np.ndarray, cov: np.ndarray, truth, index: np.ndarray) -> dict:
    """The vertical part of the second-order term less its modelled mean, at the epochs ``index``: time mean and
    RMS (m/s²), and the RMS of its σ predicted from P_φφ."""
    cf = quat_rotate(truth.attitude[index], truth.specific_force[index])
    p_att = cov[:, 6:9, 6:9]
    mean = np.array([attitude_mean_drift(p, np.eye(3), w) for p, w in zip(p_att, cf)])
    value = (second_order_term(err[:, 6:9], cf) - mean)[:, 2]
    return {"time_mean": float(value.mean()), "rms": float(np.sqrt(np.mean(value**2))),
            "predicted_rms": float(np.sqrt(np.mean(second_order_covariance(p_att, cf)[:, 2, 2])))}


def _specific_force_noise_psd(arr, cfg) -> list[float]:
    """The PSD (3,) m²/s³ per body axis of the specific-force noise the filter models (uncompensated sensors)."""
    solver, state = ArraySolver(arr), cfg.error_state(arr.n)
    sigma = np.full(arr.n, cfg.sensors_noise_density * math.sqrt(RATE))
    _offset, umix = compensation(solver, state, np.zeros(arr.n * len(state.blocks)), sigma)
    _cov, qc = term_noise(umix, sigma, 1.0 / RATE, ~solver.observable[0:3], 0.0)
    return np.diag(qc)[3:6].tolist()


def _case(runs: list[dict], duration: float, arr, cfg) -> tuple[dict, dict]:
    """The summary of one case's runs, and its ANEES series per filter for the figure."""
    t = runs[0]["t"]
    use = t >= SETTLE
    res: dict = {"band_95": nis_band(len(runs), 3), "filters": {}}
    series = {}
    for name in FILTERS:
        nees = np.stack([r[name]["nees"] for r in runs])[:, use]
        vertical = np.array([r[name]["vertical_z_sq"] for r in runs])
        res["filters"][name] = {
            "anees": dict(zip(BLOCKS, np.round(nees.mean(axis=(0, 1)), 3).tolist())),
            "median_run_time_mean_nees": dict(zip(BLOCKS, np.round(np.median(nees.mean(axis=1), axis=0), 3)
                                                  .tolist())),
            "vertical_error_sq_over_sigma_sq": {"position": float(vertical[:, 0].mean()),
                                                "velocity": float(vertical[:, 1].mean())}}
        series[name] = nees.mean(axis=0)
    fl = {k: np.array([r["fluctuation"][k] for r in runs]) for k in runs[0]["fluctuation"]}
    vertical_v = np.array([r["ekf"]["vertical_z_sq"][1] for r in runs])
    span = duration - SETTLE
    res["ekf_second_order_fluctuation"] = {
        "predicted_rms_mps2": float(np.sqrt(np.mean(fl["predicted_rms"] ** 2))),
        "actual_rms_mps2": float(np.sqrt(np.mean(fl["rms"] ** 2))),
        "run_time_mean_rms_mps2": float(np.sqrt(np.mean(fl["time_mean"] ** 2))),
        "equivalent_white_psd_m2ps3": float(span * np.mean(fl["time_mean"] ** 2)),
        "modelled_specific_force_noise_psd_per_body_axis_m2ps3": _specific_force_noise_psd(arr, cfg),
        "correlation_abs_time_mean_with_vertical_velocity_z_sq": (
            float(np.corrcoef(np.abs(fl["time_mean"]), vertical_v)[0, 1]) if len(runs) > 2 else None)}
    return res, {"t": t[use], **series}


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the study (its runs as the ``campaign``'s tasks); writes results.json and slow_motion.png; returns the
    results."""
    setup = Setup(2, 5.0, CALIBRATED_ARRAYS[:1]) if fast else Setup(20, 60.0, CALIBRATED_ARRAYS)
    setup = replace(setup, runs=campaign.size(setup.runs))
    start = time.monotonic()
    truth = simulate_truth(MOTIONS["slow"], START, setup.duration, RATE)
    contexts, cfgs = {}, {}
    for a, (name, d) in enumerate(CALIBRATED_ARRAYS):
        if (name, d) in setup.arrays:
            arr = builtin_array(name, d)
            cfgs[f"{name} d={d:g}"] = (arr, case_config(ArraySolver(arr), "slow", CALIBRATED))
            contexts[f"{name} d={d:g}"] = RunContext(arr, truth, cfgs[f"{name} d={d:g}"][1], setup.duration,
                                                     CALIBRATED_SEED + a)
    res: dict = {"setup": {"runs": setup.runs, "duration_s": setup.duration, "motion": "slow",
                           "calibrated": CALIBRATED, "filters": list(FILTERS)}, "cases": {}}
    curves = {}
    groups = {key.replace(" ", "-"): ctx for key, ctx in contexts.items()}
    for key, (_group, runs) in zip(contexts, campaign.map_groups(_run_task, groups, setup.runs, "Monte Carlo run")):
        res["cases"][key], curves[key] = _case(runs, setup.duration, *cfgs[key])
        step(f"slow-motion: {key}: " + "; ".join(
            f"{name} ANEES p/v {c['anees']['position']:.2f}/{c['anees']['velocity']:.2f}"
            for name, c in res["cases"][key]["filters"].items()))
    _figure(Path(out_dir) / "slow_motion.png", curves, res, setup)
    res["run_time_s"] = time.monotonic() - start
    write_json(Path(out_dir) / "results.json", res)
    step(f"slow-motion: results.json and slow_motion.png ({res['run_time_s']:.0f} s)")
    return res


def anees_figure(path: Path, title: str, curves: dict, res: dict, styles: dict, columns: int) -> None:
    """ANEES over time of each case (rows) and of its first ``columns`` blocks (columns): ``curves`` {case: {"t": (K,),
    filter: (K, ≥columns)}}, the band of ``res["cases"][case]["band_95"]``, a line per filter of ``styles``
    {filter: (colour, line style)}."""
    from gfnav.plots import COLORS, UNITS, figure_legend, new_figure, save_figure

    fig, axes = new_figure(len(curves), columns, (4.0 * columns + 4.0, 3.4 * len(curves) + 1.0), title, sharey=True)
    for row, (key, series) in zip(np.atleast_2d(axes), curves.items()):
        band = res["cases"][key]["band_95"]
        for b, ax in enumerate(row):
            ax.axhspan(*band, color=COLORS["sensors"], alpha=0.2, lw=0, label="95 % band of a consistent filter")
            for name, (color, ls) in styles.items():
                ax.plot(series["t"], series[name][:, b], color=color, ls=ls, lw=0.7, label=name.replace("_", " "))
            ax.set(title=f"{key}: {BLOCKS[b]} error", xlabel=UNITS["time"].axis(), ylim=(0, 4 * band[1]))
        row[0].set_ylabel(UNITS["ratio"].axis("ANEES"))
    figure_legend(fig, ncols=3)
    save_figure(fig, path)


def _figure(path: Path, curves: dict, res: dict, setup: Setup) -> None:
    from gfnav.plots import COLORS

    styles = {"ekf": (COLORS["EKF"], "-"), "oracle": (COLORS["reference"], "-"),
              "ekf_actual_second_order": (COLORS["EKF"], ":"), "oracle_actual_second_order": (COLORS["reference"], ":")}
    anees_figure(path, f"Slow motion, calibrated sensors: ANEES over {setup.runs} runs", curves, res, styles, 2)
