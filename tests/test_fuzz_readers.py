"""Property-based fuzzing of every file reader (hypothesis): a valid file, mutated at random — bytes replaced,
inserted or removed, the file cut short — is either read or refused with an ``InputError``; never another
exception.  Bounded (a few dozen derandomised examples per reader) so the suite stays fast."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gfnav import io
from gfnav.calibration.calfile import array_identity, read_calibration
from gfnav.calibration.schedule import read_table_csv
from gfnav.exceptions import InputError
from gfnav.experiments.cli_fuzz import mutated
from gfnav.filter.config import load_filter_config
from gfnav.geometry import builtin_array
from gfnav.simulation import read_scenario

ARRAY = builtin_array("paper10", 0.1)
ROWS = [[0.001 * k, *np.round(np.linspace(-9.8, 9.8, 10) + 0.01 * k, 6)] for k in range(5)]
VALID = {
    "accel.csv": "t," + ",".join(ARRAY.ids) + "\n" + "".join(",".join(map(str, r)) + "\n" for r in ROWS),
    "truth.csv": ",".join(io.TRAJECTORY_COLUMNS) + "\n"
                 + "".join(f"{0.001 * k},0,0,0,0,0,0,1,0,0,0,0,0,0\n" for k in range(4)),
    "pos.csv": "t,px,py,pz,sigma\n1.0,0.5,0.0,-1.0,1.0\n2.0,0.6,0.1,-1.0,1.0\n",
    "zupt.csv": "t_start,t_end\n0.0,1.0\n2.0,3.0\n",
    "table.csv": "t,qw,qx,qy,qz,wx,wy,wz\n0.0,1,0,0,0,0,0,0\n0.02,1,0,0,0,0,0,0.1\n0.04,1,0,0,0,0,0,0.2\n",
    "init.toml": "position = [0.0, 0.0, 0.0]\nvelocity = [0.0, 0.0, 0.0]\nattitude = [1.0, 0.0, 0.0, 0.0]\n"
                 "gravity = [0.0, 0.0, 9.80665]\nangular_rate = [0.1, 0.0, 0.0]\nt0 = 0.0\n",
    "array.toml": 'name = "two"\n[[sensor]]\nid = "a"\nposition = [0.1, 0.0, 0.0]\naxis = [1.0, 0.0, 0.0]\n'
                  '[[sensor]]\nid = "b"\nposition = [0.0, 0.1, 0.0]\naxis = [0.0, 1.0, 0.0]\n',
    "filter.toml": "[sensors]\nnoise_density = 5e-4\nbias_sigma = 0.02\n[aiding]\ngate_probability = 0.999\n",
    "scenario.toml": 'duration = 0.05\nsample_rate = 100.0\ngravity = [0.0, 0.0, 9.80665]\narray = "paper10"\n'
                     '[motion]\ntype = "constant"\nspecific_force = [0.0, 0.0, -9.80665]\n'
                     'angular_rate = [0.0, 0.0, 0.1]\n[errors.random]\nbias = 0.01\nseed = 1\n'
                     '[[faults]]\nsensor = "m2"\nkind = "step"\nt = 0.02\nsize = 0.1\n',
    "cal.json": json.dumps({**array_identity(ARRAY), "sensors": {
        sid: {"bias": 0.01, "bias_sigma": 0.001, "scale": 0.0, "scale_sigma": 1e-4, "axis": axis.tolist(),
              "axis_sigma": 1e-4} for sid, axis in zip(ARRAY.ids, ARRAY.axes)}}),
}
READERS = {
    "accel.csv": lambda p: io.read_accel_csv(p, ARRAY),
    "truth.csv": io.read_trajectory_csv,
    "pos.csv": lambda p: io.read_aiding_csv(p, "position", 1.0),
    "zupt.csv": io.read_zupt_csv,
    "table.csv": read_table_csv,
    "init.toml": io.read_init_toml,
    "array.toml": lambda p: io.load_array(str(p)),
    "filter.toml": lambda p: load_filter_config(str(p)),
    "scenario.toml": lambda p: read_scenario(str(p)),
    "cal.json": lambda p: read_calibration(p, ARRAY),
}

#: One mutation: (kind, position as a fraction of the file, bytes) — replace, insert, delete or cut.
MUTATION = st.tuples(st.sampled_from(["replace", "insert", "delete", "cut"]), st.floats(0.0, 1.0),
                     st.binary(min_size=1, max_size=6) | st.sampled_from([b"-", b"1e309", b"nan", b"\x00", b",",
                                                                         b"\n", b"=", b"[", b"9" * 400]))


def test_the_valid_files_are_read(tmp_path):
    for name, text in VALID.items():
        (tmp_path / name).write_text(text)
        READERS[name](tmp_path / name)


@pytest.mark.parametrize("name", sorted(VALID))
def test_a_mutated_file_is_read_or_refused_in_one_line(name, tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")

    @settings(max_examples=40, derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(MUTATION, min_size=1, max_size=3))
    def check(mutations):
        path = Path(folder) / name
        path.write_bytes(mutated(VALID[name].encode(), mutations))
        try:
            READERS[name](path)
        except InputError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc), str(exc)

    check()


def test_a_mutated_openshoe_log_is_imported_or_refused_in_one_line(tmp_path_factory, capsys):
    """The importer on mutated packet streams: exit 0 with the bad packets counted (never more samples than valid
    packets went in), or exit 2 with one line when no packet survives; never another exception."""
    from test_import import packet

    from gfnav.cli import main

    folder = tmp_path_factory.mktemp("openshoe")
    rng = np.random.default_rng(1)
    valid = b"\x00\x01\x02\x03" + b"".join(packet(k, 1_024_000 * k, rng.integers(-3000, 3000, 48)) for k in range(12))

    @settings(max_examples=40, derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(MUTATION, min_size=1, max_size=4))
    def check(mutations):
        data, out = folder / "data.bin", folder / "out"
        data.write_bytes(mutated(valid, mutations))
        capsys.readouterr()
        code = main(["import", "openshoe", str(data), "--board", "mimu4444-corners", "--out", str(out)])
        err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("gfnav: error:")]
        assert code in (0, 2)
        if code == 2:
            assert len(err) == 1 and "no valid openshoe packet" in err[0], err
        else:
            report = json.loads((out / "import.json").read_text())
            assert 1 <= report["samples"] <= 12

    check()
