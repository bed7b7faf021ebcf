"""gfnav.geometry: the design matrix against the rigid-body formula, the built-in layouts, TOML arrays."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav.exceptions import InputError
from gfnav.geometry import (
    KINEMATIC_TERMS,
    SensorArray,
    array_from_dict,
    builtin_array,
    cross,
    design_matrix,
    identifiable_terms,
    kinematic_vector,
)
from gfnav.io import load_array
from gfnav.sensor_model import specific_force_at_sensors
from gfnav.solvers import geometry_report, select_solver


def rigid_body_outputs(r, s, f, dw, w):
    """s·(f + ω̇×r + ω×(ω×r)), the vector formula, for sensors (N, 3) and one kinematic state."""
    a = f + np.cross(dw, r) + np.cross(w, np.cross(w, r))
    return np.sum(s * a, axis=-1)


def test_design_matrix_matches_vector_formula(rng):
    r = rng.standard_normal((40, 3)) * 0.2
    s = rng.standard_normal((40, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    m = design_matrix(r, s)
    assert m.shape == (40, 12)
    for _ in range(20):
        f, dw, w = rng.standard_normal(3) * 20, rng.standard_normal(3) * 5, rng.standard_normal(3) * 3
        want = rigid_body_outputs(r, s, f, dw, w)
        got = m @ kinematic_vector(f, dw, w)
        rn = np.linalg.norm(r, axis=1)  # relative to the size of the terms being summed
        scale = np.linalg.norm(f) + np.linalg.norm(dw) * rn + np.linalg.norm(w) ** 2 * rn
        assert np.all(np.abs(got - want) <= 1e-12 * scale)


def test_cross_is_numpys_cross_bit_for_bit(rng):
    a, b = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    assert np.array_equal(cross(a, b), np.cross(a, b))
    assert np.array_equal(cross(a[0], b), np.cross(a[0], b))  # broadcast
    assert np.array_equal(cross(np.eye(3)[0], np.eye(3)[1]), [0.0, 0.0, 1.0])  # x × y = z


def test_kinematic_vector_layout():
    x = kinematic_vector([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [2.0, 3.0, 5.0])
    assert x.tolist() == [4, 5, 6, 1, 2, 3, 4, 9, 25, 6, 10, 15]
    assert KINEMATIC_TERMS[6:] == ("wx*wx", "wy*wy", "wz*wz", "wx*wy", "wx*wz", "wy*wz")


def test_specific_force_at_sensors_is_the_vector_formula(rng):
    array = builtin_array("triad12", 0.07)
    f, dw, w = rng.standard_normal((5, 3)), rng.standard_normal((5, 3)), rng.standard_normal((5, 3))
    got = specific_force_at_sensors(array, f, dw, w)
    for k in range(5):
        for j, r in enumerate(array.positions):
            want = f[k] + np.cross(dw[k], r) + np.cross(w[k], np.cross(w[k], r))
            np.testing.assert_allclose(got[k, j], want, atol=1e-14)


@pytest.mark.parametrize("d", [0.1, 0.037])
def test_paper10_layout_is_the_one_of_the_issue(d):
    a = builtin_array("paper10", d)
    e1, e2, e3 = np.eye(3)
    spec = {  # id: (position, axis)
        "m1": (d * e1, e1), "m2": (-d * e1, e1), "m3": (d * e2, e2), "m4": (-d * e2, e2),
        "m5": (d * e3, e3), "m6": (-d * e3, e3), "m7": (d * e1, e3), "m8": (d * e3, e1),
        "m9": (d * e1, e2), "m10": (d * e2, e1),
    }
    assert a.ids == tuple(spec)
    for k, (pos, axis) in enumerate(spec.values()):
        assert a.positions[k].tolist() == pos.tolist()
        assert a.axes[k].tolist() == axis.tolist()
    assert a.scale_length == d


def test_chen6_sensors_sit_on_face_centres_with_face_diagonal_axes():
    a = builtin_array("chen6", 0.05)
    for r, s in zip(a.positions, a.axes):
        normal = r / np.linalg.norm(r)
        assert np.linalg.norm(r) == pytest.approx(0.05)
        assert np.abs(normal).max() == 1.0  # a face centre
        assert np.dot(s, normal) == pytest.approx(0.0, abs=1e-15)  # in the face
        assert sorted(np.abs(s)) == pytest.approx([0, 1 / np.sqrt(2), 1 / np.sqrt(2)])  # a diagonal


@pytest.mark.parametrize(("name", "rank"), [("paper10", 10), ("triad12", 12), ("chen6", 6), ("padgaonkar9", 9)])
def test_ranks_of_builtin_arrays(name, rank):
    a = builtin_array(name)
    assert np.linalg.matrix_rank(design_matrix(a.positions, a.axes)) == rank
    report = geometry_report(a)
    assert report.rank == rank
    assert f"of rank {rank}" in report.text()


def test_paper10_observes_all_but_roll_acceleration_and_qr():
    a = builtin_array("paper10")
    mask = identifiable_terms(design_matrix(a.positions, a.axes))
    assert [t for t, ok in zip(KINEMATIC_TERMS, mask) if not ok] == ["dwx", "wy*wz"]


def test_solver_selection():
    assert select_solver(builtin_array("paper10"))[0] == "paper10-closed-form"
    assert select_solver(builtin_array("triad12")) == ("least-squares", "all 12 terms observable")
    p = builtin_array("paper10")
    renamed = SensorArray("renamed", tuple(f"s{k}" for k in range(10)), p.positions, p.axes)
    assert select_solver(renamed)[0] == "least-squares"  # not the paper's ids: the general solver


@pytest.mark.parametrize("name", ["chen6", "padgaonkar9"])
def test_report_of_an_array_no_solver_serves(name):
    report = geometry_report(builtin_array(name))
    assert report.solver is None
    assert "solver: none (the squared rates are not all observable" in report.text()


def test_builtin_array_errors():
    with pytest.raises(InputError, match="unknown array 'nope'; built-in arrays are paper10"):
        builtin_array("nope")
    with pytest.raises(InputError, match="positive number"):
        builtin_array("paper10", -1.0)


def test_sensor_array_normalises_axes_and_checks_ids():
    a = SensorArray("x", ("a", "b"), [[0, 0, 0], [1, 0, 0]], [[2, 0, 0], [0, 0, -3]])
    np.testing.assert_array_equal(a.axes, [[1, 0, 0], [0, 0, -1]])
    assert a.scale_length == 1.0
    assert a.index("b") == 1
    for ids, msg in [(("a", "a"), "duplicate sensor id 'a'"), (("t", "b"), "not usable"), (("a,b", "c"), "not usable")]:
        with pytest.raises(InputError, match=msg):
            SensorArray("x", ids, [[0, 0, 0]] * 2, [[1, 0, 0]] * 2)
    with pytest.raises(InputError, match="zero sensitive axis"):
        SensorArray("x", ("a", "b"), [[0, 0, 0]] * 2, [[1, 0, 0], [0, 0, 0]])


TOML_ARRAY = """name = "my-array"
[[sensor]]
id = "a1"
position = [0.1, 0.0, 0.0]
axis = [1.0, 0.0, 0.0]
[[sensor]]
id = "a2"
position = [0.0, 0.1, 0]
axis = [0.0, 2.0, 0.0]
"""


def test_array_from_toml_file(tmp_path):
    path = tmp_path / "array.toml"
    path.write_text(TOML_ARRAY)
    a = load_array(str(path))
    assert a.name == "my-array"
    assert a.ids == ("a1", "a2")
    np.testing.assert_array_equal(a.positions, [[0.1, 0, 0], [0, 0.1, 0]])
    np.testing.assert_array_equal(a.axes, [[1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize(("edit", "where", "msg"), [
    (('axis = [0.0, 2.0, 0.0]', 'axis = [0.0, 0.0, 0.0]'), "sensor[1].axis", "zero sensitive axis"),
    (('id = "a2"', 'id = "a1"'), "sensor[1].id", "duplicate sensor id 'a1'"),
    (('id = "a2"\n', ''), "sensor[1].id", "missing key"),
    (('position = [0.1, 0.0, 0.0]\n', ''), "sensor[0].position", "missing key"),
    (('axis = [1.0, 0.0, 0.0]\n', ''), "sensor[0].axis", "missing key"),
    (('position = [0.0, 0.1, 0]', 'position = [0.0, 0.1]'), "sensor[1].position", "list of 3 numbers"),
    (('position = [0.0, 0.1, 0]', 'position = [0.0, "x", 0]'), "sensor[1].position", "list of 3 numbers"),
    (('id = "a1"', 'id = 3'), "sensor[0].id", "must be a string"),
    (('name = "my-array"', 'name = 5'), "name", "must be a string"),
])
def test_array_toml_errors_name_file_and_key(tmp_path, edit, where, msg):
    path = tmp_path / "bad.toml"
    path.write_text(TOML_ARRAY.replace(*edit, 1))
    with pytest.raises(InputError) as info:
        load_array(str(path))
    err = info.value
    assert (err.source, err.where) == (str(path), where)
    assert msg in err.message
    assert str(err).startswith(f"{path}: {where}: ")


def test_array_without_sensors():
    with pytest.raises(InputError, match="at least one"):
        array_from_dict({"name": "empty"})


def test_unknown_array_spec():
    with pytest.raises(InputError, match=r"neither a built-in array .* nor an existing TOML file"):
        load_array("no-such-array")
