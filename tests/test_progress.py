"""Progress on stderr (gfnav.progress): rate and ETA against a fake clock, where it shows (terminal, asked, off),
the wait of a compile, and ``gfnav --version``."""

from __future__ import annotations

import importlib.metadata
import io
import os
import re
import subprocess
import sys
import time
import types

import numpy as np
import pytest
from ekf_data import write_log

from gfnav import progress as reporter
from gfnav.cli import main
from gfnav.compile_cache import announce_compile


class FakeClock:
    """``time.monotonic`` of a loop whose every item takes ``each`` s."""

    def __init__(self, each: float):
        self.now, self.each = 100.0, each

    def monotonic(self) -> float:
        return self.now

    def advance(self) -> None:
        self.now += self.each


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _loop(monkeypatch, items: int, each: float, every: float = 2.0) -> None:
    """Run :func:`reporter.progress` over ``items`` items of ``each`` s on the fake clock."""
    clock = FakeClock(each)
    monkeypatch.setattr(reporter, "time", clock)
    for _ in reporter.progress(range(items), items, "Monte Carlo run", every=every):
        clock.advance()


def test_lines_when_asked_with_rate_and_eta(monkeypatch, capsys):
    """GFNAV_PROGRESS=1 off a terminal: a plain line every ``every`` s and at the end. 10 items of 3 s: the rate
    counts from the first item done (k = 1 at 3 s), so at k = 4 (12 s) it is 3 items / 9 s and 6 are left: 18 s."""
    monkeypatch.setenv(reporter.ENVIRONMENT, "1")
    _loop(monkeypatch, 10, 3.0, every=10.0)
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["gfnav: Monte Carlo run 4/10 (12.0 s, 3 s each, ETA 18 s)",
                     "gfnav: Monte Carlo run 8/10 (24.0 s, 3 s each, ETA 6 s)",
                     "gfnav: Monte Carlo run 10/10 (30.0 s, 3 s each)"]


def test_fast_loop_rate_per_second(monkeypatch, capsys):
    """1280 items of 1/128 s as lines every 2 s: 128/s, the ETA of the rest from it."""
    monkeypatch.setenv(reporter.ENVIRONMENT, "1")
    _loop(monkeypatch, 1280, 1 / 128)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "gfnav: Monte Carlo run 256/1280 (2.0 s, 128/s, ETA 8 s)"
    assert lines[-1] == "gfnav: Monte Carlo run 1280/1280 (10.0 s, 128/s)" and len(lines) == 5


@pytest.mark.parametrize("asked", [None, "auto", "0"])
def test_silent_off_a_terminal_unless_asked(monkeypatch, capsys, asked):
    if asked is None:
        monkeypatch.delenv(reporter.ENVIRONMENT, raising=False)
    else:
        monkeypatch.setenv(reporter.ENVIRONMENT, asked)
    _loop(monkeypatch, 50, 1.0)
    reporter.step("phase lines always show")
    assert capsys.readouterr().err == "gfnav: phase lines always show\n"


def test_terminal_one_line_redrawn_in_place(monkeypatch):
    """On a terminal: every update returns to the line's start and erases it; one newline, at the end; a step line
    in between erases the unfinished line first."""
    screen = Terminal()
    monkeypatch.setattr(reporter.sys, "stderr", screen)
    monkeypatch.delenv(reporter.ENVIRONMENT, raising=False)
    clock = FakeClock(1.0)
    monkeypatch.setattr(reporter, "time", clock)
    for k in reporter.progress(range(5), 5, "EKF stretch"):
        clock.advance()
        if k == 2:
            reporter.step("a message")
    text = screen.getvalue()
    assert text.count("\n") == 2 and text.endswith("\r\x1b[Kgfnav: EKF stretch 5/5 (5.0 s, 1/s)\n")
    assert "\r\x1b[Kgfnav: EKF stretch 2/5 (2.0 s, 1/s, ETA 3 s)\r\x1b[Kgfnav: a message\n" in text
    monkeypatch.setenv(reporter.ENVIRONMENT, "0")
    screen.truncate(0)
    _loop(monkeypatch, 5, 1.0)
    assert screen.getvalue() == ""


def test_waiting_shows_time_and_eta_then_done(monkeypatch, capsys):
    """A wait (real threads and clock): the label with the time waited and the ETA against ``about``, then done."""
    monkeypatch.setenv(reporter.ENVIRONMENT, "1")
    with reporter.waiting("compiling X once", about=60.0, delay=0.0):
        time.sleep(0.3)
    lines = capsys.readouterr().err.splitlines()
    assert re.fullmatch(r"gfnav: compiling X once: 0\.\d s, ETA (59 s|1 min 00 s)", lines[0]), lines
    assert re.fullmatch(r"gfnav: compiling X once: done in 0\.[3-9]\d* s", lines[-1]) and len(lines) == 2, lines
    with reporter.waiting("short", delay=5.0):
        pass
    assert capsys.readouterr().err == ""


def test_compile_announced_only_while_uncompiled(monkeypatch, capsys):
    """announce_compile watches the dispatcher's signatures: it stops once one appears, and a compiled dispatcher
    shows nothing."""
    monkeypatch.setenv(reporter.ENVIRONMENT, "1")
    dispatcher = types.SimpleNamespace(signatures=[])
    with announce_compile(dispatcher, "the kernel", 30.0) as _:
        monkeypatch.setattr(reporter, "REDRAW", 0.01)
        time.sleep(1.1)
        dispatcher.signatures = ["(float64,)"]
        time.sleep(0.2)
        err = capsys.readouterr().err
    assert err.startswith("gfnav: compiling the kernel once (about 30 s; cached afterwards): 1")
    assert "done in 1" in err.splitlines()[-1]
    with announce_compile(dispatcher, "the kernel", 30.0), announce_compile(lambda: None, "plain code", 30.0):
        time.sleep(1.1)
    assert capsys.readouterr().err == ""


def test_version(capsys):
    with pytest.raises(SystemExit) as end:
        main(["--version"])
    assert end.value.code == 0
    assert capsys.readouterr().out == f"gfnav {importlib.metadata.version('gfnav')}\n"


def test_navigate_process_prints_only_gfnav_lines(tmp_path):
    """``gfnav navigate`` with the EKF, the smoother and every figure, as its own process with Python's default
    warning filters (outside pytest's warnings-as-errors) and GFNAV_PROGRESS=1: every stderr line is a gfnav line
    (a library warning would add ``file.py:N: SomeWarning`` and its source line), and the figures' progress shows."""
    write_log(tmp_path, "paper10", 6.0, np.random.default_rng(7))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"} | {reporter.ENVIRONMENT: "1"}
    done = subprocess.run([sys.executable, "-m", "gfnav.cli", "navigate", "--array", "paper10",
                           "--accel", str(tmp_path / "accel.csv"), "--init", str(tmp_path / "init.toml"),
                           "--position", str(tmp_path / "pos.csv"), "--truth", str(tmp_path / "truth.csv"),
                           "--smooth", "--out", str(tmp_path / "nav")], env=env, capture_output=True, text=True,
                          timeout=300)
    lines = done.stderr.splitlines()
    assert done.returncode == 0 and all(line.startswith("gfnav: ") for line in lines), done.stderr
    # elapsed and rate as reporter.duration and the rate write them: "4.2 s" / "42 s", "1.5 s each" / "2.1/s"
    figures = r"gfnav: figure 3/3 \(\d+(\.\d+)? s, ([\d.]+(\.\d+)? s each|[\d.]+/s)\)"
    assert any(re.fullmatch(figures, line) for line in lines), lines
