"""Error-state EKF: discretisation against Van Loan, reset Jacobian, updates, consistency on short runs."""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, fields, replace
from importlib import resources

import numpy as np
import pytest
from ekf_data import attitude_reset_run, fixes, simulated
from filterpy.common import van_loan_discretization
from scipy.linalg import expm
from scipy.special import chdtri

from gfnav.exceptions import InputError
from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START
from gfnav.filter import kernel
from gfnav.filter.config import FilterConfig, load_filter_config
from gfnav.filter.error_state import SENSOR_BLOCKS, ErrorState
from gfnav.filter.kalman import cholesky_update, joseph_update
from gfnav.filter.kernel import interval_blocks
from gfnav.filter.model import (
    QUADRATIC_PAIRS,
    attitude_mean_drift,
    centripetal_jacobian,
    continuous_error_model,
    invariant_error_model,
    mean_rate_covariance,
    reset_jacobian,
    sensitivity_blocks,
    sensitivity_map,
    sensor_sensitivity,
    true_sensor_errors,
)
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter
from gfnav.geometry import builtin_array, design_matrix
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_matrix, quat_to_rotvec, skew
from gfnav.sensor_model import SensorErrors, misaligned_axes
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver


@pytest.mark.parametrize("definition", ["standard", "invariant"])
def test_discretisation_matches_van_loan(rng, definition):
    """Closed-form Φ, Φ_ns, Q_d and the noise cross-covariance equal Van Loan / expm references, for the standard
    errors (F_vφ = −[Cf]×) and the right-invariant ones (invariant_error_model: [g]× and the rate couplings
    [v̂]× C, [p̂ − o]× C, given to the kernel in the body frame)."""
    c = quat_to_matrix(quat_from_rotvec(rng.normal(size=3)))
    f_body = np.array([1.0, -2.0, -9.5])
    bmat = rng.normal(size=(6, 4))
    a = rng.normal(size=(6, 6))
    qc = a @ a.T * 1e-3
    cross_uw = rng.normal(size=(6, 2)) * 1e-3
    big_t, h = 0.05, 1e-3
    phib, emat, qdb, mb = np.empty((12, 12)), np.empty((12, 6)), np.empty((12, 12)), np.empty((12, 2))
    gravity, v_hat, p_rel = np.array([0.0, 0.0, 9.81]), np.array([8.0, -3.0, 0.5]), np.array([2.0, 1.0, -0.3])
    if definition == "standard":
        coupling = np.array([f_body, np.zeros(3), np.zeros(3)])
        f, ell = continuous_error_model(c, f_body, bmat)
    else:
        coupling = np.array([-c.T @ gravity, c.T @ v_hat, c.T @ p_rel])
        f, ell = invariant_error_model(c, gravity, v_hat, p_rel, bmat)
    interval_blocks(big_t, coupling, qc, cross_uw, h, phib, emat, qdb, mb)
    dm = np.eye(12)
    dm[0:3, 0:3] = dm[3:6, 3:6] = dm[6:9, 6:9] = c
    phi_ref, q_ref = van_loan_discretization(f, ell @ np.linalg.cholesky(qc), big_t)
    np.testing.assert_allclose(dm @ phib @ dm.T, phi_ref[:12, :12], atol=1e-12)
    np.testing.assert_allclose(dm @ emat @ bmat, phi_ref[:12, 12:], atol=1e-12)
    np.testing.assert_allclose(dm @ qdb @ dm.T, q_ref[:12, :12], rtol=1e-8, atol=1e-16)
    # M = (h/T) ∫₀ᵀ e^{Fs} L ds Σ_uW: the top-right block of expm([[F, L], [0, 0]] T).
    aug = np.zeros((18, 18))
    aug[:12, :12], aug[:12, 12:] = f[:12, :12], ell[:12]
    integral = expm(aug * big_t)[:12, 12:]
    np.testing.assert_allclose(dm @ mb, h / big_t * integral @ cross_uw, atol=1e-15)


def test_sensitivities_are_the_sensor_model_derivatives(rng):
    """g_k,s = ∂y_s/∂e_k,s of the model (bias 1, α and β tilting the axis, κ scaling it) by finite
    differences of the sensor model y = (1 + κ) design(positions, misaligned axes) x + b."""
    arr = builtin_array("paper10", 0.1)
    x12 = rng.normal(size=12)
    sens = sensor_sensitivity(sensitivity_map(arr), x12)

    def outputs(errors: dict) -> np.ndarray:
        axes = misaligned_axes(arr.axes, np.column_stack([errors["alpha"], errors["beta"]]))
        return (1.0 + errors["scale"]) * (design_matrix(arr.positions, axes) @ x12) + errors["bias"]

    eps = 1e-6
    for k, block in enumerate(SENSOR_BLOCKS):
        for s in range(arr.n):
            step = {b.name: np.zeros(arr.n) for b in SENSOR_BLOCKS}
            step[block.name][s] = eps
            fd = (outputs(step) - outputs({b: -v for b, v in step.items()})) / (2 * eps)
            np.testing.assert_allclose(fd, np.eye(arr.n)[s] * sens[k, s], atol=1e-8)
    assert np.abs(sens[1:]).min() > 1e-3  # the misalignment sensitivities are not trivially zero


@pytest.mark.parametrize("blocks, accel_axes", [(("bias", "alpha", "beta", "scale"), (0,)),
                                                (("bias", "alpha", "beta"), (0,)), (("bias",), ()),
                                                (("bias", "beta"), (0, 2)), (("bias", "scale"), ())])
def test_kernel_transition_and_centripetal_jacobian_follow_the_model(blocks, accel_axes, rng):
    """The compiled steps against the readable model, for any set of per-sensor blocks and angular-acceleration
    states: sensitivities, Φ's top rows and Q_d (Van Loan of continuous_error_model: the δa columns are
    the response to a constant ω̇ error) and the centripetal H (centripetal_jacobian)."""
    arr = builtin_array("paper10", 0.1)
    state = ErrorState(arr.n, blocks, accel_axes)
    smap = sensitivity_map(arr)
    means = np.concatenate([rng.normal(size=12), np.zeros(6), rng.normal(size=3) * 0.01])
    w, dj = rng.normal(size=3), rng.normal(size=3) * 0.01
    sens = np.empty((len(SENSOR_BLOCKS), arr.n))
    kernel.sensitivities(smap, w, dj, means, sens)
    wm = w + dj / 2
    x12 = np.concatenate([means[:6], [wm[0] ** 2, wm[1] ** 2, wm[2] ** 2, wm[0] * wm[1], wm[0] * wm[2],
                                      wm[1] * wm[2]]])
    np.testing.assert_allclose(sens, sensor_sensitivity(smap, x12), rtol=1e-13, atol=1e-15)
    c = quat_to_matrix(quat_from_rotvec(rng.normal(size=3)))
    umix = rng.normal(size=(12, arr.n))
    a = rng.normal(size=(6, 6))
    qc = a @ a.T * 1e-3
    obs = np.array([6, 7, 8, 9, 10])
    pairs = np.array([(*QUADRATIC_PAIRS[i - 6], i - 6) for i in obs])
    big_t, h = 0.05, 1e-3
    phi_top, qd, mcross = np.zeros((12, state.dim)), np.empty((12, 12)), np.empty((12, len(obs)))
    kernel.transition_rows(big_t, h, np.array([means[3:6], np.zeros(3), np.zeros(3)]), c, qc,
                           rng.normal(size=(6, len(obs))) * 1e-3,
                           umix[0:6].copy(), sens, state.offsets(), np.array(accel_axes, dtype=np.int64), phi_top,
                           qd, mcross)
    f, ell = continuous_error_model(c, means[3:6], sensitivity_blocks(umix[0:6], sens, state), accel_axes)
    phi_ref, q_ref = van_loan_discretization(f, ell @ np.linalg.cholesky(qc), big_t)
    np.testing.assert_allclose(phi_top, phi_ref[:12], atol=1e-12)
    np.testing.assert_allclose(qd, q_ref[:12, :12], rtol=1e-8, atol=1e-16)
    hh, nu, r_eff = np.zeros((len(obs), state.dim)), np.empty(len(obs)), np.empty((len(obs), len(obs)))
    p_cov = np.eye(state.dim) * 1e-4
    kernel.centripetal_measurement(w, means, 10, rng.normal(size=state.dim) * 1e-3, p_cov, pairs,
                                   np.eye(len(obs)), np.ascontiguousarray(-umix[obs]), sens, state.offsets(), phi_top,
                                   qc, big_t, hh, nu, r_eff)
    np.testing.assert_allclose(hh, centripetal_jacobian(w + means[18:21], pairs[:, :2], umix[obs], sens, state,
                                                        phi_top[9:12]), atol=1e-15)
    pw = mean_rate_covariance(p_cov[9:12, 9:12], qc[0:3, 0:3], big_t)
    r_ref = np.eye(len(obs)) / 10 + np.array([[pw[a, c] * pw[b, d] + pw[a, d] * pw[b, c] for c, d, _ in pairs]
                                              for a, b, _ in pairs])
    np.testing.assert_allclose(r_eff, r_ref, rtol=1e-12)


def test_filter_without_misalignment_states_equals_known_misalignments(rng):
    """An error state without the α, β blocks runs the same filter as one whose misalignments are known
    exactly (prior σ 0, kept at the prior): the runner and the kernel do not assume three blocks."""

    @dataclass(frozen=True)
    class BiasOnly(FilterConfig):
        def error_state(self, n: int) -> ErrorState:
            return ErrorState(n, ("bias",))

    arr, _errs, sim = simulated("paper10", 3.0, rng)
    known = replace(load_filter_config(), sensors_misalignment_sigma=0.0, sensors_estimate_misalignment=False,
                    sensors_scale_sigma=0.0)
    aiding = [fixes(sim.truth, rng)]
    full = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, known, aiding)
    bias = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, BiasOnly(**asdict(known)), aiding)
    assert bias.state.accel_axes == (0,)  # paper10 cannot sense ω̇x: one angular-acceleration state
    assert bias.state.dim == 12 + arr.n + 1 and bias.sensor_estimates.shape == (len(full.reset_t), arr.n)
    np.testing.assert_allclose(bias.trajectory.position, full.trajectory.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bias.sigma, full.sigma, rtol=1e-9)
    est, sig = full.state.unpack_sensors(full.sensor_estimates), full.state.unpack_sensors(full.sensor_sigma)
    np.testing.assert_allclose(bias.sensor_estimates, est["bias"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(bias.sensor_sigma, sig["bias"], rtol=1e-9)
    np.testing.assert_allclose(bias.centripetal_nis, full.centripetal_nis, rtol=1e-9)


def test_scale_sigma_zero_drops_the_scale_block_and_equals_known_scale_factors(rng):
    """``sensors.scale_sigma = 0``: no scale states (12 + 3N), and the same filter as one that carries them
    with prior σ 0 (known exactly: zero gain, estimates stay 0); with σ > 0 the block follows β."""

    @dataclass(frozen=True)
    class WithScale(FilterConfig):
        def error_state(self, n: int) -> ErrorState:
            return ErrorState(n)

    arr, _errs, sim = simulated("paper10", 3.0, rng)
    cfg = replace(load_filter_config(), sensors_scale_sigma=0.0)
    assert load_filter_config().error_state(arr.n).blocks == ("bias", "alpha", "beta", "scale")
    aiding = [fixes(sim.truth, rng)]
    off = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg, aiding)
    known = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, WithScale(**asdict(cfg)), aiding)
    assert off.state.blocks == ("bias", "alpha", "beta") and off.state.dim == 12 + 3 * arr.n + 1  # + δa (ω̇x)
    assert known.state.block("scale") == slice(12 + 3 * arr.n, 12 + 4 * arr.n)
    np.testing.assert_array_equal(known.state.unpack_sensors(known.sensor_estimates)["scale"], 0.0)
    np.testing.assert_array_equal(known.state.unpack_sensors(known.sensor_sigma)["scale"], 0.0)
    np.testing.assert_allclose(off.trajectory.position, known.trajectory.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(off.sigma, known.sigma, rtol=1e-9)
    np.testing.assert_allclose(off.sensor_estimates, known.sensor_estimates[:, :3 * arr.n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(off.centripetal_nis, known.centripetal_nis, rtol=1e-9)


def test_scale_errors_in_the_truth_cost_little_position_accuracy():
    """paper10 (d = 0.1 m), scale errors N(0, 1e-3) in the truth, scale states on: pooled position RMSE of
    three 30 s runs within 10 % of the same runs (same biases, misalignments, noise, fixes) without scale
    errors (unmodelled, the same errors cost 10²–10⁴ m); the scale estimates beat the prior, σ not far off."""
    arr = builtin_array("paper10", 0.1)
    n = arr.n
    sq_err = {0.0: [], 1e-3: []}
    for seed in range(3):
        for scale_sd in sq_err:
            rng = np.random.default_rng(seed)
            errs = SensorErrors.none(n).with_values(bias=rng.normal(0, 0.03, n),
                                                    misalignment=rng.normal(0, 1.5e-3, (n, 2)),
                                                    noise_density=np.full(n, 5e-4),
                                                    scale=scale_sd * np.random.default_rng(100 + seed).normal(size=n))
            sim = simulate(arr, errs, MANOEUVRE, START, 30.0, 1000.0, rng)
            res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, load_filter_config(),
                             [fixes(sim.truth, rng)])
            sq_err[scale_sd].append(np.sum(navigation_errors(res.trajectory, sim.truth)[:, 0:3] ** 2, axis=1))
        est = res.state.unpack_sensors(res.sensor_estimates[-1])["scale"]
        sig = res.state.unpack_sensors(res.sensor_sigma[-1])["scale"]
        assert np.sqrt(np.mean((est - errs.scale) ** 2)) < 0.8 * np.sqrt(np.mean(errs.scale**2))
        assert np.sqrt(np.mean(((est - errs.scale) / sig) ** 2)) < 3.0  # 0.27, 0.65, 2.05 on these seeds
    rmse = {sd: np.sqrt(np.mean(np.concatenate(e))) for sd, e in sq_err.items()}
    assert abs(rmse[1e-3] / rmse[0.0] - 1.0) < 0.1, rmse


def test_reset_jacobian_against_finite_differences(rng):
    """φ⁺(φ) = log(exp(−φ̂) exp(φ)): the reset Jacobian I − ½[φ̂]× is its derivative at φ = φ̂."""
    phi_hat = rng.normal(size=3) * 0.01

    def after_reset(phi):
        return quat_to_rotvec(quat_multiply(quat_from_rotvec(-phi_hat), quat_from_rotvec(phi)))

    eps = 1e-6
    fd = np.column_stack([(after_reset(phi_hat + eps * e) - after_reset(phi_hat - eps * e)) / (2 * eps)
                          for e in np.eye(3)])
    g = reset_jacobian(phi_hat, 15)
    size = np.linalg.norm(phi_hat)
    # First order: the Jacobian errs by O(|φ̂|²), the identity (no reset Jacobian) by ½|φ̂|.
    assert np.abs(g[6:9, 6:9] - fd).max() < 0.2 * size**2
    assert np.abs(np.eye(3) - fd).max() > 0.3 * size
    np.testing.assert_array_equal(np.delete(np.delete(g, np.s_[6:9], 0), np.s_[6:9], 1), np.eye(12))


def gaussian_condition(x, p, h, r, cross, z):
    """Brute-force posterior of e given z = H e + v, cov(e, v) = cross, by conditioning the joint Gaussian."""
    n, k = len(x), len(z)
    joint = np.zeros((n + k, n + k))
    joint[:n, :n], joint[:n, n:], joint[n:, :n], joint[n:, n:] = p, cross, cross.T, r
    t = np.zeros((n + k, n + k))
    t[:n, :n] = np.eye(n)
    t[n:, :n], t[n:, n:] = h, np.eye(k)
    cov = t @ joint @ t.T  # of [e; z]
    mean = np.concatenate([x, h @ x])
    gain = cov[:n, n:] @ np.linalg.inv(cov[n:, n:])
    return mean[:n] + gain @ (z - mean[n:]), cov[:n, :n] - gain @ cov[n:, :n]


def test_updates_match_gaussian_conditioning(rng):
    n, k = 7, 3
    a = rng.normal(size=(n, n))
    p = a @ a.T + np.eye(n)
    h = rng.normal(size=(k, n))
    r = np.diag([0.5, 1.0, 2.0])
    cross = np.zeros((n, k))
    cross[:4] = rng.normal(size=(4, k)) * 0.1
    x = rng.normal(size=n)
    z = rng.normal(size=k)
    x_ref, p_ref = gaussian_condition(x, p, h, r, cross, z)
    xj, pj, _, _, ok = joseph_update(x, p, z - h @ x, h, r, cross=cross)
    xc, pc = x.copy(), p.copy()
    cholesky_update(xc, pc, z - h @ x, h, r, cross[:4].copy(), np.ones(n, bool), np.inf)
    assert ok
    for xx, pp in ((xj, pj), (xc, pc)):
        np.testing.assert_allclose(xx, x_ref, atol=1e-10)
        np.testing.assert_allclose(pp, p_ref, atol=1e-10)
    # Frozen (consider) states: zero gain; both forms give the exact covariance of that gain.
    frozen = np.zeros(n, bool)
    frozen[5:] = True
    xj, pj, *_ = joseph_update(x, p, z - h @ x, h, r, cross=cross, frozen=frozen)
    xc, pc = x.copy(), p.copy()
    cholesky_update(xc, pc, z - h @ x, h, r, cross[:4].copy(), ~frozen, np.inf)
    np.testing.assert_allclose(xc, xj, atol=1e-10)
    np.testing.assert_allclose(pc, pj, atol=1e-10)
    np.testing.assert_array_equal(xj[5:], x[5:])
    np.testing.assert_allclose(pj[5:, 5:], p[5:, 5:], atol=1e-12)


def test_nominal_propagation_matches_truth_with_perfect_sensors(rng):
    """Perfect triad12 sensors: the filter's interval-level mechanization tracks the truth (10 s)."""
    arr, _errs, sim = simulated("triad12", 10.0, rng, errors=False)
    tiny = {name: 1e-9 for name in ("sensors_noise_density", "sensors_bias_sigma", "sensors_misalignment_sigma",
                                    "sensors_bias_random_walk",
                                    "initial_position_sigma", "initial_velocity_sigma", "initial_attitude_sigma",
                                    "initial_rate_sigma")}
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, replace(load_filter_config(), **tiny))
    err = navigation_errors(res.trajectory, sim.truth)
    assert np.abs(err[:, 0:3]).max() < 5e-4
    assert np.abs(err[:, 3:6]).max() < 1e-4
    assert np.abs(err[:, 6:9]).max() < 1e-6
    assert np.abs(res.trajectory.angular_rate - sim.truth.angular_rate).max() < 1e-6


@pytest.mark.parametrize("name", ["paper10", "triad12"])
def test_consistency_short_run(name, rng):
    """RMS(error/σ) of p, v, attitude and of the final sensor errors near 1; NIS near its dimension."""
    arr, errs, sim = simulated(name, 12.0, rng)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, load_filter_config(),
                     [fixes(sim.truth, rng)])
    ratio = np.sqrt(np.mean((navigation_errors(res.trajectory, sim.truth) / res.sigma) ** 2, axis=0))
    assert np.all(ratio < 2.0) and np.all(ratio > 0.2), ratio
    true_s = true_sensor_errors(errs, res.state)
    sens = np.sqrt(np.mean(((res.sensor_estimates[-1] - true_s) / res.sensor_sigma[-1]) ** 2))
    assert 0.4 < sens < 1.8
    assert np.all(res.sensor_sigma[-1] <= np.sqrt(np.diag(res.prior_sensor_cov)) * (1 + 1e-9))
    # Mean NIS and RMS of standardised innovations: two-sided 99.9 % χ² bands for their number of values.  triad12
    # (every ω̇ sensed) meets the centripetal χ² band (over 50 seeds 0.967 … 1.03 of its mean); paper10's
    # centripetal NIS still sits below it (0.82 of the mean before the angular-acceleration state and the
    # interval-mean moments, 0.88 after: its R is too large by that much, an open point of issue 9), so for
    # paper10 only the health rule's tolerance is asserted.
    cnis = np.mean(res.centripetal_nis) / res.centripetal_dim
    assert 0.7 < cnis < 1.2
    dof = len(res.centripetal_nis) * res.centripetal_dim
    if name == "triad12":
        assert chdtri(dof, 0.9995) / dof < cnis < chdtri(dof, 0.0005) / dof, cnis
    std = res.innovations[:, 8:11].ravel()  # the standardised innovations of the position fixes
    assert 0.6 < np.sqrt(np.mean(std**2)) < 1.5
    assert chdtri(len(std), 0.9995) < np.sum(std**2) < chdtri(len(std), 0.0005)
    assert np.linalg.eigvalsh(res.final_cov)[0] > 0


def test_frozen_misalignment_stays_at_prior(rng):
    """With estimate_misalignment false the angles are consider states: estimate 0, σ = prior exactly."""
    arr, _errs, sim = simulated("paper10", 5.0, rng)
    cfg = replace(load_filter_config(), sensors_estimate_misalignment=False)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg, [fixes(sim.truth, rng)])
    est, sig = res.state.unpack_sensors(res.sensor_estimates), res.state.unpack_sensors(res.sensor_sigma[-1])
    for block in ("alpha", "beta"):
        np.testing.assert_array_equal(est[block], 0.0)
        np.testing.assert_allclose(sig[block], cfg.sensors_misalignment_sigma, rtol=1e-9)
    assert sig["bias"].max() < 0.8 * cfg.sensors_bias_sigma  # biases still estimated


def test_zero_velocity_updates_hold_a_static_body(rng):
    """Static body (rate 0, only gravity): ZUPT and zero-rate updates bound velocity and rate errors."""
    from gfnav.motion import ConstantMotion

    arr = builtin_array("paper10", 0.1)
    n = arr.n
    errs = SensorErrors.none(n).with_values(bias=rng.normal(0, 0.03, n), noise_density=np.full(n, 5e-4))
    sim = simulate(arr, errs, ConstantMotion(-GRAVITY, np.zeros(3)), START, 10.0, 1000.0, rng)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, load_filter_config(),
                     zupts=np.array([[0.0, 10.0]]))
    assert np.abs(res.trajectory.velocity).max() < 0.02
    assert np.abs(res.trajectory.angular_rate).max() < 0.1
    counts = res.gate_counts
    for kind in ("zero_velocity", "zero_rate"):  # every 0.1 s over [0, 10] s: 101 updates, few gated
        assert counts[kind]["accepted"] + counts[kind]["rejected"] == 101 and counts[kind]["rejected"] <= 2


def test_filter_config_defaults_and_errors(tmp_path):
    cfg = load_filter_config()
    shipped = tomllib.loads(resources.files("gfnav").joinpath("data/filter_default.toml").read_text("utf-8"))
    # The shipped file is the one source of defaults: it sets every setting, and the defaults are its values.
    assert asdict(cfg) == {f"{section}_{key}": value for section, table in shipped.items()
                           for key, value in table.items()}
    assert {f.name for f in fields(FilterConfig)} == set(asdict(cfg))
    path = tmp_path / "f.toml"
    path.write_text("[numerics]\ncovariance_interval = 0.02\n")
    assert load_filter_config(str(path)).numerics_covariance_interval == 0.02
    for text in ("[numerics]\ncovariance_intervall = 0.02\n", "[aiding]\nposition_sigma = -1\n",
                 "[sensors]\nestimate_misalignment = 1\n", "[aiding]\ngate_probability = 0\n",
                 '[numerics]\nerror_definition = "iekf"\n', "[numerics]\nerror_definition = 1\n"):
        path.write_text(text)
        with pytest.raises(InputError):
            load_filter_config(str(path))


def test_attitude_error_definition(rng):
    """Documented convention: q̂ = exp(φ) ⊗ q, φ in the navigation frame, Ĉ ≈ (I + [φ]×) C."""
    q = quat_from_rotvec(rng.normal(size=3))
    phi = np.array([1e-4, -2e-4, 3e-4])
    q_hat = quat_multiply(quat_from_rotvec(phi), q)
    np.testing.assert_allclose(quat_to_rotvec(quat_multiply(q_hat, quat_conjugate(q))), phi, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q_hat), (np.eye(3) + skew(phi)) @ quat_to_matrix(q), atol=1e-7)


def test_centripetal_gate_rejects_and_counts_an_output_spike(rng):
    """A 2 m/s² spike on one sensor for one sample: its interval's centripetal update is gated and counted."""
    arr, _errs, sim = simulated("paper10", 3.0, rng)
    y = sim.outputs.copy()
    y[1505, 0] += 2.0
    res = run_filter(ArraySolver(arr), sim.truth.t, y, sim.init, load_filter_config(), [fixes(sim.truth, rng)])
    counts = res.gate_counts["centripetal"]
    assert counts["accepted"] + counts["rejected"] == len(res.centripetal_nis) == 300  # one per 10 ms interval
    assert 1 <= counts["rejected"] <= 3
    assert res.centripetal_nis[150] > gate_threshold_for(res.centripetal_dim)
    clean = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, load_filter_config(),
                       [fixes(sim.truth, rng)])
    assert clean.gate_counts["centripetal"]["rejected"] == 0


def gate_threshold_for(dim: int) -> float:
    from scipy.special import chdtri

    return float(chdtri(dim, 1.0 - load_filter_config().aiding_gate_probability))


def test_sensor_random_walks_grow_the_variance_exactly_without_measurements(rng):
    """No aiding, no centripetal update: each bias/misalignment variance is prior² + q² t, exactly."""
    arr, _errs, sim = simulated("triad12", 2.0, rng, errors=False)
    cfg = replace(load_filter_config(), numerics_centripetal=False, sensors_bias_random_walk=1e-3,
                  sensors_misalignment_random_walk=2e-4, sensors_scale_random_walk=3e-5)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg)
    t_end = sim.truth.t[-1]
    sig = res.state.unpack_sensors(res.sensor_sigma[-1])
    np.testing.assert_allclose(sig["bias"] ** 2, cfg.sensors_bias_sigma**2 + 1e-6 * t_end, rtol=1e-9)
    for block in ("alpha", "beta"):
        np.testing.assert_allclose(sig[block] ** 2, cfg.sensors_misalignment_sigma**2 + 4e-8 * t_end, rtol=1e-9)
    np.testing.assert_allclose(sig["scale"] ** 2, cfg.sensors_scale_sigma**2 + 9e-10 * t_end, rtol=1e-9)


def test_covariance_after_each_reset_is_g_p_gt(rng):
    """Every full reset maps P (after the updates) to G P Gᵀ, G = ∂e⁺/∂e of the reset map (within O(|φ̂|²) of
    its finite differences); the next stretch starts from it, the σ output at the reset sample is its diagonal."""
    run = attitude_reset_run(rng)
    res, store = run.result, run.result.smoother
    reset_k = np.searchsorted(res.trajectory.t, res.reset_t)
    epoch = np.searchsorted(res.epoch_index, reset_k)
    after = [*run.stretch_p, res.final_cov]  # P as each stretch starts (after the reset before it) and at the end
    assert len(after) == len(reset_k)
    moved = []
    for k, e, p_after in zip(reset_k, epoch, after):
        phi_hat = store["x_post"][e][6:9]
        g = reset_jacobian(phi_hat, res.state.dim)

        def after_reset(phi, phi_hat=phi_hat):
            return quat_to_rotvec(quat_multiply(quat_from_rotvec(-phi_hat), quat_from_rotvec(phi)))

        fd = np.column_stack([(after_reset(phi_hat + 1e-6 * u) - after_reset(phi_hat - 1e-6 * u)) / 2e-6
                              for u in np.eye(3)])
        assert np.abs(g[6:9, 6:9] - fd).max() <= 0.2 * np.linalg.norm(phi_hat) ** 2 + 1e-9
        p = store["p_post"][e]
        expected = g @ p @ g.T
        scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
        np.testing.assert_allclose(p_after / scale, expected / scale, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.sigma[k], np.sqrt(np.diag(expected)[:9]), rtol=1e-12)
        moved.append(np.abs((expected - p) / scale).max())
    assert max(moved) > 1e-3  # G ≠ I matters here: P without the reset Jacobian would fail by far


def test_gates_accept_exactly_the_updates_at_or_below_the_chi2_threshold(rng):
    """With a 0.9 gate (many NIS near the thresholds) the centripetal counts and the aiding decisions equal
    {NIS ≤ chdtri(dim, 0.1)}, the thresholds computed here."""
    from scipy.special import chdtri

    arr, _errs, sim = simulated("paper10", 3.0, rng)
    cfg = replace(load_filter_config(), aiding_gate_probability=0.9)
    res = run_filter(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init, cfg, [fixes(sim.truth, rng, 0.5)])
    m = res.centripetal_dim
    nis = res.centripetal_nis
    threshold = chdtri(m, 0.1)
    assert np.sum((nis > chdtri(m - 1, 0.1)) & (nis <= threshold)) >= 3  # a χ²(m − 1) gate would reject these
    counts = res.gate_counts["centripetal"]
    assert counts == {"accepted": int(np.sum(nis <= threshold)), "rejected": int(np.sum(nis > threshold))}
    decided = [(inn[3], bool(inn[4]), int(inn[2])) for inn in res.innovations]
    assert [ok for _nis, ok, _dim in decided] == [bool(v <= chdtri(dim, 0.1)) for v, _ok, dim in decided]
    assert res.gate_counts["position"]["rejected"] == sum(not ok for _nis, ok, _dim in decided)


def test_unsensed_rate_through_a_near_zero_passage():
    """manoeuvre_ned (seeds 43, errors 8), 60–75 s from the true state at 60 s: at 68 s all rates pass near
    zero.  With ω̇x a random walk on ω_x the prediction stalled at zero, the p² term committed to the
    wrong side and the position fixes were gated (before issue 9: max position error 228 m, 6 of 15 fixes
    gated, health failed); with the angular-acceleration state the rate is predicted through the passage."""
    from gfnav.filter.health import assess
    from gfnav.filter.measurements import AidingSeries
    from gfnav.simulation import scenario_from_dict, simulate_outputs, simulate_truth, simulated_fixes

    with open("experiments/scenarios/manoeuvre_ned.toml", "rb") as fh:
        data = tomllib.load(fh)
    data["seed"], data["errors"]["random"]["seed"] = 43, 8
    sc = scenario_from_dict(data, "experiments/scenarios")
    start = simulate_truth(sc.motion, sc.init, 60.0, sc.sample_rate)
    init = start.initial_state(sc.init.gravity, len(start.t) - 1)
    truth = simulate_truth(sc.motion, init, 15.0, sc.sample_rate)
    rng = np.random.default_rng(sc.seed)
    y, _ = simulate_outputs(sc.array, sc.errors, truth, sc.sample_rate, rng)
    fx = simulated_fixes(truth, "position", 1.0, 1.0, rng)
    cfg = load_filter_config()
    res = run_filter(ArraySolver(sc.array), truth.t, y, init, cfg,
                     [AidingSeries("position", fx[:, 0], fx[:, 1:4], fx[:, 4])])
    assert np.linalg.norm(truth.angular_rate[7000:9000], axis=1).min() < 0.5  # the passage is in the window
    err = navigation_errors(res.trajectory, truth.trajectory())
    assert np.abs(err[:, 0:3]).max() < 5.0
    assert res.gate_counts["position"]["rejected"] == 0
    assert assess(res, cfg.health_limits()).status == "ok"


def test_mean_rate_covariance_by_monte_carlo(rng):
    """Cov(δω̄) = P_ωω − (2/3) Q T for δω̄ the interval mean of δω(s) = δω₀ + ∫₀ˢ n, n white with PSD Q,
    and P_ωω the covariance of δω at the interval end (samples of the discretised random walk)."""
    p0, q, t_len, steps, runs = 0.02, 0.5, 0.01, 50, 200_000
    h = t_len / steps
    path = rng.normal(0, np.sqrt(p0), (runs, 1)) + np.cumsum(rng.normal(0, np.sqrt(q * h), (runs, steps)), axis=1)
    mean = path.mean(axis=1)
    p_end = p0 + q * t_len
    expected = mean_rate_covariance(np.array([[p_end]]), np.array([[q]]), t_len)[0, 0]
    assert abs(np.var(mean) - expected) < 4 * expected * np.sqrt(2 / runs) + q * h / 2


def test_unsensed_leakage_restores_the_observable_terms(rng):
    """Outputs along tilted axes (misalignments known exactly): unmixing them and removing the leak
    L x_u of the unsensed terms (paper10: ω̇x, ω_y ω_z) gives back every observable term exactly."""
    from gfnav.filter.model import compensation, unsensed_leakage

    arr = builtin_array("paper10", 0.1)
    solver, state = ArraySolver(arr), ErrorState(arr.n)
    mis = rng.normal(0, 2e-3, (arr.n, 2))
    estimates = state.pack_sensors({"bias": np.zeros(arr.n), "alpha": mis[:, 0], "beta": mis[:, 1],
                                   "scale": np.zeros(arr.n)})
    x12 = rng.normal(size=12)
    y = design_matrix(arr.positions, misaligned_axes(arr.axes, mis)) @ x12
    _offset, umix = compensation(solver, state, estimates, np.full(arr.n, 1e-3))
    cols, leak = unsensed_leakage(solver, state, estimates, umix)
    assert cols.tolist() == [0, 11]
    terms = umix @ y - leak @ x12[cols]
    np.testing.assert_allclose(terms[solver.observable], x12[solver.observable], atol=1e-12)
    assert np.abs(leak[solver.observable]).max() > 1e-4  # the leak is not trivially zero


def test_attitude_mean_drift_by_monte_carlo_and_in_the_kernel(rng):
    """E[Ĉf − exp(−[φ]×) Ĉf] over φ ~ N(0, P), with exact rotations (Rodrigues; ±φ pairs cancel the odd orders), is
    the model's second-order mean to O(φ⁴), and the kernel computes the same."""
    a = rng.normal(0, 0.02, (3, 3))
    p_att = a @ a.T + 1e-4 * np.eye(3)  # σ of 20–40 mrad, correlated
    c = quat_to_matrix(quat_from_rotvec(rng.normal(0, 1, 3)))
    f_body = np.array([0.8, -0.5, -9.7])
    cf = c @ f_body
    phi = rng.multivariate_normal(np.zeros(3), p_att, 200_000)
    theta = np.linalg.norm(phi, axis=1)[:, None]
    # exp(−[φ]×) Ĉf averaged over ±φ: Ĉf + (1 − cos θ)/θ² φ × (φ × Ĉf).
    second = (1 - np.cos(theta)) / theta**2 * np.cross(phi, np.cross(phi, cf))
    exact = -second.mean(axis=0)
    expected = attitude_mean_drift(p_att, c, f_body)
    tol = 5 * second.std(axis=0) / np.sqrt(len(phi)) + np.trace(p_att) / 12 * np.abs(expected)
    assert np.all(np.abs(exact - expected) < tol), (exact, expected, tol)
    assert np.all(tol < 0.05 * np.linalg.norm(expected))  # the test resolves the term
    drift = np.empty(3)
    p, x = np.zeros((12, 12)), np.zeros(12)
    p[6:9, 6:9] = p_att
    kernel.attitude_mean_drift(p, x, c, f_body, drift)
    assert np.allclose(drift, expected, rtol=1e-12, atol=1e-15)
    assert expected @ cf > 0  # Ĉf − E[Cf] along Ĉf: the truth's mean specific force is shorter
    # With an error-state mean x_φ (before a reset) the second moment about the nominal is P + x_φ x_φᵀ; the
    # quadratic's mean under N(x_φ, P) is exactly −½ (S − tr S I) Ĉf, here against the samples shifted by x_φ.
    x[6:9] = rng.normal(0, 0.01, 3)
    kernel.attitude_mean_drift(p, x, c, f_body, drift)
    shifted = phi + x[6:9]
    quadratic = -0.5 * (shifted * (shifted @ cf)[:, None] - np.sum(shifted**2, axis=1)[:, None] * cf)
    assert np.allclose(drift, attitude_mean_drift(p_att + np.outer(x[6:9], x[6:9]), c, f_body), rtol=1e-12,
                       atol=1e-15)
    assert np.all(np.abs(drift - quadratic.mean(axis=0)) < 5 * quadratic.std(axis=0) / np.sqrt(len(phi)))
    assert np.linalg.norm(drift - expected) > 0.05 * np.linalg.norm(expected)  # the mean's share is resolved
