"""Fuzzing of the command-line entry points on mutated valid files (issue 11).

A kit of valid inputs (:func:`make_kit`: a 0.2 s simulated paper10 log with fixes, a 102 s calibration log at 5 Hz,
ZUPT, filter, cal.json and array files) is mutated — bytes replaced, inserted or removed, a line dropped, repeated or
cut short, a field or a number replaced by an extreme (``1e308``, ``nan``, ``-0``, 400 digits, text) — and one
command reads it, run in this process by ``gfnav.cli.main``.  Each run must end with exit 0, 2 or 3; with 2 exactly
one ``gfnav: error:`` line; never a traceback (any other exception fails the campaign); nothing left in ``--out`` by
a refused run, and after a run that succeeded exactly the files its ``run.json`` lists; no staging directory or lock
left.  The figures are stubbed (:func:`stub_figures`): drawing them takes seconds and does not depend on the inputs.

``python -m gfnav.experiments.cli_fuzz [--examples N] [--seed S]`` runs N examples per target (hypothesis, seeded)
and prints how many ran and their exit codes; ``tests/test_fuzz_cli.py`` runs a small derandomised version.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io as text_io
import json
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gfnav.cli import main

#: A 0.2 s scenario at 500 Hz (101 samples) of paper10 under harmonic motion (also the tests' scenario).
BASE_SCENARIO = """duration = 0.2
sample_rate = 500.0
gravity = [0.0, 0.0, -9.81]
array = "paper10"
seed = 11

[initial]
position = [1.0, 2.0, 3.0]
velocity = [0.5, 0.0, 0.0]
attitude = [1.0, 0.0, 0.0, 0.0]

[motion]
type = "harmonic"

[motion.rate]
constant = [1.0, 2.0, 0.3]
amplitude = [0.0, 0.0, 2.0]
frequency = [0.0, 0.0, 0.2]

[motion.specific_force]
constant = [5.0, 1.0, 9.81]

[errors.default]
bias = 0.002
noise_density = 1e-5
"""
#: The kit's scenario: :data:`BASE_SCENARIO` with fixes of every kind at 20 Hz.
SCENARIO = BASE_SCENARIO + "".join(f"\n[aiding.{kind}]\nrate = 20.0\nsigma = {sigma}\n"
                                   for kind, sigma in (("position", 0.1), ("velocity", 0.01), ("attitude", 0.01)))

#: Fuzz targets: name → (the kit file mutated, the command line with ``{f}`` the mutated file and ``{o}`` --out).
TARGETS = {
    "navigate accel": ("sim/accel.csv", ("navigate", "--array", "paper10", "--accel", "{f}", "--init",
                                         "{k}/sim/init.toml", "--out", "{o}")),
    "navigate init": ("sim/init.toml", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv", "--init",
                                        "{f}", "--out", "{o}")),
    "navigate position": ("sim/position.csv", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv",
                                               "--init", "{k}/sim/init.toml", "--position", "{f}", "--out", "{o}")),
    "navigate velocity": ("sim/velocity.csv", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv",
                                               "--init", "{k}/sim/init.toml", "--velocity", "{f}", "--out", "{o}")),
    "navigate attitude": ("sim/attitude.csv", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv",
                                               "--init", "{k}/sim/init.toml", "--attitude", "{f}", "--out", "{o}")),
    "navigate zupt": ("zupt.csv", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv", "--init",
                                   "{k}/sim/init.toml", "--zupt", "{f}", "--out", "{o}")),
    "navigate filter": ("filter.toml", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv", "--init",
                                        "{k}/sim/init.toml", "--filter", "{f}", "--position",
                                        "{k}/sim/position.csv", "--out", "{o}")),
    "navigate calibration": ("cal.json", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv",
                                          "--init", "{k}/sim/init.toml", "--calibration", "{f}", "--out", "{o}")),
    "navigate truth": ("sim/truth.csv", ("navigate", "--array", "paper10", "--accel", "{k}/sim/accel.csv", "--init",
                                         "{k}/sim/init.toml", "--truth", "{f}", "--zupt", "{k}/zupt.csv",
                                         "--out", "{o}")),
    "navigate array": ("array.toml", ("navigate", "--array", "{f}", "--accel", "{k}/sim/accel.csv", "--init",
                                      "{k}/sim/init.toml", "--out", "{o}")),
    "simulate scenario": ("scenario.toml", ("simulate", "{f}", "--out", "{o}")),
    "calibrate accel": ("cal/accel.csv", ("calibrate", "--array", "paper10", "--accel", "{f}", "--table",
                                          "{k}/cal/table.csv", "--gravity", "0,0,-9.80665", "--out", "{o}/cal.json")),
    "calibrate table": ("cal/table.csv", ("calibrate", "--array", "paper10", "--accel", "{k}/cal/accel.csv",
                                          "--table", "{f}", "--gravity", "0,0,-9.80665", "--out", "{o}/cal.json")),
    "geometry array": ("array.toml", ("geometry", "{f}")),
}


def make_kit(folder: Path) -> Path:
    """Write the valid inputs into ``folder`` (created): scenario.toml and its simulation sim/, plan.toml and its
    simulation cal/ (a calibration log), zupt.csv, filter.toml, cal.json (paper10, zero errors) and array.toml
    (paper10 as an array TOML, named "mine").  Files 0644, folders 0755 (readable by every user)."""
    from gfnav.calibration.calfile import Calibration, write_calibration
    from gfnav.geometry import builtin_array

    folder.mkdir(parents=True, exist_ok=True)
    with contextlib.redirect_stderr(text_io.StringIO()), contextlib.redirect_stdout(text_io.StringIO()):
        (folder / "scenario.toml").write_text(SCENARIO)
        assert main(["simulate", str(folder / "scenario.toml"), "--out", str(folder / "sim")]) == 0
        assert main(["schedule", str(folder / "plan.toml"), "--sample-rate", "5", "--static-time", "2",
                     "--spin-time", "5"]) == 0
        assert main(["simulate", str(folder / "plan.toml"), "--out", str(folder / "cal")]) == 0
    (folder / "zupt.csv").write_text("t_start,t_end\n0.05,0.1\n")
    (folder / "filter.toml").write_text("[sensors]\nnoise_density = 1e-5\n[aiding]\ngate_probability = 0.999\n")
    array = builtin_array("paper10", 0.1)
    zero, sigma = np.zeros(array.n), np.full(array.n, 1e-3)
    write_calibration(folder / "cal.json", Calibration(array.ids, zero + 0.001, sigma, zero, sigma, array.axes,
                                                       sigma), array)
    (folder / "array.toml").write_text('name = "mine"\n' + "".join(
        f'[[sensor]]\nid = "{sid}"\nposition = {list(map(float, p))}\naxis = {list(map(float, a))}\n'
        for sid, p, a in zip(array.ids, array.positions, array.axes)))
    folder.chmod(0o755)
    for path in folder.rglob("*"):
        path.chmod(0o755 if path.is_dir() else 0o644)
    return folder


@contextlib.contextmanager
def stub_figures() -> Iterator[None]:
    """The figures of ``navigate`` and ``calibrate`` written as stub files while the block runs."""
    from gfnav.calibration import report
    from gfnav.plots import filter as filter_plots

    def stub(path, *_args, **_kwargs) -> None:
        Path(path).write_bytes(b"figure")

    saved = {name: getattr(filter_plots, name) for name in ("plot_tracks", "plot_sensor_errors", "plot_errors")}
    saved_report = report.plot_report
    try:
        for name in saved:
            setattr(filter_plots, name, stub)
        report.plot_report = lambda _result, path: stub(path)
        yield
    finally:
        for name, function in saved.items():
            setattr(filter_plots, name, function)
        report.plot_report = saved_report


EXTREMES = ("1e308", "-1e308", "nan", "inf", "-0", "0", "1e-320", "9" * 400, "abc", "", "#1", "1_0", '"x"', "[]",
            "true", "0x1p3")


def mutation_strategy():
    """One mutation (hypothesis): a tuple (kind, position in [0, 1], bytes or text)."""
    from hypothesis import strategies as st

    where = st.floats(0.0, 1.0)
    chunk = st.binary(min_size=1, max_size=6) | st.sampled_from([b"\x00", b",", b"\n", b"\r\n", b"=", b"[", b"]",
                                                                 b"\xef\xbb\xbf", b"\xff"])
    return st.one_of(st.tuples(st.sampled_from(["replace", "insert", "delete", "cut"]), where, chunk),
                     st.tuples(st.sampled_from(["drop line", "repeat line", "swap lines"]), where, st.just(b"")),
                     st.tuples(st.just("number"), where, st.sampled_from(EXTREMES).map(str.encode)))


_NUMBER = re.compile(rb"-?\d+(\.\d*)?([eE][-+]?\d+)?")


def mutated(data: bytes, mutations: list) -> bytes:
    """``data`` with each mutation applied in turn (see :func:`mutation_strategy`): bytes replaced, inserted or
    removed (as many as the chunk has), the data cut, a line dropped, repeated or swapped with the next, a number
    replaced."""
    for kind, where, chunk in mutations:
        i = int(where * len(data))
        if kind == "replace":
            data = data[:i] + chunk + data[i + len(chunk):]
        elif kind == "insert":
            data = data[:i] + chunk + data[i:]
        elif kind == "delete":
            data = data[:i] + data[i + len(chunk):]
        elif kind == "cut":
            data = data[:i]
        elif kind == "number":
            numbers = list(_NUMBER.finditer(data))
            if numbers:
                m = numbers[min(int(where * len(numbers)), len(numbers) - 1)]
                data = data[:m.start()] + chunk + data[m.end():]
        else:
            rows = data.split(b"\n")
            k = min(int(where * len(rows)), len(rows) - 1)
            if kind == "drop line":
                del rows[k]
            elif kind == "repeat line":
                rows.insert(k, rows[k])
            elif k + 1 < len(rows):
                rows[k], rows[k + 1] = rows[k + 1], rows[k]
            data = b"\n".join(rows)
    return data


def check_run(kit: Path, work: Path, target: str, data: bytes) -> int:
    """Run ``target`` on the mutated file ``data`` (in a fresh folder under ``work``) and check the outcome (see
    module doc; AssertionError when it does not hold).  The exit code."""
    name, template = TARGETS[target]
    case = Path(tempfile.mkdtemp(dir=work))
    path, out = case / Path(name).name, case / "out"
    path.write_bytes(data)
    argv = [a.format(k=kit, f=path, o=out) for a in template]
    err = text_io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(text_io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    text = err.getvalue()
    assert "Traceback" not in text, text
    assert code in (0, 2, 3), (code, text)
    leftovers = [p.name for p in case.rglob("*") if ".gfnav" in p.name]
    assert not leftovers, leftovers
    if code == 2:
        errors = [line for line in text.splitlines() if line.startswith("gfnav: error: ")]
        assert len(errors) == 1, text
        assert not out.exists(), "a refused run wrote into --out"
    elif out.exists():
        for record in out.glob("*run.json"):
            files = json.loads(record.read_text())["files"]
            assert all((out / f).is_file() for f in files), files
        listed = {f for r in out.glob("*run.json") for f in json.loads(r.read_text())["files"]}
        assert {p.name for p in out.iterdir()} == listed | {r.name for r in out.glob("*run.json")}
    shutil.rmtree(case)
    return code


def campaign(kit: Path, work: Path, targets: list[str], examples: int, derandomize: bool = True,
             seed: int | None = None) -> collections.Counter:
    """Fuzz every target with ``examples`` hypothesis examples; the count of exit codes per target."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hypothesis_seed
    from hypothesis import strategies as st

    counts: collections.Counter = collections.Counter()

    def fuzzer(target: str):
        original = (kit / TARGETS[target][0]).read_bytes()

        @settings(max_examples=examples, derandomize=derandomize, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(st.lists(mutation_strategy(), min_size=1, max_size=3))
        def fuzz(mutations):
            counts[(target, check_run(kit, work, target, mutated(original, mutations)))] += 1

        return fuzz if seed is None else hypothesis_seed(seed)(fuzz)

    for target in targets:
        fuzzer(target)()
    return counts


def run_main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--examples", type=int, default=300, help="examples per target (default 300)")
    p.add_argument("--seed", type=int, default=0, help="hypothesis seed (default 0)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gfnav-cli-fuzz-") as tmp, stub_figures():
        kit = make_kit(Path(tmp) / "kit")
        counts = campaign(kit, Path(tmp), sorted(TARGETS), args.examples, derandomize=False, seed=args.seed)
    for target in sorted(TARGETS):
        codes = {code: n for (t, code), n in sorted(counts.items()) if t == target}
        print(f"{target:22s} " + ", ".join(f"exit {code}: {n}" for code, n in codes.items()))
    print(f"{sum(counts.values())} runs, every outcome as the contract says")


if __name__ == "__main__":
    run_main()
