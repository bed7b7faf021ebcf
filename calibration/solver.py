"""Weighted nonlinear least-squares calibration in CasADi (Ipopt with a Gauss–Newton Hessian).

Pipeline (all vectorised over samples):

1. model inputs per sample from the table log (f = Cᵀ(a − g), ω̇, ω); the
   set-up checks before the fit (:mod:`gfnav.calibration.checks`: dead columns,
   the outputs at rest against --gravity and the nominal layout);
2. per sensor, the exact compression of the T residuals to n_f (see
   :mod:`gfnav.calibration.model`): a thin QR of the feature matrix;
3. identifiability: the singular values of each sensor's Jacobian, its columns
   scaled by the error budget (the prior σ), at the prior; a parameter with a
   component in a null direction cannot be determined from the data.  Requested
   parameters that cannot be identified are an InputError (exit 2); of those
   only implied by the default set a minimal set is fixed at its prior (zero),
   not estimated (σ null in cal.json), and reported;
4. the NLP: minimise ½ Σ_k |z_k − R_k g(θ_k)|²/σ_k² over the free parameters,
   residuals from a one-sensor SX function mapped over the sensors, derivatives
   by AD, the Gauss–Newton Hessian JᵀWJ (upper triangle) passed to Ipopt as
   ``hess_lag``.  No parameter is shared between sensors, so JᵀWJ is block
   diagonal and the joint problem has the same minimiser as N separate
   per-sensor problems, whatever the weights w_k = 1/σ_k (so unit weights are
   used and σ_k is estimated afterwards);
5. residuals per sample from the one-sample model function mapped over the
   samples (their sum of squares equals the compressed objective); per-sensor
   residual-based noise σ̂_k² = RSS_k/(T − n_k); covariance per block, correlations,
   condition numbers.  The covariance of the free parameters includes the
   fixed ones' budget (Schmidt "consider" covariance): with K = (J_fᵀJ_f)⁻¹J_fᵀJ_x
   the sensitivity of the free estimates to the fixed parameters x (held at 0
   while the truth is x ~ N(0, P_x)),

       C_ff = σ̂²(J_fᵀJ_f)⁻¹ + K P_x Kᵀ,   C_fx = K P_x,   C_xx = P_x,

   so a parameter confounded with fixed ones gets a σ that includes the
   confounding; one whose σ is then not below its budget is named as not
   determined;
6. the fit check: residual RMS against the noise at rest (refused above
   ``checks.RESIDUAL_LIMIT``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from gfnav.calibration import checks
from gfnav.calibration.model import (
    CLASSES,
    ERROR_BUDGET,
    PARAM_SCALE,
    PARAMS,
    budget_sigma,
    coefficient_functions,
    features,
    kinematic_data,
    map_samples,
    one_sample_function,
    sensor_constants,
)
from gfnav.calibration.schedule import TableLog, segment_kinematics
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray

__all__ = ["CalibrationResult", "Compressed", "Estimate", "Factors", "LeastSquares", "calibrate", "estimate",
           "free_mask", "free_parameters", "gauss_newton_solver", "identifiability", "model_inputs", "parse_estimate"]

DEFAULT_ESTIMATE = ("bias", "scale", "axis")
_NULL_TOL = 1e-8  # singular values below this fraction of the largest are null directions


def parse_estimate(text: str | None) -> tuple[tuple[str, ...], bool]:
    """Parameter classes from ``--estimate`` (comma list) and whether they were requested explicitly."""
    if text is None:
        return DEFAULT_ESTIMATE, False
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in CLASSES]
    if unknown or not names:
        raise InputError(f"--estimate: unknown parameter class(es) {', '.join(unknown) or '(none)'} "
                         f"(expected a comma list of {', '.join(CLASSES)})")
    return names, True


def free_mask(n_sensors: int, estimate: tuple[str, ...]) -> np.ndarray:
    """(N, 7) bool: which parameters the classes ``estimate`` ask for."""
    mask = np.zeros((n_sensors, 7), dtype=bool)
    for name in estimate:
        mask[:, list(CLASSES[name])] = True
    return mask


@dataclass(frozen=True)
class Compressed:
    """One data set in compressed form (see :mod:`gfnav.calibration.model`): r (N, n_f, n_f) upper
    triangular, z (N, n_f) = Qᵀy, rest (N,) = |y − Q z|² per sensor."""

    r: np.ndarray
    z: np.ndarray
    rest: np.ndarray


class Factors:
    """Thin QR factors Φ_k = Q_k R_k of every sensor's feature matrix; ``kin`` (T, 9) model inputs.

    They depend on the table kinematics only, so one factorisation serves any number of
    output records of the same schedule (the Monte Carlo uses that).
    """

    def __init__(self, array: SensorArray, kin: np.ndarray, n_features: int):
        qr = [np.linalg.qr(features(kin, array.positions[k], n_features)) for k in range(array.n)]
        self.q = [q for q, _ in qr]
        self.r = np.stack([r for _, r in qr])

    @property
    def n_features(self) -> int:
        return self.r.shape[1]

    def compress(self, outputs: np.ndarray) -> Compressed:
        """The compressed form of outputs (T, N) m/s²."""
        z = np.stack([q.T @ outputs[:, k] for k, q in enumerate(self.q)])
        rest = np.array([np.sum((outputs[:, k] - q @ z[k]) ** 2) for k, q in enumerate(self.q)])
        return Compressed(self.r, z, rest)


def identifiability(jacobians: np.ndarray, mask: np.ndarray,
                    scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unidentifiable parameters (N, 7) bool and a minimal set to fix (N, 7) bool.

    ``jacobians`` (N, n_f, 7): R_k ∂g/∂θ per sensor.  Columns are scaled by ``scale``
    (7,), the error budget by default (the information relative to the prior); the
    null space is where the singular values are below ``_NULL_TOL`` of the largest; a
    parameter is unidentifiable when its unit vector has a component > 1e-6 in it.
    The set to fix is built greedily: the most affected parameter (the one the data
    say least about relative to its budget) first, until the rest has full rank.
    """
    scale = budget_sigma() if scale is None else scale
    bad = np.zeros_like(mask)
    fix = np.zeros_like(mask)
    for k in range(len(jacobians)):
        free = np.flatnonzero(mask[k])
        while len(free):
            j = jacobians[k][:, free] * scale[free]
            _, sv, vt = np.linalg.svd(j, full_matrices=True)
            sv = np.concatenate([sv, np.zeros(len(free) - len(sv))])
            null = vt[sv <= _NULL_TOL * max(sv[0], 1e-300)]
            if not len(null):
                break
            weight = np.linalg.norm(null, axis=0)
            bad[k, free[weight > 1e-6]] = True
            worst = free[int(np.argmax(weight))]
            fix[k, worst] = True
            free = free[free != worst]
    return bad, fix


def gauss_newton_solver(name: str, x, p, residuals, max_iter: int):
    """Ipopt minimising ½|r(x; p)|² with the Gauss–Newton Hessian JᵀJ (upper triangle) as ``hess_lag``; ``x``, ``p``
    and ``residuals`` are CasADi MX (variables, parameters, residual vector)."""
    import casadi as ca

    jac = ca.jacobian(residuals, x)
    sigma = ca.MX.sym("sigma")
    hess = ca.Function("nlp_hess_l", {"x": x, "p": p, "lam_f": sigma,
                                      "hess_gamma_x_x": sigma * ca.triu(ca.mtimes(jac.T, jac))},
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    opts = {"hess_lag": hess, "print_time": False, "error_on_fail": False,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": max_iter}}
    return ca.nlpsol(name, "ipopt", {"x": x, "p": p, "f": 0.5 * ca.sumsqr(residuals)}, opts)


class LeastSquares:
    """The CasADi Gauss–Newton NLP for N sensors with n_f features and a fixed free-parameter mask.

    Built once, solved for any data of that shape (the Monte Carlo reuses it).
    """

    def __init__(self, n_sensors: int, n_features: int, mask: np.ndarray):
        import casadi as ca

        self.mask = np.asarray(mask, dtype=bool)
        self.n_features = n_features
        coeff, self.jac_g = coefficient_functions(n_features)
        self.coeff = coeff
        # One-sensor compressed residual e = (z − R g(θ))·w, mapped over the sensors.
        th = ca.SX.sym("theta", 7)
        c = ca.SX.sym("const", 12)
        rr = ca.SX.sym("r", n_features, n_features)
        zz = ca.SX.sym("z", n_features)
        w = ca.SX.sym("w")
        e = ca.Function("e", [th, c, rr, zz, w], [(zz - ca.mtimes(rr, coeff(th, c))) * w])
        emap = e.map(n_sensors)
        free = np.flatnonzero(self.mask.ravel())  # θ stacked sensor by sensor
        scale = np.tile(PARAM_SCALE, n_sensors)[free]
        x = ca.MX.sym("x", len(free))
        theta0 = ca.MX.sym("theta0", 7 * n_sensors)
        consts = ca.MX.sym("consts", 12, n_sensors)
        rs = ca.MX.sym("rs", n_features, n_features * n_sensors)
        zs = ca.MX.sym("zs", n_features, n_sensors)
        ws = ca.MX.sym("ws", 1, n_sensors)
        select = ca.DM(ca.Sparsity.triplet(7 * n_sensors, len(free), list(free), list(range(len(free)))),
                       list(scale))
        theta = theta0 + ca.mtimes(select, x)
        res = ca.vec(emap(ca.reshape(theta, 7, n_sensors), consts, rs, zs, ws))
        p = ca.vertcat(theta0, ca.vec(consts), ca.vec(rs), ca.vec(zs), ca.vec(ws))
        self.solver = gauss_newton_solver("calibration", x, p, res, max_iter=50)
        self.free = free
        self.scale = scale

    def solve(self, consts: np.ndarray, data: Compressed, weights: np.ndarray,
              theta0: np.ndarray) -> tuple[np.ndarray, dict]:
        """Estimates θ (N, 7) from prior θ0 (N, 7) (fixed parameters keep their prior) and solver stats;
        ``weights`` (N,) are w_k = 1/σ_k."""
        p = np.concatenate([theta0.ravel(), consts.ravel(), np.concatenate(list(data.r), axis=1).T.ravel(),
                            data.z.ravel(), weights])
        sol = self.solver(x0=np.zeros(len(self.free)), p=p)
        theta = theta0.ravel().copy()
        theta[self.free] += np.asarray(sol["x"]).ravel() * self.scale
        return theta.reshape(-1, 7), dict(self.solver.stats())


@dataclass
class CalibrationResult:
    """Estimates and their uncertainty for every sensor of an array (array order)."""

    array: SensorArray
    theta: np.ndarray  # (N, 7) see gfnav.calibration.model.PARAMS
    estimated: np.ndarray  # (N, 7) bool: free parameters
    covariance: np.ndarray  # (N, 7, 7): fixed parameters of the requested classes at their budget, others zero
    noise_sigma: np.ndarray  # (N,) residual-based σ̂ per sample, m/s²
    residuals: np.ndarray  # (T, N) m/s²
    segment: np.ndarray  # (T,) segment index per sample
    segment_labels: list[str]
    condition: np.ndarray  # (N,) condition number of each sensor's J in typical units
    messages: list[str] = field(default_factory=list)
    iterations: int = 0
    timings: dict = field(default_factory=dict)
    budget: dict = field(default_factory=lambda: dict(ERROR_BUDGET))  # 1σ per class, the fixed parameters' prior

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations (N, 7)."""
        return np.sqrt(np.maximum(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0))

    def correlations(self) -> np.ndarray:
        """Correlation matrices (N, 7, 7) of the estimates (zero for fixed parameters)."""
        s = self.sigma
        denom = s[:, :, None] * s[:, None, :]
        return np.divide(self.covariance, denom, out=np.zeros_like(self.covariance), where=denom > 0)

    def residual_rms(self) -> np.ndarray:
        """RMS residual per sensor (N,), m/s²."""
        return np.sqrt(np.mean(self.residuals**2, axis=0))

    def segment_rms(self) -> np.ndarray:
        """RMS residual per segment and sensor (n_segments, N), m/s²."""
        n_seg = len(self.segment_labels)
        sums = np.zeros((n_seg, self.array.n))
        np.add.at(sums, self.segment, self.residuals**2)
        counts = np.bincount(self.segment, minlength=n_seg)[:, None]
        return np.sqrt(sums / np.maximum(counts, 1))


def model_inputs(table: TableLog, gravity: np.ndarray) -> np.ndarray:
    """Per-sample model inputs (T, 9) from a table log and the navigation-frame gravity (m/s²)."""
    return kinematic_data(table.specific_force(gravity), table.angular_accel, table.angular_rate)


@dataclass(frozen=True)
class Estimate:
    """Estimates θ (N, 7), covariance (N, 7, 7), residual-based noise σ̂ (N,) and RSS (N,)."""

    theta: np.ndarray
    covariance: np.ndarray
    noise_sigma: np.ndarray
    rss: np.ndarray
    condition: np.ndarray
    stats: dict


def estimate(problem: LeastSquares, consts: np.ndarray, data: Compressed, n_samples: int,
             consider: np.ndarray | None = None) -> Estimate:
    """Solve one compressed data set and attach σ̂_k² = RSS_k/(T − n_k) and the covariance (see module doc).

    ``consider`` (N, 7): prior σ of fixed parameters whose uncertainty the covariance includes (zero or
    None: taken as exact).  A sensor whose Jacobian is singular at the estimate gets condition inf and a
    NaN covariance.
    """
    n, mask = len(consts), problem.mask
    consider = np.zeros((n, 7)) if consider is None else np.where(mask, 0.0, consider)
    theta, stats = problem.solve(consts, data, np.ones(n), np.zeros((n, 7)))
    g = np.stack([np.asarray(problem.coeff(theta[k], consts[k])).ravel() for k in range(n)])
    rss = np.sum((data.z - np.einsum("kij,kj->ki", data.r, g)) ** 2, axis=1) + data.rest
    noise = np.sqrt(rss / np.maximum(n_samples - mask.sum(axis=1), 1))
    cov = np.zeros((n, 7, 7))
    cond = np.zeros(n)
    for k in range(n):
        free, fixed = np.flatnonzero(mask[k]), np.flatnonzero(consider[k] > 0)
        jac = data.r[k] @ np.asarray(problem.jac_g(theta[k], consts[k]))
        jk = jac[:, free]
        sv = np.linalg.svd(jk * PARAM_SCALE[free], compute_uv=False)
        cond[k] = sv[0] / sv[-1] if len(sv) == len(free) and sv[-1] > _NULL_TOL * sv[0] else np.inf
        if not np.isfinite(cond[k]):
            cov[k][np.ix_(free, free)] = np.nan
            continue
        inverse = np.linalg.inv(jk.T @ jk)
        gain = inverse @ jk.T @ jac[:, fixed]  # K: free estimates per unit of the fixed parameters
        prior = np.diag(consider[k, fixed] ** 2)
        cov[k][np.ix_(free, free)] = noise[k] ** 2 * inverse + gain @ prior @ gain.T
        cov[k][np.ix_(free, fixed)] = gain @ prior
        cov[k][np.ix_(fixed, free)] = (gain @ prior).T
        cov[k][np.ix_(fixed, fixed)] = prior
    return Estimate(theta, cov, noise, rss, cond, stats)


def free_parameters(array: SensorArray, r: np.ndarray, classes: tuple[str, ...], explicit: bool,
                    budget: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
    """The free-parameter mask (N, 7) after the identifiability check, and messages.

    An unidentifiable requested parameter is an InputError when ``explicit``;
    otherwise a minimal set is fixed at the prior (0) and named in a message.
    """
    n = array.n
    mask = free_mask(n, classes)
    consts = sensor_constants(array)
    _, jac_g = coefficient_functions(r.shape[1])
    jacobians = np.stack([r[k] @ np.asarray(jac_g(np.zeros(7), consts[k])) for k in range(n)])
    bad, fix = identifiability(jacobians, mask, budget)
    if not bad.any():
        return mask, []
    names = [f"{array.ids[k]}.{PARAMS[j]}" for k, j in zip(*np.nonzero(bad))]
    listing = ", ".join(names[:12]) + (f" and {len(names) - 12} more" if len(names) > 12 else "")
    if explicit:
        raise InputError(f"the schedule cannot identify the requested parameter(s) {listing} (not excited, or "
                         "confounded with other parameters): use static poses with gravity along six or more "
                         "directions and spins at two or more rates about two or more axes")
    fixed = [f"{array.ids[k]}.{PARAMS[j]}" for k, j in zip(*np.nonzero(fix))]
    return mask & ~fix, [f"not identifiable from this schedule: {listing}; fixed at the prior 0 (not "
                         "estimated; their budget σ is in the other estimates' σ): " + ", ".join(fixed)]


def calibrate(array: SensorArray, kin: np.ndarray, outputs: np.ndarray, classes: tuple[str, ...] = DEFAULT_ESTIMATE,
              explicit: bool = False, segment: np.ndarray | None = None, segment_labels: list[str] | None = None,
              budget: dict[str, float] = ERROR_BUDGET) -> CalibrationResult:
    """Calibrate from model inputs ``kin`` (T, 9) and outputs (T, N) m/s² (see module doc).

    ``explicit``: the classes were requested by the user, so an unidentifiable
    one is an InputError; otherwise it is fixed at its prior with a message.
    ``segment``/``segment_labels``: the log's segments (found from ``kin`` when None).
    ``budget``: the sensor error budget, 1σ per class (the set-up checks' tolerance and
    the prior of the fixed parameters).  A set-up or fit that does not match the model
    is an InputError (:mod:`gfnav.calibration.checks`).
    """
    clock = {"start": time.perf_counter()}
    n, n_samples = array.n, len(kin)
    n_features = 13 if "position" in classes else 4
    if n_samples <= n_features:
        raise InputError(f"{n_samples} samples are too few to calibrate (need more than {n_features})")
    if segment is None:
        segment, segment_labels = segment_kinematics(kin[:, 6:9], kin[:, 3:6], kin[:, 0:3])
    prior = budget_sigma(budget)
    checks.check_columns(array, kin, outputs, prior)
    rest = checks.rest_poses(kin, outputs, segment, segment_labels)
    checks.check_rest(array, rest, prior)
    factors = Factors(array, kin, n_features)
    data = factors.compress(outputs)
    clock["compress"] = time.perf_counter()
    mask, messages = free_parameters(array, data.r, classes, explicit, prior)
    problem = LeastSquares(n, factors.n_features, mask)
    clock["build"] = time.perf_counter()
    consts = sensor_constants(array)
    est = estimate(problem, consts, data, n_samples, np.where(free_mask(n, classes), prior, 0.0))
    clock["solve"] = time.perf_counter()
    singular = [array.ids[k] for k in np.flatnonzero(~np.isfinite(est.condition))]
    if singular:
        raise InputError(f"the fit is degenerate for sensor(s) {', '.join(singular)} (their estimated sensitivity "
                         "leaves some parameter undetermined): a dead sensor, or a wrong --gravity")
    # Residuals per sample from the one-sample model mapped over the samples.
    residuals = outputs - map_samples(one_sample_function(n), [est.theta.T, consts.T], kin)
    clock["residuals"] = time.perf_counter()
    if not np.allclose(np.sum(residuals**2, axis=0), est.rss, rtol=1e-6, atol=1e-12 * n_samples):
        raise RuntimeError("compressed and per-sample residuals disagree (internal error)")
    note = checks.check_fit(array, residuals, rest, "position" in classes)
    messages += [note] if note else []
    sigma = np.sqrt(np.maximum(np.diagonal(est.covariance, axis1=1, axis2=2), 0.0))
    vague = [f"{array.ids[k]}.{PARAMS[j]}" for k, j in zip(*np.nonzero(mask & (sigma >= prior)))]
    if vague:
        messages.append("not determined better than the error budget (σ ≥ budget σ): " + ", ".join(vague))
    if not est.stats.get("success", False):
        messages.append(f"the solver stopped: {est.stats.get('return_status')}")
    timings = {name: clock[name] - clock["start"] for name in ("compress", "build", "solve", "residuals")}
    return CalibrationResult(array, est.theta, mask, est.covariance, est.noise_sigma, residuals,
                             np.asarray(segment), list(segment_labels), est.condition, messages,
                             int(est.stats.get("iter_count", 0)), timings, dict(budget))
