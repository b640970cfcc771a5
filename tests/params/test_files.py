"""Parameter files: float32-exact round trips, pymavlink can load ours, malformed files are refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavparm

from mavcal.errors import InputError
from mavcal.params import files

VALUES = {
    "INS_GYROFFS_X": 1.234567e-5,
    "COMPASS_ODI_X": -0.0012345678,
    "INS_ACCSCAL_Y": 1.0012345,
    "INS_ACC_ID": 2753028,
}
TYPES = {"INS_GYROFFS_X": 9, "COMPASS_ODI_X": 9, "INS_ACCSCAL_Y": 9, "INS_ACC_ID": 6}


@pytest.mark.parametrize("suffix", [".param", ".parm", ".params", ".json"])
def test_every_format_round_trips_float32_exactly(tmp_path, suffix):
    path = files.write(tmp_path / f"cal{suffix}", VALUES, types=TYPES)
    back = files.read(path)
    assert back.values == {n: float(np.float32(v)) if TYPES[n] == 9 else v for n, v in VALUES.items()}
    assert back.values["INS_GYROFFS_X"] != round(VALUES["INS_GYROFFS_X"], 6)  # not six decimals
    if suffix in (".params", ".json"):
        assert back.types == TYPES


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_any_float32_value_round_trips(value):
    text = files.dumps({"X": value}, "mission_planner")
    assert files.loads(text, "mission_planner").values["X"] == float(np.float32(value))


def test_large_int32_device_ids_stay_exact(tmp_path):
    path = files.write(tmp_path / "px4.params", {"CAL_ACC0_ID": 2**31 - 5}, types={"CAL_ACC0_ID": 6})
    assert files.read(path).values["CAL_ACC0_ID"] == 2**31 - 5
    assert "\tCAL_ACC0_ID\t2147483643\t6" in path.read_text()


@pytest.mark.parametrize("suffix", [".param", ".parm"])
def test_pymavlink_loads_the_ardupilot_files(tmp_path, suffix):
    path = files.write(tmp_path / f"cal{suffix}", VALUES)
    loaded = mavparm.MAVParmDict()
    assert loaded.load(str(path))
    for name, value in VALUES.items():
        assert np.float32(loaded[name]) == np.float32(value)


def test_qgc_file_has_the_documented_layout(tmp_path):
    text = files.write(tmp_path / "a.params", {"CAL_ACC0_XOFF": 0.15}, sysid=3, compid=1).read_text()
    assert "# Vehicle-Id Component-Id Name Value Type" in text
    assert text.splitlines()[-1] == "3\t1\tCAL_ACC0_XOFF\t0.15\t9"


@pytest.mark.parametrize(
    ("fmt", "text", "where"),
    [
        ("mission_planner", "# header\nINS_ACCOFFS_X,0.1\nINS_ACCOFFS_Y\n", ":3: expected NAME,VALUE"),
        ("mission_planner", "INS_ACCOFFS_X,abc\n", ":1: value 'abc' of INS_ACCOFFS_X is not a number"),
        ("mavproxy", "\nA_NAME_FAR_TOO_LONG_FOR_MAVLINK 1\n", ":2: 'A_NAME_FAR_TOO_LONG_FOR_MAVLINK' is not"),
        ("mavproxy", "X 1\nX 2\n", ":2: X is given twice"),
        ("mavproxy", "X nan\n", ":1: value 'nan' of X is not finite"),
        ("qgc", "1\t1\tX\t1.5\t6\n", ":1: value 1.5 of X does not fit its integer type 6"),
        ("qgc", "1\t1\tX\t1.5\n", ":1: expected 5 tab-separated fields"),
        ("qgc", "1\t1\tX\t1.5\t42\n", ":1: type 42 of X is not a MAV_PARAM_TYPE"),
        ("json", '{"params": {\n "X": 1,\n "Y": "a"}}', ":3: value of Y is not a number"),
        ("json", '{"params": [', ":1: not JSON"),
    ],
)
def test_malformed_files_are_refused_with_the_line_number(fmt, text, where):
    with pytest.raises(InputError) as err:
        files.loads(text, fmt, "f")
    assert f"f{where}" in str(err.value)


def test_unknown_suffix_and_missing_file_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="format"):
        files.read(tmp_path / "x.txt")
    with pytest.raises(InputError, match="cannot read"):
        files.read(tmp_path / "missing.param")
    with pytest.raises(InputError, match="cannot write"):
        files.write(tmp_path / "no" / "such" / "dir.param", {"A": 1.0})


def test_diff_compares_stored_values():
    a = {"A": 0.1, "B": 1.0, "C": 2.0}
    b = {"A": float(np.float32(0.1)), "B": 1.5, "D": 3.0}
    assert [(c.name, c.before, c.after) for c in files.diff(a, b)] == [
        ("B", 1.0, 1.5),
        ("C", 2.0, None),
        ("D", None, 3.0),
    ]


def test_cli_diff_and_export(tmp_path, capsys):
    from mavcal.cli import main

    a = files.write(tmp_path / "a.param", {"INS_ACCOFFS_X": 0.1, "INS_ACCSCAL_X": 1.01})
    b = files.write(tmp_path / "b.params", {"INS_ACCOFFS_X": 0.1, "INS_ACCSCAL_X": 1.02, "X": 3.0})
    assert main(["params", "diff", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "INS_ACCSCAL_X" in out and "1.01 -> 1.02" in out and "2 parameters differ" in out
    assert main(["params", "export", str(b), str(tmp_path / "c.json")]) == 0
    assert files.read(tmp_path / "c.json").values == files.read(b).values
    (tmp_path / "bad.param").write_text("A,1\nB\n")
    assert main(["params", "diff", str(tmp_path / "bad.param"), str(a)]) == 2
    assert "bad.param:2: expected NAME,VALUE" in capsys.readouterr().err
