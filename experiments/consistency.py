"""Experiment ``consistency``: is the EKF consistent when it is told the truth?  (issue 9's acceptance campaign)

For each array of ARRAYS and each motion of MOTIONS, ``runs`` Monte Carlo runs in which the filter's
configuration *is* the simulation's error statistics: the shipped filter file, whose priors are the
distributions the sensor errors are drawn from (bias σ 0.03 m/s², misalignment σ 1.5 mrad per angle,
scale-factor σ 10⁻³, noise 5·10⁻⁴ (m/s²)/√Hz, no random walk: the simulated sensors have none), the initial
state drawn from the filter's initial prior around the truth, and the PSD of the angular-acceleration states
from the motion class by the documented rule q_j = τ_c·E[ω̈²] (:func:`motion_class_settings`).  1 kHz, position fixes
at 1 Hz with σ 1 m, NED gravity.

Reported per case (``results.json`` → ``cases`` → ``"<array> d=<d> <motion>"``): the ANEES over time of
position, velocity, attitude and rate (3 dof each, covariance epochs after the first second) with the 95 %
band of the mean of ``runs`` χ²₃ values and the fraction of epochs inside it; the RMS of error/σ per
navigation axis of position and velocity (where an excess sits: the vertical channel is the best determined
one); the RMS over runs and sensors of the final sensor-error estimation error over the filter's σ per block;
position RMSE; the health verdicts, and the *silent failures*: runs whose time-mean NEES of some block
exceeds ``health.nis_fail_ratio`` × 3 (σ too small by √3 or more) while their health says ok.
``criterion_for_a_consistent_filter``: how often the 90 %-of-epochs criterion fails for a filter that is
consistent by construction (:func:`consistent_filter_fractions`; the ANEES of nearby epochs are strongly
correlated, so the fraction varies from campaign to campaign whatever the number of runs).  Figures
``anees_<array>_d<d>.png`` (motions in rows, blocks in columns).

Then the slow motion once more with the statistics of a calibrated array (:data:`CALIBRATED`, priors and
draws alike) on :data:`CALIBRATED_ARRAYS` (``"<array> d=<d> slow calibrated"``, figure
``anees_slow_calibrated.png``).

``fast``: 6 runs of 20 s of the manoeuvre on paper10 d = 0.2 m only.  Run k of a case of seed s draws from
``run_rng(s, k)`` (:mod:`gfnav.experiments.campaign`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.experiments.ekf_vs_openloop import RATE, block_nees, position_fixes
from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START
from gfnav.filter.config import FilterConfig, load_filter_config
from gfnav.filter.health import assess
from gfnav.filter.kalman import nis_band
from gfnav.filter.measurements import AidingSeries
from gfnav.filter.model import true_sensor_errors
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.geometry import SensorArray, builtin_array
from gfnav.io import write_json
from gfnav.motion import Harmonic, HarmonicMotion
from gfnav.progress import step
from gfnav.rotation import quat_from_rotvec, quat_multiply
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate_outputs, simulate_truth
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState, Kinematics

#: Correlation time τ_c (s) of the rule q_j = τ_c·E[ω̈²] for the angular-acceleration states.
CORRELATION_TIME = 0.5
#: (array, lever arm d in m) of the campaign.
ARRAYS = (("paper10", 0.1), ("paper10", 0.2), ("triad12", 0.1))
#: The motion classes: the experiment's manoeuvre, every rate through zero many times, a slow motion.
MOTIONS = {
    "manoeuvre": MANOEUVRE,
    "through_zero": HarmonicMotion(
        rate=Harmonic(np.zeros(3), np.array([1.5, 1.2, 1.0]), np.array([0.13, 0.17, 0.23]), np.array([0.5, 1.5, 2.5])),
        nav_acceleration=MANOEUVRE.nav_acceleration),
    "slow": HarmonicMotion(
        rate=Harmonic(np.zeros(3), np.full(3, 0.15), np.array([0.05, 0.07, 0.11]), np.array([0.5, 1.5, 2.5])),
        nav_acceleration=MANOEUVRE.nav_acceleration),
}
BLOCKS = ("position", "velocity", "attitude", "rate")
#: The statistics of a calibrated array (bias m/s², misalignment rad, scale), priors and draws alike: the slow
#: motion once more with them (with the shipped, uncalibrated statistics it is beyond the filter).
CALIBRATED = {"sensors_bias_sigma": 1e-3, "sensors_misalignment_sigma": 1e-4, "sensors_scale_sigma": 1e-4}
#: The arrays of that extra case, and the seed of its first (array a: CALIBRATED_SEED + a).
CALIBRATED_ARRAYS = (("paper10", 0.2), ("triad12", 0.1))
CALIBRATED_SEED = 20262221


@dataclass(frozen=True)
class Setup:
    """Sizes of the campaign."""

    runs: int
    duration: float
    arrays: tuple
    motions: tuple
    calibrated: tuple = ()  # arrays of the slow motion with CALIBRATED statistics


@dataclass(frozen=True)
class RunContext:
    """What every filter run of one case shares (here and in the oracle); run k draws from ``run_rng(seed, k)``."""

    arr: SensorArray
    truth: Kinematics
    cfg: FilterConfig
    duration: float
    seed: int


def _mean_square_derivative(motion: HarmonicMotion, order: int, axes: tuple[int, ...]) -> float:
    """E[(dⁿω/dtⁿ)²] of a harmonic rate c + A sin(2πft + φ), A²(2πf)²ⁿ/2, the largest over the components ``axes``
    (0 when there are none)."""
    rate = motion.rate
    values = np.asarray(rate.amplitude) ** 2 * (2 * np.pi * np.asarray(rate.frequency)) ** (2 * order) / 2
    return float(max((values[a] for a in axes), default=0.0))


def motion_class_settings(motion: HarmonicMotion, axes: tuple[int, ...]) -> dict:
    """The filter settings the motion class gives for the unsensed components ``axes``: the jerk PSD
    q_j = τ_c·E[ω̈²] (rad²/s⁵) and the prior σ of the angular-acceleration states, √E[ω̇²] (rad/s²)."""
    if not axes:
        return {}
    return {"motion_unobserved_angular_jerk_psd": CORRELATION_TIME * _mean_square_derivative(motion, 2, axes),
            "initial_angular_accel_sigma": np.sqrt(_mean_square_derivative(motion, 1, axes))}


def unsensed_components(solver: ArraySolver) -> tuple[int, ...]:
    """The rate components whose ω̇ the array cannot sense (paper10: (0,))."""
    return tuple(int(c) for c in np.flatnonzero(~solver.observable[0:3]))


def case_config(solver: ArraySolver, motion_name: str, sensors: dict | None = None) -> FilterConfig:
    """The filter of a case: the shipped defaults with the motion class's settings (:func:`motion_class_settings`)
    and ``sensors`` (FilterConfig fields, e.g. :data:`CALIBRATED`) replacing the sensor statistics."""
    return replace(load_filter_config(), **motion_class_settings(MOTIONS[motion_name], unsensed_components(solver)),
                   **(sensors or {}))


def drawn_errors(n: int, cfg: FilterConfig, rng: np.random.Generator) -> SensorErrors:
    """Sensor errors drawn from the filter's own priors (the 'told the truth' case)."""
    return SensorErrors.none(n).with_values(
        bias=rng.normal(0, cfg.sensors_bias_sigma, n), misalignment=rng.normal(0, cfg.sensors_misalignment_sigma,
                                                                                (n, 2)),
        scale=rng.normal(0, cfg.sensors_scale_sigma, n), noise_density=np.full(n, cfg.sensors_noise_density))


def drawn_initial_state(truth_init: InitialState, cfg: FilterConfig, rng: np.random.Generator) -> InitialState:
    """The true initial state with errors drawn from the filter's initial prior (q̂ = exp(φ) ⊗ q)."""
    phi = rng.normal(0, cfg.initial_attitude_sigma, 3)
    return replace(truth_init, position=truth_init.position + rng.normal(0, cfg.initial_position_sigma, 3),
                   velocity=truth_init.velocity + rng.normal(0, cfg.initial_velocity_sigma, 3),
                   attitude=quat_multiply(quat_from_rotvec(phi), truth_init.attitude),
                   angular_rate=truth_init.angular_rate + rng.normal(0, cfg.initial_rate_sigma, 3))


def _run_task(ctx: RunContext, k: int) -> dict:
    """Run ``k`` of a case (a Dask task)."""
    return _one_run(ctx.arr, ctx.truth, ctx.cfg, run_rng(ctx.seed, k), ctx.duration)


@dataclass(frozen=True)
class RunDraws:
    """What run k of a case draws from its stream: the sensor errors, the outputs (T, N), the initial state and
    the position fixes."""

    errors: SensorErrors
    outputs: np.ndarray
    init: InitialState
    fixes: AidingSeries


def draw_run(arr: SensorArray, truth: Kinematics, cfg: FilterConfig, rng: np.random.Generator,
             duration: float) -> RunDraws:
    """The draws of one run, in the campaign's order (sensor errors, outputs, initial state, fixes)."""
    errs = drawn_errors(arr.n, cfg, rng)
    y, _ = simulate_outputs(arr, errs, truth, RATE, rng)
    init = drawn_initial_state(truth.initial_state(GRAVITY), cfg, rng)
    return RunDraws(errs, y, init, position_fixes(truth, rng, duration))


def epoch_errors(res, truth: Kinematics) -> np.ndarray:
    """Errors (K, 12) of position, velocity, attitude and rate at the covariance epochs of a filter result."""
    err = navigation_errors(res.trajectory, truth)
    return np.column_stack([err, res.trajectory.angular_rate - truth.angular_rate])[res.epoch_index]


def _one_run(arr, truth, cfg: FilterConfig, rng: np.random.Generator, duration: float) -> dict:
    draws = draw_run(arr, truth, cfg, rng, duration)
    res = run_filter(ArraySolver(arr), truth.t, draws.outputs, draws.init, cfg, [draws.fixes])
    k = res.epoch_index
    err = epoch_errors(res, truth)
    nees = block_nees(err, res.epoch_cov)
    health = assess(res, cfg.health_limits())
    use = truth.t[k] >= 1.0
    z_sq = err[use, 0:6] ** 2 / np.einsum("kii->ki", res.epoch_cov[use, 0:6, 0:6])  # per axis (error/σ)²
    return {"nees": nees, "epoch_t": truth.t[k], "health": health.status, "axis_z_sq": z_sq.mean(axis=0),
            "problems": ",".join(c.name for c in health.problems()),
            "sensor_norm": ((res.sensor_estimates[-1] - true_sensor_errors(draws.errors, res.state))
                            / res.sensor_sigma[-1]),
            "position_sq": np.sum(navigation_errors(res.trajectory, truth)[:, 0:3] ** 2, axis=1)}


def _case(arr, motion_name: str, setup: Setup, seed: int, campaign: Campaign, group: str,
          sensors: dict | None = None) -> dict:
    """One case (its runs kept as ``group``): ``sensors`` (FilterConfig fields) replaces the shipped sensor
    statistics, priors and draws alike."""
    motion = MOTIONS[motion_name]
    solver = ArraySolver(arr)
    unsensed = unsensed_components(solver)
    cfg = case_config(solver, motion_name, sensors)
    truth = simulate_truth(motion, START, setup.duration, RATE)
    runs = campaign.map(_run_task, RunContext(arr, truth, cfg, setup.duration, seed), setup.runs, group,
                        "Monte Carlo run")
    stack = {key: np.stack([r[key] for r in runs]) for key in runs[0]}
    use = stack["epoch_t"][0] >= 1.0
    anees = stack["nees"].mean(axis=0)[use]
    band = nis_band(setup.runs, 3)
    inside = (anees >= band[0]) & (anees <= band[1])
    state = cfg.error_state(arr.n)
    norm = state.unpack_sensors(stack["sensor_norm"])
    statuses = list(stack["health"])
    problems = [p for row in stack["problems"] for p in str(row).split(",") if p]
    run_nees = stack["nees"][:, use].mean(axis=1)  # (runs, 4): each run's time-mean NEES per block
    overconfident = np.any(run_nees > cfg.health_nis_fail_ratio * 3, axis=1)
    return {
        "motion_class_settings": motion_class_settings(motion, unsensed),
        "anees": {b: {"mean_over_time": float(anees[:, i].mean()), "fraction_of_epochs_inside": float(inside[:, i]
                                                                                                     .mean())}
                  for i, b in enumerate(BLOCKS)},
        "band_95": band,
        "sensor_error_over_sigma_rms": {b: float(np.sqrt(np.mean(norm[b] ** 2))) for b in state.blocks},
        "position_rmse_m": float(np.sqrt(np.mean(stack["position_sq"]))),
        "error_over_sigma_rms_per_axis": {  # navigation axes (N, E, D in NED): where an excess sits
            block: np.sqrt(stack["axis_z_sq"][:, 3 * b:3 * b + 3].mean(axis=0)).round(3).tolist()
            for b, block in enumerate(("position", "velocity"))},
        "health": {s: statuses.count(s) for s in ("ok", "warning", "failed")},
        "checks_not_ok": {p: problems.count(p) for p in sorted(set(problems))},
        "runs_overconfident": int(overconfident.sum()),
        "silent_failures": int(np.sum(overconfident & (stack["health"] == "ok"))),
        "runs": [{"health": str(h), "time_mean_nees": dict(zip(BLOCKS, np.round(v, 3).tolist()))}
                 for h, v in zip(stack["health"], run_nees)],
        "_series": (stack["epoch_t"][0][use], anees),
    }


def consistent_filter_fractions(runs: int, duration: float, campaigns: int, rng: np.random.Generator) -> np.ndarray:
    """What the 90 %-of-epochs criterion asks of a filter that is consistent by construction: per campaign (C,),
    the fraction of 10 ms epochs (after 1 s) whose ANEES over ``runs`` runs lies in the 95 % band, for the exact
    Kalman filter of a linear model with this experiment's time structure (per axis position, velocity and a
    constant accelerometer bias of σ 0.03 m/s², white acceleration noise of PSD 2·10⁻⁴ m²/s³, a position fix of
    σ 1 m every second; three independent axes give the 3 degrees of freedom)."""
    dt, every = 0.01, 100
    steps, n = int(round(duration / dt)), campaigns * runs * 3
    trans = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q = 2e-4 * np.array([[dt**3 / 3, dt**2 / 2, 0.0], [dt**2 / 2, dt, 0.0], [0.0, 0.0, 0.0]])
    noise = np.linalg.cholesky(q + 1e-18 * np.eye(3))
    p = np.diag([0.01**2, 0.01**2, 0.03**2])
    x, x_hat = np.sqrt(np.diag(p))[:, None] * rng.normal(size=(3, n)), np.zeros((3, n))
    anees = np.empty((steps, campaigns))
    for k in range(steps):
        x, x_hat, p = trans @ x + noise @ rng.normal(size=(3, n)), trans @ x_hat, trans @ p @ trans.T + q
        if (k + 1) % every == 0:
            gain = p[:, 0] / (p[0, 0] + 1.0)
            x_hat += np.outer(gain, x[0] + rng.normal(size=n) - x_hat[0])
            p = p - np.outer(gain, p[0])
        anees[k] = (((x_hat[0] - x[0]) ** 2) / p[0, 0]).reshape(campaigns, runs, 3).sum(axis=2).mean(axis=1)
    lo, hi = nis_band(runs, 3)
    return np.mean((anees[every:] >= lo) & (anees[every:] <= hi), axis=0)


def acceptance(case: dict) -> bool:
    """Issue 9's 'told the truth' criterion: every block's time-mean ANEES inside the 95 % band with ≥ 90 % of the
    epochs inside, and the RMS of each final sensor error over σ in [0.85, 1.2]."""
    lo, hi = case["band_95"]
    nav = all(lo <= a["mean_over_time"] <= hi and a["fraction_of_epochs_inside"] >= 0.9
              for a in case["anees"].values())
    return nav and all(0.85 <= v <= 1.2 for v in case["sensor_error_over_sigma_rms"].values())


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the campaign (its runs as the ``campaign``'s tasks); writes results.json and one ANEES figure per array;
    returns the results."""
    setup = (Setup(6, 20.0, (("paper10", 0.2),), ("manoeuvre",)) if fast else
             Setup(30, 60.0, ARRAYS, tuple(MOTIONS), CALIBRATED_ARRAYS))
    setup = replace(setup, runs=campaign.size(setup.runs))
    start = time.monotonic()
    out_dir = Path(out_dir)
    res: dict = {"setup": {"runs": setup.runs, "duration_s": setup.duration, "sample_rate_hz": RATE,
                           "fix_rate_hz": 1.0, "correlation_time_s": CORRELATION_TIME,
                           "filter": "shipped defaults (the slow calibrated cases: CALIBRATED sensor statistics); "
                                     "paper10's angular-acceleration states from the motion class",
                           "calibrated": CALIBRATED},
                 "cases": {}}
    band = nis_band(setup.runs, 3)
    for a, (name, d) in enumerate(setup.arrays):
        series = {motion: _run_case(res, f"{name} d={d:g} {motion}", builtin_array(name, d), motion, setup,
                                    20261221 + 100 * a + m, campaign) for m, motion in enumerate(setup.motions)}
        _figure(out_dir / f"anees_{name}_d{d:g}.png", f"{name}, d = {d:g} m", series, band, setup)
    series = {f"{name} d = {d:g} m, slow": _run_case(res, f"{name} d={d:g} slow calibrated", builtin_array(name, d),
                                                      "slow", setup, CALIBRATED_SEED + a, campaign, CALIBRATED)
              for a, (name, d) in enumerate(setup.calibrated)}
    if series:
        _figure(out_dir / "anees_slow_calibrated.png", "calibrated sensors", series, band, setup)
    fractions = consistent_filter_fractions(setup.runs, setup.duration, 40 if fast else 400,
                                            np.random.default_rng(20261222))
    res["criterion_for_a_consistent_filter"] = {
        "campaigns": len(fractions), "mean_fraction_of_epochs_inside": float(fractions.mean()),
        "fraction_10th_percentile": float(np.percentile(fractions, 10)),
        "probability_below_0.9": float(np.mean(fractions < 0.9))}
    step("consistency: a consistent linear filter of the same time structure has {:.0f} % of its epochs inside on "
         "average and fewer than 90 % in {:.0f} % of campaigns".format(
             100 * fractions.mean(), 100 * res["criterion_for_a_consistent_filter"]["probability_below_0.9"]))
    res["run_time_s"] = time.monotonic() - start
    write_json(out_dir / "results.json", res)
    step(f"consistency: results.json and figures ({res['run_time_s']:.0f} s)")
    return res


def _run_case(res: dict, key: str, arr, motion: str, setup: Setup, seed: int, campaign: Campaign,
              sensors: dict | None = None) -> tuple:
    """Run one case into ``res["cases"][key]`` (with its acceptance), say so; returns its ANEES series (t, (K, 4))."""
    step(f"consistency: {key}")
    case = _case(arr, motion, setup, seed, campaign, key.replace(" ", "-"), sensors)
    series = case.pop("_series")
    case["accepted"] = acceptance(case)
    res["cases"][key] = case
    step(_summary_line(case))
    return series


def _summary_line(case: dict) -> str:
    anees = ", ".join(f"{b} {a['mean_over_time']:.2f} ({100 * a['fraction_of_epochs_inside']:.0f} %)"
                      for b, a in case["anees"].items())
    sensors = ", ".join(f"{b} {v:.2f}" for b, v in case["sensor_error_over_sigma_rms"].items())
    return (f"  ANEES (band [{case['band_95'][0]:.2f}, {case['band_95'][1]:.2f}]): {anees}; error/σ: {sensors}; "
            f"RMSE {case['position_rmse_m']:.2f} m; health ok {case['health']['ok']}, "
            f"overconfident runs {case['runs_overconfident']} (silent {case['silent_failures']}); "
            f"{'meets' if case['accepted'] else 'FAILS'} the criterion")


def _figure(path: Path, what: str, series: dict, band, setup: Setup) -> None:
    from gfnav.plots import COLORS, UNITS, figure_legend, new_figure, save_figure

    fig, axes = new_figure(len(series), 4, (16.0, 3.2 * len(series) + 1.0),
                           f"Told the truth: ANEES over {setup.runs} runs, {what}", sharey=True)
    for r, (motion, (t, anees)) in enumerate(series.items()):
        for b, block in enumerate(BLOCKS):
            ax = axes[r, b]
            ax.axhspan(*band, color=COLORS["sensors"], alpha=0.2, lw=0,
                       label=f"95 % band of a consistent filter (mean of {setup.runs} χ²₃ values)")
            ax.axhline(3, color=COLORS["reference"], ls="--", lw=0.8, label="expected value 3")
            ax.plot(t, anees[:, b], color=COLORS["EKF"], lw=0.7, label="EKF ANEES (mean NEES over the runs)")
            ax.set(title=f"{motion}: {block} error", xlabel=UNITS["time"].axis(), ylim=(0, 3 * band[1]))
        axes[r, 0].set_ylabel(UNITS["ratio"].axis("ANEES"))
    figure_legend(fig, ncols=3)
    save_figure(fig, path)
