"""The foundation CLI: help everywhere, bad input as one line and exit 2, simulate → navigate through files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gfnav import io
from gfnav.cli import build_parser, main
from gfnav.experiments.cli_fuzz import BASE_SCENARIO
from gfnav.simulation import read_scenario, simulate
from gfnav.solvers import ArraySolver
from gfnav.strapdown import navigate_open_loop

SCENARIO = BASE_SCENARIO.replace("duration = 0.2", "duration = 2.0")  # 1001 samples


def run_cli(capsys, *argv: str) -> tuple[int, str, list[str]]:
    """Exit code, stdout and the stderr lines of ``gfnav argv`` run in this process."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse: --help and usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err.splitlines()


@pytest.fixture
def simulated(tmp_path, capsys) -> Path:
    (tmp_path / "scenario.toml").write_text(SCENARIO)
    code, _, err = run_cli(capsys, "simulate", str(tmp_path / "scenario.toml"), "--out", str(tmp_path / "sim"))
    assert code == 0, err
    return tmp_path


def subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


@pytest.mark.parametrize("command", [None, *subcommands()])
def test_help_on_every_command(capsys, command):
    code, out, _ = run_cli(capsys, *([command] if command else []), "--help")
    assert code == 0
    assert out.startswith("usage: gfnav")


@pytest.mark.parametrize(("command", "codes"), [("navigate", ("0 done", "2 bad input", "3 the filter failed its "
                                                                 "health checks")),
                                               ("experiment", ("0 done", "2 bad input", "no experiment exits with 3")),
                                               (None, ("0 done", "2 bad input", "3 navigate's filter failed",
                                                       "130 interrupted", "143 terminated"))])
def test_help_states_the_exit_codes(capsys, command, codes):
    code, out, _ = run_cli(capsys, *([command] if command else []), "--help")
    text = " ".join(out.split())  # argparse wraps the epilog
    assert code == 0 and "Exit codes: " in text and all(c in text for c in codes), text


def test_help_exits_zero_as_a_process():
    done = subprocess.run([sys.executable, "-m", "gfnav.cli", "navigate", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "--accel" in done.stdout


def test_simulate_then_navigate_reproduces_the_in_memory_run(simulated, capsys):
    sim_dir, nav_dir = simulated / "sim", simulated / "nav"
    assert sorted(p.name for p in sim_dir.iterdir()) == sorted([io.RUN_MANIFEST, "accel.csv", "init.toml",
                                                                "sensor_errors.toml", "truth.csv"])
    code, _, err = run_cli(capsys, "navigate", "--array", "paper10", "--accel", str(sim_dir / "accel.csv"),
                           "--init", str(sim_dir / "init.toml"), "--out", str(nav_dir))
    assert code == 0, err
    from_files = io.read_trajectory_csv(nav_dir / "openloop.csv")

    scenario = read_scenario(str(simulated / "scenario.toml"))
    sim = simulate(scenario.array, scenario.errors, scenario.motion, scenario.init, scenario.duration,
                   scenario.sample_rate, np.random.default_rng(scenario.seed))
    in_memory = navigate_open_loop(ArraySolver(scenario.array), sim.truth.t, sim.outputs, sim.init)
    assert len(from_files.t) == 1001
    np.testing.assert_allclose(from_files.t, in_memory.t, rtol=1e-14)
    np.testing.assert_allclose(from_files.position, in_memory.position, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(from_files.velocity, in_memory.velocity, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(from_files.attitude, in_memory.attitude, atol=1e-12)
    np.testing.assert_allclose(from_files.angular_rate, in_memory.angular_rate, atol=1e-9)
    # the files written beside: the truth and the true sensor errors
    truth = io.read_trajectory_csv(simulated / "sim" / "truth.csv")
    np.testing.assert_allclose(truth.position, sim.truth.position, rtol=1e-14)
    errors = io.read_toml(simulated / "sim" / "sensor_errors.toml")["sensor"]
    assert errors["m4"]["bias"] == 0.002 and errors["m4"]["noise_density"] == 1e-5
    assert not list(simulated.rglob("*.part"))


def bad_inputs(base: Path) -> dict[str, tuple[list[str], str]]:
    """name → (arguments after `gfnav navigate`, text the error line must contain)."""
    sim = base / "sim"
    accel = (sim / "accel.csv").read_text().splitlines()
    init = io.read_toml(sim / "init.toml")

    def write(name: str, text: str) -> str:
        (base / name).write_text(text)
        return str(base / name)

    def nav(accel_path: str, init_path: str = str(sim / "init.toml"), array: str = "paper10") -> list[str]:
        return ["navigate", "--array", array, "--accel", accel_path, "--init", init_path, "--out", str(base / "nav")]

    cut = accel[:5] + [accel[5][: len(accel[5]) // 2]] + accel[6:]
    nan = accel[:7] + [accel[7].replace(accel[7].split(",")[3], "nan")] + accel[8:]
    back = accel[:3] + [accel[4], accel[3]] + accel[5:]
    ok = str(sim / "accel.csv")
    return {
        "truncated row": (nav(write("cut.csv", "\n".join(cut) + "\n")), "cut.csv: line 6: expected 11 fields"),
        "text in a number": (nav(write("txt.csv", "\n".join(accel[:1] + [accel[1].replace(",", ",x", 1)] + accel[2:])
                                       + "\n")),
                             "txt.csv: line 2: not a number: 'x"),
        "NaN": (nav(write("nan.csv", "\n".join(nan) + "\n")), "nan.csv: line 8: column 'm3' is not a finite number"),
        "time not increasing": (nav(write("back.csv", "\n".join(back) + "\n")), "back.csv: line 5: time does not"),
        "missing id": (nav(write("miss.csv", "\n".join(",".join(r.split(",")[:-1]) for r in accel) + "\n")),
                       "miss.csv: line 1: missing sensor column(s) m10"),
        "unknown id": (nav(write("unk.csv", "\n".join(accel).replace("m10", "m11", 1) + "\n")),
                       "unk.csv: line 1: unknown sensor id(s) m11"),
        "zero quaternion": (nav(ok, write("zq.toml", io.to_toml({**init, "attitude": [0.0, 0.0, 0.0, 0.0]}))),
                            "zq.toml: attitude: zero quaternion"),
        "missing gravity": (nav(ok, write("ng.toml", io.to_toml({k: v for k, v in init.items() if k != "gravity"}))),
                            "ng.toml: gravity: missing key"),
        "malformed init": (nav(ok, write("bad.toml", io.to_toml(init) + "\nvelocity = = 3\n")), "bad.toml: line"),
        "unknown array": (nav(ok, array="paper11"), "unknown array 'paper11'"),
        "missing file": (nav(str(base / "none.csv")), "none.csv: file not found"),
    }


ALL_CASES = ["truncated row", "text in a number", "NaN", "time not increasing", "missing id", "unknown id",
             "missing file", "zero quaternion", "missing gravity", "malformed init", "unknown array"]



@pytest.mark.parametrize("case", ALL_CASES)
def test_bad_input_exits_2_naming_file_and_place(simulated, capsys, case):
    argv, expected = bad_inputs(simulated)[case]
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert err[-1].startswith("gfnav: error: ") and expected in err[-1]
    assert sum("error" in line for line in err) == 1 and not any("Traceback" in line for line in err)
    assert out == ""
    assert not (simulated / "nav").exists()


@pytest.mark.parametrize("case", ALL_CASES)
def test_bad_input_is_exactly_one_line(simulated, capsys, case):
    argv, _ = bad_inputs(simulated)[case]
    _, _, err = run_cli(capsys, *argv)
    assert len(err) == 1, err


@pytest.mark.parametrize(("edit", "expected"), [
    (('type = "harmonic"', 'type = "wobble"'), "motion.type: unknown motion type 'wobble'"),
    (("[motion.rate]", "[motion.rates]"), "motion.rates: unknown key"),
    (("attitude = [1.0, 0.0, 0.0, 0.0]", 'attitude = ["a", 0.0, 0.0, 0.0]'), "initial.attitude: must be a list of 4"),
    (("attitude = [1.0, 0.0, 0.0, 0.0]", "attitude = [nan, 0.0, 0.0, 0.0]"), "initial.attitude: must be finite"),
    (("position = [1.0, 2.0, 3.0]", "position = [1.0, 2.0, inf]"), "initial.position: must be finite"),
    (("gravity = [0.0, 0.0, -9.81]\n", ""), "gravity: missing key"),
    (('type = "harmonic"', 'type = "harmonic"\nsubsteps = true'), "motion.substeps: must be a positive integer"),
    (("duration = 2.0", "duration = -2.0"), "duration: must be positive"),
])
def test_bad_scenario_writes_nothing(tmp_path, capsys, edit, expected):
    (tmp_path / "s.toml").write_text(SCENARIO.replace(*edit))
    code, _, err = run_cli(capsys, "simulate", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"))
    assert code == 2 and len(err) == 1
    assert f"s.toml: {expected}" in err[0]
    assert not (tmp_path / "out").exists()


def test_bad_input_as_a_process(simulated):
    argv, expected = bad_inputs(simulated)["zero quaternion"]
    done = subprocess.run([sys.executable, "-m", "gfnav.cli", *argv], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and expected in done.stderr and "Traceback" not in done.stderr
    assert not (simulated / "nav").exists()


def test_geometry_command(capsys):
    code, out, _ = run_cli(capsys, "geometry", "triad12", "--d", "0.05")
    assert code == 0
    assert "design matrix 12x12 of rank 12" in out and "solver: least-squares" in out
    code, _, err = run_cli(capsys, "geometry", "nope")
    assert code == 2 and len(err) == 1
