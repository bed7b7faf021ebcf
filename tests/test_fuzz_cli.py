"""Fuzzing of the command-line entry points on mutated valid files (:mod:`gfnav.experiments.cli_fuzz`), small and
derandomised: every target (a command and the input it reads) gets a few mutated files, each run must end with
exit 0, 2 or 3, one ``gfnav: error:`` line for 2, no traceback, nothing in ``--out`` after a refusal and exactly
the files its ``run.json`` lists after a success.  The longer variant: ``python -m gfnav.experiments.cli_fuzz``."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest

from gfnav.experiments.cli_fuzz import TARGETS, campaign, make_kit, mutated, stub_figures


@pytest.fixture(scope="module")
def kit():
    folder = Path(tempfile.mkdtemp(prefix="gfnav-fuzz-cli-"))
    with stub_figures():
        yield make_kit(folder / "kit"), folder
    shutil.rmtree(folder, ignore_errors=True)


def test_mutations_do_what_they_say():
    text = b"t,a\n0,1.5\n1,2e3\n"
    assert mutated(text, [("number", 0.99, b"nan")]) == b"t,a\n0,1.5\n1,nan\n"
    assert mutated(text, [("drop line", 0.0, b"")]) == b"0,1.5\n1,2e3\n"
    assert mutated(text, [("repeat line", 0.3, b"")]) == b"t,a\n0,1.5\n0,1.5\n1,2e3\n"
    assert mutated(text, [("swap lines", 0.3, b"")]) == b"t,a\n1,2e3\n0,1.5\n"
    assert mutated(text, [("cut", 0.5, b""), ("insert", 0.0, b"\xef\xbb\xbf")]) == b"\xef\xbb\xbft,a\n0,1."


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_mutated_inputs_end_as_the_contract_says(kit, target):
    examples = 2 if target.startswith("calibrate") else 4  # a calibration that still runs takes 0.5 s
    counts = campaign(*kit, [target], examples=examples)
    assert sum(counts.values()) == examples
