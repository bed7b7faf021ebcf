"""``gfnav navigate`` with aiding: outputs, calibration priors, and clean failures on bad aiding files."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest
from ekf_data import write_log

from gfnav import io
from gfnav.calibration.calfile import array_identity
from gfnav.cli import main
from gfnav.filter.error_state import ErrorState
from gfnav.navigation import SIGMA_COLUMNS, sensor_error_columns


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 6 s simulated paper10 log with position fixes, truth and init files."""
    d = tmp_path_factory.mktemp("log")
    arr, errs, sim, _fx = write_log(d, "paper10", 6.0, np.random.default_rng(7))
    return d, arr, errs, sim


def args(d, out, *extra):
    return ["navigate", "--array", "paper10", "--accel", str(d / "accel.csv"), "--init", str(d / "init.toml"),
            "--out", str(out), *extra]


def test_aided_run_writes_every_output(logged, tmp_path, capsys):
    d, arr, _errs, sim = logged
    out = tmp_path / "out"
    assert main(args(d, out, "--position", str(d / "pos.csv"), "--truth", str(d / "truth.csv"), "--smooth")) == 0
    for name in ("openloop.csv", "ekf.csv", "smoothed.csv", "sensor_errors.csv", "innovations.csv", "summary.json",
                 "openloop_vs_ekf.png", "errors_3sigma.png", "sensor_errors.png"):
        assert (out / name).stat().st_size > 0, name
    header, ekf = io.read_numeric_csv(out / "ekf.csv")
    assert header == list(io.TRAJECTORY_COLUMNS) + list(SIGMA_COLUMNS)
    assert len(ekf) == len(sim.truth.t)  # one row per accel sample
    header, _sens = io.read_numeric_csv(out / "sensor_errors.csv")
    assert header == sensor_error_columns(ErrorState(arr.n), arr.ids) and header[1:7] == [
        "m1_bias", "m1_bias_sigma", "m1_alpha", "m1_alpha_sigma", "m1_beta", "m1_beta_sigma"]
    assert header[7:9] == ["m1_scale", "m1_scale_sigma"] and header[9] == "m2_bias"
    header, inn = io.read_numeric_csv(out / "innovations.csv")
    assert len(inn) == 6 and np.all(inn[:, 1] == 1)  # six position fixes, kind code 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["innovations"]["position"]["accepted"] == 6
    assert summary["truth"]["ekf"]["rmse_position_m"] < 0.1 * summary["truth"]["openloop"]["rmse_position_m"]
    assert set(summary["final_sensor_errors"]) == set(arr.ids)
    assert summary["observability"]["n_states"] == 40  # bias, α, β, scale per sensor
    assert set(summary["final_sensor_errors"]["m1"]) == {"bias", "bias_sigma", "alpha", "alpha_sigma", "beta",
                                                         "beta_sigma", "scale", "scale_sigma"}


def test_calibration_gives_priors_and_corrects(logged, tmp_path):
    d, arr, errs, _sim = logged
    sensors = {sid: {"bias": float(errs.bias[k]), "bias_sigma": 1e-3, "scale": 0.0,
                     "scale_sigma": None if k == 0 else 2e-4,
                     "axis": [float(v) for v in arr.axes[k]], "axis_sigma": 2e-3} for k, sid in enumerate(arr.ids)}
    (tmp_path / "cal.json").write_text(json.dumps({**array_identity(arr), "sensors": sensors}))
    out = tmp_path / "out"
    assert main(args(d, out, "--position", str(d / "pos.csv"), "--calibration", str(tmp_path / "cal.json"))) == 0
    header, sens = io.read_numeric_csv(out / "sensor_errors.csv")
    assert sens[0, header.index("m1_bias_sigma")] <= 1e-3 + 1e-12  # the calibration σ is the prior
    assert 1.5e-3 < sens[0, header.index("m1_alpha_sigma")] <= 2e-3 + 1e-12
    # scale_sigma: the calibration's where given, the configuration's (1e-3) where null.
    assert 0.8e-3 < sens[0, header.index("m1_scale_sigma")] <= 1e-3 + 1e-12
    assert 1.5e-4 < sens[0, header.index("m2_scale_sigma")] <= 2e-4 + 1e-12
    # The outputs were corrected with the true biases: the residual bias estimates stay within 3σ of zero.
    b = sens[-1, [header.index(f"{s}_bias") for s in arr.ids]]
    bs = sens[-1, [header.index(f"{s}_bias_sigma") for s in arr.ids]]
    assert np.all(np.abs(b) < 3 * bs)


BAD_FILES = {
    "nan": "t,px,py,pz\n1,0,0,nan\n",
    "backwards": "t,px,py,pz\n2,0,0,0\n1,0,0,0\n",
    "missing column": "t,px,py\n1,0,0\n",
    "negative sigma": "t,px,py,pz,sigma\n1,0,0,0,-1\n",
    "text": "t,px,py,pz\n1,0,abc,0\n",
}


@pytest.mark.parametrize("option", ["--position", "--velocity"])
@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_aiding_file_exits_2_with_one_line(logged, tmp_path, capsys, case, option):
    d = logged[0]
    text = BAD_FILES[case]
    if option == "--velocity":
        text = text.replace("px,py,pz", "vx,vy,vz").replace("t,px,py", "t,vx,vy")
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    out = tmp_path / "out"
    assert main(args(d, out, option, str(bad))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gfnav: error: ") and str(bad) in err[0]
    assert "Traceback" not in err[0]
    assert not out.exists()  # nothing written, not even openloop.csv


def test_bad_zupt_filter_and_smooth_without_aiding(logged, tmp_path, capsys):
    d = logged[0]
    (tmp_path / "z.csv").write_text("t_start,t_end\n1,0.5\n")
    (tmp_path / "f.toml").write_text("[aiding]\ngate = 3\n")
    out = tmp_path / "out"
    for extra in (["--zupt", str(tmp_path / "z.csv")], ["--position", str(d / "pos.csv"), "--filter",
                                                          str(tmp_path / "f.toml")], ["--smooth"]):
        assert main(args(d, out, *extra)) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not out.exists()


def test_invariant_errors_run_with_the_smoother(logged, tmp_path):
    """``numerics.error_definition = "invariant"`` from a filter file: the run and its smoother, healthy, the
    smoothed position closer to the truth than the filter's."""
    d = logged[0]
    (tmp_path / "inv.toml").write_text('[numerics]\nerror_definition = "invariant"\n')
    out = tmp_path / "out"
    assert main(args(d, out, "--position", str(d / "pos.csv"), "--filter", str(tmp_path / "inv.toml"), "--truth",
                     str(d / "truth.csv"), "--smooth")) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["health"]["status"] == "ok"
    truth = summary["truth"]
    assert truth["smoother"]["rmse_position_m"] < truth["ekf"]["rmse_position_m"]


#: The columns of ekf.csv and smoothed.csv as docs/formats.md lists them.
DOCUMENTED_TRAJECTORY_COLUMNS = ["t", "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
                                 "sigma_px", "sigma_py", "sigma_pz", "sigma_vx", "sigma_vy", "sigma_vz",
                                 "sigma_ax", "sigma_ay", "sigma_az"]


def test_output_files_read_back_equal_the_run(logged, tmp_path):
    """ekf.csv, smoothed.csv, sensor_errors.csv and innovations.csv, read back column by column under their
    documented names (docs/formats.md), equal the FilterResult and the smoother run in memory on the same inputs."""
    from gfnav.filter.config import load_filter_config
    from gfnav.filter.kalman import Gate
    from gfnav.filter.runner import run_filter
    from gfnav.filter.smoother import smooth_result
    from gfnav.solvers import ArraySolver

    d, arr, _errs, _sim = logged
    out = tmp_path / "out"
    assert main(args(d, out, "--position", str(d / "pos.csv"), "--smooth")) == 0
    t, y = io.read_accel_csv(d / "accel.csv", arr)
    res = run_filter(ArraySolver(arr), t, y, io.read_init_toml(d / "init.toml"), load_filter_config(),
                     [io.read_aiding_csv(d / "pos.csv", "position", 1.0)], smooth=True)
    smoothed, smoothed_sigma = smooth_result(res)
    axes = "xyz"
    for name, traj, sigma in (("ekf.csv", res.trajectory, res.sigma), ("smoothed.csv", smoothed, smoothed_sigma)):
        header, data = io.read_numeric_csv(out / name)
        col = dict(zip(header, data.T))
        expected = {"t": traj.t}
        for i, c in enumerate(axes):
            expected.update({f"p{c}": traj.position[:, i], f"v{c}": traj.velocity[:, i],
                             f"w{c}": traj.angular_rate[:, i], f"sigma_p{c}": sigma[:, i],
                             f"sigma_v{c}": sigma[:, 3 + i], f"sigma_a{c}": sigma[:, 6 + i]})
        expected.update({f"q{c}": traj.attitude[:, i] for i, c in enumerate("wxyz")})
        assert header == DOCUMENTED_TRAJECTORY_COLUMNS, name
        for key, values in expected.items():
            np.testing.assert_allclose(col[key], values, rtol=1e-14, atol=1e-300, err_msg=f"{name}: {key}")
    assert np.abs(smoothed.position - res.trajectory.position).max() > 1e-3  # the two files differ
    header, data = io.read_numeric_csv(out / "sensor_errors.csv")
    col = dict(zip(header, data.T))
    est, sig = res.state.unpack_sensors(res.sensor_estimates), res.state.unpack_sensors(res.sensor_sigma)
    np.testing.assert_allclose(col["t"], res.reset_t, rtol=1e-14)
    for k, sid in enumerate(arr.ids):
        for block in ("bias", "alpha", "beta"):
            np.testing.assert_allclose(col[f"{sid}_{block}"], est[block][:, k], rtol=1e-14, atol=1e-300)
            np.testing.assert_allclose(col[f"{sid}_{block}_sigma"], sig[block][:, k], rtol=1e-14)
    header, data = io.read_numeric_csv(out / "innovations.csv")
    assert header == ["t", "kind", "dim", "nis", "accepted", "nu1", "nu2", "nu3", "std1", "std2", "std3"]
    np.testing.assert_array_equal(data, res.innovations)
    col = dict(zip(header, data.T))
    np.testing.assert_array_equal(col["kind"], 1.0)  # position fixes, 3-D
    np.testing.assert_array_equal(col["dim"], 3.0)
    # NIS = νᵀS⁻¹ν = |L⁻¹ν|²: the standardised innovation is in the std columns, not the ν ones
    np.testing.assert_allclose(col["std1"] ** 2 + col["std2"] ** 2 + col["std3"] ** 2, col["nis"], rtol=1e-10)
    assert not np.allclose(col["nu1"] ** 2 + col["nu2"] ** 2 + col["nu3"] ** 2, col["nis"], rtol=1e-3)
    threshold = Gate(load_filter_config().aiding_gate_probability).threshold(3)
    np.testing.assert_array_equal(col["accepted"], (col["nis"] <= threshold).astype(float))


def test_outputs_appear_together_and_replace_the_previous_run(logged, tmp_path, capsys, monkeypatch):
    """A run's files appear together (staged, then put in place) and replace the previous run's: an open-loop run
    into a directory of an aided run leaves no stale ekf.csv; a file of the user's own stays; a run interrupted while
    writing leaves the previous run whole and nothing half-written; a second run on a locked --out is refused."""
    import fcntl

    from gfnav.plots import filter as filter_plots

    d = logged[0]
    out = tmp_path / "out"
    umask = os.umask(0o027)
    try:
        assert main(args(d, out, "--position", str(d / "pos.csv"))) == 0
    finally:
        os.umask(umask)
    umask = 0o027
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    record = json.loads((out / io.RUN_MANIFEST).read_text())
    assert record["files"] == sorted(n for n in before if n not in ("notes.txt", io.RUN_MANIFEST))
    assert record["exit_status"] == 0 and record["writer"] == "navigate"
    assert record["command"] == ["gfnav", *args(d, out, "--position", str(d / "pos.csv"))]
    assert set(record["inputs_sha256"]) == {str(d / "accel.csv"), str(d / "init.toml"), str(d / "pos.csv")}
    assert record["inputs_sha256"][str(d / "accel.csv")] == hashlib.sha256((d / "accel.csv").read_bytes()).hexdigest()
    assert record["start"] <= record["end"]
    assert all((out / n).stat().st_mode & 0o777 == 0o666 & ~umask for n in record["files"])  # the umask honoured

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(filter_plots, "plot_tracks", interrupted)  # after every CSV is written, before the plots
    assert main(args(d, out, "--position", str(d / "pos.csv"), "--smooth")) == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no smoothed.csv, nothing changed
    assert [p.name for p in out.iterdir() if p.is_dir()] == []  # the staging directory removed
    monkeypatch.undo()

    assert main(args(d, out)) == 0  # open loop only
    assert sorted(p.name for p in out.iterdir()) == sorted([io.RUN_MANIFEST, "notes.txt", "openloop.csv"])

    with open(out / ".gfnav-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(args(d, out)) == 2
    assert "another gfnav run is writing this directory" in capsys.readouterr().err


def test_sigterm_leaves_nothing_half_written(tmp_path):
    """SIGTERM during a long simulate: exit 143, one line, no --out directory and no staging directory left."""
    import signal
    import subprocess
    import sys
    import time

    scenario = tmp_path / "long.toml"
    scenario.write_text('duration = 600.0\nsample_rate = 1000.0\ngravity = [0.0, 0.0, 9.80665]\n[motion]\n'
                        'type = "constant"\nspecific_force = [0.0, 0.0, -9.80665]\nangular_rate = [0.1, 0.2, 0.3]\n'
                        '[errors.default]\nnoise_density = 5e-4\n')
    proc = subprocess.Popen([sys.executable, "-m", "gfnav.cli", "simulate", str(scenario), "--out",
                             str(tmp_path / "sim")], stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and err.strip().endswith("gfnav: terminated"), (proc.returncode, err)
    assert not (tmp_path / "sim").exists()
    assert [p.name for p in tmp_path.iterdir() if p.is_dir()] == []
