"""Validation refuses out-of-range values before anything is sent, naming parameter, value and limit."""

from __future__ import annotations

import pytest

from mavcal.errors import ParamError
from mavcal.params.validate import validate


@pytest.mark.parametrize(
    ("flavour", "values", "message"),
    [
        ("ardupilot", {"INS_ACCSCAL_X": 1.25}, "INS_ACCSCAL_X=1.25 is outside 0.8..1.2"),
        ("ardupilot", {"INS_ACC2OFFS_Z": -4.0}, "INS_ACC2OFFS_Z=-4 is outside -3.5..3.5"),
        ("ardupilot", {"AHRS_ORIENTATION": 100}, "AHRS_ORIENTATION=100 is outside 0..43, 101 or 102"),
        ("ardupilot", {"COMPASS_SCALE2": 1.6}, "COMPASS_SCALE2=1.6 is outside 0 or 0.667..1.5"),
        ("ardupilot", {"INS_ACCOFFS_X": 0.0, "INS_ACCOFFS_Y": 0.0, "INS_ACCOFFS_Z": 0.0}, "3D Accel calibration"),
        ("ardupilot", {"COMPASS_OFS_X": 1500.0, "COMPASS_OFS_Y": 1500.0}, "above COMPASS_OFFS_MAX=1800"),
        ("ardupilot", {"INS_GYROFFS_X": float("nan")}, "INS_GYROFFS_X=nan is not a finite float32"),
        ("ardupilot", {"NOT_A_PARAM": 1.0}, "NOT_A_PARAM does not exist on this vehicle"),
        ("px4", {"CAL_ACC0_XSCALE": 3.5}, "CAL_ACC0_XSCALE=3.5 is outside 0.1..3.0"),
        ("px4", {"CAL_MAG1_YSCALE": 0.0}, "CAL_MAG1_YSCALE=0 is outside 0.1..3.0"),
        ("px4", {"SENS_BOARD_ROT": 41}, "SENS_BOARD_ROT=41 is outside -1..40"),
        ("px4", {"CAL_MAG0_ROT": 100.5}, "CAL_MAG0_ROT=100.5 is outside -1..40 or 100"),
        ("px4", {"CAL_ACC0_XOFF": 1e39}, "is not a finite float32"),
        ("px4", {"CAL_ACC0_XOFF": "0.1"}, "CAL_ACC0_XOFF='0.1' is not a number"),
        ("px4", {"CAL_ACC3_XOFF": 0.1, "CAL_ACC3_ID": 0}, "CAL_ACC3_ID=0: PX4 ignores this calibration slot"),
    ],
)
def test_violations_are_refused_by_name_value_and_limit(flavour, values, message, ap_params, px4_params):
    current = ap_params if flavour == "ardupilot" else px4_params
    with pytest.raises(ParamError) as err:
        validate(flavour, values, current | {n: 0.0 for n in values if n != "NOT_A_PARAM"})
    assert message in str(err.value) and "before sending anything" in str(err.value)


def test_good_values_pass(ap_params, px4_params):
    validate("ardupilot", {"INS_ACCSCAL_X": 1.1, "INS_ACCOFFS_X": 0.2, "COMPASS_OFS_X": -300.0}, ap_params)
    validate("px4", {"CAL_ACC0_XSCALE": 1.1, "SENS_BOARD_ROT": 6, "CAL_MAG1_ROT": 100}, px4_params)
