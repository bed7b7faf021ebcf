"""Experiment ``invariant``: does the right-invariant (SE₂(3)) error definition make the filter consistent in slow
motion?  (issue 9, a study of the numpy reference prototype)

Each run's log, fixes and initial state (the streams of ``consistency``: run k of a case is that campaign's run k)
go through the filters of :data:`FILTERS`: the numpy reference with the kernel's standard errors
(``ReferencePropagator()``, equal to the compiled kernel to rounding) and with the right-invariant ones
(``ReferencePropagator(error_definition="invariant")``: ξ in the log coordinates of SE₂(3), positions from an origin
re-centred at every reset; see :mod:`gfnav.filter.reference`), and the compiled kernel with the right-invariant
errors (``numerics.error_definition = "invariant"``, equal to the reference's ``invariant_second_order_mean`` to
rounding, ``invariant_compiled``).  :data:`CASES`: the two slow calibrated cases, the slow uncalibrated paper10
d = 0.2 m case and the manoeuvre at paper10 d = 0.1 m (no regression).

Reported per case (``results.json`` → ``cases`` → key) and filter, over the epochs after :data:`SETTLE`: the
time-mean ANEES of position, velocity, attitude and rate in the standard errors (p̂ − p, v̂ − v, φ, δω) under the
reported covariance, the median over runs of each run's time-mean NEES, the RMS of error/σ per navigation axis
(N, E, D) of position and velocity, the position RMSE, the health verdicts and the runs that diverged; for the
invariant filter also the ANEES of its own coordinates (ξ_p, ξ_v) against the true invariant error of its output,
log(X_out X⁻¹) (:func:`gfnav.filter.model.invariant_error`), under P (the reported covariance mapped back).  Figure
``invariant.png``.  ``fast``: 2 runs of 5 s of the slow calibrated paper10 case.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.experiments.consistency import (
    BLOCKS,
    CALIBRATED,
    CALIBRATED_SEED,
    MOTIONS,
    RunContext,
    case_config,
    draw_run,
    epoch_errors,
)
from gfnav.experiments.ekf_vs_openloop import RATE, block_nees
from gfnav.experiments.manoeuvres import START
from gfnav.experiments.slow_motion import anees_figure
from gfnav.filter.health import assess
from gfnav.filter.kalman import nis_band
from gfnav.filter.model import invariant_error, standard_error_map
from gfnav.filter.reference import ReferencePropagator
from gfnav.filter.runner import event_schedule, run_filter
from gfnav.geometry import builtin_array
from gfnav.io import write_json
from gfnav.progress import step
from gfnav.simulation import simulate_truth
from gfnav.solvers import ArraySolver

#: Epochs before this time (s) are left out of the time means, as in ``consistency``.
SETTLE = 1.0
#: The filters: name → (error definition, whether the invariant model's second-order rate-error terms are evaluated
#: at the actual error, a diagnostic: ``ReferencePropagator(actual_second_order=truth)``, whether their mean is
#: modelled: ``second_order_mean``, whether the compiled kernel runs it instead of the numpy reference: it has the
#: mean).
FILTERS = {"standard": ("standard", False, False, False), "invariant": ("invariant", False, False, False),
           "invariant_actual_second_order": ("invariant", True, False, False),
           "invariant_second_order_mean": ("invariant", False, True, False),
           "invariant_compiled": ("invariant", False, True, True)}


@dataclass(frozen=True)
class Case:
    """One case: array, lever arm d (m), motion, sensor statistics (FilterConfig fields; None: shipped) and the seed
    of the ``consistency`` case it repeats."""

    array: str
    d: float
    motion: str
    sensors: dict | None
    seed: int

    @property
    def key(self) -> str:
        return f"{self.array} d={self.d:g} {self.motion}{' calibrated' if self.sensors else ''}"


#: The cases, with consistency's seeds (20261221 + 100 a + m for array a, motion m; CALIBRATED_SEED + a).
CASES = (Case("paper10", 0.2, "slow", CALIBRATED, CALIBRATED_SEED), Case("triad12", 0.1, "slow", CALIBRATED,
                                                                          CALIBRATED_SEED + 1),
         Case("paper10", 0.2, "slow", None, 20261221 + 100 + 2), Case("paper10", 0.1, "manoeuvre", None, 20261221))


@dataclass(frozen=True)
class Setup:
    """Sizes: runs per case, duration (s), the cases and the filters (names of :data:`FILTERS`)."""

    runs: int
    duration: float
    cases: tuple
    filters: tuple = tuple(FILTERS)


@dataclass(frozen=True)
class StudyContext(RunContext):
    """What every run of one case shares: that of ``consistency`` and the filters run."""

    filters: tuple = tuple(FILTERS)


def own_errors(res, truth, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The invariant filter's own coordinates at its epochs: the true error ξ = (ξ_p, ξ_v, φ) (K, 9) of its output
    against the truth, and its covariance (K, 9, 9) (the reported one mapped back with T⁻¹), the origin at each
    epoch being the output position at the last reset at or before it."""
    tr, t = res.trajectory, truth.t
    resets = np.searchsorted(t, res.reset_t)
    origin = tr.position[resets[np.searchsorted(resets, index, side="right") - 1]]
    err, cov = np.empty((len(index), 9)), np.empty((len(index), 9, 9))
    for i, (k, o) in enumerate(zip(index, origin)):
        err[i] = invariant_error((tr.attitude[k], tr.velocity[k], tr.position[k]),
                                 (truth.attitude[k], truth.velocity[k], truth.position[k]), o)
        t_inv = np.linalg.inv(standard_error_map(tr.velocity[k], tr.position[k] - o)[:9, :9])
        cov[i] = t_inv @ res.epoch_cov[i, :9, :9] @ t_inv.T
    return err, cov


def _run_task(ctx: StudyContext, k: int) -> dict:
    """Run ``k`` of a case (a Dask task)."""
    return _one_run(ctx, run_rng(ctx.seed, k))


def _one_run(ctx: StudyContext, rng: np.random.Generator) -> dict:
    """One log through the filters of ``ctx``: per filter the NEES series (K, 4) on the full epoch grid (NaN after a
    divergence), per-axis (error/σ)² of position and velocity, mean squared position error, health; for the
    invariant filter its own coordinates' NEES (K, 2)."""
    arr, truth, cfg = ctx.arr, ctx.truth, ctx.cfg
    draws = draw_run(arr, truth, cfg, rng, ctx.duration)
    solver = ArraySolver(arr)
    out: dict = {}
    for name in ctx.filters:
        definition, actual, mean, compiled = FILTERS[name]
        res = run_filter(solver, truth.t, draws.outputs, draws.init, replace(cfg, numerics_error_definition=definition),
                         [draws.fixes], propagator=None if compiled else ReferencePropagator(
                             error_definition=definition, actual_second_order=truth if actual else None,
                             second_order_mean=mean))
        err, cov = epoch_errors(res, truth), res.epoch_cov
        use = truth.t[res.epoch_index] >= SETTLE
        grid = event_schedule(truth.t, cfg, [draws.fixes]).epochs  # both filters' (a divergence ends one early)
        nees = np.full((len(grid), 4), np.nan)
        nees[np.searchsorted(grid, res.epoch_index)] = block_nees(err, cov)
        z_sq = err[use, 0:6] ** 2 / np.einsum("kii->ki", cov[use, 0:6, 0:6])
        out[name] = {"nees": nees, "axis_z_sq": z_sq.mean(axis=0), "position_sq": float(np.mean(
            np.sum(err[use, 0:3] ** 2, axis=1))), "health": assess(res, cfg.health_limits()).status,
            "diverged": res.log.diverged is not None}
        if FILTERS[name][0] == "invariant":
            own, own_cov = own_errors(res, truth, res.epoch_index)
            own_nees = np.full((len(grid), 2), np.nan)
            own_nees[np.searchsorted(grid, res.epoch_index)] = block_nees(own[:, 0:6], own_cov)
            out[name]["own_nees"] = own_nees
        out["t"] = truth.t[grid]
    return out


def _summary(runs: list[dict], name: str, use: np.ndarray) -> tuple[dict, np.ndarray]:
    """One filter's summary over a case's runs, and its ANEES series (K, 4)."""
    nees = np.stack([r[name]["nees"] for r in runs])[:, use]
    run_means = np.nanmean(nees, axis=1)
    z_sq = np.stack([r[name]["axis_z_sq"] for r in runs])
    health = [r[name]["health"] for r in runs]
    summary = {
        "anees": dict(zip(BLOCKS, np.round(np.nanmean(nees, axis=(0, 1)), 3).tolist())),
        "median_run_time_mean_nees": dict(zip(BLOCKS, np.round(np.median(run_means, axis=0), 3).tolist())),
        "error_over_sigma_rms_per_axis": {block: np.sqrt(z_sq[:, 3 * b:3 * b + 3].mean(axis=0)).round(3).tolist()
                                          for b, block in enumerate(("position", "velocity"))},
        "position_rmse_m": float(np.sqrt(np.mean([r[name]["position_sq"] for r in runs]))),
        "health": {s: health.count(s) for s in ("ok", "warning", "failed")},
        "diverged": int(sum(r[name]["diverged"] for r in runs))}
    if FILTERS[name][0] == "invariant":
        own = np.stack([r[name]["own_nees"] for r in runs])[:, use]
        summary["own_coordinates_anees"] = dict(zip(("position", "velocity"),
                                                    np.round(np.nanmean(own, axis=(0, 1)), 3).tolist()))
    return summary, np.nanmean(nees, axis=0)


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS, cases: tuple | None = None,
        filters: tuple | None = None) -> dict:
    """Run the study (its runs as the ``campaign``'s tasks); writes results.json and invariant.png; returns the
    results.  ``cases`` (indices into :data:`CASES`) and ``filters`` (names of :data:`FILTERS`) select a part."""
    setup = Setup(2, 5.0, CASES[:1]) if fast else Setup(20, 60.0, CASES)
    setup = replace(setup, runs=campaign.size(setup.runs), cases=setup.cases if cases is None else tuple(
        CASES[i] for i in cases), filters=setup.filters if filters is None else tuple(filters))
    start = time.monotonic()
    contexts = {}
    for case in setup.cases:
        arr = builtin_array(case.array, case.d)
        contexts[case.key] = StudyContext(arr, simulate_truth(MOTIONS[case.motion], START, setup.duration, RATE),
                                          case_config(ArraySolver(arr), case.motion, case.sensors), setup.duration,
                                          case.seed, setup.filters)
    res: dict = {"setup": {"runs": setup.runs, "duration_s": setup.duration, "calibrated": CALIBRATED,
                           "filters": list(setup.filters)}, "cases": {}}
    curves = {}
    groups = {key.replace(" ", "-"): ctx for key, ctx in contexts.items()}
    for key, (_group, runs) in zip(contexts, campaign.map_groups(_run_task, groups, setup.runs, "Monte Carlo run")):
        use = runs[0]["t"] >= SETTLE
        case: dict = {"band_95": nis_band(len(runs), 3), "filters": {}}
        curves[key] = {"t": runs[0]["t"][use]}
        for name in setup.filters:
            case["filters"][name], curves[key][name] = _summary(runs, name, use)
        res["cases"][key] = case
        step(f"invariant: {key}: " + "; ".join(
            f"{name} ANEES p/v/φ/ω " + "/".join(f"{a:.2f}" for a in c["anees"].values())
            + f", D error/σ p/v {c['error_over_sigma_rms_per_axis']['position'][2]:.2f}/"
              f"{c['error_over_sigma_rms_per_axis']['velocity'][2]:.2f}, RMSE {c['position_rmse_m']:.2f} m, "
              f"diverged {c['diverged']}" for name, c in case["filters"].items())
            + "; own coordinates p/v: " + ", ".join(
                f"{name} " + "/".join(f"{a:.2f}" for a in case["filters"][name]["own_coordinates_anees"].values())
                for name in setup.filters if FILTERS[name][0] == "invariant"))
    _figure(Path(out_dir) / "invariant.png", curves, res, setup)
    res["run_time_s"] = time.monotonic() - start
    write_json(Path(out_dir) / "results.json", res)
    step(f"invariant: results.json and invariant.png ({res['run_time_s']:.0f} s)")
    return res


def _figure(path: Path, curves: dict, res: dict, setup: Setup) -> None:
    from gfnav.plots import COLORS

    styles = {"standard": (COLORS["EKF"], "-"), "invariant": (COLORS["reference"], "-"),
              "invariant_actual_second_order": (COLORS["reference"], ":"),
              "invariant_second_order_mean": (COLORS["smoother"], "--"),
              "invariant_compiled": (COLORS["smoother"], ":")}
    anees_figure(path, f"Standard against right-invariant errors: ANEES over {setup.runs} runs", curves, res,
                 {name: styles[name] for name in setup.filters}, len(BLOCKS))
