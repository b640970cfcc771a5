"""PX4's calibration parameters per instance and the correction chain the firmware applies.

From ``src/lib/sensor_calibration`` (autopilot_facts.md §4.1): accel ``y = R @ diag(SCALE) @ (x - OFF)``,
gyro ``y = R @ (x - OFF)``, mag ``y = R @ S @ (x - OFF)`` with S symmetric (XSCALE.., XODIAG = S[0,1],
YODIAG = S[0,2], ZODIAG = S[1,2]). R = Euler(SENS_BOARD_X/Y/Z_OFF) @ R(rot), where rot is SENS_BOARD_ROT
for an internal sensor (CAL_*_ROT = -1) or CAL_*n_ROT for an external one (mag 100 = custom Euler
CAL_MAGn_ROLL/PITCH/YAW). Power compensation (CAL_MAGn_*COMP) is zero at rest and not modelled.
Instance numbers are the CAL slot numbers 0..3.
"""

from __future__ import annotations

import numpy as np

from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.params.rotations import PX4_ENUM, enum_matrix, euler_deg_matrix
from mavcal.params.values import Params, need, vector

NAME = "PX4"
SENSORS = ("acc", "gyro", "mag")
MAX_INSTANCES = 4
AXES = "XYZ"
ROTATION_CODES = range(0, 41)
CUSTOM_EULER = 100
LEVEL_NAMES = ["SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF", "SENS_BOARD_Z_OFF"]

#: Tagged @reboot_required (autopilot_facts.md §4.2-4.3); calibration values reload live.
REBOOT_REQUIRED = {"SENS_BOARD_ROT", "IMU_GYRO_CAL_EN", "MBE_ENABLE"}

_STEM = {"acc": "CAL_ACC", "gyro": "CAL_GYRO", "mag": "CAL_MAG"}


def _stem(sensor: str, i: int) -> str:
    try:
        return f"{_STEM[sensor]}{i}"
    except KeyError:
        raise InputError(f"unknown sensor {sensor!r} (acc, gyro, mag)") from None


def offset_names(sensor: str, i: int) -> list[str]:
    return [f"{_stem(sensor, i)}_{a}OFF" for a in AXES]


def scale_names(sensor: str, i: int) -> list[str]:
    """Accel and mag only: PX4 has no gyro scale."""
    return [f"{_stem(sensor, i)}_{a}SCALE" for a in AXES]


def offdiagonal_names(i: int) -> list[str]:
    return [f"CAL_MAG{i}_{a}ODIAG" for a in AXES]


def id_name(sensor: str, i: int) -> str:
    return f"{_stem(sensor, i)}_ID"


def rot_name(sensor: str, i: int) -> str:
    return f"{_stem(sensor, i)}_ROT"


def custom_euler_names(i: int) -> list[str]:
    return [f"CAL_MAG{i}_{a}" for a in ("ROLL", "PITCH", "YAW")]


def storage_instance(params: Params, sensor: str, stream_instance: int) -> int:
    """The CAL slot of a stream's instance: PX4 fills the slots in sensor order on its first calibration."""
    return stream_instance


def needs_reboot(name: str) -> bool:
    return name in REBOOT_REQUIRED


def instances(params: Params, sensor: str) -> list[int]:
    """Slots whose parameters exist and whose device id, if listed, is set."""
    return [
        i
        for i in range(MAX_INSTANCES)
        if all(n in params for n in offset_names(sensor, i)) and params.get(id_name(sensor, i), 1) != 0
    ]


def level_adjustment(params: Params) -> np.ndarray:
    return euler_deg_matrix(*vector(params, LEVEL_NAMES))


def _enum(code: float, what: str) -> np.ndarray:
    n = int(code)
    if n != code or n not in PX4_ENUM:
        raise InputError(f"{what}={code} is not a rotation PX4 applies (0..40)")
    return enum_matrix(PX4_ENUM, n)


def board_rotation(params: Params) -> np.ndarray:
    """R for internal sensors: Euler(SENS_BOARD_*_OFF) @ R(SENS_BOARD_ROT)."""
    return level_adjustment(params) @ _enum(need(params, "SENS_BOARD_ROT"), "SENS_BOARD_ROT")


def sensor_rotation(params: Params, sensor: str, i: int) -> np.ndarray:
    code = params.get(rot_name(sensor, i), -1)
    if code < 0:
        return board_rotation(params)
    if sensor == "mag" and code == CUSTOM_EULER:
        return level_adjustment(params) @ euler_deg_matrix(*vector(params, custom_euler_names(i)))
    return level_adjustment(params) @ _enum(code, rot_name(sensor, i))


def mag_matrix(params: Params, i: int) -> np.ndarray:
    d = vector(params, scale_names("mag", i))
    o = vector(params, offdiagonal_names(i))
    return np.array([[d[0], o[0], o[1]], [o[0], d[1], o[2]], [o[1], o[2], d[2]]])


def chain(params: Params, sensor: str, instance: int) -> Affine3:
    """reported = chain.apply(raw) for one sensor slot, with the given parameter values in force."""
    r = sensor_rotation(params, sensor, instance)
    if sensor == "acc":
        a = r @ np.diag(vector(params, scale_names("acc", instance)))
    elif sensor == "gyro":
        a = r
    else:
        a = r @ mag_matrix(params, instance)
    return Affine3(a, -a @ vector(params, offset_names(sensor, instance)))


def neutral(params: Params) -> dict[str, float]:
    """Identity calibration (autopilot_facts.md §4.4), with the learners that would overwrite it off."""
    values: dict[str, float] = {"SENS_BOARD_ROT": 0.0} | {n: 0.0 for n in LEVEL_NAMES}
    for sensor in SENSORS:
        for i in instances(params, sensor):
            values.update({n: 0.0 for n in offset_names(sensor, i)})
            if sensor != "gyro":
                values.update({n: 1.0 for n in scale_names(sensor, i)})
            if sensor == "mag":
                values.update({n: 0.0 for n in offdiagonal_names(i)})
            if params.get(rot_name(sensor, i), -1) >= 0:
                values[rot_name(sensor, i)] = 0.0
    for name in ("IMU_GYRO_CAL_EN", "SENS_IMU_AUTOCAL", "MBE_ENABLE"):
        if name in params:
            values[name] = 0.0
    return values
