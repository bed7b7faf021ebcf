"""Experiment ``mimu4444``: the real MIMU4444 logs, imported, calibrated without a table, navigated (issue 12).

Data: ``--data`` (default ``../shared/data/mimu4444-bcd``), experiments ``exp_1`` … ``exp_5`` (``exp_6`` … ``exp_9``
are held out and never read). Each log is about 20 poses at rest, then about 100 s of hand-spun motion (the data
README). Per experiment:

1. **Import** (:mod:`gfnav.importers`, board ``mimu4444-corners``) and the poses at rest
   (:mod:`gfnav.static_intervals`).
2. **Static calibration** (:func:`gfnav.calibration.static.calibrate_static`, bias, scale and axis of the 24
   accelerometers, gravity magnitude :data:`GRAVITY_MAGNITUDE`, the MPU-9150 error budget :data:`BUDGET`) on the
   first two thirds of the poses; on the remaining third, before and after: the RMS residual of each sensor against
   the common specific force solved from all 24, and the spread of the solved |f| around G, on per-pose means
   (:mod:`gfnav.calibration.rest_agreement`).
3. **Noise** (``gfnav noise`` on the log): the white-noise density of each sensor; its ``filter_noise.toml`` is the
   navigation's filter file.
4. **Rate from the accelerometers alone** in the hand-spun phase (from the end of the last rest, where ω = 0): the
   open loop of the calibrated array against the mean of the 8 gyroscopes (array frame) where no gyroscope axis is
   at its range, with the single-sample Cramér–Rao bound of this array at the gyroscopes' rates and the measured
   noise (:func:`gfnav.error_analysis.rate_cramer_rao`) beside it.
5. **ω̇ across the moves** (whatever the filter): from the end of each rest, the integral of the ω̇ solved from the
   outputs against the gyroscopes' rate, with ω̇ from the 12-term least squares and from the outputs less the
   quadratic terms of the gyroscopes' own rate (the best a rate state could give).
6. **The aided EKF** (``gfnav navigate`` with the calibration, the noise file and zero-velocity and zero-rate
   updates at the detected rests) over the pose phase: for each move between two rests its duration, the
   estimated displacement with its σ, and the first zero-velocity update after it — its innovation is the
   velocity error the move left, measured, so its NIS (3 degrees of freedom) checks the filter's velocity σ on real
   data. The open loop is reported beside it: restarted at rest before each move (velocity zero, the EKF's attitude),
   its velocity at the next rest is its error.

Across the experiments: the spread of every calibration parameter (standard deviation over the five) against its
median σ (the spread includes real drift between recordings). ``results.json`` and figures
``mimu4444_calibration.png``, ``mimu4444_rate.png`` (the first experiment), and per experiment the navigate run's
standard error and summary (``exp_N_navigate.log``, ``exp_N_navigate_summary.json``). ``fast``: ``exp_1`` only,
the EKF over its first :data:`FAST_POSES` rests.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from gfnav import importers, io
from gfnav.calibration.calfile import apply_calibration, write_calibration
from gfnav.calibration.report import to_calibration
from gfnav.calibration.rest_agreement import rest_agreement
from gfnav.calibration.static import calibrate_static
from gfnav.calibration.static_command import static_summary
from gfnav.error_analysis import rate_cramer_rao
from gfnav.exceptions import InputError
from gfnav.geometry import array_to_dict, design_matrix, kinematic_vector
from gfnav.importers.boards import BOARDS
from gfnav.importers.stream import ImportedLog
from gfnav.progress import step
from gfnav.rotation import quat_from_two_vectors
from gfnav.sensor_model import tangent_basis
from gfnav.solvers import ArraySolver, integrate_trapezoid
from gfnav.state import InitialState
from gfnav.static_intervals import StaticIntervals, find_static_intervals

#: Experiments for development and tests; exp_6 … exp_9 are held out (data README) and never read here.
DEVELOPMENT = ("exp_1", "exp_2", "exp_3", "exp_4", "exp_5")
DEFAULT_DATA = Path("../shared/data/mimu4444-bcd")
BOARD = BOARDS["mimu4444-corners"]
#: Local gravity magnitude in Stockholm, where the logs were recorded (data README), m/s².
GRAVITY_MAGNITUDE = 9.818
#: MPU-9150 error budget before calibration, 1σ (bias m/s², scale, axis rad, position m): the consumer-grade
#: sensors are off by 0.06–0.58 m/s² (issue 12); the table-grade default would refuse them.
BUDGET = {"bias": 0.5, "scale": 0.03, "axis": 0.05, "position": 0.001}
CALIBRATION_SHARE = 2 / 3
FAST_POSES = 3
ZOOM = (20.0, 23.0)  # s after the last rest: the window of the rate figure's top panel
PARAMETERS = ("bias", "scale", "alpha", "beta")


def read_log(data: Path, name: str) -> ImportedLog:
    """One experiment's log, imported (board ``mimu4444-corners``)."""
    if name not in DEVELOPMENT:
        raise InputError(f"{name} is not one of the development experiments {', '.join(DEVELOPMENT)}")
    return importers.read_log(data / name / "data.bin", "openshoe", BOARD.name)


def subset(intervals: StaticIntervals, poses: slice) -> StaticIntervals:
    """The rests ``poses`` of ``intervals``."""
    return StaticIntervals(intervals.start[poses], intervals.stop[poses], intervals.noise_sigma)


def calibration_part(array, log: ImportedLog, rests: StaticIntervals) -> tuple[dict, object]:
    """Calibrate on the first two thirds of the rests; the agreement of the other third before and after."""
    n_cal = int(round(CALIBRATION_SHARE * rests.count))
    fitting, held_out = subset(rests, slice(0, n_cal)), subset(rests, slice(n_cal, None))
    fit = calibrate_static(array, log.t, log.accel, fitting, GRAVITY_MAGNITUDE, budget=BUDGET)
    cal = to_calibration(fit.result, static_summary(log.t, fit, GRAVITY_MAGNITUDE))
    means = held_out.means(log.accel)
    before = rest_agreement(array, means, GRAVITY_MAGNITUDE)
    after = rest_agreement(array, means, GRAVITY_MAGNITUDE, cal)
    result = {
        "poses": rests.count, "poses_fitted": n_cal, "poses_held_out": held_out.count, "chi2_per_dof": fit.chi2_dof,
        "held_out": {stage: {"residual_rms_mps2": dict(zip(array.ids, a.residual_rms.tolist())),
                             "median_residual_mps2": a.median_residual, "magnitude_spread_mps2": a.magnitude_spread}
                     for stage, a in (("before", before), ("after", after))},
        "parameters": parameter_table(array, cal),
    }
    return result, cal


def parameter_table(array, cal) -> dict:
    """Per sensor: bias (m/s²), scale, the axis tilt α, β (rad, along the nominal axis's tangent basis) and σ."""
    u1, u2 = tangent_basis(array.axes)
    alpha, beta = np.sum(cal.axis * u1, axis=1), np.sum(cal.axis * u2, axis=1)
    return {sid: {"bias": float(cal.bias[k]), "bias_sigma": float(cal.bias_sigma[k]), "scale": float(cal.scale[k]),
                  "scale_sigma": float(cal.scale_sigma[k]), "alpha": float(alpha[k]), "beta": float(beta[k]),
                  "alpha_sigma": float(cal.axis_sigma[k]), "beta_sigma": float(cal.axis_sigma[k])}
            for k, sid in enumerate(array.ids)}


def _gfnav(*argv: str, log: Path | None = None) -> int:
    """Run a gfnav command in this process (as a user would run it), its exit code; with ``log`` its standard error
    goes to that file instead of the console."""
    import contextlib

    from gfnav.cli import main

    if log is None:
        return main([str(a) for a in argv])
    with log.open("w") as handle, contextlib.redirect_stderr(handle):
        return main([str(a) for a in argv])


def noise_part(work: Path) -> dict:
    """``gfnav noise`` on the imported log: the densities (m/s²)/√Hz per sensor and the filter file."""
    code = _gfnav("noise", "--array", work / "array.toml", "--accel", work / "accel.csv", "--out", work / "noise",
                  log=work / "noise.log")
    if code:
        raise RuntimeError(f"gfnav noise ended with exit code {code}")
    noise = json.loads((work / "noise" / "noise.json").read_text())
    return {"filter_noise_density": {sid: v["filter_noise_density"] for sid, v in noise["sensors"].items()},
            "white_density": {sid: v["white_density"] for sid, v in noise["sensors"].items()},
            "summary": noise["summary"]}


def spin_phase(log: ImportedLog, rests: StaticIntervals) -> slice:
    """The hand-spun phase: from the last sample of the last rest (ω = 0 there) to the end of the log."""
    return slice(int(rests.stop[-1]) - 1, len(log.t))


def gyro_rate(log: ImportedLog) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the gyroscopes in the array frame (T, 3) rad/s, and (T,) where no gyroscope axis is at its range."""
    per_imu = log.gyro.reshape(len(log.t), BOARD.imus, 3)
    in_array = np.einsum("kij,tkj->tki", BOARD.imu_axes, per_imu)
    limit = BOARD.gyro_range_dps * np.pi / 180.0 * (1 - 1e-3)
    return in_array.mean(axis=1), np.all(np.abs(per_imu) < limit, axis=(1, 2))


def rate_part(array, cal, log: ImportedLog, rests: StaticIntervals, noise_sigma: np.ndarray) -> tuple[dict, dict]:
    """The rate from the calibrated accelerometers alone (open loop) against the gyroscopes in the spun phase, with
    the single-sample Cramér–Rao bound; and the series for the figure."""
    spin = spin_phase(log, rests)
    calibrated, correct = apply_calibration(array, cal)
    solver = ArraySolver(calibrated, nominal=array, noise_std=noise_sigma, method="least-squares")
    t = log.t[spin]
    accel_rate = solver.solve(t, correct(log.accel[spin]), np.zeros(3)).angular_rate
    gyro, unsaturated = (x[spin] for x in gyro_rate(log))
    bound = rate_cramer_rao(calibrated, gyro, noise_sigma)
    error = accel_rate - gyro
    ok = unsaturated
    speed = np.linalg.norm(gyro, axis=1)
    # Which kinematic terms fail: the solver's terms against the same terms from the gyroscopes (ω̇ by central
    # differences), beside each term's noise-only σ (what the measured noise alone would give).
    terms = solver.terms(correct(log.accel[spin]))
    reference = kinematic_vector(np.zeros_like(gyro), np.gradient(gyro, t, axis=0), gyro)
    both = ok & np.all(np.isfinite(terms), axis=1)
    noise_only = np.sqrt((solver.unmix**2) @ noise_sigma**2)
    names = ("dwx", "dwy", "dwz", "fx", "fy", "fz", "wx*wx", "wy*wy", "wz*wz", "wx*wy", "wx*wz", "wy*wz")
    per_term = {name: {"error_rms": float(np.sqrt(np.mean((terms[both, j] - reference[both, j]) ** 2))),
                       "signal_rms": float(np.sqrt(np.mean(reference[both, j] ** 2))),
                       "noise_only_sigma": float(noise_only[j])}
                for j, name in enumerate(names) if j not in (3, 4, 5)}
    result = {
        "terms_against_gyroscopes": per_term,
        "duration_s": float(t[-1] - t[0]), "samples_compared": int(ok.sum()),
        "gyro_saturated_share": float(1.0 - ok.mean()),
        "gyro_rate_rms_rad_s": np.sqrt(np.mean(gyro[ok] ** 2, axis=0)).tolist(),
        "error_rms_rad_s": np.sqrt(np.mean(error[ok] ** 2, axis=0)).tolist(),
        "error_median_abs_rad_s": np.median(np.abs(error[ok]), axis=0).tolist(),
        "cramer_rao_median_rad_s": np.median(bound[ok], axis=0).tolist(),
        "speed_median_rad_s": float(np.median(speed[ok])),
    }
    return result, {"t": t, "accel": accel_rate, "gyro": gyro, "ok": ok, "bound": bound}


def moves_part(array, cal, log: ImportedLog, rests: StaticIntervals, noise_sigma: np.ndarray) -> dict:
    """How well the array senses ω̇ across the hand moves between rests, whatever the filter: from the end of each
    rest (ω = 0) the integral of ω̇ solved from the outputs against the gyroscopes' ω, with ω̇ and f solved (i) by the
    12-term least squares, (ii) from the outputs less the quadratic terms *of the gyroscopes' rate* (the best a rate
    state could give). RMS over each move and its samples, rad/s, per axis, beside what the output noise
    ``noise_sigma`` (N,) alone would give; and the largest rate of the moves."""
    calibrated, correct = apply_calibration(array, cal)
    y = correct(log.accel)
    design = np.asarray(design_matrix(calibrated.positions, calibrated.axes))
    gyro, _ = gyro_rate(log)
    quadratic = kinematic_vector(np.zeros_like(gyro), np.zeros_like(gyro), gyro)[:, 6:]
    angular_accel = {"twelve_terms": (np.linalg.pinv(design) @ y.T).T[:, :3],
                     "given_the_rate": (np.linalg.pinv(design[:, :6]) @ (y - quadratic @ design[:, 6:].T).T).T[:, :3]}
    errors, elapsed = {name: [] for name in angular_accel}, []
    for p in range(rests.count - 1):
        a, b = int(rests.stop[p]) - 1, int(rests.start[p + 1])
        elapsed.append(log.t[a:b + 1] - log.t[a])
        for name, dw in angular_accel.items():
            errors[name].append(integrate_trapezoid(log.t[a:b + 1], dw[a:b + 1]) - gyro[a:b + 1])
    # White output noise alone: the integrated ω̇ error has variance σ²_ω̇ h τ after τ (σ_ω̇ per sample, step h).
    noise_sigma = np.asarray(noise_sigma, dtype=float)
    unmix = np.linalg.pinv(design[:, :6] / noise_sigma[:, None]) / noise_sigma[None, :]
    per_sample = np.sqrt((unmix[:3] ** 2) @ noise_sigma**2)
    h = float(np.median(np.diff(log.t)))
    noise_only = per_sample * np.sqrt(h * np.mean(np.concatenate(elapsed)))
    return {"moves": rests.count - 1, "largest_rate_rad_s": float(np.abs(gyro[rests.stop[0]:rests.start[-1]]).max()),
            **{f"rate_error_rms_{name}_rad_s": np.sqrt(np.mean(np.concatenate(e) ** 2, axis=0)).tolist()
               for name, e in errors.items()},
            "rate_error_rms_noise_only_given_the_rate_rad_s": noise_only.tolist()}


def level_init(calibrated, correct, y_rest: np.ndarray, t0: float) -> InitialState:
    """At rest at t0: position and velocity zero, the attitude that levels the mean specific force of the rest
    (heading as the smallest rotation gives), zero rate, gravity down (NED, :data:`GRAVITY_MAGNITUDE`)."""
    force = np.linalg.lstsq(calibrated.axes, correct(y_rest.mean(axis=0)), rcond=None)[0]
    gravity = np.array([0.0, 0.0, GRAVITY_MAGNITUDE])
    return InitialState(np.zeros(3), np.zeros(3), quat_from_two_vectors(force, -gravity), np.zeros(3), gravity, t0)


def ekf_part(work: Path, keep: Path, array, cal, log: ImportedLog, rests: StaticIntervals, poses: int | None) -> dict:
    """``gfnav navigate`` over the pose phase (up to ``poses`` rests) with zero-velocity and zero-rate updates at
    the rests, the calibration and the noise file; per move the first zero-velocity update after it. Its standard
    error and summary.json are kept as ``keep``_navigate.log and ``keep``_navigate_summary.json."""
    count = rests.count if poses is None else min(poses, rests.count)
    last = int(rests.stop[count - 1])
    calibrated, correct = apply_calibration(array, cal)
    io.write_accel_csv(work / "poses.csv", array, log.t[:last], log.accel[:last])
    io.write_init_toml(work / "init.toml", level_init(calibrated, correct, log.accel[rests.slices()[0]], log.t[0]))
    io.write_csv(work / "zupt.csv", ("t_start", "t_end"),
                 np.column_stack([log.t[rests.start[:count]], log.t[rests.stop[:count] - 1]]))
    write_calibration(work / "cal.json", cal, array)
    code = _gfnav("navigate", "--array", work / "array.toml", "--accel", work / "poses.csv", "--init",
                  work / "init.toml", "--zupt", work / "zupt.csv", "--calibration", work / "cal.json",
                  "--filter", work / "noise" / "filter_noise.toml", "--out", work / "nav",
                  log=keep.with_name(keep.name + "_navigate.log"))
    summary = json.loads((work / "nav" / "summary.json").read_text())
    io.write_json(keep.with_name(keep.name + "_navigate_summary.json"), summary)
    innovations = np.genfromtxt(work / "nav" / "innovations.csv", delimiter=",", names=True)
    ekf = np.genfromtxt(work / "nav" / "ekf.csv", delimiter=",", names=True)
    moves = []
    for p in range(count - 1):
        end, start = log.t[rests.stop[p] - 1], log.t[rests.start[p + 1]]
        zupt = innovations[(innovations["kind"] == 4) & (innovations["t"] >= start - 1e-9)]
        i0, i1 = (int(np.searchsorted(ekf["t"], x)) for x in (end, start))
        shift = np.array([ekf[c][i1] - ekf[c][i0] for c in ("px", "py", "pz")])
        sigma = np.array([ekf[f"sigma_{c}"][i1] for c in ("px", "py", "pz")])
        moves.append({"t_end_of_rest": float(end), "duration_s": float(start - end),
                      "displacement_m": shift.tolist(), "position_sigma_m": sigma.tolist(),
                      "first_zupt_nis": float(zupt["nis"][0]) if len(zupt) else None,
                      "first_zupt_accepted": bool(zupt["accepted"][0]) if len(zupt) else None})
    return {"exit_code": code, "health": summary["health"]["status"],
            "failed_checks": [c["name"] for c in summary["health"]["checks"] if c["status"] == "failed"],
            "rests": count, "moves": moves}


def repeatability(per_experiment: dict[str, dict], ids: tuple[str, ...]) -> dict:
    """Per parameter class: for every sensor the spread (standard deviation over the experiments) of the estimate
    and its median σ; summarised by the median and largest spread/σ over the sensors."""
    out = {}
    for name in PARAMETERS:
        spread, sigma = [], []
        for sid in ids:
            values = [e["calibration"]["parameters"][sid][name] for e in per_experiment.values()]
            sigmas = [e["calibration"]["parameters"][sid][f"{name}_sigma"] for e in per_experiment.values()]
            spread.append(float(np.std(values, ddof=1)) if len(values) > 1 else float("nan"))
            sigma.append(float(np.median(sigmas)))
        ratio = np.array(spread) / np.array(sigma)
        out[name] = {"spread": dict(zip(ids, spread)), "median_sigma": dict(zip(ids, sigma)),
                     "spread_over_sigma_median": float(np.nanmedian(ratio)) if len(per_experiment) > 1 else None,
                     "spread_over_sigma_max": float(np.nanmax(ratio)) if len(per_experiment) > 1 else None}
    return out


def plot_calibration(path: Path, per_experiment: dict, ids: tuple[str, ...]) -> None:
    """Held-out residual per sensor before and after calibration, every experiment (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 5.5))
    x = np.arange(len(ids))
    for k, (name, e) in enumerate(per_experiment.items()):
        held = e["calibration"]["held_out"]
        for stage, marker in (("before", "o"), ("after", "s")):
            ax.semilogy(x + 0.08 * k, [1e3 * held[stage]["residual_rms_mps2"][s] for s in ids], marker, ms=4,
                        color=f"C{k}", mfc="none" if stage == "before" else f"C{k}",
                        label=f"{name} {stage}")
    ax.axhline(10.0, color="k", lw=0.8, ls="--", label="issue 12 target after (10 mm/s²)")
    ax.set_xticks(x, ids, rotation=90)
    ax.set_xlabel("sensor")
    ax.set_ylabel("RMS residual on held-out poses [mm/s²]")
    ax.set_title("Static calibration: agreement at rest on the poses not used by the fit (open: before, filled: after)")
    ax.legend(ncol=6, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.28))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_rate(path: Path, series: dict, name: str) -> None:
    """Rate magnitude from the accelerometers alone against the gyroscopes, and the error against the Cramér–Rao
    bound (infinite at ω = 0, where one sample's quadratic terms carry no first-order information)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, ok = series["t"] - series["t"][0], series["ok"]
    fig, axes = plt.subplots(2, 1, figsize=(11, 7))
    shown = (t >= ZOOM[0]) & (t <= ZOOM[1])
    for c, label in enumerate("xyz"):
        axes[0].plot(t[shown], series["gyro"][shown, c], color=f"C{c}", lw=1.2, label=f"ω{label} gyroscopes")
        axes[0].plot(t[shown], series["accel"][shown, c], color=f"C{c}", lw=0.9, ls=":",
                     label=f"ω{label} accelerometers alone")
    axes[0].set_xlabel("time since the last rest [s]")
    axes[0].set_ylabel("angular rate [rad/s]")
    axes[0].set_title(f"{name}: hand-spun phase, {ZOOM[1] - ZOOM[0]:g} s of it (the gyroscopes clip at ±34.9 rad/s)")
    axes[0].legend(ncol=3, fontsize=7, loc="upper right")
    error = np.linalg.norm(series["accel"] - series["gyro"], axis=1)
    bound = np.linalg.norm(series["bound"], axis=1)
    axes[1].semilogy(t[ok], error[ok], ".", ms=1.5, color="C3", label="|ω accelerometers − ω gyroscopes|")
    axes[1].semilogy(t[ok], bound[ok], ".", ms=1.5, color="k",
                     label="Cramér–Rao bound of one sample (noise only; grows without bound as ω → 0)")
    axes[1].set_ylim(1e-3, 1e3)
    axes[1].axvspan(*ZOOM, color="0.9", zorder=0, label="the window above")
    axes[1].set_xlabel("time since the last rest [s]")
    axes[1].set_ylabel("rate error [rad/s]")
    axes[1].set_title("error of the accelerometer rate where no gyroscope is at its range, and the information limit")
    axes[1].legend(fontsize=8, markerscale=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(out_dir: Path, fast: bool = False, data: Path | None = None) -> dict:
    """Run the experiment into ``out_dir``: results.json and the figures (module doc)."""
    data = Path(data) if data is not None else DEFAULT_DATA
    names = DEVELOPMENT[:1] if fast else DEVELOPMENT
    for name in names:  # every input checked before any work
        with io.open_input(data / name / "data.bin", "rb"):
            pass
    array = BOARD.array()
    per_experiment, rate_series = {}, {}
    with tempfile.TemporaryDirectory(prefix="gfnav-mimu4444-") as tmp:
        for name in names:
            step(f"{name}: import, poses, static calibration, noise, rate, EKF")
            log = read_log(data, name)
            work = Path(tmp) / name
            work.mkdir()
            io.write_accel_csv(work / "accel.csv", array, log.t, log.accel)
            io.write_toml(work / "array.toml", array_to_dict(array), f"nominal layout of board {BOARD.name}")
            rests = find_static_intervals(log.t, log.accel)
            calibration, cal = calibration_part(array, log, rests)
            noise = noise_part(work)
            density = np.array([noise["filter_noise_density"][sid] for sid in array.ids])
            noise_sigma = density / np.sqrt(float(np.median(np.diff(log.t))))
            rate, rate_series[name] = rate_part(array, cal, log, rests, noise_sigma)
            ekf = ekf_part(work, out_dir / name, array, cal, log, rests, FAST_POSES if fast else None)
            step(f"{name}: held-out residual {1e3 * calibration['held_out']['after']['median_residual_mps2']:.2f} "
                 f"mm/s² (before {1e3 * calibration['held_out']['before']['median_residual_mps2']:.0f}); rate "
                 f"error median {max(rate['error_median_abs_rad_s']):.2g} rad/s (bound "
                 f"{max(rate['cramer_rao_median_rad_s']):.2g}); EKF health {ekf['health']} (exit {ekf['exit_code']}, "
                 f"{name}_navigate.log)")
            moves = moves_part(array, cal, log, rests, noise_sigma)
            per_experiment[name] = {"samples": len(log.t), "calibration": calibration, "noise": noise,
                                    "rate": rate, "angular_accel_across_moves": moves, "ekf": ekf}
    results = {"data": str(data), "experiments": per_experiment, "board": BOARD.name,
               "gravity_magnitude": GRAVITY_MAGNITUDE, "budget": BUDGET,
               "repeatability": repeatability(per_experiment, array.ids), "fast": fast}
    io.write_json(out_dir / "results.json", results)
    plot_calibration(out_dir / "mimu4444_calibration.png", per_experiment, array.ids)
    plot_rate(out_dir / "mimu4444_rate.png", rate_series[names[0]], names[0])
    return results
