"""Refuse a parameter set before anything is sent: ranges, sanity limits and pre-arm traps.

Every violation names the parameter, the value and the limit (autopilot_facts.md §1.3-1.5, §2.1-2.3,
§4.2). The ranges are the firmware's documented ones; where the firmware enforces nothing
(ArduPilot uses INS_ACCSCAL as stored) the documented range is the sanity limit.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np

from mavcal.errors import ParamError
from mavcal.params import ardupilot, px4
from mavcal.params.rotations import ARDUPILOT_ENUM
from mavcal.params.values import Params, f32

FLOAT32_MAX = float(np.finfo(np.float32).max)
Rule = tuple[str, Callable[[float], bool], str]  # (name pattern, accepts value, the limit in words)

_AP_ROTATIONS = set(ARDUPILOT_ENUM) | set(ardupilot.CUSTOM_ROTATIONS)


def _between(lo: float, hi: float) -> Callable[[float], bool]:
    return lambda v: lo <= v <= hi


def _one_of(*allowed: float) -> Callable[[float], bool]:
    return lambda v: v in allowed


ARDUPILOT_RULES: list[Rule] = [
    (r"INS_ACC\d?SCAL_[XYZ]", _between(0.8, 1.2), "0.8..1.2 (documented range; onboard cal accepts the same)"),
    (r"INS_ACC\d?OFFS_[XYZ]", _between(-3.5, 3.5), "-3.5..3.5 m/s² (documented range)"),
    (r"INS_GYR\d?OFFS_[XYZ]", _between(-math.radians(90), math.radians(90)), "|offset| <= 90 deg/s (sanity)"),
    (r"AHRS_ORIENTATION|COMPASS_ORIENT\d?", lambda v: v in _AP_ROTATIONS, "0..43, 101 or 102 (100 is invalid)"),
    (r"CUST_ROT\d_(ROLL|PITCH|YAW)", _between(-180, 180), "-180..180 deg"),
    (r"CUST_ROT_ENABLE", _one_of(0, 1), "0 or 1"),
    (r"COMPASS_SCALE\d?", lambda v: v == 0 or ardupilot.COMPASS_SCALE_RANGE[0] <= v <= 1.5, "0 or 0.667..1.5"),
    (r"COMPASS_DIA\d?_[XYZ]", lambda v: v == 0 or 0.2 < v < 5.0, "0 (matrix off) or 0.2..5.0 (onboard cal limit)"),
    (r"COMPASS_ODI\d?_[XYZ]", _between(-1.0, 1.0), "-1..1 (onboard cal limit)"),
    (r"COMPASS_MOTCT", _one_of(0, 1, 2), "0, 1 or 2"),
    (r"INS_TCAL\d_ENABLE", _one_of(0, 1, 2), "0, 1 or 2"),
    (r"INS_GYR_CAL", _one_of(0, 1), "0 or 1"),
]
PX4_RULES: list[Rule] = [
    (r"CAL_(ACC|MAG)\d_[XYZ]SCALE", _between(0.1, 3.0), "0.1..3.0 (PX4 metadata)"),
    (r"CAL_ACC\d_[XYZ]OFF", _between(-35.0, 35.0), "-35..35 m/s² (sanity)"),
    (r"CAL_GYRO\d_[XYZ]OFF", _between(-math.radians(90), math.radians(90)), "|offset| <= 90 deg/s (sanity)"),
    (r"CAL_MAG\d_[XYZ]OFF", _between(-5.0, 5.0), "-5..5 gauss (sanity)"),
    (r"CAL_MAG\d_[XYZ]ODIAG", _between(-1.0, 1.0), "-1..1 (sanity)"),
    (r"SENS_BOARD_ROT", lambda v: v in px4.ROTATION_CODES or v == -1, "-1..40"),
    (r"CAL_(ACC|GYRO)\d_ROT", lambda v: v in px4.ROTATION_CODES or v == -1, "-1..40"),
    (r"CAL_MAG\d_ROT", lambda v: v in px4.ROTATION_CODES or v in (-1, px4.CUSTOM_EULER), "-1..40 or 100"),
    (r"SENS_BOARD_[XYZ]_OFF|CAL_MAG\d_(ROLL|PITCH|YAW)", _between(-180, 180), "-180..180 deg"),
    (r"IMU_GYRO_CAL_EN|SENS_IMU_AUTOCAL|MBE_ENABLE", _one_of(0, 1), "0 or 1"),
]
RULES = {"ardupilot": ARDUPILOT_RULES, "px4": PX4_RULES}


def _range_violations(flavour: str, values: Params) -> list[str]:
    found = []
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
            found.append(f"{name}={value!r} is not a number")
            continue
        if not math.isfinite(value) or abs(value) > FLOAT32_MAX:
            found.append(f"{name}={value} is not a finite float32")
            continue
        for pattern, accepts, limit in RULES[flavour]:
            if re.fullmatch(pattern, name) and not accepts(value):
                found.append(f"{name}={value:.9g} is outside {limit}")
    return found


def _ardupilot_checks(merged: Params, values: Params) -> list[str]:
    found = []
    for i in ardupilot.instances(merged, "acc"):
        names = ardupilot.accel_offset_names(i)
        if any(n in values for n in names) and not any(f32(merged[n]) for n in names):
            found.append(f"{'/'.join(names)} are all exactly 0: the pre-arm check '3D Accel calibration needed' fails")
    limit = merged.get("COMPASS_OFFS_MAX", 1800.0)
    for i in ardupilot.instances(merged, "mag"):
        names = ardupilot.compass_offset_names(i)
        if any(n in values for n in names):
            length = float(np.linalg.norm([merged[n] for n in names]))
            if length > limit:
                found.append(f"{'/'.join(names)} has length {length:.1f} mGauss, above COMPASS_OFFS_MAX={limit:g}")
            if length == 0:
                found.append(f"{'/'.join(names)} are all exactly 0: the pre-arm check 'Compass not calibrated' fails")
    return found


def _px4_checks(merged: Params, values: Params) -> list[str]:
    """A CAL slot is used only if its device id matches a sensor (§4.2): a slot with id 0 is ignored."""
    found = []
    for sensor in px4.SENSORS:
        for i in range(px4.MAX_INSTANCES):
            stem = px4.id_name(sensor, i).removesuffix("_ID")
            if any(n.startswith(stem + "_") for n in values) and merged.get(px4.id_name(sensor, i), 1) == 0:
                found.append(f"{px4.id_name(sensor, i)}=0: PX4 ignores this calibration slot (no device id)")
    return found


def validate(flavour: str, values: Params, current: Params | None = None, *, prearm: bool = True) -> None:
    """Raise ParamError listing every violation in ``values`` (checked against ``current`` if given).

    ``prearm=False`` skips the checks that only matter for flying (zero offsets, device-id slots),
    for neutral values that are meant to be temporary.
    """
    if flavour not in RULES:
        raise ParamError(f"cannot validate parameters for unknown autopilot {flavour!r}")
    found = []
    if current is not None:
        found += [f"{n} does not exist on this vehicle" for n in values if n not in current]
    found += _range_violations(flavour, values)
    if prearm and not found:
        checks = _ardupilot_checks if flavour == "ardupilot" else _px4_checks
        found += checks({**(current or {}), **values}, values)
    if found:
        raise ParamError("refused before sending anything: " + "; ".join(found))
