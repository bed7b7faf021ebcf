"""gfnav.solvers: closed form vs least squares, exact noise-free recovery, the sign of ω, noise near zero."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav.exceptions import InputError
from gfnav.geometry import builtin_array, kinematic_vector
from gfnav.motion import ConstantMotion, Harmonic, HarmonicMotion
from gfnav.sensor_model import SensorErrors, ideal_outputs, sensor_outputs
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver, integrate_trapezoid, paper10_terms
from gfnav.state import InitialState

START = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
FORCE = Harmonic(np.array([50.0, 10.0, 10.0]))
MOTIONS = {
    "paper": ConstantMotion(np.array([50.0, 10.0, 10.0]), np.array([1.0, 2.0, 3.0])),
    # r = 0.3 + 2 sin(2π 0.2 t) crosses zero twice per period
    "r crosses": HarmonicMotion(Harmonic(np.array([1.0, 2.0, 0.3]), np.array([0.0, 0.0, 2.0]),
                                         np.array([0.0, 0.0, 0.2])), specific_force=FORCE),
    # p crosses zero: paper10 observes neither ṗ nor q·r, only p² and the products p·q, p·r
    "p crosses": HarmonicMotion(Harmonic(np.array([0.2, 2.0, 1.0]), np.array([1.0, 0.0, 0.0]),
                                         np.array([0.3, 0.0, 0.0])), specific_force=FORCE),
    # ω(t) = ω0 cos(2π 0.1 t): the whole vector reverses through zero at t = 2.5 s and 7.5 s, with ω̇ ≠ 0
    "reversal": HarmonicMotion(Harmonic(np.zeros(3), np.array([1.0, 2.0, 3.0]), np.full(3, 0.1),
                                        np.full(3, np.pi / 2)), specific_force=FORCE),
}


def noise_free(array_name: str, motion: str, duration: float = 8.0, rate: float = 1000.0):
    array = builtin_array(array_name)
    return array, simulate(array, SensorErrors.none(array.n), MOTIONS[motion], START, duration, rate)


def test_paper10_closed_form_equals_least_squares(rng):
    array = builtin_array("paper10", 0.08)
    y = rng.standard_normal((200, 10)) * 20  # rank 10 = N: every output vector is consistent
    closed = paper10_terms(y, 0.08)
    lsq = ArraySolver(array, method="least-squares").terms(y)
    assert ArraySolver(array).method == "paper10-closed-form"
    np.testing.assert_array_equal(np.isnan(closed), np.isnan(lsq))
    observed = ~np.isnan(closed[0])
    assert observed.tolist() == [False] + [True] * 10 + [False]
    np.testing.assert_allclose(closed[:, observed], lsq[:, observed], rtol=1e-12, atol=1e-12 * np.abs(y).max() / 0.08)


@pytest.mark.parametrize("name", ["paper10", "triad12"])
def test_noise_free_terms_are_exact(rng, name):
    array = builtin_array(name, 0.05)
    f, dw, w = rng.standard_normal((100, 3)) * 30, rng.standard_normal((100, 3)) * 5, rng.standard_normal((100, 3)) * 3
    x = kinematic_vector(f, dw, w)
    got = ArraySolver(array).terms(ideal_outputs(array, x))
    observed = ~np.isnan(got[0])
    assert observed.sum() == (10 if name == "paper10" else 12)
    np.testing.assert_allclose(got[:, observed], x[:, observed], rtol=1e-10, atol=1e-10)
    # one sample as a 1-D vector
    np.testing.assert_allclose(ArraySolver(array).terms(ideal_outputs(array, x)[7])[observed], x[7, observed],
                               rtol=1e-10)


@pytest.mark.parametrize("name", ["paper10", "triad12"])
@pytest.mark.parametrize("motion", ["paper", "r crosses", "p crosses"])
def test_noise_free_rates_keep_their_sign(name, motion):
    array, sim = noise_free(name, motion)
    sol = ArraySolver(array).solve(sim.truth.t, sim.outputs, sim.init.angular_rate)
    assert np.abs(sol.angular_rate - sim.truth.angular_rate).max() < 1e-6
    np.testing.assert_allclose(sol.specific_force, sim.truth.specific_force, atol=1e-9)
    observed = sol.angular_accel_observed
    assert observed.tolist() == ([False, True, True] if name == "paper10" else [True] * 3)
    np.testing.assert_allclose(sol.angular_accel[:, observed], sim.truth.angular_accel[:, observed], atol=1e-8)
    assert not sol.angular_accel[:, ~observed].any()


def test_whole_vector_reversal_least_squares():
    array, sim = noise_free("triad12", "reversal", duration=10.0)
    w = ArraySolver(array).rates(sim.truth.t, ArraySolver(array).terms(sim.outputs), sim.init.angular_rate)
    assert np.abs(w - sim.truth.angular_rate).max() < 1e-6  # √(round-off) at the exact zero
    assert np.sign(w[5000, 0]) == -np.sign(w[0, 0])  # reversed


def test_whole_vector_reversal_paper10():
    # ṗ is unobservable: p's sign comes from p·q and p·r, which vanish like |ω|² near the reversal
    array, sim = noise_free("paper10", "reversal", duration=10.0)
    solver = ArraySolver(array)
    w = solver.rates(sim.truth.t, solver.terms(sim.outputs), sim.init.angular_rate)
    err = np.abs(w - sim.truth.angular_rate).max(axis=1)
    speed = np.linalg.norm(sim.truth.angular_rate, axis=1)
    assert err[speed > 0.05].max() < 1e-6
    assert np.all(err <= 2 * speed + 1e-6)  # near zero: at worst a wrong sign on a small component


@pytest.mark.parametrize(("name", "motion"), [("paper10", "paper"), ("triad12", "paper"), ("paper10", "p crosses")])
def test_global_sign_follows_the_initial_rate(name, motion):
    # −ω(t) explains the data as well as ω(t) only where the observed ω̇ is zero: a constant rate,
    # or paper10 with only p varying (ṗ unobservable).  Then the initial rate alone picks the sign.
    array, sim = noise_free(name, motion)
    solver = ArraySolver(array)
    w = solver.rates(sim.truth.t, solver.terms(sim.outputs), -sim.init.angular_rate)
    assert np.abs(w + sim.truth.angular_rate).max() < 1e-6


@pytest.mark.parametrize("block", [1, 5, 32, 1000])
def test_block_size_does_not_change_noise_free_rates(block):
    array, sim = noise_free("paper10", "p crosses")
    solver = ArraySolver(array, block=block)
    w = solver.rates(sim.truth.t, solver.terms(sim.outputs), sim.init.angular_rate)
    assert np.abs(w - sim.truth.angular_rate).max() < 1e-6


def noisy_rate_errors(rng, rate: np.ndarray, sigma: float, n: int = 20000) -> np.ndarray:
    """Rate errors (n, 3) of paper10 (d = 0.1) at a constant rate with white output noise σ per sample."""
    array = builtin_array("paper10")
    errors = SensorErrors.none(10).with_values(noise_density=np.full(10, sigma / np.sqrt(1000.0)))
    x = kinematic_vector(np.tile([5.0, 1.0, 2.0], (n, 1)), np.zeros((n, 3)), np.tile(rate, (n, 1)))
    y, _ = sensor_outputs(array, errors, x, 1e-3, rng)
    solver = ArraySolver(array, noise_std=np.full(10, sigma))
    t = np.arange(n) * 1e-3
    return solver.rates(t, solver.terms(y), rate) - rate


# Each squared rate of paper10 is a combination of three pair half-differences: its noise σ_sq = √6 σ / (4 d).
def squared_rate_sigma(sigma: float, d: float = 0.1) -> float:
    return np.sqrt(6.0) * sigma / (4 * d)


@pytest.mark.parametrize("sigma", [1e-3, 4e-3])
def test_noise_at_zero_rate_scales_like_root_sigma(rng, sigma):
    # |ω_i| = √max(ω_i² + n, 0): E[|ω_i|²] = σ_sq E[max(z, 0)] = σ_sq/√(2π), an error ∝ √(σ/d)
    rms = np.sqrt(np.mean(noisy_rate_errors(rng, np.zeros(3), sigma) ** 2, axis=0))
    predicted = np.sqrt(squared_rate_sigma(sigma) / np.sqrt(2 * np.pi))
    np.testing.assert_allclose(rms, predicted, rtol=0.1)


def test_noise_at_zero_rate_grows_as_root_sigma(rng):
    small, large = (np.sqrt(np.mean(noisy_rate_errors(rng, np.zeros(3), s) ** 2)) for s in (1e-3, 1.6e-2))
    assert 4 / 2 < large / small < 4 * 2  # √16 = 4


@pytest.mark.parametrize("sigma", [1e-3, 4e-3])
def test_noise_at_speed_scales_like_sigma_over_rate(rng, sigma):
    # |ω_i| = √(ω_i² + n) ≈ |ω_i| + n / (2|ω_i|): std σ_sq / (2|ω_i|) = √6 σ / (8 d |ω_i|)
    rate = np.array([1.0, 2.0, 3.0])
    err = noisy_rate_errors(rng, rate, sigma)
    assert np.all(np.sign(err + rate) == 1)  # no sign slips at this speed
    std = err.std(axis=0)
    np.testing.assert_allclose(std, squared_rate_sigma(sigma) / (2 * rate), rtol=0.1)
    rough = sigma / (2 * 0.1 * rate)  # the documented law σ/(2 d |ω|), within a factor 2
    assert np.all((std > rough / 2) & (std < rough * 2))


@pytest.mark.parametrize("name", ["chen6", "padgaonkar9"])
def test_refusal_names_why(name):
    with pytest.raises(InputError) as info:
        ArraySolver(builtin_array(name))
    message = str(info.value)
    assert message.startswith(f"array '{name}' cannot be solved for the angular rate: ")
    assert "the squared rates are not all observable" in message
    assert "wx*wx, wy*wy, wz*wz" in message


def test_trapezoid_is_exact_for_linear_integrands(rng):
    t = np.cumsum(rng.uniform(0.1, 1.0, 50))
    values = np.stack([2.0 + 3.0 * t, -t, np.ones_like(t)], axis=1)
    got = integrate_trapezoid(t, values)
    tau = t - t[0]
    want = np.stack([2 * tau + 1.5 * (t**2 - t[0] ** 2), -(t**2 - t[0] ** 2) / 2, tau], axis=1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(integrate_trapezoid(t, values[:, 0]), want[:, 0], rtol=1e-12)


def test_trapezoid_is_second_order():
    errors = []
    for n in (20001, 40001):  # longer than one internal chunk
        t = np.linspace(0.0, 3.0, n)
        errors.append(np.abs(integrate_trapezoid(t, np.cos(t)) - np.sin(t)).max())
    assert 3.8 < errors[0] / errors[1] < 4.2
