"""``gfnav navigate`` health verdicts on deliberately broken set-ups: failed runs exit 3 after writing their
outputs and say why on stderr; rejected-then-recovered aiding is a warning (exit 0)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ekf_data import write_log

from gfnav import io
from gfnav.calibration.calfile import array_identity
from gfnav.cli import main
from gfnav.geometry import builtin_array
from gfnav.sensor_model import tangent_basis
from gfnav.state import InitialState


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 40 s simulated paper10 log with 1 Hz position fixes (σ 1 m)."""
    d = tmp_path_factory.mktemp("log")
    _arr, _errs, sim, fx = write_log(d, "paper10", 40.0, np.random.default_rng(11))
    jumped = fx.values + np.where(fx.t[:, None] > 25.0, [100.0, 0.0, 0.0], 0.0)
    io.write_csv(d / "pos_jump.csv", ("t", "px", "py", "pz", "sigma"), np.column_stack([fx.t, jumped, fx.sigma]))
    init = sim.init
    flipped = InitialState(init.position, init.velocity, init.attitude, init.angular_rate, -init.gravity, init.t0)
    io.write_init_toml(d / "init_flipped.toml", flipped)
    return d


def navigate(d, out, init="init.toml", pos="pos.csv", *extra):
    return main(["navigate", "--array", "paper10", "--accel", str(d / "accel.csv"), "--init", str(d / init),
                 "--position", str(d / pos), "--out", str(out), *extra])


def health(out) -> dict:
    data = json.loads((out / "summary.json").read_text())["health"]
    return {"status": data["status"], **{c["name"]: c["status"] for c in data["checks"]}}


def test_a_correct_run_is_healthy(logged, tmp_path, capsys):
    assert navigate(logged, tmp_path) == 0
    verdict = health(tmp_path)
    assert verdict["status"] == "ok", verdict
    assert "warning" not in capsys.readouterr().err


def test_flipped_gravity_fails_with_exit_3_and_says_so(logged, tmp_path, capsys):
    assert navigate(logged, tmp_path, "init_flipped.toml") == 3
    verdict = health(tmp_path)
    assert verdict["status"] == "failed" and verdict["gated_fraction_position"] == "failed"
    err = capsys.readouterr().err
    assert "gfnav: warning: gated_fraction_position (failed)" in err and "gravity" in err
    assert (tmp_path / "ekf.csv").exists() and (tmp_path / "innovations.csv").exists()  # written for diagnosis


def test_wrong_array_size_fails(logged, tmp_path, capsys):
    assert navigate(logged, tmp_path, "init.toml", "pos.csv", "--d", "0.2") == 3
    verdict = health(tmp_path)
    assert verdict["nis_centripetal"] == "failed" and verdict["status"] == "failed"
    assert "--d" in capsys.readouterr().err


def test_calibration_of_another_sensor_set_fails(logged, tmp_path, capsys):
    """A cal.json of the same array and ids, but of other sensors (their own biases and axes, tight σ)."""
    arr, other = builtin_array("paper10", 0.1), np.random.default_rng(99)
    u1, u2 = tangent_basis(arr.axes)
    tilt = other.normal(0, 1.5e-3, (arr.n, 2))
    axes = arr.axes + tilt[:, :1] * u1 + tilt[:, 1:] * u2
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    bias = other.normal(0, 0.03, arr.n)
    sensors = {sid: {"bias": float(bias[k]), "bias_sigma": 1e-3, "scale": 0.0, "scale_sigma": 2e-4,
                     "axis": axes[k].tolist(), "axis_sigma": 2e-4} for k, sid in enumerate(arr.ids)}
    (tmp_path / "cal.json").write_text(json.dumps({**array_identity(arr), "sensors": sensors}))
    assert navigate(logged, tmp_path / "out", "init.toml", "pos.csv", "--calibration", str(tmp_path / "cal.json")) == 3
    verdict = health(tmp_path / "out")
    assert verdict["status"] == "failed" and verdict["nis_centripetal"] == "failed"
    assert "calibration file of other sensors" in capsys.readouterr().err


def test_jumped_fixes_are_rejected_then_recovered(logged, tmp_path, capsys):
    assert navigate(logged, tmp_path, "init.toml", "pos_jump.csv") == 0
    verdict = health(tmp_path)
    assert verdict["status"] == "warning" and verdict["consecutive_gated_position"] == "warning"
    assert "recovered" in capsys.readouterr().err
    recoveries = json.loads((tmp_path / "summary.json").read_text())["recoveries"]
    assert [r["kind"] for r in recoveries] == ["position"] and 25.0 < recoveries[0]["t"] < 29.0
    pos = io.read_trajectory_csv(tmp_path / "ekf.csv").position
    truth_jump = np.loadtxt(logged / "pos_jump.csv", delimiter=",", skiprows=1)[-1, 1]
    assert abs(pos[-1, 0] - truth_jump) < 5.0  # the filter follows the aiding again after the recovery
