"""gfnav.rotation against direction-cosine algebra, the exponential series, a plain sequential product and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rotation_distance

from gfnav.rotation import (
    cumulative_quat_product,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_euler,
    quat_to_matrix,
    quat_to_rotvec,
    skew,
)


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rodrigues(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([φ]×) by the Rodrigues formula (independent of quaternions)."""
    angle = np.linalg.norm(phi)
    k = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]) / angle
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_product_matches_matrix_product(rng):
    p, q = random_quats(rng, 50), random_quats(rng, 50)
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(p, q)), quat_to_matrix(p) @ quat_to_matrix(q),
                               atol=1e-14)


def test_matrix_is_a_rotation_and_rotate_applies_it(rng):
    q = random_quats(rng, 50)
    c = quat_to_matrix(q)
    np.testing.assert_allclose(c @ np.swapaxes(c, 1, 2), np.broadcast_to(np.eye(3), c.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(c), 1.0, atol=1e-14)
    v = rng.standard_normal((50, 3))
    np.testing.assert_allclose(quat_rotate(q, v), (c @ v[..., None])[..., 0], atol=1e-14)
    # one quaternion applied to many vectors, and the conjugate undoing it
    np.testing.assert_allclose(quat_rotate(q[0], v), v @ c[0].T, atol=1e-14)
    np.testing.assert_allclose(quat_rotate(quat_conjugate(q), quat_rotate(q, v)), v, atol=1e-13)


def test_body_to_navigation_convention():
    # 90° about the body z axis: the body x axis points along navigation y.
    q = quat_from_rotvec(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(quat_rotate(q, np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0], atol=1e-15)


def test_exponential_matches_rodrigues(rng):
    for phi in rng.standard_normal((20, 3)):
        np.testing.assert_allclose(quat_to_matrix(quat_from_rotvec(phi)), rodrigues(phi), atol=1e-14)


def test_exp_log_round_trip(rng):
    phi = rng.standard_normal((200, 3))
    phi *= rng.uniform(0.0, np.pi - 1e-6, (200, 1)) / np.linalg.norm(phi, axis=1, keepdims=True)
    np.testing.assert_allclose(quat_to_rotvec(quat_from_rotvec(phi)), phi, atol=1e-12)
    q = random_quats(rng, 200)
    back = quat_from_rotvec(quat_to_rotvec(q))
    np.testing.assert_allclose(rotation_distance(back, q), 0.0, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 5e-5, 0.99999e-4, 1e-4, 1.00001e-4, 2e-4, 1e-2])
def test_small_angle_series_is_continuous(angle):
    axis = np.array([2.0, -1.0, 0.5]) / np.sqrt(5.25)
    q = quat_from_rotvec(angle * axis)
    # sin(θ/2)/θ by its Taylor series to θ⁴ (truncation < 1e-21 here) and cos(θ/2) directly.
    k = 0.5 - angle**2 / 48 + angle**4 / 3840
    np.testing.assert_allclose(q, np.concatenate([[np.cos(angle / 2)], k * angle * axis]), rtol=1e-15, atol=1e-300)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
    np.testing.assert_allclose(quat_to_rotvec(q), angle * axis, rtol=1e-10, atol=1e-300)


def test_shapes_of_stacked_inputs(rng):
    phi = rng.standard_normal((4, 5, 3))
    q = quat_from_rotvec(phi)
    assert q.shape == (4, 5, 4)
    np.testing.assert_allclose(q[2, 3], quat_from_rotvec(phi[2, 3]))
    assert quat_from_rotvec(np.zeros(3)).tolist() == [1.0, 0.0, 0.0, 0.0]
    assert quat_multiply(q, q[0, 0]).shape == (4, 5, 4)


def test_normalize_keeps_rotation_with_positive_scalar(rng):
    q = rng.standard_normal((30, 4)) * 3
    n = quat_normalize(q)
    assert np.all(n[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(rotation_distance(n, q / np.linalg.norm(q, axis=1, keepdims=True)), 0.0, atol=1e-14)


def test_skew_is_the_cross_product(rng):
    v, u = rng.standard_normal((10, 3)), rng.standard_normal((10, 3))
    np.testing.assert_allclose((skew(v) @ u[..., None])[..., 0], np.cross(v, u), atol=1e-15)


def test_euler_angles_of_known_rotations():
    roll, pitch, yaw = 0.3, -0.4, 2.0
    # C = Rz(yaw) Ry(pitch) Rx(roll): body→navigation, aerospace z-y-x sequence.
    q = quat_multiply(quat_multiply(quat_from_rotvec(np.array([0, 0, yaw])), quat_from_rotvec(np.array([0, pitch, 0]))),
                      quat_from_rotvec(np.array([roll, 0, 0])))
    np.testing.assert_allclose(quat_to_euler(q), [roll, pitch, yaw], atol=1e-14)


def sequential_product(q0: np.ndarray, increments: np.ndarray) -> np.ndarray:
    """q_k = q_{k−1} ⊗ Δq_k one step at a time, with the product as a 4×4 matrix (independent algebra)."""
    out = [np.asarray(q0, dtype=float)]
    for w, x, y, z in increments:
        right = np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])  # p ⊗ Δq = R(Δq) p
        out.append(right @ out[-1])
    return np.array(out)


@pytest.mark.parametrize(("n", "block"), [(1001, None), (1001, 1), (1001, 7), (1001, 64), (1001, 1001),
                                          (1000, 10), (2, None), (1, None), (13, 5)])
def test_cumulative_product_matches_sequential_loop(rng, n, block):
    increments = quat_from_rotvec(rng.standard_normal((n, 3)) * 0.3)
    q0 = random_quats(rng, 1)[0]
    got = cumulative_quat_product(q0, increments, block)
    assert got.shape == (n + 1, 4)
    np.testing.assert_allclose(got, sequential_product(q0, increments), atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=1e-15)


def test_cumulative_product_of_nothing_is_the_start():
    q0 = np.array([0.5, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(cumulative_quat_product(q0, np.empty((0, 4))), [q0])


def test_agrees_with_scipy_rotation(rng):
    from scipy.spatial.transform import Rotation

    def rot(q: np.ndarray) -> Rotation:
        return Rotation.from_quat(q[..., [1, 2, 3, 0]])  # scipy's default order is scalar last

    def quat(r: Rotation) -> np.ndarray:
        return r.as_quat()[..., [3, 0, 1, 2]]

    p, q = random_quats(rng, 50), random_quats(rng, 50)
    phi, v = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    np.testing.assert_allclose(rotation_distance(quat_multiply(p, q), quat(rot(p) * rot(q))), 0.0, atol=1e-14)
    np.testing.assert_allclose(rotation_distance(quat_conjugate(q), quat(rot(q).inv())), 0.0, atol=1e-14)
    np.testing.assert_allclose(rotation_distance(quat_from_rotvec(phi), quat(Rotation.from_rotvec(phi))), 0.0,
                               atol=1e-14)
    np.testing.assert_allclose(quat_to_rotvec(q), rot(quat_normalize(q)).as_rotvec(), atol=1e-13)
    np.testing.assert_allclose(quat_to_matrix(q), rot(q).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(quat_rotate(q, v), rot(q).apply(v), atol=1e-14)
    np.testing.assert_allclose(quat_to_euler(q), rot(q).as_euler("ZYX")[:, ::-1], atol=1e-12)


def test_quat_from_two_vectors_is_the_smallest_rotation(rng):
    from gfnav.rotation import quat_from_two_vectors

    for _ in range(20):
        u, v = rng.normal(size=3), rng.normal(size=3)
        q = quat_from_two_vectors(u, 3 * v)
        assert quat_rotate(q, u / np.linalg.norm(u)) == pytest.approx(v / np.linalg.norm(v), abs=1e-12)
        # the smallest: its angle is the angle between u and v, about u × v
        angle = np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))
        assert np.linalg.norm(quat_to_rotvec(q)) == pytest.approx(angle, abs=1e-12)
        assert quat_to_rotvec(q) @ u == pytest.approx(0.0, abs=1e-12)
    assert quat_from_two_vectors([0, 0, 1], [0, 0, 5]) == pytest.approx([1, 0, 0, 0])
