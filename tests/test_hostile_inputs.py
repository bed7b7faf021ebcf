"""A hostile-input campaign (issue 11): a table of malformed inputs and hostile environments across every command.

Each case runs ``gfnav.cli.main`` in this process and asserts the documented outcome: the exit code; with exit 2
exactly one ``gfnav: error:`` line on standard error, matching the case's pattern; never a traceback; with exit 2
nothing written (the case's folder and the shared inputs unchanged); with exit 0 or 3 ``--out`` holding exactly the
files its ``run.json`` lists; no staging directory or lock left anywhere.  Permission cases run with the effective
user ``tester`` (uid 1001; the tests run as root, for whom permissions do not apply).  Almost every case fails while
reading, so the whole table takes a few seconds.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from gfnav import io
from gfnav.cli import main
from gfnav.experiments.cli_fuzz import make_kit, stub_figures

TESTER = 1001  # the non-root user of the test machine
BIG = "1" * 401  # an integer literal no float can hold
TOO_LONG = "a" * 300  # longer than any file system's NAME_MAX (255)


@pytest.fixture(scope="module")
def base() -> Path:
    """A folder every user can enter (pytest's own temporary folders are root's only), removed at the end."""
    root = Path(tempfile.mkdtemp(prefix="gfnav-hostile-"))
    root.chmod(0o755)
    yield root
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def kit(base) -> Path:
    """Valid inputs of every command (:func:`gfnav.experiments.cli_fuzz.make_kit`)."""
    return make_kit(base / "kit")


@pytest.fixture(scope="module", autouse=True)
def quick_figures():
    """The figures of accepted runs as stub files: the outcomes here do not depend on them, and drawing the filter
    figures takes seconds (the figures themselves are tested in test_plots and test_navigate_cli)."""
    with stub_figures():
        yield


# ---------------------------------------------------------------- the case table

Content = str | bytes | Callable[[Path], str | bytes]


@dataclass(frozen=True)
class Case:
    """One run: ``argv`` with ``{k}`` (the kit) and ``{t}`` (the case's own folder), the files written into ``{t}``
    first, an optional hostile set-up ``setup(t)``, the exit code and a pattern of the error line (after
    ``gfnav: error: ``; for exit 0 or 3 a pattern standard error must contain, or empty)."""

    id: str
    argv: tuple[str, ...]
    match: str
    code: int = 2
    files: tuple[tuple[str, Content], ...] = ()
    setup: Callable[[Path], None] | None = None
    user: bool = False


def edit(name: str, old: str, new: str, count: int = 1) -> Callable[[Path], str]:
    """The kit file ``name`` with ``old`` replaced by ``new`` (``count`` times; -1: all)."""
    def content(kit: Path) -> str:
        text = (kit / name).read_text()
        assert old in text, (name, old)
        return text.replace(old, new, count)
    return content


def lines(name: str, change: Callable[[list[str]], list[str]]) -> Callable[[Path], str]:
    """The kit file ``name`` with its lines changed by ``change``."""
    return lambda kit: "\n".join(change((kit / name).read_text().splitlines())) + "\n"


def field(name: str, line: int, column: int, text: str) -> Callable[[Path], str]:
    """The kit CSV ``name`` with field ``column`` of line ``line`` (1 = header) replaced by ``text``."""
    def change(rows: list[str]) -> list[str]:
        fields = rows[line - 1].split(",")
        fields[column] = text
        return [*rows[:line - 1], ",".join(fields), *rows[line:]]
    return lines(name, change)


def raw(name: str, transform: Callable[[bytes], bytes]) -> Callable[[Path], bytes]:
    return lambda kit: transform((kit / name).read_bytes())


BOM = b"\xef\xbb\xbf"
JUNK = bytes(range(256)) * 4


def nav(*extra: str, accel="{k}/sim/accel.csv", init="{k}/sim/init.toml", out="{t}/out", array="paper10"):
    return ("navigate", "--array", array, "--accel", accel, "--init", init, "--out", out, *extra)


def sim(scenario="{k}/scenario.toml", *extra: str, out="{t}/out"):
    return ("simulate", scenario, "--out", out, *extra)


def cal(*extra: str, accel="{k}/cal/accel.csv", table="{k}/cal/table.csv", gravity="0,0,-9.80665",
        out="{t}/cal.json", array="paper10"):
    return ("calibrate", "--array", array, "--accel", accel, "--table", table, "--gravity", gravity, "--out", out,
            *extra)


def sched(out="{t}/plan.toml", *extra: str):
    return ("schedule", out, *extra)


def exp(*extra: str, name="faults", out="{t}/out"):
    return ("experiment", name, "--fast", "--out", out, *extra)


CASES: list[Case] = []
D_REFUSED = r"^--d: the sensor distance d must be a positive number of metres between 1e-100 and 1e\+100, got "


def case(id: str, argv: tuple[str, ...], match: str, code: int = 2, files: dict | None = None,
         setup: Callable[[Path], None] | None = None, user: bool = False) -> None:
    CASES.append(Case(id, argv, match, code, tuple((files or {}).items()), setup, user))


# ---- 1. usage
case("usage/no-command", (), r"the following arguments are required: COMMAND")
case("usage/unknown-command", ("fly",), r"invalid choice: 'fly'")
case("usage/unknown-option", (*nav(), "--fast"),
     r"^navigate: unrecognized arguments: --fast \(see gfnav navigate --help\)$")
case("usage/unknown-option-before-the-required", ("navigate", "--bogus"),
     r"^navigate: unrecognized arguments: --bogus \(see gfnav navigate --help\)$")
case("usage/unknown-option-with-value", ("simulate", "--bogus=3", "--seed", "-3"),
     r"^simulate: unrecognized arguments: --bogus=3 \(see gfnav simulate --help\)$")
case("usage/abbreviated-option-is-known", ("navigate", "--arr", "paper10"), r"required: --accel, --init, --out")
case("usage/unknown-option-without-command", ("--bogus",), r"^unrecognized arguments: --bogus \(see gfnav --help\)$")
case("usage/extra-positional", ("geometry", "paper10", "extra"),
     r"^geometry: unrecognized arguments: extra \(see gfnav geometry --help\)$")
case("usage/navigate-no-accel", ("navigate", "--array", "paper10", "--init", "x", "--out", "{t}/o"),
     r"navigate: the following arguments are required: --accel")
case("usage/navigate-no-out", ("navigate", "--array", "paper10", "--accel", "x", "--init", "x"),
     r"required: --out")
case("usage/navigate-no-array", ("navigate", "--accel", "x", "--init", "x", "--out", "{t}/o"), r"required: --array")
case("usage/simulate-no-scenario", ("simulate", "--out", "{t}/o"), r"required: scenario")
case("usage/simulate-seed-text", sim("{k}/scenario.toml", "--seed", "abc"), r"argument --seed: invalid int value")
case("usage/simulate-seed-float", sim("{k}/scenario.toml", "--seed", "1.5"), r"argument --seed: invalid int value")
case("usage/d-text", ("geometry", "paper10", "--d", "x"), r"argument --d: invalid float value")
case("usage/calibrate-no-gravity", ("calibrate", "--array", "paper10", "--accel", "a", "--table", "b", "--out", "c"),
     r"--gravity --gravity-magnitude is required")
case("usage/schedule-rate-text", sched("{t}/plan.toml", "--sample-rate", "fast"), r"--sample-rate: invalid float")
case("usage/experiment-unknown", ("experiment", "paper-section7", "--out", "{t}/o"), r"invalid choice")
case("usage/experiment-no-out", ("experiment", "faults"), r"required: --out")
case("usage/geometry-no-array", ("geometry",), r"required: array")
case("usage/smooth-without-aiding", nav("--smooth"), r"^--smooth needs at least one aiding file")

# ---- 2. every input file option: missing, a directory, empty, binary, name too long, through a file, a symlink
# loop, a device, unreadable (as tester)
FILE_OPTIONS = {  # option → argv with the file {f}
    "accel": nav(accel="{f}"), "init": nav(init="{f}"), "position": nav("--position", "{f}"),
    "velocity": nav("--velocity", "{f}"), "attitude": nav("--attitude", "{f}"), "zupt": nav("--zupt", "{f}"),
    "filter": nav("--filter", "{f}"), "calibration": nav("--calibration", "{f}"), "truth": nav("--truth", "{f}"),
    "array": nav(array="{f}"), "scenario": sim("{f}"), "cal-accel": cal(accel="{f}"), "cal-table": cal(table="{f}"),
    "geometry": ("geometry", "{f}"),
}


def _loop(t: Path) -> None:
    os.symlink("loop", t / "loop")


def _device(t: Path) -> None:
    os.mknod(t / "zero", 0o666 | stat.S_IFCHR, os.makedev(1, 5))  # a /dev/zero of our own: read forever


def _fifo(t: Path) -> None:
    os.mkfifo(t / "fifo")


def _unreadable(t: Path) -> None:
    (t / "secret").write_text("t\n")
    (t / "secret").chmod(0o000)


FILE_PROBLEMS = {  # kind → (path, files, setup, pattern, as tester)
    "missing": ("{t}/missing.csv", {}, None, r"missing\.csv: file not found$", False),
    "directory": ("{t}", {}, None, r": is a directory, not a file$", False),
    "empty": ("{t}/empty", {"empty": ""}, None, None, False),
    "binary": ("{t}/junk", {"junk": JUNK}, None, None, False),
    "too-long": ("{t}/" + TOO_LONG, {}, None, r": file name too long$", False),
    "through-a-file": ("{k}/zupt.csv/x", {}, None, r"x: a part of the path is not a directory$", False),
    "symlink-loop": ("{t}/loop", {}, _loop, r"loop: too many levels of symbolic links$", False),
    "device": ("{t}/zero", {}, _device, r"zero: not a regular file", False),
    "fifo": ("{t}/fifo", {}, _fifo, r"fifo: not a regular file", False),
    "unreadable": ("{t}/secret", {}, _unreadable, r"secret: permission denied$", True),
}
EMPTY = {"init": r"empty: position: missing key", "calibration": r"empty: not a valid JSON file",
         "array": r"empty: sensor: needs at least one", "geometry": r"empty: sensor: needs at least one",
         "scenario": r"empty: motion: missing \[motion\] table$"}  # the CSV files: line 1: empty file
for option, template in FILE_OPTIONS.items():
    for kind, (path, files, setup, pattern, user) in FILE_PROBLEMS.items():
        code = 2
        if option in ("array", "geometry") and kind in ("missing", "too-long", "through-a-file", "symlink-loop"):
            pattern = r"unknown array '.*': neither a built-in array \(.*\) nor an existing TOML file$"
        if kind == "empty":
            pattern = EMPTY.get(option, r"empty: line 1: empty file: expected a header line$")
            code, pattern = (0, r"") if option == "filter" else (code, pattern)  # every key has a default
        if kind == "binary":
            pattern = r"junk: not a text file$"
        argv = tuple(a.replace("{f}", path) for a in template)
        case(f"file/{option}/{kind}", argv, pattern, code=code, files=files, setup=setup, user=user)

# ---- 3. accel CSV contents (navigate)
ACCEL = "sim/accel.csv"
for id, content, pattern in [
    ("header-only", lines(ACCEL, lambda r: r[:1]), r"line 2: no data rows"),
    ("nan", field(ACCEL, 3, 1, "nan"), r"line 3: column 'm1' is not a finite number"),
    ("inf", field(ACCEL, 3, 2, "-inf"), r"line 3: column 'm2' is not a finite number"),
    ("1e308", field(ACCEL, 4, 1, "1e308"), r"line 4: column 'm1': must be at most 1e\+100"),
    ("big-integer", field(ACCEL, 4, 1, BIG),
     r"line 4: column 'm1' is not a finite number \(infinite, or beyond the largest float; must be at most 1e\+100"),
    ("beyond-physical", field(ACCEL, 3, 1, "2e6"), r"line 3: sensor m1: 2e\+06 is beyond the physical limit"),
    ("text", field(ACCEL, 5, 3, "abc"), r"line 5: not a number: 'abc'"),
    ("comment-row", field(ACCEL, 4, 0, "#0.004"), r"line 4: not a number: '#0.004'"),
    ("digit-separator", field(ACCEL, 5, 2, "1_0"), r"line 5: not a number: '1_0'"),
    ("hex", field(ACCEL, 5, 2, "0x10"), r"line 5: not a number: '0x10'"),
    ("empty-field", field(ACCEL, 5, 2, ""), r"line 5: not a number: ''"),
    ("truncated-row", lines(ACCEL, lambda r: [*r[:-1], r[-1][:20]]), r"line 102: expected 11 fields, found"),
    ("extra-field", lines(ACCEL, lambda r: [*r[:3], r[3] + ",1.0", *r[4:]]), r"line 4: expected 11 fields"),
    ("duplicate-column", field(ACCEL, 1, 2, "m1"), r"line 1: duplicate column 'm1'"),
    ("unknown-id", field(ACCEL, 1, 2, "m99"), r"line 1: unknown sensor id\(s\) m99"),
    ("missing-id", lines(ACCEL, lambda r: [",".join(x.split(",")[:-1]) for x in r]),
     r"line 1: missing sensor column\(s\) m10"),
    ("t-not-first", lines(ACCEL, lambda r: [",".join([x.split(",")[1], x.split(",")[0], *x.split(",")[2:]])
                                            for x in r]), r"line 1: first column must be 't', found 'm1'"),
    ("time-backwards", field(ACCEL, 5, 0, "0.001"), r"line 5: time does not increase"),
    ("time-repeated", field(ACCEL, 3, 0, "0"), r"line 3: time does not increase \(0.0 then 0.0\)"),
    ("gap-1e6-s", lines(ACCEL, lambda r: [*r[:50], *(
        ",".join([f"{float(x.split(',')[0]) + 1e6:.15g}", *x.split(",")[1:]]) for x in r[50:])]),
     r"line 51: a gap of 1e\+06 s after t = 0.096 s, more than 10 times the median sample interval 0.002 s"),
    ("gap-just-over", lines(ACCEL, lambda r: [*r[:50], *r[61:]]),
     r"line 51: a gap of 0.024 s after t = 0.096 s, more than 10 times .*\(split the log at this line"),
    ("binary-in-a-row", raw(ACCEL, lambda b: b[:300] + b"\x00\xff\xfe" + b[303:]), r"(line \d+|not a text file)"),
    ("utf16", raw(ACCEL, lambda b: b.decode().encode("utf-16")), r"not a text file"),
    ("only-newlines", "\n\n\n", r"line 1: empty file: expected a header line"),
]:
    case(f"accel/{id}", nav(accel="{t}/accel.csv"), pattern, files={"accel.csv": content})
for id, content, pattern in [  # accepted: documented as such
    ("bom", raw(ACCEL, lambda b: BOM + b), r"writing"),
    ("crlf", raw(ACCEL, lambda b: b.replace(b"\n", b"\r\n")), r"writing"),
    ("blank-lines", lines(ACCEL, lambda r: [*r[:10], "", *r[10:]]), r"writing"),
    ("gap-within-limit", lines(ACCEL, lambda r: [*r[:50], *r[58:]]),
     r"gfnav: warning: \S+accel.csv: 1 gap\(s\) in the log, the longest 0.018 s \(9 median sample intervals\): "
     r"integrated across"),
    ("columns-reordered", lines(ACCEL, lambda r: [",".join([x.split(",")[0], *x.split(",")[1:][::-1]]) for x in r]),
     r"writing"),
]:
    case(f"accel-accepted/{id}", nav(accel="{t}/accel.csv"), pattern, code=0, files={"accel.csv": content})

# ---- 4. init TOML
INIT = "sim/init.toml"
for id, content, pattern in [
    ("missing-gravity", lambda k: (k / INIT).read_text().split("gravity")[0], r"gravity: missing key"),
    ("unknown-key", edit(INIT, "t0 = 0.0", "t0 = 0.0\nspeed = 3.0"), r"speed: unknown key"),
    ("string", edit(INIT, "t0 = 0.0", 't0 = "zero"'), r"t0: "),
    ("bool", edit(INIT, "t0 = 0.0", "t0 = true"), r"t0: "),
    ("short-vector", edit(INIT, "    1.0,\n    2.0,\n    3.0,\n", "    1.0,\n    2.0,\n"), r"position: "),
    ("nested-vector", edit(INIT, "    1.0,\n    2.0,\n", "    [1.0],\n    2.0,\n"), r"position: "),
    ("zero-attitude", edit(INIT, "attitude = [\n    1.0,", "attitude = [\n    0.0,"), r"attitude: zero quaternion"),
    ("non-unit-attitude", edit(INIT, "attitude = [\n    1.0,", "attitude = [\n    2.0,"),
     r"attitude: quaternion is not unit length \(norm 2\)"),
    ("velocity-1e308", edit(INIT, "velocity = [\n    0.5,", "velocity = [\n    1e308,"),
     r"velocity: must be at most 1e\+100"),
    ("velocity-beyond", edit(INIT, "velocity = [\n    0.5,", "velocity = [\n    2e5,"),
     r"velocity: beyond the physical limit 100000 m/s"),
    ("nan", edit(INIT, "    1.0,\n    2.0,\n    3.0,", "    nan,\n    2.0,\n    3.0,"), r"position: "),
    ("inf", edit(INIT, "t0 = 0.0", "t0 = inf"), r"t0: "),
    ("big-integer", edit(INIT, "t0 = 0.0", f"t0 = {BIG}"), r"t0: must be at most 1e\+100"),
    ("huge-literal", edit(INIT, "t0 = 0.0", "t0 = " + "9" * 5000), r"invalid TOML: an integer of more than 4300"),
    ("duplicate-key", edit(INIT, "t0 = 0.0", "t0 = 0.0\nt0 = 0.0"), r"line 3: invalid TOML"),
    ("syntax", edit(INIT, "t0 = 0.0", "t0 = = 0.0"), r"line 2: invalid TOML"),
    ("gravity-beyond", edit(INIT, "    -9.81,", "    -9.81e7,"), r"gravity: beyond the physical limit"),
    ("rate-size", edit(INIT, "    1.0,\n    2.0,\n    0.3,\n", "    1.0,\n"), r"angular_rate: "),
    ("t0-mismatch", edit(INIT, "t0 = 0.0", "t0 = 1.5"),
     r"t0: the first accel sample is at t = 0.0 but the initial state is at t0 = 1.5"),
    ("keys-under-a-table", edit(INIT, "t0 = 0.0", "[t0]\nx = 1"), r"init.toml: position: missing key$"),
    ("binary", lambda k: JUNK, r"not a text file"),
]:
    case(f"init/{id}", nav(init="{t}/init.toml"), pattern, files={"init.toml": content})
for id, content in [("bom", raw(INIT, lambda b: BOM + b)), ("crlf", raw(INIT, lambda b: b.replace(b"\n", b"\r\n"))),
                    ("no-rate", lambda k: (k / INIT).read_text().replace("angular_rate = [\n    1.0,\n    2.0,\n"
                                                                          "    0.3,\n]\n", ""))]:
    case(f"init-accepted/{id}", nav(init="{t}/init.toml"), r"writing", code=0, files={"init.toml": content})

# ---- 5. aiding files
for kind, columns in (("position", 4), ("velocity", 4), ("attitude", 5)):
    name = f"sim/{kind}.csv"
    for id, content, pattern in [
        ("sigma-zero", field(name, 2, columns, "0"), r"line 2: sigma must be positive"),
        ("sigma-negative", field(name, 3, columns, "-1"), r"line 3: sigma must be positive"),
        ("sigma-1e308", field(name, 2, columns, "1e308"), r"line 2: column 'sigma': must be at most 1e\+100"),
        ("sigma-1e-200", field(name, 2, columns, "1e-200"), r"line 2: sigma must be positive, at least 1e-100"),
        ("missing-column", lines(name, lambda r: [",".join(x.split(",")[:2] + x.split(",")[3:]) for x in r]),
         r"line 1: missing column"),
        ("unknown-column", field(name, 1, 1, "north"), r"line 1: (missing|unknown) column"),
        ("nan", field(name, 2, 1, "NaN"), r"line 2: column '\w+' is not a finite number"),
        ("time-backwards", field(name, 3, 0, "0.01"), r"line 3: time does not increase"),
        ("text", field(name, 2, 2, "north"), r"line 2: not a number: 'north'"),
        ("header-only", lines(name, lambda r: r[:1]), r"line 2: no data rows"),
    ]:
        case(f"{kind}/{id}", nav(f"--{kind}", "{t}/fix.csv"), pattern, files={"fix.csv": content})
case("attitude/zero-quaternion", nav("--attitude", "{t}/fix.csv"), r"line 2: zero quaternion",
     files={"fix.csv": lines("sim/attitude.csv", lambda r: [r[0], "0.05,0,0,0,0,0.01", *r[2:]])})
case("attitude/non-unit", nav("--attitude", "{t}/fix.csv"), r"line 2: quaternion is not unit length",
     files={"fix.csv": field("sim/attitude.csv", 2, 1, "0.5")})
for id, content, pattern in [
    ("end-before-start", "t_start,t_end\n0.1,0.05\n", r"line 2: t_end must be after t_start"),
    ("overlap", "t_start,t_end\n0.0,0.1\n0.05,0.15\n", r"line 3: interval overlaps the previous one"),
    ("missing-column", "t_start\n0.0\n", r"line 1: missing column\(s\) t_end"),
    ("nan", "t_start,t_end\nnan,0.1\n", r"line 2: column 't_start' is not a finite number"),
    ("1e308", "t_start,t_end\n0.0,1e308\n", r"line 2: column 't_end': must be at most 1e\+100"),
    ("header-only", "t_start,t_end\n", r"line 2: no data rows"),
    ("swapped-columns", "t_end,t_start\n0.0,0.1\n", r"line 2: t_end must be after t_start"),  # by name
]:
    case(f"zupt/{id}", nav("--zupt", "{t}/zupt.csv"), pattern, files={"zupt.csv": content})
case("zupt-accepted/row-0.1-1e9", nav("--zupt", "{t}/zupt.csv"), r"no update was accepted", code=3,  # moving
     files={"zupt.csv": "t_start,t_end\n0.1,1e9\n"})

# ---- 6. filter TOML
for id, text, pattern in [
    ("unknown-section", "[sensor]\nnoise_density = 1e-4\n", r"sensor: unknown"),
    ("unknown-key", "[sensors]\nnoise_densty = 1e-4\n", r"sensors.noise_densty: unknown key"),
    ("gate-above-one", "[aiding]\ngate_probability = 2.0\n", r"aiding.gate_probability: must be a probability"),
    ("negative-noise", "[sensors]\nnoise_density = -1e-4\n", r"sensors.noise_density: "),
    ("string-noise", '[sensors]\nnoise_density = "small"\n', r"sensors.noise_density: "),
    ("noise-1e308", "[sensors]\nnoise_density = 1e308\n", r"sensors.noise_density: must be at most 1e\+100"),
    ("noise-1e-320", "[sensors]\nnoise_density = 1e-320\n",  # found by the long CLI fuzz: its square is 0
     r"sensors.noise_density: must be 0 or at least 1e-100 in magnitude$"),
    ("nan-noise", "[sensors]\nnoise_density = nan\n", r"sensors.noise_density: "),
    ("big-integer", f"[sensors]\nbias_sigma = {BIG}\n", r"sensors.bias_sigma: must be at most 1e\+100"),
    ("bool-as-number", "[sensors]\nbias_sigma = true\n", r"sensors.bias_sigma: "),
    ("number-as-bool", "[sensors]\nestimate_misalignment = 1\n", r"sensors.estimate_misalignment: "),
    ("duplicate-key", "[sensors]\nbias_sigma = 0.1\nbias_sigma = 0.2\n", r"line 3: invalid TOML"),
    ("duplicate-table", "[sensors]\n[sensors]\n", r"line 2: invalid TOML"),
    ("syntax", "[sensors\n", r"line 1: invalid TOML"),
    ("zupt-interval-zero", "[aiding]\nzupt_interval = 0.0\n", r"aiding.zupt_interval: "),
]:
    case(f"filter/{id}", nav("--filter", "{t}/filter.toml"), pattern, files={"filter.toml": text})
case("filter-accepted/bom", nav("--filter", "{t}/filter.toml"), r"writing", code=0,
     files={"filter.toml": raw("filter.toml", lambda b: BOM + b)})

# ---- 7. cal.json
CALJ = "cal.json"
for id, content, pattern in [
    ("not-json", "{bias: 1}", r"not a valid JSON file"),
    ("truncated", raw(CALJ, lambda b: b[: len(b) // 2]), r"not a valid JSON file"),
    ("a-list", "[1, 2]", r"cal.json: "),
    ("wrong-array", edit(CALJ, '"array": "paper10"', '"array": "triad12"'), r"cal.json: (array|d|layout)"),
    ("missing-sensor", lambda k: json.dumps({**json.loads((k / CALJ).read_text()), "sensors": {
        sid: v for sid, v in json.loads((k / CALJ).read_text())["sensors"].items() if sid != "m3"}}),
     r"sensors"),
    ("bias-1e308", edit(CALJ, '"bias": 0.001', '"bias": 1e308'), r"sensors.m1.bias: must be at most 1e\+100"),
    ("bias-big-integer", edit(CALJ, '"bias": 0.001', f'"bias": {BIG}'), r"sensors.m1.bias: must be at most"),
    ("bias-beyond", edit(CALJ, '"bias": 0.001', '"bias": 2e6'), r"sensors.m1.bias: beyond the physical limit"),
    ("bias-nan", edit(CALJ, '"bias": 0.001', '"bias": NaN'), r"not a valid JSON file \(NaN is not a JSON number\)"),
    ("bias-infinity", edit(CALJ, '"bias": 0.001', '"bias": -Infinity'), r"-Infinity is not a JSON number"),
    ("bias-string", edit(CALJ, '"bias": 0.001', '"bias": "0.001"'), r"sensors.m1.bias: "),
    ("duplicate-key", edit(CALJ, '"bias": 0.001', '"bias": 0.001, "bias": 0.5'),
     r"not a valid JSON file \(duplicate key 'bias'\)"),
    ("zero-axis", lambda k: re.sub(r'"axis": \[[^\]]*\]', '"axis": [0.0, 0.0, 0.0]', (k / CALJ).read_text(),
                                   count=1),
     r"sensors.m1.axis: "),
    ("old-format", edit(CALJ, "gfnav-calibration 2", "gfnav-calibration 1"), r"format: .*recalibrate"),
    ("huge-literal", edit(CALJ, '"bias": 0.001', '"bias": ' + "9" * 5000), r"not a valid JSON file"),
    ("binary", JUNK, r"not a text file|not a valid JSON"),
]:
    case(f"calibration/{id}", nav("--calibration", "{t}/cal.json"), pattern, files={"cal.json": content})
case("calibration-accepted/bom", nav("--calibration", "{t}/cal.json"), r"writing", code=0,
     files={"cal.json": raw(CALJ, lambda b: BOM + b)})

# ---- 8. truth
TRUTH = "sim/truth.csv"
for id, content, pattern in [
    ("other-times", lines(TRUTH, lambda r: r[:-1]), r"truth times must equal the accel times"),
    ("missing-column", lines(TRUTH, lambda r: [",".join(x.split(",")[:-1]) for x in r]), r"line 1: missing column"),
    ("zero-quaternion", lines(TRUTH, lambda r: [r[0], ",".join([*r[1].split(",")[:7], "0", "0", "0", "0",
                                                                 *r[1].split(",")[11:]]), *r[2:]]),
     r"line 2: zero quaternion"),
    ("nan", field(TRUTH, 4, 3, "nan"), r"line 4: column 'pz' is not a finite number"),
]:
    case(f"truth/{id}", nav("--truth", "{t}/truth.csv", "--position", "{k}/sim/position.csv"), pattern,
         files={"truth.csv": content})

# ---- 9. scenario TOML (simulate)
SCEN = "scenario.toml"
for id, old, new, pattern in [
    ("unknown-key", "seed = 11", "seed = 11\nseeds = 3", r"seeds: unknown key"),
    ("duration-zero", "duration = 0.2", "duration = 0.0", r"duration: "),
    ("duration-negative", "duration = 0.2", "duration = -1.0", r"duration: "),
    ("duration-nan", "duration = 0.2", "duration = nan", r"duration: "),
    ("duration-big-integer", "duration = 0.2", f"duration = {BIG}", r"duration: must be at most 1e\+100"),
    ("duration-disk", "duration = 0.2", "duration = 1e9", r"duration: 1e\+09 s at 500 Hz .* GiB free in "),
    ("duration-string", "duration = 0.2", 'duration = "0.2"', r"duration: "),
    ("rate-zero", "sample_rate = 500.0", "sample_rate = 0.0", r"sample_rate: "),
    ("rate-inf", "sample_rate = 500.0", "sample_rate = inf", r"sample_rate: "),
    ("unknown-array", 'array = "paper10"', 'array = "paper11"', r"unknown array 'paper11'"),
    ("seed-negative", "seed = 11", "seed = -1", r"seed: must be a non-negative integer"),
    ("seed-float", "seed = 11", "seed = 1.5", r"seed: "),
    ("attitude-not-unit", "attitude = [1.0, 0.0, 0.0, 0.0]", "attitude = [2.0, 0.0, 0.0, 0.0]",
     r"initial.attitude: quaternion is not unit length"),
    ("velocity-beyond", "velocity = [0.5, 0.0, 0.0]", "velocity = [2e5, 0.0, 0.0]",
     r"initial.velocity: beyond the physical limit"),
    ("gravity-beyond", "gravity = [0.0, 0.0, -9.81]", "gravity = [0.0, 0.0, -1e7]", r"gravity: beyond"),
    ("motion-type", 'type = "harmonic"', 'type = "teleport"', r"motion.type: "),
    ("noise-negative", "noise_density = 1e-5", "noise_density = -1e-5",
     r"errors.default.noise_density: cannot be negative$"),
    ("noise-1e308", "noise_density = 1e-5", "noise_density = 1e308", r"errors.default.noise_density: must be at"),
    ("duplicate-key", "seed = 11", "seed = 11\nseed = 12", r"invalid TOML"),
    ("aiding-rate-zero", "rate = 20.0\nsigma = 0.1", "rate = 0.0\nsigma = 0.1", r"aiding.position.rate: "),
    ("aiding-unknown-kind", "[aiding.position]", "[aiding.altitude]", r"aiding.altitude: "),
    ("fault-unknown-sensor", "seed = 11", 'seed = 11\n[[faults]]\nsensor = "m99"\nkind = "step"\nt = 0.1\nsize = 1.0',
     r"faults\[0\].sensor: "),
    ("fault-unknown-kind", "seed = 11", 'seed = 11\n[[faults]]\nsensor = "m2"\nkind = "melt"\nt = 0.1\nsize = 1.0',
     r"faults\[0\].kind: "),
]:
    case(f"scenario/{id}", sim("{t}/scenario.toml"), pattern, files={"scenario.toml": edit(SCEN, old, new)})
case("scenario/array-file-missing", sim("{t}/scenario.toml"), r"unknown array",
     files={"scenario.toml": edit(SCEN, 'array = "paper10"', 'array = "nowhere.toml"')})
case("scenario-accepted/bom-crlf", sim("{t}/scenario.toml"), r"wrote 101 samples", code=0,
     files={"scenario.toml": raw(SCEN, lambda b: BOM + b.replace(b"\n", b"\r\n"))})

# ---- 10. array TOML (geometry, navigate)
ARR = "array.toml"
for id, old, new, pattern in [
    ("unknown-key", 'name = "mine"', 'name = "mine"\nsize = 3', r"size: unknown key"),
    ("sensor-unknown-key", "axis = [1.0", "axiss = [1.0", r"sensor\[0\].axiss: unknown key"),
    ("duplicate-id", 'id = "m2"', 'id = "m1"', r"sensor\[1\].id: duplicate sensor id 'm1'"),
    ("zero-axis", "axis = [1.0, 0.0, 0.0]", "axis = [0.0, 0.0, 0.0]", r"sensor\[0\].axis: zero sensitive axis"),
    ("short-position", "position = [0.1, 0.0, 0.0]", "position = [0.1, 0.0]", r"sensor\[0\].position: "),
    ("position-1e308", "position = [0.1, 0.0, 0.0]", "position = [1e308, 0.0, 0.0]",
     r"sensor\[0\].position: must be at most 1e\+100"),
    ("axis-big-integer", "axis = [1.0, 0.0, 0.0]", f"axis = [{BIG}, 0.0, 0.0]", r"sensor\[0\].axis: must be at"),
    ("id-number", 'id = "m1"', "id = 1", r"sensor\[0\].id: "),
    ("no-sensors", "[[sensor]]", "[[sensors]]", r"sensors: unknown key"),
]:
    case(f"array/{id}", ("geometry", "{t}/array.toml"), pattern, files={"array.toml": edit(ARR, old, new)})
case("array/empty", ("geometry", "{t}/array.toml"), r"sensor: needs at least one \[\[sensor\]\] table",
     files={"array.toml": ""})
case("array/ids-do-not-match-the-log", nav(array="{t}/array.toml"), r"accel.csv: line 1: unknown sensor id",
     files={"array.toml": edit(ARR, 'id = "m1"', 'id = "x1"')})
case("array-accepted/geometry", ("geometry", "{k}/array.toml"), r"", code=0)
case("array-accepted/navigate", nav(array="{k}/array.toml"), r"writing", code=0)

# ---- 11. calibrate: table log and options
TABLE = "cal/table.csv"
for id, content, pattern in [
    ("missing-column", lines(TABLE, lambda r: [",".join(x.split(",")[:-4]) for x in r]), r"table.csv: line 1: "),
    ("non-unit", field(TABLE, 3, 1, "3"), r"table.csv: line 3: quaternion is not unit length"),
    ("nan", field(TABLE, 3, 5, "nan"), r"table.csv: line 3: column 'wx' is not a finite number"),
    ("other-times", lines(TABLE, lambda r: [r[0], *(",".join([f"{float(x.split(',')[0]) + 0.05:g}",
                                                              *x.split(",")[1:]]) for x in r[1:])]),
     r"table.csv: accel and table sample times do not match"),
    ("no-overlap", lines(TABLE, lambda r: [r[0], *(",".join([f"{float(x.split(',')[0]) + 1000:g}",
                                                             *x.split(",")[1:]]) for x in r[1:])]),
     r"do not overlap in time"),
]:
    case(f"table/{id}", cal(table="{t}/table.csv"), pattern, files={"table.csv": content})
for id, extra, pattern in [
    ("gravity-count", {"gravity": "0,-9.8"}, r"--gravity: must be 3 comma-separated numbers"),
    ("gravity-nan", {"gravity": "0,0,nan"}, r"--gravity: must be 3 comma-separated numbers"),
    ("gravity-text", {"gravity": "down"}, r"--gravity: must be 3 comma-separated numbers"),
    ("gravity-1e308", {"gravity": "0,0,1e308"}, r"--gravity: must be at most 1e\+100"),
    ("gravity-beyond", {"gravity": "0,0,1e7"}, r"--gravity: beyond the physical limit"),
]:
    case(f"calibrate/{id}", cal(**extra), pattern)
for id, extra, pattern in [
    ("budget-negative", ("--budget", "0.05,-1,0.003,0.001"), r"--budget: must be 4 comma-separated positive"),
    ("budget-count", ("--budget", "0.05"), r"--budget: must be 4 comma-separated positive"),
    ("budget-1e-320", ("--budget", "0.05,1e-320,0.003,0.001"), r"--budget: must be 0 or at least 1e-100"),
    ("estimate-unknown", ("--estimate", "bias,colour"), r"--estimate: "),
    ("estimate-empty", ("--estimate", ""), r"--estimate: "),
    ("d-zero", ("--d", "0"), D_REFUSED),
]:
    case(f"calibrate/{id}", cal(*extra), pattern)
case("calibrate/accel-gap", cal(accel="{t}/accel.csv"), r"accel.csv: line 101: a gap of 40.4 s after t = 19.6 s",
     files={"accel.csv": lines("cal/accel.csv", lambda r: [*r[:100], *r[301:]])})
case("calibrate-accepted/run", cal(), r"wrote \S+cal.json and \S+cal_report.png", code=0)

# ---- 12. schedule options
for id, extra, pattern in [
    ("rate-zero", ("--sample-rate", "0"), r"--sample-rate: "),
    ("rate-nan", ("--sample-rate", "nan"), r"--sample-rate: "),
    ("rate-inf", ("--sample-rate", "inf"), r"--sample-rate: "),
    ("rates-zero", ("--rates", "0"), r"--rates: must be comma-separated positive numbers"),
    ("rates-text", ("--rates", "fast"), r"--rates: must be comma-separated positive numbers"),
    ("rates-1e308", ("--rates", "1e308"), r"--rates: must be at most 1e\+100"),
    ("spin-short", ("--spin-time", "1"), r"--spin-time: must be at least 4 s"),
    ("static-negative", ("--static-time", "-1"), r"--static-time: "),
    ("noise-negative", ("--noise-density", "-1"), r"--noise-density: "),
    ("unknown-array", ("--array", "paper11"), r"unknown array 'paper11'"),
    ("d-nan", ("--d", "nan"), D_REFUSED),
]:
    case(f"schedule/{id}", sched("{t}/plan.toml", *extra), pattern)
case("schedule-accepted/write", sched("{t}/plan.toml"), r"", code=0)

# ---- 13. geometry and --d
for id, argv, pattern in [
    ("unknown", ("geometry", "paper11"), r"unknown array 'paper11'"),
    ("d-zero", ("geometry", "paper10", "--d", "0"), D_REFUSED),
    ("d-negative", ("geometry", "paper10", "--d", "-0.1"), D_REFUSED),
    ("d-nan", ("geometry", "paper10", "--d", "nan"), D_REFUSED),
    ("d-1e308", ("geometry", "paper10", "--d", "1e308"), D_REFUSED),
    ("d-1e-320", ("geometry", "paper10", "--d", "1e-320"), D_REFUSED),
    ("navigate-d-zero", nav("--d", "0"), D_REFUSED),
]:
    case(f"geometry/{id}", argv, pattern)

# ---- 14. output places
def _read_only(t: Path) -> None:
    (t / "ro").mkdir()
    (t / "ro").chmod(0o555)


def _file(t: Path) -> None:
    (t / "file").write_text("mine")


def _null(t: Path) -> None:
    os.mknod(t / "null", 0o666 | stat.S_IFCHR, os.makedev(1, 3))  # a /dev/null of our own: never the system's


def _out_loop(t: Path) -> None:
    os.symlink("loop", t / "loop")


def _blocked(name: str) -> Callable[[Path], None]:
    def setup(t: Path) -> None:
        (t / "out" / name).mkdir(parents=True)
    return setup


OUT_PROBLEMS = {  # kind → (out path, setup, what is wrong with a directory --out, with a file --out, as tester)
    "a-file": ("{t}/file", _file, "exists and is not a directory", None, False),
    "a-device": ("{t}/null", _null, "exists and is not a directory", "exists and is not a regular file", False),
    "too-long": ("{t}/" + TOO_LONG, None, "file name too long", "file name too long", False),
    "inside-a-file": ("{t}/file/x", _file, r"cannot create it: \S+/file is not a directory",
                      r"cannot create it: \S+/file is not a directory", False),
    "symlink-loop": ("{t}/loop", _out_loop, "exists and is not a directory", "exists and is not a regular file",
                     False),
    "proc": ("/proc/gfnav-out", None, r"cannot create files in /proc \(.*\)", r"cannot create files in /proc \(.*\)",
             False),
    "read-only-parent": ("{t}/ro/out", _read_only, r"cannot create files in \S+/ro \(permission denied\)",
                         r"cannot create files in \S+/ro \(permission denied\)", True),
    "read-only-missing-parents": ("{t}/ro/a/b/out", _read_only, r"cannot create files in \S+/ro \(permission denied\)",
                                  r"cannot create files in \S+/ro \(permission denied\)", True),
}
for kind, (out, setup, dir_problem, file_problem, user) in OUT_PROBLEMS.items():
    for command, argv in (("navigate", nav(out=out)), ("simulate", sim("{k}/scenario.toml", out=out)),
                          ("experiment", exp(out=out))):
        case(f"out/{command}/{kind}", argv, rf": --out: {dir_problem}$", setup=setup, user=user)
    file_out = out if kind in ("a-file", "a-device", "symlink-loop") else out + ".json"
    if file_problem is None:  # an existing file is replaced: documented
        case(f"out-accepted/schedule/{kind}", sched(file_out), r"", code=0, setup=setup, user=user)
        continue
    case(f"out/calibrate/{kind}", cal(out=file_out), rf": --out: {file_problem}$", setup=setup, user=user)
    case(f"out/schedule/{kind}", sched(file_out), rf": OUT: {file_problem}$", setup=setup, user=user)
case("out/calibrate/a-directory", cal(out="{t}"), r"--out: is a directory, not a file$")
case("out/schedule/a-directory", sched("{t}"), r"OUT: is a directory, not a file$")
case("out/calibrate/report-a-directory", cal(out="{t}/cal.json"),
     r"cal_report.png: --out \(its report beside it\): is a directory", setup=lambda t: (t / "cal_report.png").mkdir())
case("out/calibrate/record-a-directory", cal(out="{t}/cal.json"),
     r"cal_run.json: --out \(its run record beside it\): is a directory",
     setup=lambda t: (t / "cal_run.json").mkdir())
for name in ("openloop.csv", "run.json"):
    case(f"out/navigate/{name}-a-directory", nav(), rf"out: --out: \S+out/{name} exists and is not a regular file$",
         setup=_blocked(name))
case("out/simulate/accel.csv-a-directory", sim("{k}/scenario.toml"),
     r"out: --out: \S+out/accel.csv exists and is not a regular file$", setup=_blocked("accel.csv"))
case("out-accepted/navigate-missing-parents", nav(out="{t}/a/b/c/out"), r"writing", code=0)
case("out-accepted/navigate-existing-empty", nav(), r"writing", code=0, setup=lambda t: (t / "out").mkdir())
case("out-accepted/simulate-into-a-symlink", sim("{k}/scenario.toml", out="{t}/link"), r"wrote 101 samples", code=0,
     setup=lambda t: ((t / "real").mkdir(), os.symlink("real", t / "link")))
case("out-accepted/tester-writes-its-own-folder", nav(out="{t}/out"), r"writing", code=0, user=True)


# ---- 15. the commands for recorded logs: import, noise, calibrate --static, experiment --data
def _packets(count: int, imus: int = 8, start: int = 0) -> bytes:
    """``count`` valid OpenShoe packets (the data README's layout, written here independently of the importer)."""
    import struct

    out = bytearray(b"\x01\x02\x03\x04")
    for k in range(count):
        payload = struct.pack(">I", (start + k) * 1_024_000) + struct.pack(f">{6 * imus}h", *([0, 0, 2048] * 2 * imus))
        head = bytes([0xAA]) + struct.pack(">H", (start + k) % 65536) + bytes([len(payload)])
        out += head + payload + struct.pack(">H", sum(head + payload) % 65536)
    return bytes(out)


def imp(data="{t}/data.bin", out="{t}/out", board="mimu4444-corners", fmt="openshoe"):
    return ("import", fmt, data, "--board", board, "--out", out)


for id, argv, pattern, files in [
    ("junk", imp(), r"data.bin: no valid openshoe packet", {"data.bin": JUNK}),
    ("empty", imp(), r"data.bin: no valid openshoe packet", {"data.bin": b""}),
    ("cut-first-packet", imp(), r"data.bin: no valid openshoe packet", {"data.bin": _packets(1)[:60]}),
    ("missing", imp(data="{t}/none.bin"), r"none.bin: file not found", {}),
    ("a-directory", imp(data="{t}"), r"is a directory, not a file", {}),
    ("unknown-board", imp(board="mimu22"), r"invalid choice: 'mimu22'", {"data.bin": _packets(3)}),
    ("unknown-format", imp(fmt="csv"), r"invalid choice: 'csv'", {"data.bin": _packets(3)}),
    ("out-a-file", imp(out="{t}/data.bin"), r"--out: exists and is not a directory", {"data.bin": _packets(3)}),
]:
    case(f"import/{id}", argv, pattern, files=files)
case("import/a-device", imp(data="{t}/null"), r"null: .*not a regular file", setup=_null)
case("import-accepted/packets", imp(), r"imported 5 samples", code=0, files={"data.bin": _packets(5)})
case("import-accepted/junk-between", imp(), r"imported 6 samples", code=0,
     files={"data.bin": _packets(3) + JUNK[:50] + _packets(3, start=3)[4:]})


def noise(accel="{t}/accel.csv", out="{t}/out", *extra: str):
    return ("noise", "--accel", accel, "--out", out, *extra)


def _moving_log(rows: int) -> str:
    """An accel CSV of 3 sensors always moving, unevenly (random walks with steps of 1 m/s²): no rest.

    (A motion as even as noise — a steady rotation — would be taken for rest: gfnav.static_intervals.)"""
    import numpy as np

    y = np.cumsum(np.random.default_rng(3).normal(0.0, 1.0, (rows, 3)), axis=0)
    return "t,a,b,c\n" + "".join(f"{k / 100!r},{a!r},{b!r},{c!r}\n" for k, (a, b, c) in enumerate(y.tolist()))


for id, argv, pattern, files in [
    ("no-rest", noise(), r"accel.csv: no static interval found", {"accel.csv": _moving_log(2000)}),
    ("too-short", noise(), r"accel.csv: 3 samples: too few", {"accel.csv": "t,a\n0,1\n0.01,1\n0.02,1\n"}),
    ("text", noise(), r"accel.csv: line 3: not a number", {"accel.csv": "t,a\n0,1\n0.01,x\n"}),
    ("array-ids", noise("{k}/sim/accel.csv", "{t}/out", "--array", "triad12"), r"unknown sensor id", {}),
    ("out-a-file", noise(out="{t}/accel.csv"), r"--out: exists and is not a directory",
     {"accel.csv": _moving_log(100)}),
]:
    case(f"noise/{id}", argv, pattern, files=files)


def static(*extra: str, accel="{k}/sim/accel.csv", out="{t}/cal.json", g="9.80665"):
    return ("calibrate", "--static", "--array", "paper10", "--accel", accel, "--gravity-magnitude", g, "--out", out,
            *extra)


for id, argv, pattern in [
    ("with-table", (*static(), "--table", "{k}/cal/table.csv"), r"--table: not allowed with argument --static"),
    ("with-gravity", ("calibrate", "--static", "--array", "paper10", "--accel", "{k}/sim/accel.csv", "--gravity",
                      "0,0,-9.8", "--out", "{t}/cal.json"), r"--static goes with --gravity-magnitude"),
    ("g-text", static(g="heavy"), r"--gravity-magnitude: "),
    ("g-negative", static(g="-9.8"), r"--gravity-magnitude: "),
    ("g-huge", static(g="1e300"), r"--gravity-magnitude: "),
    ("position", static("--estimate", "bias,position"), r"position"),
    ("out-a-directory", static(out="{t}"), r"--out: is a directory, not a file$"),
]:
    case(f"calibrate-static/{id}", argv, pattern)
case("calibrate-static/no-rest", static(accel="{t}/accel.csv"), r"static",
     files={"accel.csv": lambda kit: "t," + ",".join(f"m{k}" for k in range(1, 11)) + "\n" + "".join(
         f"{i / 100!r}," + ",".join(str((i * k) % 17) for k in range(1, 11)) + "\n" for i in range(2000))})
case("experiment/data-for-a-simulated-one", exp("--data", "{t}"), r"^--data: experiment faults runs on simulated")
case("experiment/data-missing", exp("--data", "{t}/nowhere", name="mimu4444"),
     r"nowhere/exp_1/data.bin: file not found")


# ---------------------------------------------------------------- running a case

def _tree(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder`` (not following symbolic links): file bytes, or None for anything else."""
    tree = {}
    for path in sorted(folder.rglob("*")):
        try:
            regular = path.is_file() and not path.is_symlink()
            tree[str(path.relative_to(folder))] = path.read_bytes() if regular else None
        except OSError:  # an unreadable or special file
            tree[str(path.relative_to(folder))] = None
    return tree


def _run(argv: list[str], user: bool) -> int:
    if user:
        os.setegid(TESTER)
        os.seteuid(TESTER)
    try:
        return main(argv)
    except SystemExit as exc:  # argparse usage errors
        return exc.code
    finally:
        if user:
            os.seteuid(0)
            os.setegid(0)


def test_the_campaign_has_more_than_200_distinct_cases():
    assert len(CASES) > 200 and len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_hostile_case(c: Case, kit, base, capsys):
    if c.user and os.geteuid() != 0:
        pytest.skip("needs root to act as the user tester")
    t = base / c.id.replace("/", "_")
    t.mkdir()
    t.chmod(0o777)
    for name, content in c.files:
        data = content(kit) if callable(content) else content
        (t / name).write_bytes(data.encode() if isinstance(data, str) else data)
        (t / name).chmod(0o644)
    if c.setup is not None:
        c.setup(t)
    kit_before, before = _tree(kit), _tree(t)
    capsys.readouterr()
    code = _run([a.format(k=kit, t=t) for a in c.argv], c.user)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    assert code == c.code, err
    assert _tree(kit) == kit_before, "the shared inputs changed"
    assert not [p for p in t.rglob(".*gfnav*")], "a staging directory or lock was left"
    if code == 2:
        errors = [line for line in err.splitlines() if line.startswith("gfnav: error: ")]
        assert len(errors) == 1, err
        assert re.search(c.match, errors[0].removeprefix("gfnav: error: ")), errors[0]
        assert _tree(t) == before, "a refused run wrote something"
    else:
        assert re.search(c.match, err), err
        for record in t.rglob(io.RUN_MANIFEST):
            files = json.loads(record.read_text())["files"]
            assert sorted(p.name for p in record.parent.iterdir()) == sorted([*files, io.RUN_MANIFEST])
    shutil.rmtree(t, ignore_errors=True)
