"""Analytical error model: sensor errors → errors of f, ω̇, ω → navigation errors.

First order throughout.  For sensor k with nominal axis s_k and tangent basis
(u1_k, u2_k) (see :mod:`gfnav.sensor_model`), seeing the specific force a_k:

    δy_k = δbias_k + δscale_k (s_k·a_k) + α_k (u1_k·a_k) + β_k (u2_k·a_k).

The solver is linear up to the square roots: δ[ω̇, f, ωωᵀ] = U δy with the
unmixing matrix U, and δωᵢ = δ(ωᵢ²) / (2 ωᵢ) (singular at ωᵢ = 0: rates near
zero are poorly observed).

Navigation errors (estimate minus truth): with the attitude error φ as a small
rotation in the navigation frame (C_est = (I + [φ]×) C), φ̇ = C δω,
δv̇ = C δf + φ × (C f), δṗ = δv — cumulative integrals, vectorised.
"""

from __future__ import annotations

import numpy as np

from gfnav.geometry import SensorArray, design_matrix
from gfnav.rotation import quat_rotate
from gfnav.sensor_model import SensorErrors, specific_force_at_sensors, tangent_basis
from gfnav.solvers import ArraySolver, integrate_trapezoid
from gfnav.state import Trajectory

__all__ = [
    "kinematic_errors",
    "output_sensitivities",
    "paper10_bias_errors",
    "propagate_first_order",
    "rate_cramer_rao",
    "solver_jacobian",
]


def output_sensitivities(array: SensorArray, specific_force, angular_accel, angular_rate) -> np.ndarray:
    """∂y_k/∂(bias_k, scale_k, α_k, β_k) at the nominal axes, shape (T, N, 4)."""
    a = specific_force_at_sensors(array, specific_force, angular_accel, angular_rate)
    u1, u2 = tangent_basis(array.axes)
    out = np.empty(a.shape[:-1] + (4,))
    out[..., 0] = 1.0
    out[..., 1] = np.sum(a * array.axes, axis=-1)
    out[..., 2] = np.sum(a * u1, axis=-1)
    out[..., 3] = np.sum(a * u2, axis=-1)
    return out


def solver_jacobian(solver: ArraySolver, angular_rate: np.ndarray) -> np.ndarray:
    """∂[f, ω̇, ω]/∂y, shape (T, 9, N), at the true rates (T, 3); unobservable ω̇ rows are zero."""
    w = np.atleast_2d(np.asarray(angular_rate, dtype=float))
    u = solver.unmix
    jac = np.empty((len(w), 9, u.shape[1]))
    jac[:, 0:3] = u[3:6]
    jac[:, 3:6] = np.where(solver.observable[0:3, None], u[0:3], 0.0)
    with np.errstate(divide="ignore"):
        jac[:, 6:9] = u[None, 6:9] / (2.0 * w[:, :, None])
    return jac


def kinematic_errors(solver: ArraySolver, errors: SensorErrors, specific_force, angular_accel,
                     angular_rate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First-order δf, δω̇, δω (each (T, 3)) from the deterministic errors (bias, scale, misalignment)."""
    sens = output_sensitivities(solver.array, specific_force, angular_accel, angular_rate)
    dy = (sens[..., 0] * errors.bias + sens[..., 1] * errors.scale
          + sens[..., 2] * errors.misalignment[:, 0] + sens[..., 3] * errors.misalignment[:, 1])
    d = np.einsum("tjn,tn->tj", solver_jacobian(solver, angular_rate), dy)
    return d[:, 0:3], d[:, 3:6], d[:, 6:9]


def paper10_bias_errors(bias: np.ndarray, angular_rate: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's closed form for ``paper10``: δf and δω from per-sensor biases b1..b10.

    δf_j is the half-sum of pair j's biases; the sums of squares err by the
    half-differences over d, and δωᵢ = δ(ωᵢ²)/(2ωᵢ).  Equal biases give δf = b
    and δω = 0, as the paper states.
    """
    b = np.asarray(bias, dtype=float)
    w = np.asarray(angular_rate, dtype=float)
    df = np.array([(b[0] + b[1]) / 2, (b[2] + b[3]) / 2, (b[4] + b[5]) / 2])
    d_qr, d_pr, d_pq = (b[1] - b[0]) / (2 * d), (b[3] - b[2]) / (2 * d), (b[5] - b[4]) / (2 * d)
    d_squares = np.array([d_pr + d_pq - d_qr, d_qr + d_pq - d_pr, d_qr + d_pr - d_pq]) / 2
    return df, d_squares / (2 * w)


def propagate_first_order(truth: Trajectory, specific_force: np.ndarray, delta_f: np.ndarray,
                          delta_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Navigation-frame attitude error φ (rad), velocity and position errors over time, each (T, 3).

    ``specific_force`` is the true body specific force (T, 3); ``delta_f`` and
    ``delta_w`` the body-frame errors of f and ω (T, 3); all errors start at zero.
    """
    q = truth.attitude
    phi = integrate_trapezoid(truth.t, quat_rotate(q, delta_w))
    dv = integrate_trapezoid(truth.t, quat_rotate(q, delta_f) + np.cross(phi, quat_rotate(q, specific_force)))
    dp = integrate_trapezoid(truth.t, dv)
    return phi, dv, dp


def rate_cramer_rao(array: SensorArray, angular_rate: np.ndarray, noise_std) -> np.ndarray:
    """Cramér–Rao bound (T, 3) on ω (rad/s, body frame) from one sample of the outputs, f and ω̇ unknown.

    The information the array's N outputs (white noise ``noise_std``, m/s², scalar or (N,)) carry about
    θ = (ω̇, f, ω) at the rates ``angular_rate`` (T, 3): J = Hᵀ R⁻¹ H with H = ∂y/∂θ. The quadratic terms
    [ωx², ωy², ωz², ωxωy, ωxωz, ωyωz] enter through the design matrix M (N, 12), so H = [M₀:₆, M₆:₁₂ D(ω)] with D
    the (6, 3) derivative of those terms. The bound is √diag of J⁻¹'s ω block (inf where J is singular, e.g.
    at ω = 0 where the quadratic terms carry no first-order information). A single-sample bound: an estimator that
    also uses the continuity of ω (the sensed ω̇) can do better.
    """
    w = np.atleast_2d(np.asarray(angular_rate, dtype=float))
    sigma = np.broadcast_to(np.asarray(noise_std, dtype=float), (array.n,))
    m = design_matrix(array.positions, array.axes) / sigma[:, None]  # whitened (N, 12)
    x, y, z = w[:, 0], w[:, 1], w[:, 2]
    zero = np.zeros_like(x)
    d = np.stack([np.stack(row, axis=-1) for row in (  # (T, 6, 3): ∂(ωiωj)/∂ω
        (2 * x, zero, zero), (zero, 2 * y, zero), (zero, zero, 2 * z),
        (y, x, zero), (z, zero, x), (zero, z, y))], axis=1)
    h = np.concatenate([np.broadcast_to(m[:, 0:6], (len(w),) + m[:, 0:6].shape), m[:, 6:12] @ d], axis=2)
    info = np.einsum("tni,tnj->tij", h, h)
    bound = np.full((len(w), 3), np.inf)
    full_rank = np.linalg.matrix_rank(info) == 9
    bound[full_rank] = np.sqrt(np.diagonal(np.linalg.inv(info[full_rank]), axis1=1, axis2=2)[:, 6:9])
    return bound
