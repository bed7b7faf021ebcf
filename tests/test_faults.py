"""Sensor faults: the screening's tests against their stated false-alarm rates and closed forms, the filter's
handling of a step and a stuck output against fault-free twins, and the ``navigate`` contract (summary, stderr,
health, exit code)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from ekf_data import fixes, simulated

from gfnav.cli import main
from gfnav.experiments.ekf_vs_openloop import rms_norm
from gfnav.experiments.manoeuvres import MANOEUVRE, START
from gfnav.faults import PARITY_WINDOW, Fault, exclusion_psd, inject_fault, per_test_probability, screen_outputs
from gfnav.filter.config import load_filter_config
from gfnav.filter.health import assess
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter, screen
from gfnav.geometry import SensorArray, builtin_array, design_matrix
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate
from gfnav.solvers import ArraySolver
from gfnav.strapdown import navigate_open_loop

SIGMA, H = 0.0158, 1e-3
IDS = tuple(f"s{k}" for k in range(1, 11))


def noise_log(rng, seconds: float = 60.0, n: int = 10, amplitude: np.ndarray | float = 1.0):
    """White noise σ on a slow smooth signal (``amplitude`` m/s² at 0.2 Hz: its change per sample is far below
    the noise)."""
    t = np.arange(int(seconds / H) + 1) * H
    y = amplitude * np.sin(2 * np.pi * 0.2 * t + np.arange(n)[:, None]).T + rng.normal(0, SIGMA, (len(t), n))
    return t, y


@pytest.mark.parametrize("kind", ["spike", "step"])
def test_false_alarms_follow_the_stated_rate(kind):
    """At a rate chosen so that 40 false alarms of one test are expected in the log, the count is Poisson(40)
    (spike and step tests are per sample and sensor; their share is a third of the rate)."""
    t, y = noise_log(np.random.default_rng(5))
    expected = 40.0
    rate = expected * 3 * 3600.0 / t[-1]  # per hour, so that one detector expects 40 in this log
    found = screen_outputs(t, y, np.full(10, SIGMA), IDS, rate, stuck_window=1e9)
    count = sum(f.kind == kind for f in found.faults)
    assert abs(count - expected) < 4.5 * math.sqrt(expected), count  # 4.5σ of Poisson(40)


def test_stuck_test_false_alarms_follow_the_stated_rate():
    """The stuck test's lower χ² quantile: with the probability per window set to 2 %, 150 windows per sensor flag
    a sensor with probability 1 − 0.98¹⁵⁰ = 0.952 (one fault per sensor at most); 40 sensors."""
    rng = np.random.default_rng(8)
    t, y = noise_log(rng, 30.0, 40)
    windows_per_second = 40 / 0.2
    rate = 0.02 * 3 * 3600.0 * windows_per_second
    assert per_test_probability(rate, windows_per_second) == pytest.approx(0.02)
    found = screen_outputs(t, y, np.full(40, SIGMA), tuple(f"s{k}" for k in range(40)), 1e-9, stuck_window=0.2)
    assert found.faults == []  # at a tiny rate: nothing
    found = screen_outputs(t, y, np.full(40, SIGMA), tuple(f"s{k}" for k in range(40)), rate, stuck_window=0.2)
    flagged = sum(f.kind == "stuck" for f in found.faults)
    p = 1 - 0.98 ** (t[-1] / 0.2)
    assert abs(flagged - 40 * p) < 4.5 * math.sqrt(40 * p * (1 - p)) + 1, flagged


@pytest.mark.parametrize("kind, size", [("step", 0.5), ("step", -0.3), ("stuck", 0.0), ("spike", 20 * SIGMA),
                                        ("saturation", 0.9)])
def test_each_fault_is_found_where_and_as_large_as_it_is(kind, size):
    # a range of 0.9 m/s² that only s4's ±1 m/s² signal reaches (the others' are ±0.5)
    t, y = noise_log(np.random.default_rng(2), 20.0, amplitude=np.where(np.arange(10) == 3, 1.0, 0.5))
    fault = Fault("s4", kind, 12.3456, size=size)
    bad = inject_fault(t, y, fault, IDS)
    found = screen_outputs(t, bad, np.full(10, SIGMA), IDS, 0.1, output_range=0.9 if kind == "saturation" else 0)
    hits = [f for f in found.faults if f.kind == kind]
    assert hits and {f.sensor for f in found.faults} == {"s4"}, found.faults
    first = hits[0]
    if kind == "saturation":  # one fault per span at the range (gaps below 0.2 s inside); every clipped sample out
        clipped = np.flatnonzero(np.abs(bad[:, 3]) >= 0.9)
        spans = 1 + np.count_nonzero(np.diff(clipped) > 200)
        excluded = np.zeros(len(t), bool)
        for e in found.exclusions:
            excluded[e.start:e.stop] = True
        assert len(hits) == spans == len(found.exclusions) and excluded[clipped].all()
        assert hits[-1].t_onset == pytest.approx(t[clipped[np.flatnonzero(np.diff(clipped) > 200)[-1] + 1]])
        return
    assert first.t_onset == pytest.approx(12.346, abs=1e-9)
    assert first.t_detect - first.t_onset <= (0.4 if kind == "stuck" else 0.011)
    if kind == "step":  # the jump less the local trend: noise σ√2 and the trend's σ√2/20 … (≤ 5σ)
        assert abs(first.size - size) < 5 * SIGMA * math.sqrt(2)
        assert found.jumps[0].sample == 12346 and found.jumps[0].size == first.size
    if kind == "spike":  # replaced by the mean of its neighbours; the size is the outlier less that mean
        assert abs(first.size - size) < 5 * SIGMA * math.sqrt(1.5)
        assert found.outputs[12346, 3] == pytest.approx(0.5 * (y[12345, 3] + y[12347, 3]))
        assert np.array_equal(np.delete(found.outputs, 12346, 0), np.delete(bad, 12346, 0))
    if kind == "stuck":
        assert found.exclusions[0].start == 12346 and found.exclusions[0].stop == len(t)


def test_exclusion_psd_is_the_fastest_change_of_the_output():
    """For y = A sin(2πft) + noise the fastest rate of change is 2πfA: PSD (2πfA)² h.  The largest difference of
    10 ms means sees it less (πf·0.01)²/6 and plus the noise's extreme over 500 differences, ≤ 4 × σ√(2/10)."""
    t = np.arange(5001) * H
    amplitude, freq = 3.0, 0.7
    y = amplitude * np.sin(2 * np.pi * freq * t) + np.random.default_rng(1).normal(0, SIGMA, len(t))
    fastest = 2 * np.pi * freq * amplitude
    low = (fastest * (1 - (np.pi * freq * 0.01) ** 2 / 6)) ** 2 * H
    high = (fastest + 4 * SIGMA * math.sqrt(0.2) / 0.01) ** 2 * H
    assert low < exclusion_psd(y, H, SIGMA) < high
    assert exclusion_psd(np.zeros(5000), H, SIGMA) == pytest.approx((SIGMA * math.sqrt(0.2) / 0.01) ** 2 * H)


@pytest.fixture(scope="module")
def manoeuvre():
    rng = np.random.default_rng(21)
    arr, errs, sim = simulated("paper10", 20.0, rng)
    return arr, errs, sim, fixes(sim.truth, rng)


def _filtered(arr, sim, y, fx, cfg):
    sc = screen(sim.truth.t, y, ArraySolver(arr), cfg)
    res = run_filter(ArraySolver(arr), sim.truth.t, sc.outputs, sim.init, cfg, [fx], screening=sc)
    return sc, res, navigation_errors(res.trajectory, sim.truth)


def test_a_step_reestimates_the_bias(manoeuvre):
    """A 0.5 m/s² step in m3 at 10 s: found at once, the bias estimate moves to the true bias + step within 3σ,
    and the position error after it is the fault-free twin's (within 10 %)."""
    arr, errs, sim, fx = manoeuvre
    cfg = load_filter_config()
    bad = inject_fault(sim.truth.t, sim.outputs, Fault("m3", "step", 10.0, size=0.5), arr.ids)
    sc, res, err = _filtered(arr, sim, bad, fx, cfg)
    assert [(f.sensor, f.kind, f.action) for f in sc.faults] == [("m3", "step", "bias re-estimated")]
    bias = res.state.unpack_sensors(res.sensor_estimates[-1])["bias"][2]
    bias_sigma = res.state.unpack_sensors(res.sensor_sigma[-1])["bias"][2]
    assert abs(bias - (errs.bias[2] + 0.5)) < 3 * bias_sigma, (bias, errs.bias[2] + 0.5, bias_sigma)
    _sc, _res, twin = _filtered(arr, sim, sim.outputs, fx, cfg)
    after = sim.truth.t >= 10.0
    assert rms_norm(err[after, :3]) < 1.1 * rms_norm(twin[after, :3])
    assert assess(res, cfg.health_limits()).status == "warning"
    # the open loop navigates with the jump taken out: as the clean log's within 5 % of that one's error
    open_loop = navigate_open_loop(ArraySolver(arr), sim.truth.t, sc.without_jumps(0, sc.outputs), sim.init)
    clean = navigate_open_loop(ArraySolver(arr), sim.truth.t, sim.outputs, sim.init)
    assert np.max(np.abs(sc.without_jumps(0, sc.outputs)[:, 2] - sim.outputs[:, 2])) < 5 * 0.0158 * math.sqrt(2)
    clean_error = np.abs(clean.position[-1] - sim.truth.position[-1]).max()
    assert np.abs(open_loop.position[-1] - clean.position[-1]).max() < 0.05 * clean_error


def test_a_stuck_sensor_is_excluded_and_navigation_continues(manoeuvre):
    """m8 stuck at 10 s (paper10 has no redundancy: the filter takes m8's share from its rate state): position
    RMSE after the fault at most 2× the fault-free twin's, the run complete, health warning."""
    arr, _errs, sim, fx = manoeuvre
    cfg = load_filter_config()
    bad = inject_fault(sim.truth.t, sim.outputs, Fault("m8", "stuck", 10.0), arr.ids)
    sc, res, err = _filtered(arr, sim, bad, fx, cfg)
    assert [(f.sensor, f.kind, f.action) for f in sc.faults] == [("m8", "stuck", "excluded")]
    _sc, _res, twin = _filtered(arr, sim, sim.outputs, fx, cfg)
    after = sim.truth.t >= 10.0
    assert len(res.trajectory.t) == len(sim.truth.t)
    assert rms_norm(err[after, :3]) < 2.0 * rms_norm(twin[after, :3])
    assert assess(res, cfg.health_limits()).status == "warning"


def _navigate_faulty_log(tmp_path, duration: float, faults: str) -> int:
    """Simulate ``duration`` s of a paper10 manoeuvre with 1 Hz fixes and the ``[[faults]]`` tables ``faults``,
    navigate it into tmp_path/run; the exit code."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'duration = {duration}\nsample_rate = 1000.0\ngravity = [0.0, 0.0, 9.80665]\n'
                        'array = "paper10"\nseed = 3\n[motion]\ntype = "harmonic"\n[motion.rate]\n'
                        'constant = [0.3, 1.0, -0.5]\namplitude = [2.0, 1.5, 1.5]\nfrequency = [0.05, 0.07, 0.11]\n'
                        '[motion.nav_acceleration]\namplitude = [1.0, 1.0, 0.5]\nfrequency = [0.03, 0.05, 0.08]\n'
                        '[errors.default]\nnoise_density = 5e-4\n[aiding.position]\nrate = 1.0\nsigma = 1.0\n'
                        + faults)
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "sim")]) == 0
    sim = tmp_path / "sim"
    return main(["navigate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--init", str(sim / "init.toml"),
                 "--position", str(sim / "position.csv"), "--out", str(tmp_path / "run")])


def test_navigate_reports_each_fault(tmp_path, capsys):
    """The contract: summary.json → faults entries with sensor, kind, t_detect, t_onset, action; one stderr line
    per fault; health warning with the check ``faults``; exit 0."""
    code = _navigate_faulty_log(tmp_path, 20.0, '[[faults]]\nsensor = "m2"\nkind = "spike"\nt = 5.0\nsize = 0.4\n'
                                               '[[faults]]\nsensor = "m5"\nkind = "stuck"\nt = 12.0\n')
    assert code == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [(f["sensor"], f["kind"], f["action"]) for f in summary["faults"]] == [("m2", "spike", "flagged"),
                                                                                  ("m5", "stuck", "excluded")]
    assert {"sensor", "kind", "t_detect", "t_onset", "action"} <= set(summary["faults"][0])
    assert summary["faults"][0]["t_onset"] == pytest.approx(5.0) and summary["faults"][1]["t_onset"] == 12.0
    assert summary["health"]["status"] == "warning"
    assert [c["status"] for c in summary["health"]["checks"] if c["name"] == "faults"] == ["warning"]
    err = capsys.readouterr().err
    assert "gfnav: warning: sensor m2: spike from t = 5 s" in err and "gfnav: warning: sensor m5: stuck" in err


def test_scenario_fault_entries_are_checked(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text('duration = 1.0\nsample_rate = 100.0\ngravity = [0.0, 0.0, 9.80665]\n[motion]\n'
                        'type = "constant"\nspecific_force = [0.0, 0.0, -9.80665]\nangular_rate = [0.0, 0.0, 0.0]\n'
                        '[[faults]]\nsensor = "m11"\nkind = "step"\nt = 0.5\n')
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "o")]) == 2
    assert "faults[0].sensor: unknown sensor 'm11'" in capsys.readouterr().err
    scenario.write_text(scenario.read_text().replace('"m11"', '"m1"').replace('"step"', '"drift"'))
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "o")]) == 2
    assert "faults[0].kind: unknown fault kind 'drift'" in capsys.readouterr().err


def test_saturation_range_is_a_filter_setting(tmp_path):
    """``[sensors] range``: outputs at or beyond it are saturated (here every m1 output of a log around 9.8 m/s²).
    paper10 has no spare sensor: one excluded at a time is handled, two at once are not."""
    (tmp_path / "f.toml").write_text("[sensors]\nrange = 9.0\n")
    cfg = load_filter_config(str(tmp_path / "f.toml"))
    solver = ArraySolver(builtin_array("paper10", 0.1))
    t = np.arange(2001) * H
    y = np.random.default_rng(0).normal(0, SIGMA, (2001, 10))
    y[:, 0] += 9.80665
    sc = screen(t, y, solver, cfg)
    assert [(f.sensor, f.kind, f.handled) for f in sc.faults] == [("m1", "saturation", True)]
    assert (sc.exclusions[0].start, sc.exclusions[0].stop) == (0, 2001)
    y[1500:, 4] -= 9.5
    sc = screen(t, y, solver, cfg)
    assert [(f.sensor, f.handled) for f in sc.faults if f.kind == "saturation"] == [("m1", False), ("m5", False)]


def test_per_sample_tests_are_not_made_where_the_motion_outruns_the_noise():
    """At 50 Hz a 2 Hz, 3 m/s² output changes by far more than its noise between samples: no spike or step test
    (and no false alarm) while it does — for any sensor, as the motion is the body's."""
    t = np.arange(3001) / 50.0
    rng = np.random.default_rng(4)
    y = rng.normal(0, SIGMA, (3001, 3))
    y[:, 1] += 3.0 * np.sin(2 * np.pi * 2.0 * t)
    y[1500, 2] += 20 * SIGMA
    found = screen_outputs(t, y, np.full(3, SIGMA), ("a", "b", "c"), 0.1)
    assert found.untested == ["a", "b", "c"] and found.untested_s["b"] == pytest.approx(60.0, abs=0.1)
    assert found.faults == []


def test_a_jolt_of_the_whole_array_is_not_a_fault():
    """A one-sample knock in every output (too short to move a block's percentile) is not a step nor a spike of any
    sensor; a spike in one sensor alone still is."""
    t = np.arange(20000) * H
    rng = np.random.default_rng(6)
    y = rng.normal(0, SIGMA, (len(t), 5))
    y[8000:8002] += rng.choice([-1.0, 1.0], 5) * 40 * SIGMA  # every sensor, two samples
    y[12000, 3] += 25 * SIGMA
    found = screen_outputs(t, y, np.full(5, SIGMA), tuple("abcde"), 0.1)
    assert [(f.sensor, f.kind, f.t_onset) for f in found.faults] == [("d", "spike", pytest.approx(12.0))]


def test_per_sample_tests_pause_only_during_fast_moves():
    """At 62.5 Hz, rests joined by 0.5 s hand-like moves (a raised cosine of 5 m/s² in every output): the tests pause
    in the moves and the blocks beside them only, find a spike and a step at rest, and raise nothing in the moves."""
    rate = 62.5
    t = np.arange(int(60 * rate)) / rate
    rng = np.random.default_rng(5)
    y = rng.normal(0, SIGMA, (len(t), 4))
    moves = (10.0, 25.0, 40.0)
    for start in moves:
        inside = (t >= start) & (t < start + 0.5)
        y[inside] += (5.0 * (0.5 - 0.5 * np.cos(2 * np.pi * (t[inside] - start) / 0.5)))[:, None]
    y[int(17 * rate), 1] += 20 * SIGMA
    y[int(33 * rate):, 2] += 0.5
    found = screen_outputs(t, y, np.full(4, SIGMA), ("a", "b", "c", "d"), 0.1)
    assert [(f.sensor, f.kind) for f in found.faults] == [("b", "spike"), ("c", "step")]
    # per move at least the move itself, at most the blocks of 32 samples it touches and one beside them each side,
    # and a few samples at its ends where several sensors exceed their thresholds at once (a jolt, not a fault)
    assert all(3 * 0.5 <= s <= 3 * (4 * 32 + 8) / rate for s in found.untested_s.values())


def _triad15_log(seed: int):
    """triad12 and a triad at the centre (15 sensors for 12 terms, 3 spare: a parity space), 20 s of the manoeuvre
    with sensor errors from the filter's priors: the array, the errors, the simulation, the random generator."""
    tri = builtin_array("triad12", 0.1)
    arr = SensorArray("triad15", tri.ids + ("c1", "c2", "c3"), np.vstack([tri.positions, np.zeros((3, 3))]),
                      np.vstack([tri.axes, np.eye(3)]))
    rng, n = np.random.default_rng(seed), arr.n
    errs = SensorErrors.none(n).with_values(bias=rng.normal(0, 0.03, n), misalignment=rng.normal(0, 1.5e-3, (n, 2)),
                                            scale=rng.normal(0, 1e-3, n), noise_density=np.full(n, 5e-4))
    return arr, errs, simulate(arr, errs, MANOEUVRE, START, 20.0, 1000.0, rng), rng


def test_parity_finds_steps_too_small_for_one_sample():
    """A redundant array: a 0.1 m/s² step (below the one-sample test's ≈ 0.15 m/s²) of each sensor whose parity column
    is not parallel to another's is found within PARITY_WINDOW, named, and sized within 4σ of its estimate; no fault
    in the same logs without the step (sensor errors from the filter's priors: biases leave the parity test blind,
    misalignments and scale factors barely move it)."""
    arr, _errs, sim, _rng = _triad15_log(12)
    solver, cfg, n = ArraySolver(arr), load_filter_config(), arr.n
    assert screen(sim.truth.t, sim.outputs, solver, cfg).faults == []
    m = design_matrix(arr.positions, arr.axes)[:, solver.observable]
    basis, _ = np.linalg.qr(m)
    proj = np.eye(n) - basis @ basis.T
    share = np.clip(np.diag(proj), 0.0, None)
    cos = proj / np.sqrt(np.maximum(np.outer(share, share), 1e-30))
    tested = np.flatnonzero(share > 1e-9)
    assert len(tested) >= 6  # the sensors the solution does not need whole
    for k in tested:
        twins = {arr.ids[j] for j in range(n) if abs(cos[j, k]) > 0.999}
        bad = inject_fault(sim.truth.t, sim.outputs, Fault(arr.ids[k], "step", 10.0, size=0.1), arr.ids)
        found = screen(sim.truth.t, bad, solver, cfg).faults
        assert len(found) == 1 and found[0].kind == "step", (arr.ids[k], found)
        assert found[0].sensor in twins and abs(found[0].t_onset - 10.0) < 0.01
        assert found[0].t_detect - 10.0 <= PARITY_WINDOW + 0.011
        if len(twins) == 1:
            sd = SIGMA * math.sqrt(2.0 / (PARITY_WINDOW / H) / proj[k, k])
            assert abs(found[0].size - 0.1) < 4 * sd, (arr.ids[k], found[0].size, sd)


def test_alike_sensors_are_told_apart_by_the_filter():
    """triad15's t1 and c1 look alike in the parity space (both see f_x): a 0.1 m/s² step of t1 re-opens both biases;
    the filter's rate dynamics tell them apart (both final biases within 3σ of the truth, t1's with the step), and
    the position error after the step is the fault-free twin's within 10 %."""
    arr, errs, sim, rng = _triad15_log(2)
    solver, cfg = ArraySolver(arr), load_filter_config()
    fx = fixes(sim.truth, rng)
    bad = inject_fault(sim.truth.t, sim.outputs, Fault("t1", "step", 10.0, size=0.1), arr.ids)
    runs = {}
    for name, y in (("twin", sim.outputs), ("step", bad)):
        sc = screen(sim.truth.t, y, solver, cfg)
        res = run_filter(solver, sim.truth.t, sc.outputs, sim.init, cfg, [fx], screening=sc)
        runs[name] = (sc, res, navigation_errors(res.trajectory, sim.truth))
    sc, res, err = runs["step"]
    assert [(f.kind, {f.sensor, *f.alike}) for f in sc.faults] == [("step", {"t1", "c1"})]
    bias = res.state.unpack_sensors(res.sensor_estimates[-1])["bias"]
    sigma = res.state.unpack_sensors(res.sensor_sigma[-1])["bias"]
    true = errs.bias + np.where(np.array(arr.ids) == "t1", 0.1, 0.0)
    for k in (arr.ids.index("t1"), arr.ids.index("c1")):
        assert abs(bias[k] - true[k]) < 3 * sigma[k], (arr.ids[k], bias[k], true[k], sigma[k])
    after = sim.truth.t >= 10.0
    assert rms_norm(err[after, :3]) < 1.1 * rms_norm(runs["twin"][2][after, :3])


def test_an_overstated_noise_density_is_not_a_stuck_array():
    """Outputs 20× quieter than configured would make every sensor "stuck": the stuck test is not made and the ratio
    is reported; with one sensor really stuck among honest ones, only that one is."""
    t, y = noise_log(np.random.default_rng(6), 10.0)
    found = screen_outputs(t, y, np.full(10, 20 * SIGMA), IDS, 0.1)
    assert found.faults == [] and found.noise_ratio == pytest.approx(0.05, rel=0.1)
    bad = inject_fault(t, y, Fault("s7", "stuck", 5.0), IDS)
    found = screen_outputs(t, bad, np.full(10, SIGMA), IDS, 0.1)
    assert found.noise_ratio is None and [(f.sensor, f.kind) for f in found.faults] == [("s7", "stuck")]


def test_two_stuck_sensors_of_a_square_array_fail_loudly(tmp_path, capsys):
    """paper10 has no spare sensor: two stuck at once are not handled — the fault lines say so, the health check
    ``faults`` is failed and named on stderr, exit 3."""
    code = _navigate_faulty_log(tmp_path, 12.0, '[[faults]]\nsensor = "m8"\nkind = "stuck"\nt = 6.0\n'
                                               '[[faults]]\nsensor = "m2"\nkind = "stuck"\nt = 7.0\n')
    err = capsys.readouterr().err
    assert code == 3
    assert err.count("NOT HANDLED") == 2 and "gfnav: warning: faults (failed): 2 of 2 sensor faults not handled" in err
