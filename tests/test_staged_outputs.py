"""A run's outputs as one set (issue 11) for ``experiment`` and ``calibrate``, and what a run into another command's
directory removes: only the files of an earlier run of the same command, never its own inputs."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from gfnav import io
from gfnav.cli import main
from gfnav.experiments import oracle
from gfnav.experiments.cli_fuzz import make_kit, stub_figures


@pytest.fixture(scope="module")
def kit(tmp_path_factory) -> Path:
    return make_kit(tmp_path_factory.mktemp("staged") / "kit")


def _experiment(files: dict[str, str], terminate: bool = False):
    """A stand-in for a campaign experiment's ``run``: writes ``files`` into its folder, then (``terminate``) gets
    SIGTERM."""
    def run(out_dir: Path, fast: bool = False, campaign=None) -> dict:
        for name, text in files.items():
            (Path(out_dir) / name).write_text(text)
        if terminate:
            os.kill(os.getpid(), signal.SIGTERM)
        return {}
    return run


def _listing(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.iterdir()}


def test_an_experiment_appears_as_one_set(tmp_path, monkeypatch, capsys):
    """The files appear together with run.json; a re-run removes the files the earlier run of the same experiment
    wrote and this one does not; a SIGTERM in the middle (exit 143) leaves --out as it was; another experiment's
    run into the same folder leaves the first one's files alone."""
    out = tmp_path / "out"
    monkeypatch.setattr(oracle, "run", _experiment({"results.json": "{}", "a.png": "A"}))
    assert main(["experiment", "oracle", "--fast", "--workers", "1", "--out", str(out)]) == 0
    record = json.loads((out / io.RUN_MANIFEST).read_text())
    assert (record["writer"], record["files"], record["exit_status"]) == ("experiment oracle",
                                                                          ["a.png", "results.json"], 0)
    assert record["command"] == ["gfnav", "experiment", "oracle", "--fast", "--workers", "1", "--out", str(out)]
    before = _listing(out)

    monkeypatch.setattr(oracle, "run", _experiment({"results.json": "new", "b.png": "B"}, terminate=True))
    assert main(["experiment", "oracle", "--workers", "1", "--out", str(out)]) == 143
    assert capsys.readouterr().err.strip().endswith("gfnav: terminated")
    assert _listing(out) == before  # no b.png, the old results.json, no staging directory or lock

    monkeypatch.setattr(oracle, "run", _experiment({"results.json": "2"}))
    assert main(["experiment", "oracle", "--workers", "1", "--out", str(out)]) == 0
    assert sorted(_listing(out)) == ["results.json", io.RUN_MANIFEST]  # a.png of the earlier run removed

    from gfnav.experiments import faults

    monkeypatch.setattr(faults, "run", _experiment({"faults.png": "F"}))
    assert main(["experiment", "faults", "--workers", "1", "--out", str(out)]) == 0
    assert sorted(_listing(out)) == ["faults.png", "results.json", io.RUN_MANIFEST]  # oracle's file stays
    assert main(["experiment", "faults", "--workers", "1", "--out", str(tmp_path / "fresh")]) == 0


def test_an_interrupted_experiment_into_a_new_folder_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(oracle, "run", _experiment({"results.json": "{}"}, terminate=True))
    assert main(["experiment", "oracle", "--workers", "1", "--out", str(tmp_path / "a" / "b")]) == 143
    assert list(tmp_path.iterdir()) == []  # neither --out nor the parent it created


def test_navigate_into_the_simulated_folder_keeps_the_log(kit, tmp_path):
    """Before, navigate --out into the folder simulate wrote removed accel.csv, truth.csv, ... (the files simulate's
    run.json listed).  Now a run removes only files of an earlier run of the same command, never an input."""
    folder = tmp_path / "sim"
    assert main(["simulate", str(kit / "scenario.toml"), "--out", str(folder)]) == 0
    simulated = sorted(p.name for p in folder.iterdir())
    assert main(["navigate", "--array", "paper10", "--accel", str(folder / "accel.csv"), "--init",
                 str(folder / "init.toml"), "--out", str(folder)]) == 0
    assert sorted(p.name for p in folder.iterdir()) == sorted({*simulated, "openloop.csv"})
    assert json.loads((folder / io.RUN_MANIFEST).read_text())["writer"] == "navigate"


def test_calibrate_writes_its_set_beside_a_simulated_log(kit, tmp_path, capsys):
    """cal.json, cal_report.png and the record cal_run.json appear together; the folder's run.json (simulate's)
    and everything else are left alone; a second calibrate on the same file while one runs is refused."""
    import fcntl

    folder = tmp_path / "cal"
    assert main(["simulate", str(kit / "plan.toml"), "--out", str(folder)]) == 0
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    argv = ["calibrate", "--array", "paper10", "--accel", str(folder / "accel.csv"), "--table",
            str(folder / "table.csv"), "--gravity", "0,0,-9.80665", "--out", str(folder / "cal.json")]
    with stub_figures():
        assert main(argv) == 0
    after = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert sorted(set(after) - set(before)) == ["cal.json", "cal_report.png", "cal_run.json"]
    assert all(after[name] == data for name, data in before.items())
    record = json.loads(after["cal_run.json"])
    assert (record["writer"], record["files"]) == ("calibrate", ["cal.json", "cal_report.png"])
    assert set(record["inputs_sha256"]) == {str(folder / "accel.csv"), str(folder / "table.csv")}
    capsys.readouterr()
    with open(folder / ".cal.json.gfnav-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(argv) == 2
    assert capsys.readouterr().err.splitlines()[-1] == (f"gfnav: error: {folder / 'cal.json'}: --out: another gfnav "
                                                        "run is writing this file; wait for it or choose another --out")


def test_a_full_disk_ends_with_one_line_and_leaves_the_output_folder_as_it_was(kit, tmp_path, monkeypatch, capsys):
    """The file system refusing a write halfway (ENOSPC in the filter's table) ends with exit 2 and one line naming
    it, no traceback, and nothing in --out: no partial table, no staging folder."""
    import errno

    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    written = io.TableWriter.write

    def write(self, first_index, block):
        if Path(self.path).name.startswith("ekf"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written(self, first_index, block)

    monkeypatch.setattr(io.TableWriter, "write", write)
    sim = kit / "sim"
    code = main(["navigate", "--array", "paper10", "--accel", str(sim / "accel.csv"), "--init", str(sim / "init.toml"),
                 "--position", str(sim / "position.csv"), "--out", str(out)])
    err = [line for line in capsys.readouterr().err.splitlines() if "error:" in line or "Traceback" in line]
    assert code == 2 and err == [f"gfnav: error: the file system: {os.strerror(errno.ENOSPC)}; nothing was written "
                                 "into the output folder"]
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
