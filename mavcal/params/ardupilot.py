"""ArduPilot's calibration parameters per instance and the correction chain the firmware applies.

The chain, reported = A @ raw + c, follows autopilot_facts.md §1-2 (and ardupilot_observed.md):
accel ``y = R_B @ diag(INS_ACCSCAL) @ (x - INS_ACCOFFS)``, gyro ``y = R_B @ (x - INS_GYROFFS)``,
compass ``y = s * M @ (R_O @ x + COMPASS_OFS)`` (offset ADDED, stored in mGauss; M from DIA/ODI, skipped when DIA is
all zero; s = COMPASS_SCALE when inside [1/1.5, 1.5], else 1). R_B = AHRS_ORIENTATION (enum or
custom 101/102 from CUST_ROTn), shared by every IMU and internal compass; R_O = COMPASS_ORIENTn for
an external compass. Motor compensation (COMPASS_MOTCT) is zero with the motors off and not modelled.
Instance numbers are 0-based storage indices (COMPASS_OFS2 is compass 1).
"""

from __future__ import annotations

import numpy as np

from mavcal.conventions.sensor_model import Affine3
from mavcal.conventions.units import MGAUSS
from mavcal.errors import InputError
from mavcal.params.rotations import ARDUPILOT_ENUM, enum_matrix, euler_deg_matrix
from mavcal.params.values import Params, need, vector

NAME = "ArduPilot"
SENSORS = ("acc", "gyro", "mag")
MAX_INSTANCES = 3
AXES = "XYZ"
CUSTOM_ROTATIONS = (101, 102)
COMPASS_SCALE_RANGE = (1 / 1.5, 1.5)

#: Parameters that act only after a reboot (autopilot_facts.md §1.2, §1.4, §1.7, §2.5).
REBOOT_PREFIXES = ("INS_TCAL", "CUST_ROT", "COMPASS_PRIO", "COMPASS_ENABLE")


def _sfx(instance: int) -> str:
    return "" if instance == 0 else str(instance + 1)


def _xyz(stem: str) -> list[str]:
    return [f"{stem}_{a}" for a in AXES]


def accel_offset_names(i: int) -> list[str]:
    return _xyz(f"INS_ACC{_sfx(i)}OFFS")


def accel_scale_names(i: int) -> list[str]:
    return _xyz(f"INS_ACC{_sfx(i)}SCAL")


def gyro_offset_names(i: int) -> list[str]:
    return _xyz(f"INS_GYR{_sfx(i)}OFFS")


def accel_id_name(i: int) -> str:
    return f"INS_ACC{_sfx(i)}_ID"


def gyro_id_name(i: int) -> str:
    return f"INS_GYR{_sfx(i)}_ID"


def tcal_enable_name(i: int) -> str:
    return f"INS_TCAL{i + 1}_ENABLE"


def compass_offset_names(i: int) -> list[str]:
    return _xyz(f"COMPASS_OFS{_sfx(i)}")


def compass_diagonal_names(i: int) -> list[str]:
    return _xyz(f"COMPASS_DIA{_sfx(i)}")


def compass_offdiagonal_names(i: int) -> list[str]:
    """ODI_X = M[0,1], ODI_Y = M[0,2], ODI_Z = M[1,2]."""
    return _xyz(f"COMPASS_ODI{_sfx(i)}")


def compass_scale_name(i: int) -> str:
    return f"COMPASS_SCALE{_sfx(i)}"


def compass_orient_name(i: int) -> str:
    return f"COMPASS_ORIENT{_sfx(i)}"


def compass_external_name(i: int) -> str:
    return "COMPASS_EXTERNAL" if i == 0 else f"COMPASS_EXTERN{i + 1}"


def compass_dev_id_name(i: int) -> str:
    return f"COMPASS_DEV_ID{_sfx(i)}"


def custom_rotation_names(n: int) -> list[str]:
    return [f"CUST_ROT{n}_{a}" for a in ("ROLL", "PITCH", "YAW")]


def compass_for_priority(params: Params, priority: int) -> int:
    """Storage index of the compass that the MAVLink fields of a priority slot (0-based) carry.

    Streams use priority order, parameter blocks storage order; they match by device id (§2.2).
    """
    prio_id = params.get(f"COMPASS_PRIO{priority + 1}_ID")
    if prio_id is None or prio_id == 0:
        return priority
    for i in range(MAX_INSTANCES):
        if params.get(compass_dev_id_name(i)) == prio_id:
            return i
    raise InputError(f"COMPASS_PRIO{priority + 1}_ID={int(prio_id)} matches no COMPASS_DEV_ID")


def storage_instance(params: Params, sensor: str, stream_instance: int) -> int:
    """The parameter block of a stream's instance: compasses by priority (device id), IMUs as they are."""
    return compass_for_priority(params, stream_instance) if sensor == "mag" else stream_instance


def needs_reboot(name: str) -> bool:
    return name.startswith(REBOOT_PREFIXES)


def instances(params: Params, sensor: str) -> list[int]:
    """The instances the vehicle has: their parameters exist and their device id, if listed, is set."""
    found = []
    for i in range(MAX_INSTANCES):
        if sensor == "acc":
            names, id_name = accel_offset_names(i), accel_id_name(i)
        elif sensor == "gyro":
            names, id_name = gyro_offset_names(i), gyro_id_name(i)
        else:
            names, id_name = compass_offset_names(i), compass_dev_id_name(i)
        if all(n in params for n in names) and params.get(id_name, 1) != 0:
            found.append(i)
    return found


def rotation(params: Params, code: float, what: str) -> np.ndarray:
    """The matrix of an AHRS_ORIENTATION / COMPASS_ORIENT value (enum 0..43 or custom 101/102)."""
    n = int(code)
    if n != code:
        raise InputError(f"{what}={code} is not an integer rotation code")
    if n in CUSTOM_ROTATIONS:
        return euler_deg_matrix(*vector(params, custom_rotation_names(n - 100)))
    if n not in ARDUPILOT_ENUM:
        raise InputError(f"{what}={n} is not a rotation ArduPilot applies (0..43, 101, 102)")
    return enum_matrix(ARDUPILOT_ENUM, n)


def board_rotation(params: Params) -> np.ndarray:
    return rotation(params, need(params, "AHRS_ORIENTATION"), "AHRS_ORIENTATION")


def compass_rotation(params: Params, i: int) -> np.ndarray:
    """R_O: the board rotation for an internal compass, COMPASS_ORIENTn for an external one."""
    if need(params, compass_external_name(i)) == 0:
        return board_rotation(params)
    return rotation(params, need(params, compass_orient_name(i)), compass_orient_name(i))


def compass_matrix(params: Params, i: int) -> np.ndarray:
    """s * M, the soft-iron part of the compass chain."""
    dia = vector(params, compass_diagonal_names(i))
    odi = vector(params, compass_offdiagonal_names(i))
    m = (
        np.eye(3)
        if not dia.any()
        else np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    )
    s = need(params, compass_scale_name(i))
    lo, hi = COMPASS_SCALE_RANGE
    return (s if lo <= s <= hi else 1.0) * m


def _refuse_tcal(params: Params, i: int) -> None:
    name = tcal_enable_name(i)
    if params.get(name, 0) == 1:
        raise InputError(
            f"{name}=1: temperature calibration makes the chain depend on temperature; neutralise it first"
        )


def chain(params: Params, sensor: str, instance: int) -> Affine3:
    """reported = chain.apply(raw) for one sensor instance, with the given parameter values in force."""
    if sensor == "acc":
        _refuse_tcal(params, instance)
        a = board_rotation(params) @ np.diag(vector(params, accel_scale_names(instance)))
        return Affine3(a, -a @ vector(params, accel_offset_names(instance)))
    if sensor == "gyro":
        _refuse_tcal(params, instance)
        r = board_rotation(params)
        return Affine3(r, -r @ vector(params, gyro_offset_names(instance)))
    if sensor == "mag":
        sm = compass_matrix(params, instance)
        ofs = vector(params, compass_offset_names(instance)) * MGAUSS
        return Affine3(sm @ compass_rotation(params, instance), sm @ ofs)
    raise InputError(f"unknown sensor {sensor!r} (acc, gyro, mag)")


def neutral(params: Params) -> dict[str, float]:
    """Values that make every stream carry the driver-rotated sensor data (autopilot_facts.md §3.2a).

    INS_GYR_CAL=0 keeps a reboot (needed when temperature calibration was on) from re-learning gyro offsets.
    """
    values: dict[str, float] = {"AHRS_ORIENTATION": 0.0}
    for i in instances(params, "acc"):
        values.update({n: 0.0 for n in accel_offset_names(i)} | {n: 1.0 for n in accel_scale_names(i)})
    for i in instances(params, "gyro"):
        values.update({n: 0.0 for n in gyro_offset_names(i)})
    for i in range(MAX_INSTANCES):
        if tcal_enable_name(i) in params:
            values[tcal_enable_name(i)] = 0.0
    for i in instances(params, "mag"):
        values.update({n: 0.0 for n in compass_offset_names(i)} | {n: 1.0 for n in compass_diagonal_names(i)})
        values.update({n: 0.0 for n in compass_offdiagonal_names(i)} | {compass_scale_name(i): 0.0})
        if compass_orient_name(i) in params:
            values[compass_orient_name(i)] = 0.0
    for name in ("INS_GYR_CAL", "COMPASS_MOTCT"):
        if name in params:
            values[name] = 0.0
    return values
