"""gfnav.sensor_model: misalignment geometry, deterministic errors, noise statistics, the error TOML."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray, builtin_array, kinematic_vector
from gfnav.sensor_model import (
    SensorErrors,
    errors_from_dict,
    errors_to_dict,
    ideal_outputs,
    misaligned_axes,
    sensor_outputs,
    tangent_basis,
)


def unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_tangent_basis_is_orthonormal_and_right_handed(rng):
    s = np.vstack([unit_vectors(rng, 100), np.eye(3), -np.eye(3), [[1 / np.sqrt(2), 1 / np.sqrt(2), 0]]])
    u1, u2 = tangent_basis(s)
    for a, b in [(u1, s), (u2, s), (u1, u2)]:
        np.testing.assert_allclose(np.sum(a * b, axis=1), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(u1, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(u2, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(np.cross(s, u1), u2, atol=1e-15)


def test_tangent_basis_documented_examples():
    u1, u2 = tangent_basis(np.eye(3)[[0, 2]])
    np.testing.assert_array_equal(u1, [[0, 1, 0], [1, 0, 0]])  # s = b1 → u1 = b2; s = b3 → u1 = b1
    np.testing.assert_array_equal(u2, [[0, 0, 1], [0, 1, 0]])  # s = b1 → u2 = b3; s = b3 → u2 = b2


def test_misaligned_axis_is_unit_and_tilted_by_the_angles(rng):
    s = unit_vectors(rng, 200)
    m = rng.uniform(-0.3, 0.3, (200, 2))
    tilted = misaligned_axes(s, m)
    np.testing.assert_allclose(np.linalg.norm(tilted, axis=1), 1.0, rtol=1e-15)
    tilt = np.arctan2(np.linalg.norm(np.cross(s, tilted), axis=1), np.sum(s * tilted, axis=1))
    np.testing.assert_allclose(tilt, np.arctan(np.hypot(m[:, 0], m[:, 1])), rtol=1e-12)
    # the tilt direction: α along u1, β along u2
    u1, u2 = tangent_basis(s)
    sin_tilt = np.sin(tilt)[:, None]
    np.testing.assert_allclose(np.sum(tilted * u1, axis=1) / sin_tilt[:, 0],
                               m[:, 0] / np.hypot(m[:, 0], m[:, 1]), rtol=1e-10)
    np.testing.assert_allclose(np.sum(tilted * u2, axis=1) / sin_tilt[:, 0],
                               m[:, 1] / np.hypot(m[:, 0], m[:, 1]), rtol=1e-10)


def test_small_misalignment_about_b1():
    alpha, beta = np.radians(0.1), np.radians(-0.05)
    s1 = misaligned_axes(np.array([[1.0, 0.0, 0.0]]), np.array([[alpha, beta]]))[0]
    np.testing.assert_allclose(s1, np.array([1.0, alpha, beta]) / np.sqrt(1 + alpha**2 + beta**2), rtol=1e-15)


def static_array(n: int) -> SensorArray:
    return SensorArray("static", tuple(f"s{k}" for k in range(n)), np.zeros((n, 3)), np.tile([1.0, 0, 0], (n, 1)))


def random_motion(rng: np.random.Generator, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f (m/s²), ω̇ (rad/s²), ω (rad/s), each (t, 3)."""
    return rng.standard_normal((t, 3)) * 10, rng.standard_normal((t, 3)), rng.standard_normal((t, 3))


def kinematics_of(rng: np.random.Generator, t: int) -> np.ndarray:
    return kinematic_vector(*random_motion(rng, t))


def test_bias_scale_and_misalignment_enter_as_documented(rng):
    array = builtin_array("paper10")
    f, dw, w = random_motion(rng, 50)
    x = kinematic_vector(f, dw, w)
    errors = SensorErrors.none(10).with_values(bias=rng.standard_normal(10) * 0.1,
                                               scale=rng.standard_normal(10) * 1e-3,
                                               misalignment=rng.standard_normal((10, 2)) * 1e-3)
    y, saturated = sensor_outputs(array, errors, x, 1e-3)
    assert not saturated.any()
    axes = misaligned_axes(array.axes, errors.misalignment)
    for k in range(10):  # the vector formula on the tilted axes, then gain and bias
        r = array.positions[k]
        a = f + np.cross(dw, r) + np.cross(w, np.cross(w, r))
        np.testing.assert_allclose(y[:, k], (1 + errors.scale[k]) * (a @ axes[k]) + errors.bias[k],
                                   rtol=1e-12, atol=1e-12)


def test_white_noise_sigma_is_density_times_root_rate(rng):
    n, rate, density = 200_000, 400.0, 2e-3
    errors = SensorErrors.none(2).with_values(noise_density=[density, 2 * density])
    y, _ = sensor_outputs(static_array(2), errors, np.zeros((n, 12)), 1 / rate, rng)
    sigma = density * np.sqrt(rate)
    # the sample std of n Gaussian draws errs by σ/√(2n) ≈ 0.16 %: allow 1 %
    np.testing.assert_allclose(y.std(axis=0), [sigma, 2 * sigma], rtol=0.01)
    assert abs(y.mean(axis=0)).max() < 5 * 2 * sigma / np.sqrt(n)
    assert abs(np.corrcoef(y[1:, 0], y[:-1, 0])[0, 1]) < 5 / np.sqrt(n)  # white


def test_bias_random_walk_variance_grows_linearly(rng):
    sensors, steps, dt, walk = 2000, 400, 0.01, 0.05
    errors = SensorErrors.none(sensors).with_values(bias_random_walk=np.full(sensors, walk))
    y, _ = sensor_outputs(static_array(sensors), errors, np.zeros((steps, 12)), dt, rng)
    t = np.arange(1, steps + 1) * dt
    var = y.var(axis=1)  # across sensors (independent walks), at each time
    # the variance estimate over 2000 walks errs by about √(2/2000) ≈ 3 %: allow 12 %
    for k in (steps // 4 - 1, steps // 2 - 1, steps - 1):
        assert var[k] == pytest.approx(walk**2 * t[k], rel=0.12)


def test_stochastic_errors_need_a_generator():
    errors = SensorErrors.none(1).with_values(noise_density=[1e-3])
    with pytest.raises(ValueError, match="random generator"):
        sensor_outputs(static_array(1), errors, np.zeros((3, 12)), 0.01)


def test_quantisation_rounds_to_the_step(rng):
    x = kinematics_of(rng, 1000)
    array = builtin_array("paper10")
    ideal = ideal_outputs(array, x)
    q = 0.01
    y, _ = sensor_outputs(array, SensorErrors.none(10).with_values(quantization=np.full(10, q)), x, 1e-3)
    np.testing.assert_allclose(y / q, np.round(y / q), atol=1e-9)
    assert np.abs(y - ideal).max() <= q / 2 + 1e-12
    assert np.abs(y - ideal).max() > 0.4 * q


def test_saturation_clips_and_flags(rng):
    x = kinematics_of(rng, 500)
    array = builtin_array("paper10")
    ideal = ideal_outputs(array, x)
    y, saturated = sensor_outputs(array, SensorErrors.none(10).with_values(saturation=np.full(10, 5.0)), x, 1e-3)
    np.testing.assert_array_equal(saturated, np.abs(ideal) > 5.0)
    np.testing.assert_array_equal(y, np.clip(ideal, -5.0, 5.0))
    assert saturated.any() and not saturated.all()


def test_error_toml_defaults_and_overrides():
    array = builtin_array("paper10")
    doc = {"default": {"bias": 0.01, "noise_density": 1e-4, "misalignment": [1e-3, -2e-3]},
           "sensor": {"m3": {"bias": -0.5, "scale": 2e-3, "saturation": 100.0, "misalignment": 4e-4}}}
    e = errors_from_dict(doc, array)
    assert e.bias.tolist() == [0.01, 0.01, -0.5] + [0.01] * 7
    assert e.scale.tolist() == [0, 0, 2e-3] + [0] * 7
    assert e.noise_density.tolist() == [1e-4] * 10
    assert e.misalignment.tolist() == [[1e-3, -2e-3]] * 2 + [[4e-4, 4e-4]] + [[1e-3, -2e-3]] * 7
    assert e.saturation.tolist() == [np.inf, np.inf, 100.0] + [np.inf] * 7
    assert e.quantization.tolist() == [0.0] * 10
    none = errors_from_dict({}, array)
    for name in ("bias", "scale", "misalignment", "noise_density", "bias_random_walk", "quantization"):
        assert not getattr(none, name).any()


def test_error_toml_random_draws_are_seeded_and_sized():
    array = static_array(4000)
    doc = {"default": {"bias": 0.2}, "random": {"bias": 0.05, "misalignment": [1e-3, 2e-3], "seed": 7}}
    e1, e2 = errors_from_dict(doc, array), errors_from_dict(doc, array)
    np.testing.assert_array_equal(e1.bias, e2.bias)
    other = errors_from_dict({**doc, "random": {**doc["random"], "seed": 8}}, array)
    assert not np.array_equal(e1.bias, other.bias)
    # mean and σ of 4000 draws: errors about 1.6 % of σ and 1.1 % in σ
    assert e1.bias.mean() == pytest.approx(0.2, abs=4 * 0.05 / np.sqrt(4000))
    assert e1.bias.std() == pytest.approx(0.05, rel=0.05)
    np.testing.assert_allclose(e1.misalignment.std(axis=0), [1e-3, 2e-3], rtol=0.05)
    assert not e1.scale.any()


def test_error_toml_random_draws_without_seed_use_the_callers_generator():
    array = builtin_array("paper10")
    doc = {"random": {"bias": 0.1}}
    a = errors_from_dict(doc, array, np.random.default_rng(3))
    b = errors_from_dict(doc, array, np.random.default_rng(3))
    np.testing.assert_array_equal(a.bias, b.bias)
    with pytest.raises(InputError, match="random draws need a seed") as info:
        errors_from_dict(doc, array)
    assert info.value.where == "random.seed"


@pytest.mark.parametrize(("doc", "where", "msg"), [
    ({"defaults": {}}, "defaults", "unknown table"),
    ({"default": {"biass": 1.0}}, "default.biass", "unknown key"),
    ({"default": {"bias": "x"}}, "default.bias", "must be a number"),
    ({"default": {"misalignment": [1, 2, 3]}}, "default.misalignment", "two angles"),
    ({"sensor": {"m11": {"bias": 1.0}}}, "sensor.m11", "unknown sensor id 'm11'"),
    ({"random": {"bias": -1.0, "seed": 1}}, "random.bias", "cannot be negative"),
    ({"random": {"noise_density": 1.0, "seed": 1}}, "random.noise_density", "unknown key"),
    ({"random": {"seed": 1.5}}, "random.seed", "integer"),
    ({"default": {"noise_density": -1e-3}}, "default.noise_density", "cannot be negative"),
    ({"sensor": {"m2": {"quantization": -1.0}}}, "sensor.m2.quantization", "cannot be negative"),
    ({"default": {"saturation": 0.0}}, "default.saturation", "must be positive"),
])
def test_error_toml_mistakes(doc, where, msg):
    with pytest.raises(InputError, match=msg) as info:
        errors_from_dict(doc, builtin_array("paper10"))
    assert info.value.where == where


def test_errors_round_trip_through_the_per_sensor_form(rng):
    array = builtin_array("paper10")
    e = SensorErrors.none(10).with_values(bias=rng.standard_normal(10), scale=rng.standard_normal(10) * 1e-3,
                                          misalignment=rng.standard_normal((10, 2)) * 1e-3,
                                          noise_density=np.full(10, 1e-4), quantization=np.full(10, 1e-3))
    back = errors_from_dict(errors_to_dict(e, array), array)
    for name in ("bias", "scale", "misalignment", "noise_density", "bias_random_walk", "quantization", "saturation"):
        np.testing.assert_array_equal(getattr(back, name), getattr(e, name))
