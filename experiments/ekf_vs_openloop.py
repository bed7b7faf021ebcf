"""Experiment ``ekf-vs-openloop``: Monte Carlo of the aided error-state EKF against open-loop navigation.

Scenario (issue 3): 60 s, gravity [0, 0, 9.80665] m/s² (NED), ``paper10`` at
1 kHz, the manoeuvre of :mod:`gfnav.experiments.manoeuvres` (rates of a few
rad/s; every component changes direction, ω_x and ω_z cross zero), per-run
sensor errors drawn with bias σ 0.03 m/s², misalignment σ 1.5 mrad (0.086°),
noise density 5·10⁻⁴ (m/s²)/√Hz;
position fixes at 1 Hz with σ = 1 m.  The filter uses the shipped defaults
(whose priors are these σ).  The campaign runs for each lever arm of
LEVER_ARMS (accelerometers d = 0.2 m, then d = 0.1 m from the centre): the
quadratic terms that carry ω scale with d, so the smaller array shows where
the same sensors stop being enough (see README).

Per run: open loop (paper10 closed form, uncompensated), EKF + RTS smoother
with fixes over the whole run, and a release run (fixes stop at 50 s) whose
error growth over the next 10 s is compared with an open-loop run started at
50 s from the true state with uncompensated sensors.  Reported per lever arm
(``results.json`` → ``lever_arms`` → ``"0.2"``, ``"0.1"``): RMSE of position,
velocity and attitude (3-D norms; position also per axis); ANEES of each with
its 95 % χ² band and the fraction of epochs inside it; final sensor-error
estimation error against the filter's σ; the release ratio.  Figures
``rmse_d<d>.png``, ``anees_d<d>.png``, ``release_d<d>.png``.  ``fast``: 6 runs
of 30 s, release at 20 s.  Run k draws its errors, noise and fixes from ``run_rng(SEED, k)``
(:mod:`gfnav.experiments.campaign`).

A run returns its sums of squared errors over every sample (:func:`squared_error_sums`: what the RMSEs need, 11
numbers per estimator however long the run), per-run values, and the series the figures plot at 100 Hz
(FIGURE_STEP): about 0.3 MB a run of the fast variant instead of 3.8 MB with the squared errors of every sample,
which the campaign's process received, kept and stacked (measured: ``python -m gfnav.experiments.bench_campaign``,
"MB returned per run").  An array's figures are drawn as the campaign's tasks while the next array's runs go on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START
from gfnav.filter.config import FilterConfig, load_filter_config
from gfnav.filter.health import assess
from gfnav.filter.kalman import nis_band
from gfnav.filter.measurements import AidingSeries
from gfnav.filter.model import true_sensor_errors
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.filter.smoother import smooth_result
from gfnav.geometry import SensorArray, builtin_array
from gfnav.io import atomic_write, write_json
from gfnav.progress import step
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate_outputs, simulate_truth
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState, Kinematics
from gfnav.strapdown import navigate_open_loop

RATE = 1000.0
BIAS_SIGMA, MIS_SIGMA, NOISE_DENSITY, FIX_SIGMA = 0.03, 1.5e-3, 5e-4, 1.0
#: paper10 lever arms d (m) run by the experiment: the acceptance array first, then a smaller one.
LEVER_ARMS = (0.2, 0.1)
#: The campaign's seed: run k draws from ``run_rng(SEED, k)``, the same draws for every lever arm.
SEED = 20260613
#: The figures plot every FIGURE_STEP-th sample (100 Hz); the summaries use every sample.
FIGURE_STEP = 10
#: The navigation error blocks of the summaries and figures (3-D norms).
BLOCKS = ("position", "velocity", "attitude")


@dataclass(frozen=True)
class Setup:
    """Sizes of one variant."""

    runs: int
    duration: float
    release: float


@dataclass(frozen=True)
class RunContext:
    """What every run of one array shares: the array, the true motion, its initial state, the filter, the sizes."""

    arr: SensorArray
    truth: Kinematics
    init: InitialState
    cfg: FilterConfig
    setup: Setup


def position_fixes(truth, rng, t_end: float) -> AidingSeries:
    """Position fixes at 1 Hz from 1 s to ``t_end`` on the sample grid, σ = FIX_SIGMA (m) per axis."""
    tf = np.arange(1.0, t_end + 1e-9, 1.0)
    idx = np.round(tf * RATE).astype(int)
    return AidingSeries("position", tf, truth.position[idx] + rng.normal(0.0, FIX_SIGMA, (len(tf), 3)),
                        np.full(len(tf), FIX_SIGMA))


def block_nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """NEES (K, B) of each 3-component block of the errors ``err`` (K, 3B) under the covariances ``cov`` (K, ≥3B, ≥3B)
    (the epoch covariances: position, velocity, attitude, rate)."""
    blocks = [slice(3 * b, 3 * b + 3) for b in range(err.shape[1] // 3)]
    return np.stack([np.einsum("ki,ki->k", err[:, s], np.linalg.solve(cov[:, s, s], err[:, s][..., None])[..., 0])
                     for s in blocks], axis=1)


def _run_task(ctx: RunContext, k: int) -> dict:
    """Run ``k`` of the campaign (a Dask task)."""
    return _one_run(ctx.arr, ctx.truth, ctx.init, ctx.cfg, run_rng(SEED, k), ctx.setup)


def _one_run(arr, truth, init, cfg, rng, setup: Setup) -> dict:
    """One run's result: what the summary needs at every sample (:func:`squared_errors`), per-run values, and
    the series the figures plot at every FIGURE_STEP-th sample."""
    n = arr.n
    errs = SensorErrors.none(n).with_values(bias=rng.normal(0, BIAS_SIGMA, n),
                                            misalignment=rng.normal(0, MIS_SIGMA, (n, 2)),
                                            noise_density=np.full(n, NOISE_DENSITY))
    y, _ = simulate_outputs(arr, errs, truth, RATE, rng)
    t = truth.t
    fixes = position_fixes(truth, rng, setup.duration)
    solver = ArraySolver(arr)
    open_loop = navigate_open_loop(solver, t, y, init)
    res = run_filter(solver, t, y, init, cfg, [fixes], smooth=True)
    smoothed, _ = smooth_result(res, sigma=False)  # the smoother's σ is not reported: means only
    keep = fixes.t <= setup.release + 1e-9
    released = run_filter(solver, t, y, init, cfg, [AidingSeries("position", fixes.t[keep], fixes.values[keep],
                                                                 fixes.sigma[keep])])
    k50 = int(round((setup.release - t[0]) * RATE))
    ol50 = navigate_open_loop(solver, t[k50:], y[k50:], truth.initial_state(GRAVITY, k50))
    ek = res.epoch_index
    err_ekf = navigation_errors(res.trajectory, truth)
    true_s = true_sensor_errors(errs, res.state)
    rel_e = navigation_errors(released.trajectory, truth)
    release_ekf, release_open = rel_e[k50:] - rel_e[k50], navigation_errors(ol50, truth.slice(k50))
    health = assess(res, cfg.health_limits())
    return {
        "health": health.status, "health_problems": ",".join(c.name for c in health.problems()),
        **squared_error_sums(navigation_errors(open_loop, truth), "open"), **squared_error_sums(err_ekf, "ekf"),
        **squared_error_sums(navigation_errors(smoothed, truth), "smooth"),
        "sigma_ekf_sq": np.stack([np.sum(res.sigma[::FIGURE_STEP, 3 * b:3 * b + 3] ** 2, axis=-1) for b in range(3)],
                                 axis=1),
        "nees": block_nees(err_ekf[ek], res.epoch_cov), "epoch_t": t[ek],
        "sensor_norm": (res.sensor_estimates[-1] - true_s) / res.sensor_sigma[-1],
        "sensor_err": res.sensor_estimates[-1] - true_s, "sensor_sigma": res.sensor_sigma[-1],
        "release_ekf_end": release_ekf[-1], "release_open_end": release_open[-1], "release_ekf_abs_end": rel_e[-1],
        "release_ekf_position_sq": np.sum(release_ekf[::FIGURE_STEP, 0:3] ** 2, axis=-1),
        "release_open_position_sq": np.sum(release_open[::FIGURE_STEP, 0:3] ** 2, axis=-1),
        "cnis": float(np.mean(res.centripetal_nis)),
        "pos_nis": float(np.mean(res.innovations[res.innovations[:, 4] == 1, 3])),
    }


def squared_error_sums(err: np.ndarray, name: str) -> dict[str, np.ndarray]:
    """Of the navigation errors ``err`` (T, 9) of ``name``, keyed ``<name>_<what>``: ``sq_sums`` (5,), the sums over
    the samples of the squared position error per axis (m²) and of the squared 3-D norms of the velocity and attitude
    errors ((m/s)², rad²) — what the RMSEs over every sample of every run need (:func:`rmse_summary`);
    ``position_sq_end`` (3,), the squared position error per axis at the last sample; ``sq_curve`` (T', 3), the
    squared 3-D norms of the position, velocity and attitude errors at every FIGURE_STEP-th sample (the figures)."""
    squared = np.column_stack([err[:, 0:3] ** 2, np.sum(err[:, 3:6] ** 2, axis=-1), np.sum(err[:, 6:9] ** 2, axis=-1)])
    curve = np.column_stack([np.sum(squared[::FIGURE_STEP, 0:3], axis=-1), squared[::FIGURE_STEP, 3:5]])
    return {f"{name}_sq_sums": np.sum(squared, axis=0), f"{name}_position_sq_end": squared[-1, 0:3],
            f"{name}_sq_curve": curve}


def rmse_summary(stack: dict[str, np.ndarray], name: str, samples: int) -> dict:
    """The RMSEs of ``name`` over every sample of every run, from the runs' :func:`squared_error_sums` stacked (runs
    first) for runs of ``samples`` samples each: 3-D position (m), position per axis, velocity (m/s), attitude (rad),
    3-D position at the end."""
    mean_sq = np.sum(stack[f"{name}_sq_sums"], axis=0) / (len(stack[f"{name}_sq_sums"]) * samples)  # (5,)
    return {"position_m": float(np.sqrt(np.sum(mean_sq[0:3]))),
            "position_per_axis_m": [float(v) for v in np.sqrt(mean_sq[0:3])],
            "velocity_mps": float(np.sqrt(mean_sq[3])), "attitude_rad": float(np.sqrt(mean_sq[4])),
            "position_at_end_m": float(np.sqrt(np.mean(np.sum(stack[f"{name}_position_sq_end"], axis=-1))))}


def rms_norm(e: np.ndarray, axis=None) -> np.ndarray:
    """√(mean of the squared 3-D norms) of e (..., 3), over all axes or ``axis``."""
    return np.sqrt(np.mean(np.sum(e**2, axis=-1), axis=axis))


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the Monte Carlo for every lever arm of LEVER_ARMS (its runs as the ``campaign``'s tasks); writes
    results.json and figures; returns the results."""
    setup = Setup(6, 30.0, 20.0) if fast else Setup(50, 60.0, 50.0)
    setup = replace(setup, runs=campaign.size(setup.runs))
    start = time.monotonic()
    step(f"ekf-vs-openloop: truth for {setup.duration:g} s at {RATE:g} Hz")
    with campaign.timed("truth"):
        truth = simulate_truth(MANOEUVRE, START, setup.duration, RATE)
    res: dict = {"setup": {"runs": setup.runs, "duration_s": setup.duration, "release_s": setup.release,
                           "array": "paper10", "lever_arms_m": list(LEVER_ARMS), "sample_rate_hz": RATE,
                           "bias_sigma": BIAS_SIGMA, "misalignment_sigma_rad": MIS_SIGMA,
                           "noise_density": NOISE_DENSITY, "fix_sigma_m": FIX_SIGMA, "fix_rate_hz": 1.0,
                           "gravity": GRAVITY.tolist()}, "lever_arms": {}}
    out_dir = Path(out_dir)
    cfg, init = load_filter_config(), truth.initial_state(GRAVITY)
    contexts = {f"d{d:g}": RunContext(builtin_array("paper10", d), truth, init, cfg, setup) for d in LEVER_ARMS}
    drawn = []  # (path, the function that waits for its PNG)
    for d, (group, runs) in zip(LEVER_ARMS, campaign.map_groups(_run_task, contexts, setup.runs, "Monte Carlo run")):
        step(f"ekf-vs-openloop: paper10 with d = {d:g} m, {setup.runs} runs")
        with campaign.timed("summaries"):
            res["lever_arms"][f"{d:g}"], figure_data = _campaign(contexts[group], runs, f"{d:g}")
        with campaign.timed("figures"):  # drawn as tasks while the next array's runs go on
            drawn += [(out_dir / f"{name}_{group}.png", campaign.submit(_draw, name, figure_data)) for name in FIGURES]
    with campaign.timed("figures"):
        for path, png in drawn:
            with atomic_write(path, "wb") as handle:
                handle.write(png())
    res["run_time_s"] = time.monotonic() - start
    write_json(out_dir / "results.json", res)
    step(f"ekf-vs-openloop: results.json and figures ({res['run_time_s']:.0f} s)")
    return res


def _campaign(context: RunContext, runs: list[dict], d: str) -> tuple[dict, FigureData]:
    """The results of the Monte Carlo ``runs`` of the array of lever arm ``d`` (m), and what its figures plot."""
    arr, truth, cfg, setup = context.arr, context.truth, context.cfg, context.setup
    stack = {k: np.stack([r[k] for r in runs]) for k in runs[0]}
    m = setup.runs
    res: dict = {}
    rmse = {name: rmse_summary(stack, name, len(truth.t)) for name in ("open", "ekf", "smooth")}
    res["rmse"] = rmse
    res["position_rmse_ratio_open_over_ekf_at_end"] = rmse["open"]["position_at_end_m"] / rmse["ekf"][
        "position_at_end_m"]
    # ANEES at the covariance epochs after the first second.
    epoch_t = stack["epoch_t"][0]
    use = epoch_t >= 1.0
    anees_t = stack["nees"].mean(axis=0)[use]
    band = nis_band(m, 3)
    res["anees"] = {name: {"mean_over_time": float(anees_t[:, b].mean()), "band_95_per_epoch": band,
                           "fraction_of_epochs_inside": float(np.mean((anees_t[:, b] >= band[0])
                                                                      & (anees_t[:, b] <= band[1])))}
                    for b, name in enumerate(("position", "velocity", "attitude"))}
    state = cfg.error_state(arr.n)
    sn, err, sig = (state.unpack_sensors(stack[k]) for k in ("sensor_norm", "sensor_err", "sensor_sigma"))
    res["sensor_errors"] = {name: {"rms_error_over_sigma": float(np.sqrt(np.mean(sn[name] ** 2))),
                                   "rms_error": float(np.sqrt(np.mean(err[name] ** 2))),
                                   "mean_sigma": float(np.mean(sig[name])), "prior_sigma": cfg.sensor_sigma(name)}
                            for name in state.blocks}
    rel_ekf = rms_norm(stack["release_ekf_end"][:, 0:3])
    rel_open = rms_norm(stack["release_open_end"][:, 0:3])
    res["release"] = {"window_s": setup.duration - setup.release,
                      "ekf_position_error_growth_m": float(rel_ekf),
                      "ekf_position_error_at_end_m": float(rms_norm(stack["release_ekf_abs_end"][:, 0:3])),
                      "openloop_from_truth_position_error_m": float(rel_open),
                      "ratio_ekf_over_openloop": float(rel_ekf / rel_open),
                      "ekf_attitude_error_growth_rad": float(rms_norm(stack["release_ekf_end"][:, 6:9])),
                      "openloop_attitude_error_rad": float(rms_norm(stack["release_open_end"][:, 6:9]))}
    statuses = list(stack["health"])
    problems = [name for row in stack["health_problems"] for name in str(row).split(",") if name]
    res["health"] = {"runs": {s: statuses.count(s) for s in ("ok", "warning", "failed")},
                     "fraction_ok": statuses.count("ok") / m,
                     "checks_not_ok": {name: problems.count(name) for name in sorted(set(problems))}}
    res["innovations"] = {"position_mean_nis": float(np.mean(stack["pos_nis"])), "position_dim": 3,
                          "centripetal_mean_nis": float(np.mean(stack["cnis"])), "centripetal_dim": 5}
    figure_data = FigureData(_figure_curves(truth.t, stack), epoch_t[use], anees_t, band, m, setup.release, d)
    ekf = rmse["ekf"]
    step(f"position RMSE 3-D: open loop {rmse['open']['position_m']:.0f} m, EKF {ekf['position_m']:.2f} m "
         f"(x, y, z {', '.join(f'{v:.2f}' for v in ekf['position_per_axis_m'])}), "
         f"smoother {rmse['smooth']['position_m']:.2f} m")
    step("ANEES, band [{:.2f}, {:.2f}]: ".format(*band) + ", ".join(
        f"{name} {a['mean_over_time']:.2f} ({100 * a['fraction_of_epochs_inside']:.0f} % of epochs inside)"
        for name, a in res["anees"].items()))
    step(f"health: {res['health']['runs']['ok']} of {m} runs ok" + "".join(
        f", {name} not ok in {count}" for name, count in res["health"]["checks_not_ok"].items()))
    step(f"release test: EKF/open-loop error growth {res['release']['ratio_ekf_over_openloop']:.3f} (≤ 0.2 required)")
    return res, figure_data


def _figure_curves(t: np.ndarray, stack: dict) -> dict[str, np.ndarray]:
    """The curves of the figures at every FIGURE_STEP-th sample of the times ``t`` (T,), from the runs' results
    ``stack`` (each key stacked over the runs): ``t``; RMS over the runs of the 3-D error of each block (position,
    velocity, attitude) by estimator (``open``, ``ekf``, ``smooth``; (T', 3)) and of the EKF's σ (``sigma_ekf``);
    RMS over the runs of the position error growth after the release (``release_ekf``, ``release_open``; (T'',))."""
    curves = {"t": t[::FIGURE_STEP], "sigma_ekf": np.sqrt(np.mean(stack["sigma_ekf_sq"], axis=0))}
    for name in ("open", "ekf", "smooth"):
        curves[name] = np.sqrt(np.mean(stack[f"{name}_sq_curve"], axis=0))
    for name in ("ekf", "open"):
        curves[f"release_{name}"] = np.sqrt(np.mean(stack[f"release_{name}_position_sq"], axis=0))
    return curves


@dataclass(frozen=True)
class FigureData:
    """What the figures of one array's campaign plot: ``curves`` (:func:`_figure_curves`), the ANEES (E, 3) at the
    epochs ``epoch_t`` (E,) after the first second with its 95 % ``band``, the number of runs, the release time (s)
    and the array's lever arm ``d`` (m)."""

    curves: dict[str, np.ndarray]
    epoch_t: np.ndarray
    anees: np.ndarray
    band: tuple[float, float]
    runs: int
    release: float
    d: str

    @property
    def what(self) -> str:
        """The campaign, in the figures' titles."""
        return f"{self.runs} Monte Carlo runs, paper10 with d = {self.d} m"


def _draw(name: str, data: FigureData) -> bytes:
    """The PNG of the figure ``name`` (of FIGURES) of ``data`` (a task of the campaign)."""
    from gfnav.plots import figure_bytes

    return figure_bytes(FIGURES[name](data))


def _rmse_figure(data: FigureData):
    from gfnav.plots import COLORS, UNITS, figure_legend, log_floor, new_figure

    t = data.curves["t"]
    fig, axes = new_figure(1, 3, (15.0, 4.8), f"RMS navigation error over {data.what}")
    for b, (ax, block) in enumerate(zip(axes[0], BLOCKS)):
        unit = UNITS[block]
        for name, label in (("open", "open loop"), ("ekf", "EKF"), ("smooth", "smoother")):
            ax.semilogy(t, unit.factor * data.curves[name][:, b], color=COLORS[label], label=f"{label} RMSE",
                        nonpositive="mask")
        ax.semilogy(t, unit.factor * data.curves["sigma_ekf"][:, b], color=COLORS["sigma"], ls="--",
                    label="EKF's own σ (RMS over runs, 3-D)", nonpositive="mask")
        ax.set(title=f"{block} (3-D norm)", xlabel=UNITS["time"].axis(), ylabel=unit.axis(f"RMSE of {block}"))
        log_floor(ax, 6.0)
    figure_legend(fig, ncols=4)
    return fig


def _anees_figure(data: FigureData):
    from gfnav.plots import COLORS, UNITS, figure_legend, new_figure

    fig, axes = new_figure(1, 3, (15.0, 4.4), f"Filter consistency: ANEES over {data.what}", sharey=True)
    for b, (ax, block) in enumerate(zip(axes[0], BLOCKS)):
        ax.axhspan(*data.band, color=COLORS["sensors"], alpha=0.2, lw=0,
                   label=f"95 % band of a consistent filter (mean of {data.runs} χ²₃ values)")
        ax.axhline(3, color=COLORS["reference"], ls="--", lw=0.8, label="expected value 3 (3 degrees of freedom)")
        ax.plot(data.epoch_t, data.anees[:, b], color=COLORS["EKF"], lw=0.7,
                label="EKF ANEES (mean NEES over the runs)")
        ax.set(title=f"{block} error", xlabel=UNITS["time"].axis(), ylim=(0, None))
    axes[0, 0].set_ylabel(UNITS["ratio"].axis("ANEES"))
    figure_legend(fig, ncols=3)
    return fig


def _release_figure(data: FigureData):
    from gfnav.plots import COLORS, UNITS, figure_legend, log_floor, new_figure

    fig, axes = new_figure(1, 1, (8.0, 5.0), f"After the fixes stop at {data.release:g} s: position error growth "
                           f"({data.what})")
    ax = axes[0, 0]
    tr = data.curves["t"][: len(data.curves["release_open"])]
    ax.semilogy(tr, data.curves["release_open"], color=COLORS["open loop"],
                label="open loop from the true state, uncorrected sensors", nonpositive="mask")
    ax.semilogy(tr, data.curves["release_ekf"], color=COLORS["EKF"],
                label="EKF without fixes (its sensor-error estimates)", nonpositive="mask")
    ax.set(title="RMS over the runs of the growth since the release", xlabel=UNITS["time"].axis("time since release"),
           ylabel=UNITS["position"].axis("position error growth"))
    log_floor(ax, 6.0)
    figure_legend(fig, ncols=2)
    return fig


#: The figures of each array, by file name prefix (``<name>_d<d>.png``).
FIGURES = {"rmse": _rmse_figure, "anees": _anees_figure, "release": _release_figure}
