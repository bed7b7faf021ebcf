"""Table-free static calibration (``gfnav calibrate --static``) on poses at rest made from the sensor model."""

from __future__ import annotations

import re

import numpy as np
import pytest
import tomli_w

from gfnav.calibration.calfile import read_calibration
from gfnav.calibration.report import to_calibration
from gfnav.calibration.rest_agreement import rest_agreement
from gfnav.calibration.static import StaticLeastSquares, calibrate_static, gauge_basis, poses_at_rest
from gfnav.cli import main
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray
from gfnav.sensor_model import misaligned_axes
from gfnav.static_intervals import StaticIntervals

G = 9.818
NOISE = 0.04  # m/s² per sample
BUDGET = {"bias": 0.5, "scale": 0.03, "axis": 0.05, "position": 1e-3}


def corner_array() -> SensorArray:
    """Eight triads at the corners of a 19 mm board, the even ones flipped (as the MIMU4444 of the real logs)."""
    flip = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    ids, positions, axes = [], [], []
    for k in range(8):
        frame = np.eye(3) if k % 2 == 0 else flip.T
        corner = [(-1, 1), (-1, 1), (-1, -1), (-1, -1), (1, 1), (1, 1), (1, -1), (1, -1)][k]
        for j, name in enumerate("xyz"):
            ids.append(f"a{k + 1}{name}")
            positions.append([0.00945 * corner[0], 0.00945 * corner[1], 0.001 * (1 if k % 2 == 0 else -1)])
            axes.append(frame[j])
    return SensorArray("corners", tuple(ids), np.array(positions), np.array(axes))


def spread_directions(n: int) -> np.ndarray:
    """n unit vectors spread over the sphere (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z, phi = 1 - 2 * k / n, np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z**2)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def true_errors(array: SensorArray, rng: np.random.Generator) -> np.ndarray:
    """θ (N, 7): bias, scale and misalignment of the budget's size, the angles in the gauge (no common rotation)."""
    theta = np.zeros((array.n, 7))
    theta[:, 0] = 0.2 * rng.standard_normal(array.n)
    theta[:, 1] = 5e-3 * rng.standard_normal(array.n)
    angles = 5e-3 * rng.standard_normal((array.n, 2))
    constraint, basis = gauge_basis(array, np.tile([True] * 4 + [False] * 3, (array.n, 1)), 0)
    x = np.zeros((array.n, 4))
    x[:, 2:] = angles / 1e-3  # the gauge's variables are in PARAM_SCALE units (1 mrad for the angles)
    x = (basis @ (basis.T @ x.ravel())).reshape(array.n, 4)
    theta[:, 2:4] = x[:, 2:] * 1e-3
    assert np.allclose(constraint @ x.ravel(), 0.0)
    return theta


def static_log(array: SensorArray, theta: np.ndarray, directions: np.ndarray, rng: np.random.Generator,
               rest_s: float = 8.0, move_s: float = 2.0, rate: float = 25.0):
    """Times, outputs (T, N) and the true rest ranges of a log: rests with the specific force G·u_p, joined by
    moves that sweep the direction from one pose to the next (outputs from the sensor model plus white noise)."""
    axes = misaligned_axes(array.axes, theta[:, 2:4])
    n_rest, n_move = int(rest_s * rate), int(move_s * rate)
    forces, ranges = [], []
    for p, u in enumerate(directions):
        ranges.append((sum(len(f) for f in forces), sum(len(f) for f in forces) + n_rest))
        forces.append(np.repeat(u[None] * G, n_rest, axis=0))
        if p + 1 < len(directions):
            s = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n_move + 1) / (n_move + 1))
            path = (1 - s)[:, None] * u + s[:, None] * directions[p + 1]
            forces.append(G * path / np.linalg.norm(path, axis=1, keepdims=True))
    force = np.vstack(forces)
    y = theta[:, 0] + (1 + theta[:, 1]) * (force @ axes.T) + NOISE * rng.standard_normal((len(force), array.n))
    return np.arange(len(force)) / rate, y, np.array(ranges)


def test_static_fit_recovers_the_errors_within_sigma(rng):
    array = corner_array()
    theta = true_errors(array, rng)
    t, y, ranges = static_log(array, theta, spread_directions(14), rng)
    fit = calibrate_static(array, t, y, StaticIntervals(ranges[:, 0], ranges[:, 1], np.full(array.n, NOISE)), G,
                           budget=BUDGET)
    est, sigma = fit.result.theta[:, :4], fit.result.sigma[:, :4]
    z = (est - theta[:, :4]) / sigma
    assert 0.75 < np.sqrt(np.mean(z**2)) < 1.3  # 96 parameters: the RMS of z has a spread of about 0.07
    assert np.max(np.abs(z)) < 4.5
    assert 0.5 < fit.chi2_dof < 1.5
    assert np.allclose(fit.rest.noise, NOISE, rtol=0.1)
    assert any("positions are not identifiable" in m for m in fit.result.messages)


def test_static_sigma_matches_a_monte_carlo_of_fits(rng):
    """σ of the estimates against the spread of 25 fits of the same poses with new noise (means only)."""
    array = corner_array()
    theta = true_errors(array, rng)
    directions = spread_directions(10)
    axes = misaligned_axes(array.axes, theta[:, 2:4])
    exact = theta[:, 0] + (1 + theta[:, 1]) * (G * directions @ axes.T)
    counts = 200
    rows = [np.arange(p * counts, (p + 1) * counts) for p in range(len(directions))]
    t = np.arange(len(directions) * counts) * 0.01
    y = np.repeat(exact, counts, axis=0) + NOISE * rng.standard_normal((len(t), array.n))
    intervals = StaticIntervals(np.array([r[0] for r in rows]), np.array([r[-1] + 1 for r in rows]),
                                np.full(array.n, NOISE))
    rest = poses_at_rest(t, y, intervals, array.axes, G)
    rest = type(rest)(rest.rows, rest.labels, rest.mean, rest.force, np.full(array.n, NOISE))
    problem = StaticLeastSquares(array, len(directions), np.tile([True] * 4 + [False] * 3, (array.n, 1)))
    params = problem.parameters(rest, G)
    n_means = len(directions) * array.n
    x, _ = problem.solve(params)
    sigma = np.sqrt(np.diag(problem.covariance(x, params)))[:problem.n_sensor_variables]
    draws = []
    for _ in range(25):
        noisy = params.copy()
        noisy[:n_means] = (exact + NOISE / np.sqrt(counts) * rng.standard_normal(exact.shape)).ravel(order="F")
        draws.append(problem.solve(noisy)[0][:problem.n_sensor_variables])
    ratio = np.std(draws, axis=0, ddof=1) / sigma
    assert 0.85 < np.median(ratio) < 1.15  # one ratio scatters by ±14 % over 25 draws; the median of 96 by ±2 %
    assert np.all((ratio > 0.45) & (ratio < 1.7))


@pytest.mark.parametrize(("directions", "expected"), [
    (spread_directions(3), "3 static pose(s) found: their 72 mean outputs cannot determine the 99 unknowns"),
    (np.column_stack([np.cos(np.linspace(0, 6, 8)), np.zeros(8), np.sin(np.linspace(0, 6, 8))]),
     "the 8 static poses cannot identify"),
])
def test_a_pose_set_that_cannot_identify_the_parameters_is_refused(rng, directions, expected):
    array = corner_array()
    t, y, ranges = static_log(array, true_errors(array, rng), directions, rng)
    with pytest.raises(InputError, match=re.escape(expected)) as info:
        calibrate_static(array, t, y, StaticIntervals(ranges[:, 0], ranges[:, 1], np.full(array.n, NOISE)), G,
                         budget=BUDGET)
    assert "\n" not in str(info.value) and "six or more poses" in str(info.value)


def test_held_out_poses_agree_after_calibration(rng):
    """The agreement at rest on poses the fit did not use: from the errors' size to the noise of the means."""
    array = corner_array()
    theta = true_errors(array, rng)
    t, y, ranges = static_log(array, theta, spread_directions(18), rng)
    noise = np.full(array.n, NOISE)
    fit = calibrate_static(array, t, y, StaticIntervals(ranges[:12, 0], ranges[:12, 1], noise), G, budget=BUDGET)
    held = poses_at_rest(t, y, StaticIntervals(ranges[12:, 0], ranges[12:, 1], noise), array.axes, G)
    before = rest_agreement(array, held.mean, G)
    after = rest_agreement(array, held.mean, G, to_calibration(fit.result, {}))
    mean_noise = NOISE / np.sqrt(ranges[0, 1] - ranges[0, 0])  # 2.5 mm/s²
    assert before.median_residual > 20 * mean_noise
    # Residual dof per pose: 24 − 3 of the 24 means; plus the calibration's own error (same order).
    assert after.median_residual < 2 * mean_noise
    assert after.magnitude_spread < 2 * mean_noise


def _write_log(tmp_path, array, t, y) -> None:
    sensors = [{"id": sid, "position": r.tolist(), "axis": a.tolist()}
               for sid, r, a in zip(array.ids, array.positions, array.axes)]
    (tmp_path / "array.toml").write_text(tomli_w.dumps({"name": array.name, "sensor": sensors}))
    np.savetxt(tmp_path / "accel.csv", np.column_stack([t, y]), delimiter=",", comments="",
               header="t," + ",".join(array.ids), fmt="%.10g")


def test_calibrate_static_command(tmp_path, rng, capsys):
    array = corner_array()
    theta = true_errors(array, rng)
    t, y, _ = static_log(array, theta, spread_directions(10), rng)
    _write_log(tmp_path, array, t, y)
    common = ["calibrate", "--array", str(tmp_path / "array.toml"), "--accel", str(tmp_path / "accel.csv"),
              "--out", str(tmp_path / "cal.json")]
    budget = ["--budget", "0.5,0.03,0.05,0.001"]
    assert main([*common, "--static", "--gravity-magnitude", str(G), *budget]) == 0
    out = capsys.readouterr().out
    assert "10 poses at rest" in out and "calibration of corners" in out
    cal = read_calibration(tmp_path / "cal.json", array)
    assert np.allclose(cal.bias, theta[:, 0], atol=5 * np.nanmax(cal.bias_sigma))
    assert cal.extra["schedule"]["poses"] == 10 and "nominal axes" in cal.extra["gauges"]
    assert (tmp_path / "cal_report.png").stat().st_size > 1000
    # a gravity magnitude the budget cannot explain is refused before the fit (a smaller error goes into the scales)
    assert main([*common, "--static", "--gravity-magnitude", "7.0", *budget]) == 2
    err = capsys.readouterr().err
    assert "--gravity-magnitude: wrong gravity magnitude?" in err and err.strip().count("\n") == 2  # 2 progress


@pytest.mark.parametrize(("extra", "expected"), [
    (["--static", "--gravity", "0,0,-9.8"], "--static goes with --gravity-magnitude"),
    (["--table", "table.csv", "--gravity-magnitude", "9.8"], "--static goes with --gravity-magnitude"),
    (["--static", "--table", "table.csv", "--gravity-magnitude", "9.8"], "not allowed with argument"),
    (["--static"], "one of the arguments --gravity --gravity-magnitude is required"),
    (["--static", "--gravity-magnitude", "9.8", "--estimate", "position"], "positions are not identifiable"),
    (["--static", "--gravity-magnitude", "-9.8"], "must be 1 comma-separated positive number"),
])
def test_calibrate_static_bad_options(tmp_path, capsys, extra, expected):
    array = corner_array()
    _write_log(tmp_path, array, np.arange(3.0), np.zeros((3, array.n)))
    try:
        code = main(["calibrate", "--array", str(tmp_path / "array.toml"), "--accel", str(tmp_path / "accel.csv"),
                     "--out", str(tmp_path / "cal.json"), *extra])
    except SystemExit as exc:  # a usage error
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and expected in err and err.count("\n") == 1


@pytest.mark.parametrize("name", ["exp_1", "exp_2", "exp_3", "exp_4", "exp_5"])
def test_real_logs_held_out_poses_agree_after_static_calibration(mimu4444_data, name):
    """The issue's target on the real logs: calibrated on the first two thirds of the poses, on the rest the median
    over the 24 sensors of the RMS residual against the common specific force ≤ 10 mm/s² (before: about 200) and the
    |f| spread ≤ 5 mm/s², on per-pose means.  Measured: 1.3–2.1 and 0.5–2.1 mm/s² (exp_1 … exp_5)."""
    from gfnav.importers import openshoe
    from gfnav.importers.boards import BOARDS
    from gfnav.importers.stream import assemble
    from gfnav.static_intervals import find_static_intervals

    board = BOARDS["mimu4444-corners"]
    array = board.array()
    log = assemble(openshoe.decode((mimu4444_data / name / "data.bin").read_bytes(), board.imus), board)
    static = find_static_intervals(log.t, log.accel)
    n_fit = int(np.ceil(2 * static.count / 3))
    fitted, held = (StaticIntervals(static.start[part], static.stop[part], static.noise_sigma)
                    for part in (slice(None, n_fit), slice(n_fit, None)))
    fit = calibrate_static(array, log.t, log.accel, fitted, G, budget=BUDGET)
    means = poses_at_rest(log.t, log.accel, held, array.axes, G).mean
    before = rest_agreement(array, means, G)
    after = rest_agreement(array, means, G, to_calibration(fit.result, {}))
    assert 0.15 < before.median_residual < 0.25
    assert after.median_residual <= 0.010 and after.magnitude_spread <= 0.005


def test_a_wrong_gravity_magnitude_is_refused(mimu4444_data, capsys, tmp_path):
    """exp_1 calibrated with G = 9.0 m/s² (Stockholm's is 9.818): every scale factor would absorb the −8 %, a common
    error 15× beyond independent scale errors of the budget's σ: one line naming --gravity-magnitude and the G the
    outputs imply (within 0.02 m/s² of 9.818), exit 2, nothing written."""
    import re

    from gfnav import io
    from gfnav.cli import main
    from gfnav.geometry import array_to_dict
    from gfnav.importers import read_log
    from gfnav.importers.boards import BOARDS

    board = BOARDS["mimu4444-corners"]
    log = read_log(mimu4444_data / "exp_1" / "data.bin", "openshoe", board.name)
    io.write_accel_csv(tmp_path / "accel.csv", board.array(), log.t, log.accel)
    io.write_toml(tmp_path / "array.toml", array_to_dict(board.array()))
    capsys.readouterr()
    code = main(["calibrate", "--static", "--array", str(tmp_path / "array.toml"), "--accel",
                 str(tmp_path / "accel.csv"), "--gravity-magnitude", "9.0", "--budget", "0.5,0.03,0.05,0.001",
                 "--out", str(tmp_path / "c" / "cal.json")])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("gfnav: error:")]
    assert code == 2 and len(err) == 1 and "--gravity-magnitude: wrong gravity magnitude?" in err[0]
    assert abs(float(re.search(r"imply G = ([\d.]+)", err[0]).group(1)) - 9.818) < 0.02
    assert not (tmp_path / "c" / "cal.json").exists()
