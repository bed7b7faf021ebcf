"""The error model of the gyro-free EKF, in readable form: the specification the compiled kernel is tested against.

Error state e (see :mod:`gfnav.filter.error_state`): δp, δv (navigation frame), φ (left,
navigation frame), δω (body frame), then the per-sensor blocks, every component
*estimate minus truth*.

**Sensor errors.**  Each per-sensor block enters the outputs through its sensitivity
g_k,s = ∂y_s/∂e_k,s, affine in the kinematic vector x = [ω̇, f, ωωᵀ terms]
(:data:`gfnav.geometry.KINEMATIC_TERMS`): bias 1, misalignment α and β the output of
the tangent axes u1, u2 (u·a, a the specific force at the sensor, see
:mod:`gfnav.sensor_model`), scale factor κ the output of the axis itself (s·a).  The
estimates compensate the outputs: the bias is subtracted, the scale divided out
(y_c = (y − b̂)/(1 + κ̂), folded into the unmixing's columns), the axes tilted by (α̂, β̂)
in the unmixing (:func:`compensation`).

**Process model.**  The unmixed outputs u = [ω̇, f] of the compensated outputs drive
the nominal: ω integrates ω̇, q, v, p integrate ω and f.  On a component c whose ω̇ the
array cannot sense (paper10: x) the nominal rate integrates the estimate â_c of an
angular-acceleration state instead; its error δa_c = â_c − a_c is a random walk
(δȧ = n_j, PSD ``motion.unobserved_angular_jerk_psd``) and δω̇_c = δa_c + n_ω (small PSD
``motion.unobserved_angular_accel_psd``), so the rate is predicted through a zero
crossing instead of stalling at zero.  Linearised: δṗ = δv, δv̇ = Ĉ δf − [Ĉf̂]× φ,
φ̇ = Ĉ δω, δω̇ = δ(ω̇) + Σ_c e_c δa_c, with δ[ω̇, f] = −U G δs + U n: U the unmixing
matrix, G the sensitivities (:func:`sensitivity_blocks`), n the output noise.  Sensor
errors follow random walks.  The velocity error's mean gains the second-order term of the attitude
error, −½ (S − tr(S) I) Ĉf with S = P_φφ + x_φx_φᵀ (:func:`attitude_mean_drift`; about ½ g σ²_tilt along gravity).

**Centripetal measurement.**  The interval mean of the unmixed quadratic terms ωₐω_b
(those the array observes) against the nominal rate: H = [−∂(ωₐω_b)/∂ω, −U_ab G, 0]
(:func:`centripetal_jacobian`), seen through the interval-*mean* rate error δω̄ = δω_end − ξ
(ξ the rate noise's interval weighting), which carries half of the interval's drift of the
rate error: H[:, c] −= ½ H_ω Φ_ω,c for every non-navigation state c (the angular-acceleration
states: Φ_ω,a = T e_c, the −(T/2) H_ω,c column).  The Gaussian moment terms of the quadratic
use Cov(δω̄) = P_ωω − (2/3) Q_ω̇ T (:func:`mean_rate_covariance`).

**Leakage.**  The unsensed terms leak into the compensated terms through the estimated
axes (:func:`unsensed_leakage`); the nominal subtracts the leak of its own â and ω̂_a ω̂_b.

**Reset.**  Feeding the estimate back (p, v, ω and the sensor estimates subtracted,
q ← exp(−φ̂) ⊗ q) maps the covariance with G = ∂e⁺/∂e (:func:`reset_jacobian`).

Adding a per-sensor block: its sensitivity (:func:`sensitivity_map`), its compensation
(:func:`compensation`) and its true value in :class:`gfnav.sensor_model.SensorErrors`
(:func:`true_sensor_errors`).
"""

from __future__ import annotations

import numpy as np

from gfnav.filter.error_state import NAV_DIM, RATE, SENSOR_BLOCKS, ErrorState
from gfnav.geometry import SensorArray, design_matrix
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_rotvec, skew
from gfnav.sensor_model import SensorErrors, misaligned_axes, tangent_basis
from gfnav.solvers import ArraySolver, restricted_unmixing

__all__ = [
    "QUADRATIC_PAIRS",
    "attitude_mean_drift",
    "centripetal_jacobian",
    "compensation",
    "continuous_error_model",
    "estimated_axes",
    "estimated_design",
    "invariant_correction",
    "invariant_error",
    "invariant_error_model",
    "invariant_reset_jacobian",
    "invariant_second_order",
    "invariant_second_order_mean",
    "mean_rate_covariance",
    "reset_jacobian",
    "sensitivity_blocks",
    "sensitivity_map",
    "sensor_sensitivity",
    "so3_left_jacobian",
    "standard_covariance",
    "standard_error_map",
    "term_noise",
    "true_sensor_errors",
    "unsensed_leakage",
]

#: Rate components (a, b) of the quadratic kinematic terms 6…11, [ω₁², ω₂², ω₃², ω₁ω₂, ω₁ω₃, ω₂ω₃].
QUADRATIC_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def sensitivity_map(array: SensorArray) -> np.ndarray:
    """Affine maps (K, N, 13) of the sensitivities of every block of :data:`SENSOR_BLOCKS`.

    g_k,s = map[k, s, :12] · x + map[k, s, 12] for the kinematic vector x (12,).
    """
    u1, u2 = tangent_basis(array.axes)
    ones, zeros = np.ones((array.n, 1)), np.zeros((array.n, 1))
    affine = {"bias": np.hstack([np.zeros((array.n, 12)), ones]),  # ∂y/∂b = 1
              "alpha": np.hstack([design_matrix(array.positions, u1), zeros]),  # ∂y/∂α = u1·a
              "beta": np.hstack([design_matrix(array.positions, u2), zeros]),  # ∂y/∂β = u2·a
              "scale": np.hstack([design_matrix(array.positions, array.axes), zeros])}  # ∂y/∂κ = s·a
    return np.stack([affine[b.name] for b in SENSOR_BLOCKS])


def sensor_sensitivity(smap: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Sensitivities g (K, N) of every per-sensor block at the kinematic vector x (12,)."""
    return smap[..., :12] @ x + smap[..., 12]


def sensitivity_blocks(rows: np.ndarray, sens: np.ndarray, state: ErrorState) -> np.ndarray:
    """∂(rows · y)/∂(sensor errors) (k, B·N) = [rows·diag(g_b) for each block b of ``state``].

    ``rows`` (k, N) unmixing rows, ``sens`` (K, N) the sensitivities of every block of :data:`SENSOR_BLOCKS`.
    """
    by_name = dict(zip((b.name for b in SENSOR_BLOCKS), sens))
    return np.concatenate([rows * by_name[b] for b in state.blocks], axis=1)


def compensation(solver: ArraySolver, state: ErrorState, estimates: np.ndarray, sigma: np.ndarray,
                 design: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Output offset (N,) and unmixing (12, N) of the compensated outputs: terms = (y − offset) Uᵀ.

    ``estimates`` (B·N,) the sensor-error estimates in state order, ``sigma`` (N,) the output noise σ,
    ``design`` their :func:`estimated_design` when already at hand (computed here otherwise).
    The unmixing includes the scale compensation: U = U_axes · diag(1/(1 + κ̂)), and U_axes weighs the
    compensated outputs, whose noise σ is sigma/(1 + κ̂).
    """
    est = state.unpack_sensors(estimates)
    gain = 1.0 + est.get("scale", np.zeros(state.n))
    design = estimated_design(solver, state, estimates) if design is None else design
    return est.get("bias", np.zeros(state.n)), restricted_unmixing(design, sigma / gain, solver.observable) / gain


def estimated_axes(solver: ArraySolver, state: ErrorState, estimates: np.ndarray,
                   basis: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Sensitive axes (N, 3) tilted by the misalignment estimates (B·N,) in state order; ``basis`` the
    :func:`~gfnav.sensor_model.tangent_basis` of the array's axes when already at hand."""
    est, zero = state.unpack_sensors(estimates), np.zeros(state.n)
    return misaligned_axes(solver.array.axes, np.column_stack([est.get("alpha", zero), est.get("beta", zero)]),
                           basis)


def estimated_design(solver: ArraySolver, state: ErrorState, estimates: np.ndarray,
                     basis: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Design matrix (N, 12) of the array with the :func:`estimated_axes` (``basis`` as there)."""
    return design_matrix(solver.array.positions, estimated_axes(solver, state, estimates, basis))


def unsensed_leakage(solver: ArraySolver, state: ErrorState, estimates: np.ndarray, umix: np.ndarray,
                     design: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """How the terms the layout cannot sense leak into the compensated terms: (indices (U,), L (12, U)).

    Along the estimated (tilted) axes the outputs contain (1 + κ̂) M_u(ŝ) x_u, the design-matrix columns of the
    unsensed kinematic terms x_u (paper10: ω̇x and ω_y ω_z) scaled by the estimated gain; the unmixing ``umix``
    (12, N) of :func:`compensation` (which divides the gain out) passes L = umix diag(1 + κ̂) M_u(ŝ) of them
    into the terms, which the nominal removes: terms −= L x̂_u (x̂_u from the nominal: â for ω̇, ω̂_a ω̂_b for
    the products).  ``design`` as in :func:`compensation`.
    """
    gain = 1.0 + state.unpack_sensors(estimates).get("scale", np.zeros(state.n))
    cols = np.flatnonzero(~solver.observable)
    design = estimated_design(solver, state, estimates) if design is None else design
    return cols, (umix * gain) @ design[:, cols]


def true_sensor_errors(errors: SensorErrors, state: ErrorState) -> np.ndarray:
    """The true values (B·N,) of the per-sensor blocks in state order."""
    return state.pack_sensors({"bias": errors.bias, "alpha": errors.misalignment[:, 0],
                               "beta": errors.misalignment[:, 1], "scale": errors.scale})


def term_noise(umix: np.ndarray, sigma: np.ndarray, h: float, unobserved_accel: np.ndarray,
               accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample covariance (12, 12) of the unmixed terms and the PSD (6, 6) of the [ω̇, f] process noise.

    ``sigma`` (N,) output noise σ per sample, ``h`` the sample step (s); the ω̇ components the array
    cannot sense (``unobserved_accel`` (3,) bool) get the random-walk PSD ``accel_psd`` (rad²/s³).
    """
    cov = (umix * sigma**2) @ umix.T
    qc = cov[0:6, 0:6] * h
    qc[np.flatnonzero(unobserved_accel), np.flatnonzero(unobserved_accel)] += accel_psd
    return cov, qc


def continuous_error_model(c: np.ndarray, f_body: np.ndarray, bmat: np.ndarray,
                           accel_axes: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time F (12+M+A square) and noise input L (12+M+A, 6) of the error state.

    ``c`` body→navigation matrix, ``f_body`` specific force (m/s²), ``bmat`` (6, M) = ∂[ω̇, f]/∂(−δs)
    (:func:`sensitivity_blocks` of the [ω̇, f] unmixing rows), ``accel_axes`` the rate components of the
    A angular-acceleration states (δω̇_c = δa_c; their own noise, the jerk, is not an input of L).  The
    filter uses the closed-form discretisation of this model; tests and the per-sample baseline of
    ``experiments/bench_ekf`` use it directly.
    """
    m, n_a = bmat.shape[1], len(accel_axes)
    p, v, att, rate = ErrorState.position, ErrorState.velocity, ErrorState.attitude, ErrorState.rate
    dim = NAV_DIM + m + n_a
    f = np.zeros((dim, dim))
    f[p, v] = np.eye(3)
    f[v, att] = -skew(c @ f_body)
    f[att, rate] = c
    f[v, NAV_DIM:NAV_DIM + m] = -c @ bmat[3:6]
    f[rate, NAV_DIM:NAV_DIM + m] = -bmat[0:3]
    for j, comp in enumerate(accel_axes):
        f[RATE + comp, NAV_DIM + m + j] = 1.0
    ell = np.zeros((dim, 6))
    ell[v, 3:6] = c
    ell[rate, 0:3] = np.eye(3)
    return f, ell


def centripetal_jacobian(w: np.ndarray, pairs: np.ndarray, rows: np.ndarray, sens: np.ndarray,
                         state: ErrorState, phi_rate: np.ndarray) -> np.ndarray:
    """H (m, dim) of the centripetal measurement of the m observed products ω_a ω_b over an interval.

    ``w`` (3,) the nominal interval-mean rate, ``pairs`` (m, 2) the components (a, b) of each product,
    ``rows`` (m, N) their unmixing rows, ``sens`` (K, N) the sensitivities of every block of
    :data:`SENSOR_BLOCKS`, ``phi_rate`` (3, dim) the δω rows of the interval's Φ.  The state holds δω
    at the interval's end; the measurement sees its mean, δω − ½ Φ_ω,c δe_c over the non-navigation states.
    """
    h = np.zeros((len(pairs), state.dim))
    for i, (a, b) in enumerate(pairs):
        h[i, RATE + a] -= w[b]
        h[i, RATE + b] -= w[a]
    h[:, state.sensors] = -sensitivity_blocks(rows, sens, state)
    h[:, NAV_DIM:] -= 0.5 * h[:, ErrorState.rate] @ phi_rate[:, NAV_DIM:]
    return h


def mean_rate_covariance(p_rate: np.ndarray, qc_rate: np.ndarray, t_len: float) -> np.ndarray:
    """Cov(δω̄) (3, 3) of the interval-mean rate error δω̄ = δω_end − ξ, ξ = ∫₀ᵀ n(s) s/T ds.

    ``p_rate`` P_ωω at the interval end, ``qc_rate`` the PSD of the rate noise n (rad²/s³), ``t_len`` T (s):
    P_ωω − E[δω ξᵀ] − E[ξ δωᵀ] + E[ξ ξᵀ] = P_ωω − 2 (Q T/2) + Q T/3 = P_ωω − (2/3) Q T.
    """
    return p_rate - 2.0 / 3.0 * qc_rate * t_len


def attitude_mean_drift(p_att: np.ndarray, c: np.ndarray, f_body: np.ndarray) -> np.ndarray:
    """The mean (3,) m/s² (navigation frame) that the attitude error adds to the velocity error rate at second order.

    Given the data the truth is C = exp(−[φ]×) Ĉ with φ ~ N(x_φ, P_φφ) about the nominal Ĉ, so
    ė_v = Ĉf − exp(−[φ]×) Ĉf = [φ]× Ĉf − ½ [φ]×² Ĉf + O(φ³); with E[[φ]×²] = S − tr(S) I, S = E[φφᵀ] =
    P_φφ + x_φ x_φᵀ, the mean is −½ (S − tr(S) I) Ĉf: the rotated specific force the truth integrates is on
    average shorter than Ĉf by ½ tr(S_⊥)|f|, S_⊥ the attitude second moment across f (for f ≈ −g,
    ½ g (S_NN + S_EE) along gravity).  ``p_att`` S (3, 3) rad², ``c`` Ĉ body→navigation, ``f_body`` f̂ (3,) m/s².
    """
    cf = c @ f_body
    return -0.5 * (p_att @ cf - np.trace(p_att) * cf)


def reset_jacobian(phi: np.ndarray, dim: int) -> np.ndarray:
    """G = ∂e⁺/∂e of the reset that feeds back the estimate: I except the attitude block I − ½[φ̂]×."""
    g = np.eye(dim)
    g[ErrorState.attitude, ErrorState.attitude] -= 0.5 * skew(phi)
    return g


# ---- the right-invariant (SE₂(3)) error definition: a prototype of the numpy reference path (issue 9)
#
# The state's navigation part holds ξ = (ξ_p, ξ_v, φ) in the log coordinates of the right-invariant error
# η = X̂ X⁻¹ = exp(ξ) of the extended pose X = (C, v, p − o), positions relative to an origin o near the vehicle:
# exp(φ) = Ĉ Cᵀ (φ as in the standard definition), J(φ) ξ_v = v̂ − exp(φ) v, J(φ) ξ_p = (p̂ − o) − exp(φ) (p − o),
# J the left Jacobian of SO(3).  The truth is X = exp(−ξ) X̂.

def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """J(φ) (3, 3) = I + (1 − cos θ)/θ² [φ]× + (θ − sin θ)/θ³ [φ]×², θ = |φ| rad: exp([φ]×) = I + [φ]× J(φ)."""
    theta, k = float(np.linalg.norm(phi)), skew(phi)
    if theta < 1e-5:  # the series to O(θ²): errors below 1e-16
        return np.eye(3) + k / 2 + k @ k / 6
    return np.eye(3) + (1 - np.cos(theta)) / theta**2 * k + (theta - np.sin(theta)) / theta**3 * k @ k


def _rotation(phi: np.ndarray) -> np.ndarray:
    """exp([φ]×) (3, 3) of a rotation vector φ (3,) rad."""
    return np.eye(3) + skew(phi) @ so3_left_jacobian(phi)


def invariant_error(nominal: tuple, truth: tuple, origin: np.ndarray) -> np.ndarray:
    """ξ = (ξ_p, ξ_v, φ) (9,) = log(X̂ X⁻¹) of the nominal (q̂, v̂, p̂) against the truth (q, v, p) (quaternions
    body→navigation, navigation frame m/s and m), positions relative to ``origin`` (3,) m."""
    (q_hat, v_hat, p_hat), (q, v, p) = nominal, truth
    phi = quat_to_rotvec(quat_multiply(q_hat, quat_conjugate(q)))
    r, jac = _rotation(phi), so3_left_jacobian(phi)
    return np.concatenate([np.linalg.solve(jac, (p_hat - origin) - r @ (p - origin)),
                           np.linalg.solve(jac, v_hat - r @ v), phi])


def invariant_correction(q: np.ndarray, v: np.ndarray, p_rel: np.ndarray, x_nav: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """exp(−ξ̂) X̂: the nominal corrected by the error-state mean ``x_nav`` = (ξ̂_p, ξ̂_v, φ̂) (9,).

    ``q`` (..., 4) body→navigation, ``v`` (..., 3) m/s and ``p_rel`` (..., 3) m the nominal (positions relative
    to the origin); returns exp(−φ̂) ⊗ q, exp(−[φ̂]×) (v − J(φ̂) ξ̂_v) and exp(−[φ̂]×) (p_rel − J(φ̂) ξ̂_p).
    """
    back, jac = _rotation(-x_nav[6:9]), so3_left_jacobian(x_nav[6:9])
    return (quat_multiply(quat_from_rotvec(-x_nav[6:9]), q), (v - jac @ x_nav[3:6]) @ back.T,
            (p_rel - jac @ x_nav[0:3]) @ back.T)


def invariant_error_model(c: np.ndarray, gravity: np.ndarray, v_hat: np.ndarray, p_rel: np.ndarray,
                          bmat: np.ndarray, accel_axes: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """F and L of :func:`continuous_error_model` for the right-invariant error ξ (navigation rows ξ_p, ξ_v, φ, δω):

    ξ̇_p = ξ_v + [p̂ − o]× Ĉ δω,  ξ̇_v = [g]× φ + Ĉ δf + [v̂]× Ĉ δω,  φ̇ = Ĉ δω

    (δf, δω and their sensor and noise inputs as there; no specific-force term: without sensor errors the
    navigation part is exactly linear in ξ, ξ̇ = A ξ).  ``gravity`` g (3,) m/s², ``v_hat`` v̂ (3,) m/s and
    ``p_rel`` p̂ − o (3,) m the nominal at the linearisation point, navigation frame.
    """
    f, ell = continuous_error_model(c, np.zeros(3), bmat, accel_axes)
    p, v, att, rate = ErrorState.position, ErrorState.velocity, ErrorState.attitude, ErrorState.rate
    f[v, att] = skew(gravity)
    f[v, rate] = skew(v_hat) @ c
    f[p, rate] = skew(p_rel) @ c
    return f, ell


def standard_error_map(v: np.ndarray, p_rel: np.ndarray) -> np.ndarray:
    """T (12, 12) with e_std ≈ T ξ: the standard errors (δp, δv, φ, δω) = (p̂ − p, v̂ − v, φ, δω) from the
    invariant ones to first order, δp = ξ_p − [p̂ − o]× φ, δv = ξ_v − [v̂]× φ (``v`` v̂ (3,) m/s, ``p_rel``
    p̂ − o (3,) m, navigation frame).  Measurement Jacobians over the invariant state are H_std T."""
    t = np.eye(NAV_DIM)
    t[ErrorState.position, ErrorState.attitude] = -skew(p_rel)
    t[ErrorState.velocity, ErrorState.attitude] = -skew(v)
    return t


def standard_covariance(p: np.ndarray, v: np.ndarray, p_rel: np.ndarray) -> np.ndarray:
    """The covariance (12, 12) of the standard errors [δp, δv, φ, δω], T P_nav Tᵀ, from P (≥12 square) of the
    invariant ones (T of :func:`standard_error_map` at ``v``, ``p_rel``)."""
    t_map = standard_error_map(v, p_rel)
    return t_map @ p[:NAV_DIM, :NAV_DIM] @ t_map.T


def invariant_reset_jacobian(x_nav: np.ndarray, shift: np.ndarray, dim: int) -> np.ndarray:
    """G (dim, dim) of the invariant reset X̂ ← exp(−ξ̂) X̂ followed by moving the origin by ``shift`` (3,) m.

    First-order BCH: ξ⁺ = log(exp(−ξ̂) exp(ξ)) ≈ (I − ½ ad_ξ̂)(ξ − ξ̂), ad_ξ̂ = [[φ̂]×, 0, 0; [ξ̂_v]×, [φ̂]×, 0;
    [ξ̂_p]×, 0, [φ̂]×] on (φ, ξ_v, ξ_p); a new origin o + Δ changes ξ_p by −[Δ]× φ, exactly.  ``x_nav`` the mean
    (ξ̂_p, ξ̂_v, φ̂) (9,); the other states are fed back by subtraction (I).
    """
    p, v, att = ErrorState.position, ErrorState.velocity, ErrorState.attitude
    g = reset_jacobian(x_nav[6:9], dim)
    half = 0.5 * skew(x_nav[6:9])
    g[p, p] -= half
    g[v, v] -= half
    g[p, att] = -0.5 * skew(x_nav[0:3])
    g[v, att] = -0.5 * skew(x_nav[3:6])
    g[p] -= skew(shift) @ g[att]
    return g


def invariant_second_order(phi: np.ndarray, xi: np.ndarray, c_dw: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The second-order part (3,) of ξ̇_v (or ξ̇_p) that :func:`invariant_error_model` leaves out, from the rate error:
    ½ [Ĉδω]× ξ + ½ [φ]× [Ĉδω]× r, with ξ = ξ_v and r = v̂ (m/s; m/s²) or ξ = ξ_p and r = p̂ − o (m; m/s).

    From J(φ)ξ_v = v̂ − exp(φ) v: ė_v ∋ −[Ĉδω]× (v̂ − e_v), and d/dt J⁻¹ = −½ [Ĉδω]× + O(φ δω).  The rate error is a
    state here, not a sensor's white noise, so this product of current errors is of the size of g|φ|² (|ξ_v| grows
    as g|φ| over the time |φ|/|δω|).  ``phi`` φ (3,) rad, ``c_dw`` Ĉδω (3,) rad/s, navigation frame.
    """
    return 0.5 * np.cross(c_dw, xi) + 0.5 * np.cross(phi, np.cross(c_dw, reference))


def invariant_second_order_mean(moment: np.ndarray, c: np.ndarray, v_hat: np.ndarray, p_rel: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray]:
    """The means (3,) m/s and (3,) m/s² of :func:`invariant_second_order` for ξ_p and ξ_v, given the second moment
    ``moment`` (≥12 square) = E[ξξᵀ] = P + x xᵀ of the navigation states (ξ_p, ξ_v, φ, δω): with M_ab = Ĉ E[δω bᵀ],
    E[½ (Ĉδω) × b]_i = ½ ε_ijk (M_ab)_jk and E[½ φ × ((Ĉδω) × r)] = ½ (M_aφ r − tr(M_aφ) r).  ``c`` Ĉ
    body→navigation, ``v_hat`` v̂ (m/s), ``p_rel`` p̂ − o (m)."""
    rate, att = ErrorState.rate, ErrorState.attitude
    m_att = c @ moment[rate, att]

    def mean(block: slice, reference: np.ndarray) -> np.ndarray:
        m_b = c @ moment[rate, block]
        cross = np.array([m_b[1, 2] - m_b[2, 1], m_b[2, 0] - m_b[0, 2], m_b[0, 1] - m_b[1, 0]])
        return 0.5 * cross + 0.5 * (m_att @ reference - np.trace(m_att) * reference)

    return mean(ErrorState.position, p_rel), mean(ErrorState.velocity, v_hat)
