"""The reference paper's section 6, reproduced (Ghasemzadeh & Heyrani Nobari 2011).

``paper10`` (d = 0.1 m), constant body specific force [50, 10, 10] m/s² and
body rate [1, 2, 3] rad/s for 10 s, no gravity, inertial frame, 1 kHz.  For each
error case the position error after 10 s is computed three ways:

* ``analytical`` — the paper's route: the closed-form paper10 relations applied
  to the erroneous outputs ("with minus without" errors) give constant δf, δω;
  the closed-form constant-rate trajectory with (f + δf, ω + δω) minus the true one;
* ``numerical`` — full simulation: truth, sampled outputs with the errors, the
  solver and the strapdown mechanization, sample by sample;
* ``first_order`` — the solver Jacobian and linear error propagation
  (:mod:`gfnav.error_analysis`), valid while the attitude error stays small.

Run: ``gfnav experiment paper-section6 --out DIR`` → DIR/results.json and PNGs (``euler_angles``, ``position``,
``position_error_<case>``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gfnav.error_analysis import kinematic_errors, propagate_first_order
from gfnav.experiments.campaign import IN_PROCESS, Campaign
from gfnav.geometry import SensorArray, builtin_array, kinematic_vector
from gfnav.io import write_json
from gfnav.motion import ConstantMotion
from gfnav.progress import step
from gfnav.rotation import quat_to_euler
from gfnav.sensor_model import SensorErrors, sensor_outputs
from gfnav.simulation import simulate_outputs, simulate_truth
from gfnav.solvers import ArraySolver, paper10_terms
from gfnav.state import InitialState, Kinematics
from gfnav.strapdown import navigate_open_loop

SPECIFIC_FORCE = np.array([50.0, 10.0, 10.0])  # m/s², body frame
RATE = np.array([1.0, 2.0, 3.0])  # rad/s, body frame
DURATION = 10.0  # s
SAMPLE_RATE = 1000.0  # Hz
DISTANCE = 0.1  # m
PAPER = {"analytical": [-0.45, -2.04, -2.98], "simulated": [-0.5, -2.0, -3.0]}
SEED = 2011


def error_cases(n: int, rng: np.random.Generator) -> dict[str, SensorErrors]:
    """The four error cases; every value is written to results.json."""
    none = SensorErrors.none(n)
    distinct = rng.normal(0.0, 0.01, n)  # m/s², ≈ 1 mg
    direction = rng.uniform(0.0, 2 * np.pi, n)
    tilt = np.radians(0.1) * rng.uniform(0.2, 1.0, n)  # at most 0.1°
    angles = np.column_stack([np.tan(tilt) * np.cos(direction), np.tan(tilt) * np.sin(direction)])
    return {
        "equal_bias": none.with_values(bias=np.full(n, 1.0)),  # the paper's surviving "1 m/s²"
        "distinct_bias": none.with_values(bias=distinct),
        "misalignment": none.with_values(misalignment=angles),
        "combined": none.with_values(bias=distinct, misalignment=angles),
    }


def analytical_error(array, errors: SensorErrors, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position error (T, 3) by the paper's closed form, and the constant δf, δω it implies."""
    x = kinematic_vector(SPECIFIC_FORCE, np.zeros(3), RATE)[None, :]
    y, _ = sensor_outputs(array, errors, x, 1.0 / SAMPLE_RATE)
    terms = paper10_terms(y, array.scale_length)[0]
    f_est = terms[3:6]
    w_est = np.sign(RATE) * np.sqrt(np.clip(terms[6:9], 0.0, None))  # sign carried from the true state
    q0, zero = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
    est = ConstantMotion(f_est, w_est).kinematics(t, zero, zero, q0, zero)
    true = ConstantMotion(SPECIFIC_FORCE, RATE).kinematics(t, zero, zero, q0, zero)
    return est.position - true.position, f_est - SPECIFIC_FORCE, w_est - RATE


@dataclass(frozen=True)
class CaseContext:
    """What every error case shares: the array, its solver, the true motion (no noise: one truth for all) and the
    cases by name."""

    array: SensorArray
    solver: ArraySolver
    truth: Kinematics
    cases: dict[str, SensorErrors]


def _case_task(ctx: CaseContext, k: int) -> tuple[dict, tuple]:
    """The ``k``-th error case (a Dask task): its entry of results.json and its series (numerical, analytical,
    first-order position errors (T, 3), navigated trajectory)."""
    errors = list(ctx.cases.values())[k]
    truth = ctx.truth
    outputs, _ = simulate_outputs(ctx.array, errors, truth, SAMPLE_RATE)
    nav = navigate_open_loop(ctx.solver, truth.t, outputs, truth.initial_state(np.zeros(3)))
    numerical = nav.position - truth.position
    analytical, df, dw = analytical_error(ctx.array, errors, truth.t)
    df1, _, dw1 = kinematic_errors(ctx.solver, errors, truth.specific_force, truth.angular_accel, truth.angular_rate)
    first_order = propagate_first_order(truth.trajectory(), truth.specific_force, df1, dw1)[2]
    rel = np.abs(numerical[-1] - analytical[-1]) / np.abs(analytical[-1])
    entry = {
        "analytical": analytical[-1], "numerical": numerical[-1], "first_order": first_order[-1],
        "relative_difference_numerical_vs_analytical": rel,
        "delta_f": df, "delta_w": dw, "delta_f_first_order": df1[0], "delta_w_first_order": dw1[0],
        "bias": errors.bias, "misalignment_rad": errors.misalignment,
        "tilt_deg": np.degrees(np.arctan(np.hypot(*errors.misalignment.T))),
    }
    return entry, (numerical, analytical, first_order, nav)


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run every case (each a task of the ``campaign``), write results.json and the figures into ``out_dir``."""
    out_dir = Path(out_dir)
    array = builtin_array("paper10", DISTANCE)
    init = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), RATE, np.zeros(3))
    cases = error_cases(array.n, np.random.default_rng(SEED))
    results: dict = {"cases": {}, "paper": PAPER, "settings": {
        "array": "paper10", "d": DISTANCE, "specific_force": SPECIFIC_FORCE, "angular_rate": RATE,
        "duration": DURATION, "sample_rate": SAMPLE_RATE, "gravity": [0.0, 0.0, 0.0], "seed": SEED,
        "position_error": "estimate minus truth after 10 s, navigation (inertial) frame, m"}}
    step(f"paper-section6: cases {', '.join(cases)}")
    truth = simulate_truth(ConstantMotion(SPECIFIC_FORCE, RATE), init, DURATION, SAMPLE_RATE)
    done = campaign.map(_case_task, CaseContext(array, ArraySolver(array), truth, cases), len(cases), "cases",
                        "paper-section6 case")
    series = {}
    for name, (entry, curves) in zip(cases, done):
        results["cases"][name], series[name] = entry, curves
    write_json(out_dir / "results.json", results)
    _figures(out_dir, truth, series)
    _print_table(results)
    return results


#: What each error case is, in the figures' words.
CASE_TITLES = {"equal_bias": "equal biases of 1 m/s² on every sensor",
               "distinct_bias": "distinct biases (σ 0.01 m/s²)",
               "misalignment": "misaligned sensor axes (tilts up to 0.1°)",
               "combined": "distinct biases and misaligned axes"}


def _figures(out_dir: Path, truth, series: dict) -> None:
    from gfnav.plots import COLORS
    from gfnav.plots.series import plot_axes_series

    step("paper-section6: figures")
    t = truth.t
    nav = series["combined"][3]
    navigated = f"navigated with {CASE_TITLES['combined']}"
    styles = {"truth": {"color": COLORS["truth"], "lw": 4.0, "alpha": 0.3}}
    euler = {"truth": quat_to_euler(truth.attitude), navigated: quat_to_euler(nav.attitude)}
    for angles in euler.values():  # no vertical lines where an angle wraps at ±180°
        angles[1:][np.abs(np.diff(angles, axis=0)) > np.pi] = np.nan
    plot_axes_series(out_dir / "euler_angles.png", t, euler, "angle",
                     "Attitude as Euler angles (z-y-x: roll, pitch, yaw), 10 s of the paper's manoeuvre",
                     components=("roll", "pitch", "yaw"), styles=styles)
    plot_axes_series(out_dir / "position.png", t, {"truth": truth.position, navigated: nav.position}, "position",
                     "Position in the inertial frame, 10 s of the paper's manoeuvre", styles=styles)
    for name, (numerical, analytical, first_order, _) in series.items():
        plot_axes_series(out_dir / f"position_error_{name}.png", t,
                         {"numerical (full simulation)": numerical,
                          "analytical (the paper's closed form)": analytical,
                          "first order (linear error propagation)": first_order},
                         "position", f"Position error (navigated − true) with {CASE_TITLES[name]}",
                         "position error", styles={"analytical (the paper's closed form)": {"ls": "--"},
                                                   "first order (linear error propagation)": {"ls": ":"}})


#: The table's columns: each three numbers (x, y, z, m) of a case's entry, and the paper's entry in that column.
TABLE_COLUMNS = (("analytical", "analytical"), ("numerical", "simulated"), ("first_order", None))


def _print_table(results: dict) -> None:
    """The position errors after 10 s: a row a case and the paper's, three cells of three numbers (x, y, z, m);
    where the paper gives no number (first order) its cell holds dashes."""
    print(f"{'case':<15}" + "".join(f" {title + ' x, y, z (m)':>29}" for title in ("analytical", "numerical",
                                                                                   "first order")))
    rows = {name: [case[key] for key, _ in TABLE_COLUMNS] for name, case in results["cases"].items()}
    rows["paper"] = [results["paper"][key] if key else None for _, key in TABLE_COLUMNS]
    for name, cells in rows.items():
        print(f"{name:<15}" + "".join(" " + _cell(cell) for cell in cells))


def _cell(values: list[float] | None) -> str:
    """Three numbers of the table, 29 characters; dashes for none."""
    return " ".join(f"{v:9.3f}" for v in values) if values is not None else " ".join([f"{'—':>9}"] * 3)
