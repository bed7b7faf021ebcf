"""Table-free static calibration: bias, scale factor and misalignment from poses at rest (CasADi least squares).

At rest (ω = 0) every sensor k of the array senses the same specific force G·u_p in pose p:

    ȳ_kp = b_k + (1 + c_k) s'_k(α_k, β_k) · G u_p,   |u_p| = 1,

with ȳ_kp the mean output over the pose (m/s²), G the known gravity magnitude and u_p (array frame) a nuisance
direction per pose, u_p = (u0_p + a_p e1_p + b_p e2_p)/√(1 + a_p² + b_p²) about the nominal array's estimate u0_p
(tangent basis e1, e2 as for the sensor axes).  Positions do not enter: they are not identifiable from poses at rest
and stay nominal.

**Means, weighted.**  Σ_t (y_t − ŷ_p)² over the samples of a pose is n_p (ȳ_p − ŷ_p)² plus the scatter about the
mean, which no parameter changes: fitting the means with weights √n_p/σ_k has the same minimiser and covariance as
fitting all samples.  σ_k is the scatter at rest (pooled over the poses), so the covariance is (JᵀJ)⁻¹ of the
weighted residuals; the fit's χ²/dof says whether the means scatter as that noise predicts.

**Gauge.**  A common rotation of all sensitive axes and all u_p leaves every ȳ unchanged (3 DOF).  The array frame
is fixed by the nominal axes: Σ_k s_k × (α_k u1_k + β_k u2_k) = Σ_k (α_k u2_k − β_k u1_k) = 0, i.e. the
least-squares small rotation of the nominal axes onto the calibrated ones is zero.  The constraint is linear in the
angles; the solver works in a basis B of its null space (x = B z), and the covariance is B (J_zᵀJ_z)⁻¹ Bᵀ.  Without
axis estimation the nominal axes fix the frame and there is no gauge.

**Identifiability.**  The weighted Jacobian at the prior, its sensor columns scaled by the error budget, with the
gauge rows appended: a parameter with a component in its null space (singular values below 10⁻⁸ of the largest) is
not determined by the poses.  Such a pose set is refused (one line, with the number of poses found and needed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gfnav.calibration import checks
from gfnav.calibration.model import (
    ERROR_BUDGET,
    PARAM_SCALE,
    PARAMS,
    budget_sigma,
    coefficient_functions,
    sensor_constants,
)
from gfnav.calibration.solver import CalibrationResult, free_mask, gauss_newton_solver, identifiability
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray
from gfnav.sensor_model import misaligned_axes, tangent_basis
from gfnav.static_intervals import StaticIntervals

__all__ = ["GAUGES", "POSITION_NOTE", "StaticFit", "StaticLeastSquares", "calibrate_static", "check_classes",
           "check_setup", "gauge_basis", "pose_bases", "poses_at_rest"]

#: What fixes the array frame of a static calibration (written to cal.json ``gauges``).
GAUGES = ("array frame = the nominal axes' frame: the calibrated axes have no common rotation from the nominal ones "
          "(sum over sensors of s_k x (alpha_k u1_k + beta_k u2_k) = 0, the least-squares small rotation of the "
          "nominal axes onto the calibrated ones is zero); the per-pose gravity directions are in that frame; "
          "positions are nominal (not identifiable at rest)")
POSITION_NOTE = "positions are not identifiable from poses at rest (ω = 0): kept nominal, not estimated"
#: A mean scale error of the estimated sensors beyond this many σ/√n is a wrong gravity magnitude (refused).
COMMON_SCALE_SIGMAS = 5.0
#: The solver's unit of a pose-direction correction (rad).
POSE_SCALE = 1e-2
_NULL_TOL = 1e-8
_RESOLUTION = 1e-10  # relative to the largest output: the noise floor of noise-free (simulated) outputs


def poses_at_rest(t: np.ndarray, outputs: np.ndarray, intervals: StaticIntervals, axes: np.ndarray,
                  gravity_magnitude: float) -> checks.Rest:
    """The poses of static ``intervals`` (:mod:`gfnav.static_intervals`): rows, labels, mean outputs (P, N),
    the nominal array's specific force G·u0_p (P, 3, array frame: least squares over the nominal ``axes``) and the
    pooled scatter σ (N,) at rest.  Times ``t`` (T,) s, outputs (T, N) m/s²."""
    rows = [np.arange(a, b) for a, b in zip(intervals.start, intervals.stop)]
    labels = [f"pose {p + 1}: static {t[r[0]]:.1f}-{t[r[-1]]:.1f} s" for p, r in enumerate(rows)]
    mean = np.array([outputs[r].mean(axis=0) for r in rows]).reshape(-1, outputs.shape[1])
    sensed = np.linalg.lstsq(axes, mean.T, rcond=None)[0].T
    force = gravity_magnitude * sensed / np.linalg.norm(sensed, axis=1, keepdims=True)
    dof = sum(len(r) - 1 for r in rows)
    scatter = sum(np.sum((outputs[r] - m) ** 2, axis=0) for r, m in zip(rows, mean))
    noise = np.sqrt(scatter / dof) if dof else np.full(outputs.shape[1], np.nan)
    return checks.Rest(rows, labels, mean, force, noise)


def gauge_basis(array: SensorArray, mask: np.ndarray, n_poses: int) -> tuple[np.ndarray, np.ndarray]:
    """The gauge constraint C (g, n_x) on the solver's variables x (free sensor parameters in ``PARAM_SCALE``
    units, sensor by sensor, then 2 pose angles per pose in ``POSE_SCALE`` units) and an orthonormal basis
    B (n_x, n_x − g) of its null space; g = 3 when the axes are free, else 0."""
    slots = np.flatnonzero(mask.ravel())
    n_x = len(slots) + 2 * n_poses
    u1, u2 = tangent_basis(array.axes)
    rows = np.zeros((3, n_x))
    for i, slot in enumerate(slots):
        k, j = divmod(int(slot), 7)
        if PARAMS[j] == "alpha":
            rows[:, i] = u2[k] * PARAM_SCALE[j]
        elif PARAMS[j] == "beta":
            rows[:, i] = -u1[k] * PARAM_SCALE[j]
    _, sv, vt = np.linalg.svd(rows, full_matrices=True)
    rank = int(np.sum(sv > _NULL_TOL * max(sv[0], 1e-300))) if sv[0] > 0 else 0
    return rows[:rank] if rank else np.zeros((0, n_x)), vt[rank:].T


class StaticLeastSquares:
    """The CasADi Gauss–Newton problem of N sensors and P poses with a fixed free-parameter mask (N, 7).

    Built once, solved for any mean outputs of that shape (a Monte Carlo reuses it).  Parameters p of the NLP:
    mean outputs (P, N), weights √n_p/σ_k (P, N), the pose bases u0, e1, e2 (P, 3 each) and G.
    """

    def __init__(self, array: SensorArray, n_poses: int, mask: np.ndarray):
        import casadi as ca

        n = array.n
        self.array, self.n_poses, self.mask = array, n_poses, np.asarray(mask, dtype=bool)
        self.slots = np.flatnonzero(self.mask.ravel())
        self.constraint, self.basis = gauge_basis(array, self.mask, n_poses)
        n_x = len(self.slots) + 2 * n_poses
        self.scale = np.concatenate([np.tile(PARAM_SCALE, n)[self.slots], np.full(2 * n_poses, POSE_SCALE)])
        x = ca.SX.sym("x", n_x)
        mean, weight = ca.SX.sym("mean", n_poses, n), ca.SX.sym("weight", n_poses, n)
        u0, e1, e2 = (ca.SX.sym(name, n_poses, 3) for name in ("u0", "e1", "e2"))
        g = ca.SX.sym("G")
        theta = ca.SX.zeros(7 * n)
        for i, slot in enumerate(self.slots):
            theta[int(slot)] = x[i] * self.scale[i]
        coeff, _ = coefficient_functions(4)
        consts = sensor_constants(array)
        coefficients = [coeff(theta[7 * k:7 * k + 7], consts[k]) for k in range(n)]  # [b, v] per sensor
        residuals = []
        for p in range(n_poses):
            a, b = x[len(self.slots) + 2 * p] * POSE_SCALE, x[len(self.slots) + 2 * p + 1] * POSE_SCALE
            u = (u0[p, :].T + a * e1[p, :].T + b * e2[p, :].T) / ca.sqrt(1 + a**2 + b**2)
            for k in range(n):
                predicted = coefficients[k][0] + ca.dot(coefficients[k][1:4], g * u)
                residuals.append(weight[p, k] * (mean[p, k] - predicted))
        res = ca.vertcat(*residuals)
        params = ca.vertcat(ca.vec(mean), ca.vec(weight), ca.vec(u0), ca.vec(e1), ca.vec(e2), g)
        self.residual = ca.Function("r", [x, params], [res])
        self.jacobian = ca.Function("dr", [x, params], [ca.densify(ca.jacobian(res, x))])
        z = ca.MX.sym("z", self.basis.shape[1])
        p = ca.MX.sym("p", params.shape[0])
        self.solver = gauss_newton_solver("static_calibration", z, p,
                                          self.residual(ca.mtimes(ca.DM(self.basis), z), p), max_iter=100)

    @property
    def n_sensor_variables(self) -> int:
        return len(self.slots)

    def parameters(self, rest: checks.Rest, gravity_magnitude: float) -> np.ndarray:
        """The NLP parameter vector of a pose set (its nominal directions are the linearisation points)."""
        counts = np.array([len(r) for r in rest.rows], dtype=float)
        weight = np.sqrt(counts)[:, None] / np.maximum(rest.noise, _RESOLUTION * np.max(np.abs(rest.mean)))[None, :]
        u0 = rest.force / np.linalg.norm(rest.force, axis=1, keepdims=True)
        e1, e2 = tangent_basis(u0)
        return np.concatenate([m.ravel(order="F") for m in (rest.mean, weight, u0, e1, e2)] + [[gravity_magnitude]])

    def solve(self, params: np.ndarray) -> tuple[np.ndarray, dict]:
        """The variables x (n_x,) at the minimum (on the gauge) and the solver stats."""
        sol = self.solver(x0=np.zeros(self.basis.shape[1]), p=params)
        return self.basis @ np.asarray(sol["x"]).ravel(), dict(self.solver.stats())

    def theta(self, x: np.ndarray) -> np.ndarray:
        """Sensor parameters θ (N, 7) of variables x."""
        theta = np.zeros(7 * self.array.n)
        theta[self.slots] = x[:len(self.slots)] * self.scale[:len(self.slots)]
        return theta.reshape(-1, 7)

    def directions(self, x: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Unit specific-force directions u_p (P, 3) of variables x (array frame)."""
        u0, e1, e2 = pose_bases(params, self.array.n, self.n_poses)
        ab = x[len(self.slots):].reshape(-1, 2) * POSE_SCALE
        u = u0 + ab[:, :1] * e1 + ab[:, 1:] * e2
        return u / np.linalg.norm(u, axis=1, keepdims=True)

    def covariance(self, x: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Covariance (n_x, n_x) of the variables in their own units: B (J_zᵀJ_z)⁻¹ Bᵀ."""
        jz = np.asarray(self.jacobian(x, params)) @ self.basis
        return self.basis @ np.linalg.inv(jz.T @ jz) @ self.basis.T


@dataclass(frozen=True)
class StaticFit:
    """A static calibration: the result in the table calibration's form, and per pose the fitted specific-force
    direction (P, 3, array frame; gravity points the other way) with its 1σ angle (P,) rad and χ²/dof of the fit."""

    result: CalibrationResult
    rest: checks.Rest
    directions: np.ndarray
    direction_sigma: np.ndarray
    chi2_dof: float


def check_classes(classes: tuple[str, ...]) -> None:
    """Refuse classes a static calibration cannot estimate (positions)."""
    if "position" in classes:
        raise InputError(f"--estimate position with --static: {POSITION_NOTE}")


def check_setup(array: SensorArray, rest: checks.Rest, outputs: np.ndarray, gravity_magnitude: float,
                budget: np.ndarray) -> None:
    """Before the fit: a dead or stuck sensor (:func:`gfnav.calibration.checks.check_columns`, against the nominal
    array's specific force), and per pose the magnitude the array senses through its nominal axes against
    ``gravity_magnitude`` within ``checks.GROSS`` budget σ; ``budget`` (7,) θ order."""
    rows = np.concatenate(rest.rows)
    force = np.concatenate([np.repeat(f[None], len(r), axis=0) for f, r in zip(rest.force, rest.rows)])
    checks.check_columns(array, np.hstack([force, np.zeros((len(rows), 6))]), outputs[rows], budget)
    size, size_sigma = checks.sensed_magnitude(array.axes, rest, budget)
    off = np.abs(size - gravity_magnitude) / size_sigma
    if np.max(off) > checks.GROSS:
        p = int(np.argmax(off))
        raise InputError(f"wrong gravity magnitude? at rest the array senses |f| = {size[p]:.4f} m/s² in "
                         f"'{rest.labels[p]}', not {gravity_magnitude:.4f} (the sensor error budget allows "
                         f"±{checks.GROSS * size_sigma[p]:.2g}; if the sensors are worse, say so with --budget)",
                         where="--gravity-magnitude")


def _check_identifiable(problem: StaticLeastSquares, params: np.ndarray, budget: np.ndarray) -> None:
    """Refuse a pose set whose Jacobian at the prior, with the gauge rows, leaves a sensor parameter in a null
    direction (module doc), or that has fewer mean outputs than unknowns."""
    array, n_poses = problem.array, problem.n_poses
    n_s, gauge = problem.n_sensor_variables, len(problem.constraint)
    unknowns = n_s + 2 * n_poses - gauge
    needed = int(np.ceil((n_s - gauge) / max(array.n - 2, 1)))
    ask = "use six or more poses with gravity along well-spread directions (e.g. ±x, ±y, ±z up and between)"
    if array.n * n_poses < unknowns:
        raise InputError(f"{n_poses} static pose(s) found: their {array.n * n_poses} mean outputs cannot determine "
                         f"the {unknowns} unknowns (at least {max(needed, 2)} poses are needed); {ask}")
    columns = np.concatenate([budget[problem.slots % 7] / problem.scale[:n_s], np.ones(2 * n_poses) / POSE_SCALE])
    jac = np.asarray(problem.jacobian(np.zeros(len(problem.scale)), params)) * columns
    rows = problem.constraint * columns
    if len(rows):
        rows *= np.linalg.norm(jac, 2) / np.linalg.norm(rows, 2)
    bad, _ = identifiability(np.vstack([jac, rows])[None], np.ones((1, len(columns)), dtype=bool),
                             np.ones(len(columns)))
    bad_sensor = np.flatnonzero(bad[0, :n_s])
    if len(bad_sensor) or bad.any():
        names = [f"{array.ids[s // 7]}.{PARAMS[s % 7]}" for s in problem.slots[bad_sensor]] or ["pose directions"]
        listing = ", ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "")
        spread = np.linalg.svd(pose_bases(params, array.n, n_poses)[0], compute_uv=False)
        raise InputError(f"the {n_poses} static poses cannot identify {listing} (their gravity directions span "
                         f"{int(np.sum(spread > 0.05 * spread[0]))} dimension(s), singular values "
                         f"{', '.join(f'{v:.2f}' for v in spread)}); {ask}")


def pose_bases(params: np.ndarray, n_sensors: int, n_poses: int) -> list[np.ndarray]:
    """The nominal pose directions u0 and their tangent bases e1, e2 (P, 3 each) in an NLP parameter vector."""
    start = 2 * n_sensors * n_poses
    return [params[start + 3 * n_poses * i:start + 3 * n_poses * (i + 1)].reshape(3, n_poses).T for i in range(3)]


def calibrate_static(array: SensorArray, t: np.ndarray, outputs: np.ndarray, intervals: StaticIntervals,
                     gravity_magnitude: float, classes: tuple[str, ...] = ("bias", "scale", "axis"),
                     budget: dict[str, float] = ERROR_BUDGET) -> StaticFit:
    """Calibrate bias, scale and axis (``classes``) from the static ``intervals`` of a log (poses, in time order):
    times ``t`` (T,) s, outputs (T, N) m/s², ``gravity_magnitude`` m/s².  InputError for a position request, a pose
    set that cannot identify the parameters, or a fit that does not match the model (module doc)."""
    clock = {"start": time.perf_counter()}
    check_classes(classes)
    rest = poses_at_rest(t, outputs, intervals, array.axes, gravity_magnitude)
    if len(rest.rows) < 2 or np.any(np.array([len(r) for r in rest.rows]) < 2):
        raise InputError(f"{len(rest.rows)} static pose(s) of two or more samples found: at least six with gravity "
                         "along well-spread directions are needed")
    prior = budget_sigma(budget)
    check_setup(array, rest, outputs, gravity_magnitude, prior)
    mask = free_mask(array.n, classes)
    problem = StaticLeastSquares(array, len(rest.rows), mask)
    params = problem.parameters(rest, gravity_magnitude)
    clock["build"] = time.perf_counter()
    _check_identifiable(problem, params, prior)
    x, stats = problem.solve(params)
    clock["solve"] = time.perf_counter()
    cov_x = problem.covariance(x, params) * np.outer(problem.scale, problem.scale)
    theta = problem.theta(x)
    _check_common_scale(theta[:, 1], mask[:, 1], budget["scale"], gravity_magnitude)
    directions = problem.directions(x, params)
    n, n_s = array.n, problem.n_sensor_variables
    covariance = np.zeros((n, 7, 7))
    for i, si in enumerate(problem.slots):
        for j, sj in enumerate(problem.slots):
            if si // 7 == sj // 7:
                covariance[si // 7, si % 7, sj % 7] = cov_x[i, j]
    pose_cov = cov_x[n_s:, n_s:]
    direction_sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(
        np.stack([pose_cov[2 * p:2 * p + 2, 2 * p:2 * p + 2] for p in range(len(rest.rows))]))[:, -1], 0.0))
    chi2 = float(np.sum(np.asarray(problem.residual(x, params)) ** 2))
    dof = n * len(rest.rows) - (n_s + 2 * len(rest.rows) - len(problem.constraint))
    fitted = checks.Rest(rest.rows, rest.labels, rest.mean, gravity_magnitude * directions, rest.noise)
    predicted = theta[:, 0] + (1 + theta[:, 1]) * (fitted.force @ misaligned_axes(array.axes, theta[:, 2:4]).T)
    rows = np.concatenate(rest.rows)
    segment = np.concatenate([np.full(len(r), p) for p, r in enumerate(rest.rows)])
    residuals = outputs[rows] - predicted[segment]
    note = checks.check_fit(array, residuals, fitted, False)
    messages = [POSITION_NOTE] + ([note] if note else []) + _scatter_note(chi2, dof)
    sigma = np.sqrt(np.maximum(np.diagonal(covariance, axis1=1, axis2=2), 0.0))
    vague = [f"{array.ids[k]}.{PARAMS[j]}" for k, j in zip(*np.nonzero(mask & (sigma >= prior)))]
    if vague:
        messages.append("not determined better than the error budget (σ ≥ budget σ): " + ", ".join(vague))
    if not stats.get("success", False):
        messages.append(f"the solver stopped: {stats.get('return_status')}")
    condition = np.array([_condition(problem, x, params, k) for k in range(n)])
    timings = {name: clock[name] - clock["start"] for name in ("build", "solve")}
    result = CalibrationResult(array, theta, mask, covariance, rest.noise.copy(), residuals, segment,
                               list(rest.labels), condition, messages, int(stats.get("iter_count", 0)), timings,
                               dict(budget))
    return StaticFit(result, fitted, directions, direction_sigma, chi2 / max(dof, 1))


def _check_common_scale(scale: np.ndarray, estimated: np.ndarray, budget: float, gravity_magnitude: float) -> None:
    """A wrong G goes into every scale factor alike: refuse a mean scale error (over the n estimated sensors, each
    independent with σ = the scale budget) beyond COMMON_SCALE_SIGMAS · budget/√n, naming the G the sensors imply."""
    n = int(np.count_nonzero(estimated))
    if n < 2:
        return
    common = float(np.mean(scale[estimated]))
    if abs(common) > COMMON_SCALE_SIGMAS * budget / np.sqrt(n):
        raise InputError(f"wrong gravity magnitude? all {n} sensors read it {100 * common:+.2f} % off (a common "
                         f"scale error, {abs(common) * np.sqrt(n) / budget:.0f}× what independent scale errors of σ "
                         f"{budget:g} explain): the outputs imply G = {gravity_magnitude * (1 + common):.4f} m/s²",
                         where="--gravity-magnitude")


def _scatter_note(chi2: float, dof: int) -> list[str]:
    """A message when the pose means scatter more than the noise at rest predicts (χ² beyond its 0.1 % point)."""
    from scipy.special import chdtri

    if dof < 1 or chi2 <= chdtri(dof, 1e-3):
        return []
    return [f"the pose means scatter {np.sqrt(chi2 / dof):.2f}x more than the noise at rest predicts (chi2/dof "
            f"{chi2 / dof:.2f}, {dof} dof): the σ may be optimistic by that factor (bias drift during the log, or "
            "effects the model lacks)"]


def _condition(problem: StaticLeastSquares, x: np.ndarray, params: np.ndarray, sensor: int) -> float:
    """Condition number of one sensor's columns of the Jacobian (poses held), in typical units."""
    cols = np.flatnonzero(problem.slots // 7 == sensor)
    if not len(cols):
        return 1.0
    sv = np.linalg.svd(np.asarray(problem.jacobian(x, params))[:, cols], compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > _NULL_TOL * sv[0] else float("inf")
