"""Simulation in pieces (``gfnav simulate`` in bounded memory): every piece-by-piece step gives, bit for bit, the
numbers, random draws and files of the one-piece (in-memory) run, however the samples are cut."""

from __future__ import annotations

import numpy as np
import pytest

from gfnav import io, simulation
from gfnav.cli import main
from gfnav.faults import Fault, FaultInjection, inject_fault
from gfnav.geometry import builtin_array
from gfnav.motion import ConstantMotion, Harmonic, HarmonicMotion, Segment, TableSchedule
from gfnav.rotation import QuaternionChain, cumulative_quat_product_components, quat_from_rotvec
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import FixSampler, SampleTimes, simulate, simulate_pieces, simulated_fixes
from gfnav.state import InitialState

ARRAY = builtin_array("paper10", 0.1)
RATE = Harmonic(np.array([0.3, 1.0, -0.5]), np.array([1.5, 2.0, 1.0]), np.array([0.2, 0.15, 0.3]),
                np.array([0.0, 1.0, 2.0]))
MOTIONS = {
    "constant": ConstantMotion(np.array([5.0, 1.0, -9.0]), np.array([0.4, -0.2, 1.1])),
    "harmonic, navigation frame": HarmonicMotion(RATE, nav_acceleration=Harmonic(
        np.zeros(3), np.array([2.0, 1.5, 0.5]), np.array([0.05, 0.08, 0.1]), np.zeros(3))),
    "harmonic, body frame": HarmonicMotion(RATE, specific_force=Harmonic(
        np.array([0.0, 0.0, -9.8]), np.array([2.0, 1.5, 0.5]), np.array([0.5, 0.8, 1.0]), np.zeros(3)), substeps=6),
    "table": TableSchedule((Segment("static", 0.5), Segment("move", 1.0, (1.0, 0.0, 0.0), 1.5),
                            Segment("spin", 1.5, (0.0, 1.0, 0.0), rate=2.0, ramp=0.5))),
}
INIT = InitialState(np.array([10.0, 20.0, -5.0]), np.array([1.0, -2.0, 0.5]),
                    quat_from_rotvec(np.array([0.3, -0.2, 0.5])), None, np.array([0.0, 0.0, 9.81]), t0=0.25)
FIELDS = ("t", "position", "velocity", "attitude", "angular_rate", "angular_accel", "specific_force")


def _errors() -> SensorErrors:
    """Every error of the model, the range low enough that some outputs saturate."""
    rng = np.random.default_rng(9)
    n = ARRAY.n
    return SensorErrors(rng.normal(0, 0.02, n), rng.normal(0, 1e-3, n), rng.normal(0, 1e-3, (n, 2)), np.full(n, 5e-4),
                        np.full(n, 2e-3), np.full(n, 1e-4), np.full(n, 9.0))


@pytest.mark.parametrize("name", MOTIONS)
def test_pieces_are_the_one_piece_simulation_bit_for_bit(name):
    errors, whole_rng, pieces_rng = _errors(), np.random.default_rng(3), np.random.default_rng(3)
    whole = simulate(ARRAY, errors, MOTIONS[name], INIT, 3.0, 1000.0, whole_rng)
    pieces = list(simulate_pieces(ARRAY, errors, MOTIONS[name], INIT, 3.0, 1000.0, pieces_rng, size=250))
    assert len(pieces) >= 4 and len(whole.truth.t) == 3001
    for field in FIELDS:
        assert np.array_equal(np.concatenate([getattr(p.truth, field) for p in pieces]), getattr(whole.truth, field))
    assert np.array_equal(np.concatenate([p.outputs for p in pieces]), whole.outputs)
    assert np.array_equal(np.concatenate([p.saturated for p in pieces]), whole.saturated)
    assert 0 < whole.saturated.sum() < whole.saturated.size
    assert all(p.init == pieces[0].init for p in pieces) and pieces[0].init.t0 == whole.init.t0 == 0.25
    assert pieces_rng.bit_generator.state == whole_rng.bit_generator.state  # the stream ends where one piece's does


def test_sample_times_are_the_grid_of_one_array():
    grid = SampleTimes.of(INIT, 3.0, 1000.0)
    reference = 0.25 + np.arange(3001) / 1000.0
    assert len(grid) == 3001 and np.array_equal(grid[:], reference) and np.array_equal(grid[17:923], reference[17:923])
    assert grid[0] == reference[0] and grid[1234] == reference[1234] and grid[-1] == reference[-1]


def test_quaternion_chain_in_whole_blocks_is_the_one_chain():
    rng = np.random.default_rng(4)
    increments = quat_from_rotvec(rng.standard_normal((1000, 3)) * 0.3).T
    q0 = np.array([0.5, 0.5, 0.5, 0.5])
    whole = cumulative_quat_product_components(q0, increments, 7)
    chain = QuaternionChain(q0, 7)
    got = np.hstack([chain.extend(increments[:, a:a + 70]) for a in range(0, 1000, 70)])
    assert np.array_equal(got, whole[:, 1:])
    with pytest.raises(ValueError, match="ended inside a block"):
        chain.extend(increments[:, :7])  # the last piece (1000 = 14·70 + 20) ended inside a block


@pytest.mark.parametrize("cuts", [(1, 500), (499, 500, 501), (500,), (502, 900)])
def test_faults_in_pieces_are_the_faults_of_one_piece(cuts):
    """The onset at sample 500: pieces that end just before, at and after it; a stuck output holds the value from
    the earlier piece, and a step on it afterwards moves the held value."""
    t = np.arange(1000) / 100.0
    y = np.random.default_rng(5).standard_normal((1000, 3))
    ids = ("s1", "s2", "s3")
    faults = (Fault("s2", "stuck", 5.0), Fault("s2", "step", 7.0, size=0.5), Fault("s1", "spike", 5.0, size=3.0),
              Fault("s3", "saturation", 4.995, size=0.5), Fault("s1", "step", 20.0, size=1.0))
    whole = y
    for fault in faults:
        whole = inject_fault(t, whole, fault, ids)
    injections = [FaultInjection(fault, ids) for fault in faults]
    got = []
    for a, b in zip((0, *cuts), (*cuts, 1000)):
        piece = y[a:b]
        for injection in injections:
            piece = injection(t[a:b], piece)
        got.append(piece)
    assert np.array_equal(np.concatenate(got), whole)
    assert np.all(whole[500:700, 1] == y[499, 1]) and np.all(whole[700:, 1] == y[499, 1] + 0.5)
    assert whole[500, 0] == y[500, 0] + 3.0 and np.array_equal(whole[501:, 0], y[501:, 0])


def test_fixes_in_pieces_are_the_fixes_of_one_piece():
    """Fixes at 13 Hz over 3 s: the last fix time (39/13 s) comes out of np.arange just past the last sample and
    falls on it."""
    truth = MOTIONS["harmonic, navigation frame"].kinematics(np.arange(301) / 100.0, INIT.position, INIT.velocity,
                                                             INIT.attitude, INIT.gravity)
    whole = simulated_fixes(truth, "attitude", 13.0, 0.01, np.random.default_rng(6))
    sampler = FixSampler(truth.t[0], truth.t[-1], 13.0)
    assert sampler.times[-1] > truth.t[-1]
    for a, b in ((0, 1), (1, 30), (30, 31), (31, 300), (300, 301)):
        sampler.add(truth.slice(a, b))
    assert np.array_equal(sampler.fixes("attitude", 0.01, np.random.default_rng(6)), whole)
    assert len(whole) == 39 and whole[-1, 0] == truth.t[-1] and whole[0, 0] == truth.t[8] == 0.08  # ⌈100/13⌉


SCENARIO = """duration = 2.0
sample_rate = 1000.0
gravity = [0.0, 0.0, 9.80665]
seed = 42
array = "paper10"
[motion]
{motion}
[errors.random]
bias = 0.02
seed = 7
[errors.default]
noise_density = 5e-4
bias_random_walk = 1e-3
[aiding.position]
rate = 1.0
sigma = 1.0
[aiding.velocity]
rate = 10.0
sigma = 0.1
[aiding.attitude]
rate = 3.0
sigma = 0.01
[[faults]]
sensor = "m2"
kind = "stuck"
t = 0.5
[[faults]]
sensor = "m3"
kind = "spike"
t = 0.8
size = 2.0
"""
HARMONIC = """type = "harmonic"
rate = {constant = [0.0, 0.5, 0.0], amplitude = [2.0, 1.5, 2.5], frequency = [0.11, 0.07, 0.05]}
nav_acceleration = {amplitude = [2.0, 1.5, 0.5], frequency = [0.05, 0.08, 0.1]}"""
TABLE = """type = "table"
segment = [{kind = "static", duration = 0.5},
           {kind = "spin", duration = 1.5, axis = [0.0, 1.0, 0.0], rate = 2.0, ramp = 0.5}]"""


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
@pytest.mark.parametrize("motion", [HARMONIC, TABLE])
def test_simulate_in_pieces_writes_the_files_of_one_piece(tmp_path, monkeypatch, fmt, motion):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO.format(motion=motion))
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "one"), "--format", fmt]) == 0
    monkeypatch.setattr(simulation, "PIECE_SAMPLES", 150)
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "pieces"), "--format", fmt]) == 0
    files = sorted(p.name for p in (tmp_path / "one").iterdir() if p.name != io.RUN_MANIFEST)
    assert len(files) == 7 + (motion == TABLE) and f"accel.{fmt}" in files
    for name in files:
        assert (tmp_path / "pieces" / name).read_bytes() == (tmp_path / "one" / name).read_bytes(), name
