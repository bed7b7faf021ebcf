"""The paper's section-6 reproduction: results.json contract and analytical/numerical agreement."""

import json

import numpy as np
import pytest

from gfnav.experiments import paper_section6
from gfnav.motion import rotation_integrals


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("ps6")
    paper_section6.run(out)
    return out, json.loads((out / "results.json").read_text())


def test_results_file_contract(results):
    out, data = results
    assert data["paper"] == {"analytical": [-0.45, -2.04, -2.98], "simulated": [-0.5, -2, -3]}
    assert set(data["cases"]) >= {"equal_bias", "distinct_bias", "misalignment", "combined"}
    for case in data["cases"].values():
        assert len(case["analytical"]) == 3 and len(case["numerical"]) == 3
    for name in ["euler_angles", "position", "position_error_equal_bias", "position_error_combined"]:
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert not list(out.glob("*.part"))


def test_analytical_and_numerical_agree_within_five_percent(results):
    _, data = results
    for name, case in data["cases"].items():
        a, n = np.array(case["analytical"]), np.array(case["numerical"])
        assert np.all(np.abs(n - a) <= 0.05 * np.abs(a)), name


def test_equal_bias_case_is_the_rotated_double_integral_of_the_bias(results):
    # Equal biases give δf = b on every body axis and no rate error (the paper's statement), so the
    # position error is the closed-form double integral of the rotating constant error.
    _, data = results
    np.testing.assert_allclose(data["cases"]["equal_bias"]["delta_f"], [1.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(data["cases"]["equal_bias"]["delta_w"], [0.0, 0.0, 0.0], atol=1e-12)
    _, _, second = rotation_integrals(np.array([1.0, 2.0, 3.0]), np.array([10.0]))
    numerical = data["cases"]["equal_bias"]["numerical"]
    np.testing.assert_allclose(numerical, second[0] @ np.ones(3), rtol=1e-5)
    # The same figure derived independently in paper-notes.md §8: b·(20.7, 44.3, 63.6) m.
    np.testing.assert_allclose(numerical, [20.7, 44.3, 63.6], atol=0.05)


def test_the_printed_table_has_nine_number_cells_a_row_with_the_papers_where_it_gives_them(results, capsys):
    """The paper gives analytical and simulated (Fig. 14) errors, no first-order ones: dashes stand there."""
    _, data = results
    capsys.readouterr()
    paper_section6._print_table(data)
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == ["case", *data["cases"], "paper"]
    rows = {line.split()[0]: line.split()[1:] for line in lines[1:]}
    assert all(len(cells) == 9 for cells in rows.values())
    assert rows["paper"] == ["-0.450", "-2.040", "-2.980", "-0.500", "-2.000", "-3.000", "—", "—", "—"]
    combined = data["cases"]["combined"]
    assert rows["combined"] == [f"{v:.3f}" for k in ("analytical", "numerical", "first_order") for v in combined[k]]
    widths = {len(line) for line in lines}
    assert len(widths) == 1  # every cell under its heading: the rows as wide as the heading line
