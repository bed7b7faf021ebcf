"""The array measurement model in CasADi symbols, and its exact compression for least squares.

Same model as :mod:`gfnav.sensor_model` (``tests/test_calibration_model.py``
proves them equal to round-off).  Per sensor k the parameter vector is

    θ_k = [b, c, α, β, δx, δy, δz]

bias b (m/s²), scale factor c (output = (1 + c)·input), misalignment angles α, β
(rad) in gfnav's tangent parametrisation (``gfnav.sensor_model.tangent_basis``:
s' = (s + α u1 + β u2)/√(1 + α² + β²)), and the position offset δr (m, body
frame) from the nominal position r0.  With table-known kinematics — body
specific force f, angular acceleration ω̇, angular rate ω of the array origin —

    ŷ_k = b + v·(f + A (r0 + δr)),   v = (1 + c) s',   A = [ω̇]× + [ω]×².

**Compression.**  ŷ_k is linear in the 13 features φ = [1, f + A r0, vec(A)]
(vec row-major) with coefficients g(θ) = [b, v, vec(v δrᵀ)]; without position
offsets only the first 4 are needed.  With Φ = QR (thin QR of the T×n_f
feature matrix) and z = Qᵀy, Σ_t (y_t − ŷ_t)² = |z − R g(θ)|² + |y − Q z|² exactly,
so Gauss–Newton on the n_f compressed residuals z − R g(θ) takes the same
steps, has the same JᵀJ and Jᵀe and the same minimiser as on the T raw residuals.
Φ may be rank deficient (spins about body axes only make ω_iω_j ≡ 0 for i ≠ j);
the compression stays exact, and identifiability is judged on R ∂g/∂θ.

**Gauges** (what the data cannot determine, fixed by convention): the body frame
*is* the table frame of the log (a common rotation of all axes and positions
relative to the array's mechanical frame is not observable and is not
estimated); positions are relative to the point whose motion the table log
gives (the table centre, or the point with acceleration ax,ay,az), so an
offset of the array origin from the table axes appears as a common δr.
"""

from __future__ import annotations

import numpy as np

from gfnav.geometry import SensorArray
from gfnav.rotation import skew
from gfnav.sensor_model import tangent_basis

__all__ = [
    "CLASSES",
    "CLASS_LABELS",
    "ERROR_BUDGET",
    "PARAMS",
    "PARAM_SCALE",
    "budget_sigma",
    "coefficient_functions",
    "features",
    "kinematic_data",
    "map_samples",
    "one_sample_function",
    "sensor_constants",
]

#: Per-sensor parameters, in θ_k order.
PARAMS = ("bias", "scale", "alpha", "beta", "dx", "dy", "dz")
#: Parameter classes (the ``--estimate`` names) and their slots in θ_k.
CLASSES = {"bias": (0,), "scale": (1,), "axis": (2, 3), "position": (4, 5, 6)}
#: The classes in a reader's words (figures and reports).
CLASS_LABELS = {"bias": "bias", "scale": "scale-factor error", "axis": "axis misalignment (α, β)",
                "position": "position offset (x, y, z)"}
#: Typical magnitudes (m/s², 1, rad, rad, m, m, m): the solver works in these units.
PARAM_SCALE = np.array([1e-2, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
#: The error budget of an uncalibrated sensor, 1σ per class (m/s², 1, rad, m): the prior of the set-up checks
#: and of the parameters the schedule cannot identify (``gfnav calibrate --budget``; ``gfnav schedule
#: --random-errors`` draws bias, scale and misalignment from it).
ERROR_BUDGET = {"bias": 0.05, "scale": 1e-3, "axis": float(np.radians(0.2)), "position": 1e-3}


def budget_sigma(budget: dict[str, float] = ERROR_BUDGET) -> np.ndarray:
    """The budget (7,) in θ order."""
    return np.array([budget[name] for name, slots in CLASSES.items() for _ in slots])


def sensor_constants(array: SensorArray) -> np.ndarray:
    """Per-sensor constants (N, 12): nominal position r0, axis s, tangent basis u1, u2 (body frame)."""
    u1, u2 = tangent_basis(array.axes)
    return np.hstack([array.positions, array.axes, u1, u2])


def kinematic_data(specific_force: np.ndarray, angular_accel: np.ndarray, angular_rate: np.ndarray) -> np.ndarray:
    """Per-sample model inputs (T, 9): f (m/s²), ω̇ (rad/s²), ω (rad/s), body frame."""
    return np.hstack([specific_force, angular_accel, angular_rate])


def _sensitivity(ca, theta, const):
    """v = (1 + c)·s'(α, β) (CasADi expression)."""
    s, u1, u2 = const[3:6], const[6:9], const[9:12]
    alpha, beta = theta[2], theta[3]
    return (1 + theta[1]) * (s + alpha * u1 + beta * u2) / ca.sqrt(1 + alpha**2 + beta**2)


def one_sample_function(n_sensors: int):
    """CasADi Function ``y_hat(Θ (7, N), C (12, N), kin (9)) → ŷ (N)``: the model at one sample."""
    import casadi as ca

    theta = ca.SX.sym("theta", 7, n_sensors)
    const = ca.SX.sym("const", 12, n_sensors)
    kin = ca.SX.sym("kin", 9)
    f, dw, w = kin[0:3], kin[3:6], kin[6:9]
    out = []
    for k in range(n_sensors):
        th, c = theta[:, k], const[:, k]
        r = c[0:3] + th[4:7]
        acc = f + ca.cross(dw, r) + ca.cross(w, ca.cross(w, r))
        out.append(th[0] + ca.dot(_sensitivity(ca, th, c), acc))
    return ca.Function("y_hat", [theta, const, kin], [ca.vertcat(*out)], ["theta", "const", "kin"], ["y"])


def coefficient_functions(n_features: int):
    """CasADi Functions of one sensor's θ (7) and constants (12): the coefficients g (n_f) of the
    features and their Jacobian ∂g/∂θ (n_f × 7)."""
    import casadi as ca

    theta = ca.SX.sym("theta", 7)
    const = ca.SX.sym("const", 12)
    v = _sensitivity(ca, theta, const)
    g = ca.vertcat(theta[0], v, ca.vec(ca.mtimes(theta[4:7], v.T)))[:n_features]
    coeff = ca.Function("g", [theta, const], [g], ["theta", "const"], ["g"])
    jac = ca.Function("dg", [theta, const], [ca.densify(ca.jacobian(g, theta))], ["theta", "const"], ["dg"])
    return coeff, jac


def features(kin: np.ndarray, position: np.ndarray, n_features: int) -> np.ndarray:
    """Feature matrix (T, n_f) of one sensor at nominal ``position`` (3,) m: [1, f + A r0, vec(A)]."""
    f, dw, w = kin[:, 0:3], kin[:, 3:6], kin[:, 6:9]
    sw = skew(w)
    a = skew(dw) + sw @ sw  # (T, 3, 3)
    cols = [np.ones((len(kin), 1)), f + a @ position]
    if n_features > 4:
        cols.append(a.reshape(len(kin), 9))
    return np.hstack(cols)


def map_samples(fun, fixed: list, per_sample: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Evaluate a one-sample CasADi Function over samples: ``fun(*fixed, x_t)`` for the rows x_t of
    ``per_sample`` (T, m); returns (T, n_out).

    ``fun.map(chunk)`` is built once and called chunk by chunk (the last one zero-padded):
    CasADi's map construction cost grows with the map size, its evaluation does not.
    """
    import casadi as ca

    n = len(per_sample)
    size = min(chunk, n)
    args = [ca.MX.sym(f"a{k}", fun.sparsity_in(k)) for k in range(len(fixed))]
    block_in = ca.MX.sym("x", fun.size1_in(len(fixed)), size)
    mapped = ca.Function("mapped", [*args, block_in], [fun.map(size)(*args, block_in)])
    out = np.empty((n, fun.size1_out(0)))
    for start in range(0, n, size):
        block = per_sample[start:start + size]
        pad = size - len(block)
        if pad:
            block = np.vstack([block, np.zeros((pad, block.shape[1]))])
        out[start:start + size] = np.asarray(mapped(*fixed, block.T)).T[:size - pad]
    return out
