"""Aiding models: Jacobians against finite differences, the Mahalanobis gate, file readers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from gfnav.exceptions import InputError
from gfnav.filter.kalman import Gate, joseph_update
from gfnav.filter.measurements import INNOVATION_COLUMNS, KIND_CODES, InnovationLog, NavPoint, measurement_model
from gfnav.io import read_aiding_csv, read_zupt_csv
from gfnav.rotation import quat_from_rotvec, quat_multiply, quat_rotate

GRAVITY = np.array([0.0, 0.0, 9.80665])


def nav_state(truth: dict, e: np.ndarray, f_body: np.ndarray, dt: float) -> NavPoint:
    """The estimate of ``truth`` with error e = [δp, δv, φ, δω] (estimate minus truth, φ left/nav frame)."""
    q = quat_multiply(quat_from_rotvec(e[6:9]), truth["q"])
    return NavPoint(truth["p"] + e[0:3], truth["v"] + e[3:6], q, truth["w"] + e[9:12], quat_rotate(q, f_body),
                    GRAVITY, dt)


@pytest.mark.parametrize("kind", ["position", "velocity", "attitude", "zero_velocity", "zero_rate"])
def test_jacobian_against_finite_differences(kind, rng):
    truth = {"p": rng.normal(size=3) * 10, "v": rng.normal(size=3), "q": quat_from_rotvec(rng.normal(size=3)),
             "w": rng.normal(size=3)}
    f_body = np.array([0.5, -1.0, -9.0])
    dt = 4e-4
    exact = nav_state(truth, np.zeros(12), f_body, dt)
    # The measurement the truth would give at t + dt (to second order), noise free.
    if kind == "position":
        z = exact.p + exact.v * dt + 0.5 * exact.acc * dt**2
    elif kind in ("velocity", "zero_velocity"):
        z = exact.v + exact.acc * dt
    elif kind == "attitude":
        z = quat_multiply(exact.q, quat_from_rotvec(exact.w * dt))
    else:
        z = exact.w
    r0, h, rr = measurement_model(kind, z, 0.5, exact)
    np.testing.assert_allclose(r0, 0.0, atol=1e-12)
    np.testing.assert_allclose(rr, np.eye(3) * 0.25)
    eps = 1e-6
    fd = np.column_stack([(measurement_model(kind, z, 0.5, nav_state(truth, eps * e, f_body, dt))[0]
                           - measurement_model(kind, z, 0.5, nav_state(truth, -eps * e, f_body, dt))[0]) / (2 * eps)
                          for e in np.eye(12)])
    # The attitude model's rate column is first order in ω dt: log(e^{ω dt} e^{−(ω+δω) dt}) = −δω dt + ½ [ω dt]× δω dt
    # + …, so it differs from the exact derivative by at most ½ |ω| dt² per element.
    tol = 0.5 * np.linalg.norm(truth["w"]) * dt**2 * (1 + 1e-3) + 1e-9 if kind == "attitude" else 1e-7
    np.testing.assert_allclose(h, fd, rtol=0, atol=tol)
    assert np.abs(h).max() > 0.5  # the model depends on the state


def test_gate_threshold_and_counts():
    gate = Gate(0.99)
    for dim in (1, 3, 5):
        assert gate.threshold(dim) == pytest.approx(chi2.ppf(0.99, dim), rel=1e-12)
    assert gate.accept("position", 11.3, 3) and not gate.accept("position", 11.4, 3)  # χ²₃(0.99) = 11.345
    assert gate.counts == {"position": {"accepted": 1, "rejected": 1}}
    assert Gate(1.0).threshold(3) == np.inf


def test_gated_update_leaves_state_unchanged(rng):
    p = np.eye(6)
    x = np.zeros(6)
    h = np.zeros((3, 6))
    h[:, 0:3] = -np.eye(3)
    gate = Gate(0.999)
    nu = np.array([30.0, 0.0, 0.0])  # NIS = 900/2 far beyond χ²₃(0.999) = 16.3
    x2, p2, nis, std, ok = joseph_update(x, p, nu, h, np.eye(3), gate=(gate, "position"))
    assert not ok and nis == pytest.approx(450.0)
    np.testing.assert_allclose(std, nu / np.sqrt(2.0))
    assert x2 is x and p2 is p
    x3, _p3, _, _, ok = joseph_update(x, p, nu / 30, h, np.eye(3), gate=(gate, "position"))
    assert ok and x3[0] == pytest.approx(-0.5)  # K = −½ on δp_x
    assert gate.counts["position"] == {"accepted": 1, "rejected": 1}


def write(tmp_path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_readers_good_files(tmp_path):
    pos = read_aiding_csv(write(tmp_path, "p.csv", "t,px,py,pz\n0.5,1,2,3\n1.5,4,5,6\n"), "position", 2.0)
    np.testing.assert_array_equal(pos.sigma, [2.0, 2.0])
    np.testing.assert_array_equal(pos.values[1], [4, 5, 6])
    vel = read_aiding_csv(write(tmp_path, "v.csv", "t,sigma,vz,vy,vx\n1,0.1,3,2,1\n"), "velocity", 9.0)
    np.testing.assert_array_equal(vel.values[0], [1, 2, 3])  # columns matched by name
    assert vel.sigma[0] == 0.1
    att = read_aiding_csv(write(tmp_path, "a.csv", "t,qw,qx,qy,qz\n1,0.99999,0,0,0\n"), "attitude", 0.01)
    assert np.linalg.norm(att.values[0]) == pytest.approx(1.0)
    iv = read_zupt_csv(write(tmp_path, "z.csv", "t_start,t_end\n0,1\n2,3\n"))
    np.testing.assert_array_equal(iv, [[0, 1], [2, 3]])


@pytest.mark.parametrize("text, message", [
    ("t,px,py,pz\n0,1,2,nan\n", "not a finite number"),
    ("t,px,py,pz\n1,1,2,3\n0.5,1,2,3\n", "time does not increase"),
    ("t,px,py\n0,1,2\n", "missing column"),
    ("t,px,py,pz,sigma\n0,1,2,3,-1\n", "sigma must be positive"),
    ("t,px,py,pz\n0,1,two,3\n", "not a number"),
])
def test_reader_rejects_bad_position_files(tmp_path, text, message):
    with pytest.raises(InputError, match=message):
        read_aiding_csv(write(tmp_path, "bad.csv", text), "position", 1.0)


def test_reader_rejects_bad_quaternion_and_intervals(tmp_path):
    with pytest.raises(InputError, match="line 2: quaternion is not unit"):
        read_aiding_csv(write(tmp_path, "a.csv", "t,qw,qx,qy,qz\n0,0.5,0,0,0\n"), "attitude", 0.01)
    with pytest.raises(InputError, match="t_end must be after"):
        read_zupt_csv(write(tmp_path, "z.csv", "t_start,t_end\n0,1\n2,2\n"))
    with pytest.raises(InputError, match="overlaps"):
        read_zupt_csv(write(tmp_path, "z2.csv", "t_start,t_end\n0,1\n0.5,3\n"))


def test_innovation_log_rows_are_the_updates_in_the_file_layout():
    """Each update a row of INNOVATION_COLUMNS (ν and L⁻¹ν zero-padded to 3), in order, past the buffer's growth."""
    rng = np.random.default_rng(5)
    log, expected = InnovationLog(), []
    for k in range(200):
        kind = ("position", "zero_rate", "attitude")[k % 3]
        nu, std = rng.normal(size=3), rng.normal(size=3)
        nis, ok = float(std @ std), bool(k % 7)
        log.append(0.01 * k, kind, nis, ok, nu, std)
        expected.append([0.01 * k, KIND_CODES[kind], 3, nis, float(ok), *nu, *std])
    assert len(log) == 200 and log.rows.shape == (200, len(INNOVATION_COLUMNS))
    np.testing.assert_array_equal(log.rows, expected)
    short = InnovationLog()
    short.append(1.5, "velocity", 0.3, False, np.array([0.1, 0.2]), np.array([0.3, 0.4]))
    np.testing.assert_array_equal(short.rows, [[1.5, 2, 2, 0.3, 0.0, 0.1, 0.2, 0.0, 0.3, 0.4, 0.0]])
