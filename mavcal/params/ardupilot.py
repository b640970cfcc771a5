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

import math

import numpy as np
import scipy.linalg

from mavcal.conventions.sensor_model import Affine3
from mavcal.conventions.units import MGAUSS
from mavcal.errors import InputError, ParamError
from mavcal.params.hold import ENUM_TOLERANCE, Draft, compass_off_by, positive_definite, refit_constant, sym
from mavcal.params.rotations import ARDUPILOT_ENUM, enum_matrix, euler_deg_matrix, matrix_euler_deg, nearest_enum
from mavcal.params.rules import Rule, between, one_of
from mavcal.params.values import Params, f32, need, vector

NAME = "ArduPilot"
SENSORS = ("acc", "gyro", "mag")
MAX_INSTANCES = 3
AXES = "XYZ"
CUSTOM_ROTATIONS = (101, 102)
COMPASS_SCALE_RANGE = (1 / 1.5, 1.5)

#: The IMU streams a calibration records, most preferred first: HIGHRES_IMU (floats) and RAW_IMU carry the
#: first IMU and compass, SCALED_IMU2 the second; each through the chain below, which inverts exactly.
IMU_STREAMS = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU2")

#: Parameters that act only after a reboot (autopilot_facts.md §1.2, §1.4, §1.7, §2.5).
REBOOT_PREFIXES = ("INS_TCAL", "CUST_ROT", "COMPASS_PRIO", "COMPASS_ENABLE")
#: calibration values EKF3 has learned biases and field states against: after a change without a reboot its
#: attitude re-converges for tens of seconds (seen on SITL: heading -9 -> -2 -> +4 deg, roll/pitch 2-2.5 deg)
SETTLE_PREFIXES = ("INS_", "COMPASS_", "AHRS_", "CUST_ROT")
#: Stand-in for an exactly zero accel offset, which fails the pre-arm check (m/s², §1.5).
NONZERO_ACCEL_OFFSET = 1e-6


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


def offset_names(sensor: str, i: int) -> list[str]:
    return {"acc": accel_offset_names, "gyro": gyro_offset_names, "mag": compass_offset_names}[_known(sensor)](i)


def scale_names(sensor: str, i: int) -> list[str]:
    """Accel scales and the compass diagonal; the gyro has none."""
    return {"acc": accel_scale_names, "gyro": lambda i: [], "mag": compass_diagonal_names}[_known(sensor)](i)


def id_name(sensor: str, i: int) -> str:
    return {"acc": accel_id_name, "gyro": gyro_id_name, "mag": compass_dev_id_name}[_known(sensor)](i)


def _known(sensor: str) -> str:
    if sensor not in SENSORS:
        raise InputError(f"unknown sensor {sensor!r} (acc, gyro, mag)")
    return sensor


def custom_rotation_names(n: int) -> list[str]:
    return [f"CUST_ROT{n}_{a}" for a in ("ROLL", "PITCH", "YAW")]


#: AP_Param leaves the rest of a group out of the parameter list while the group's enable (AP_PARAM_FLAG_ENABLE)
#: is 0, and answers reads and sets by name all the same. Seen on ArduCopter SITL: 1354 parameters listed with
#: CUST_ROT_ENABLE=0, 1360 the moment it is 1 (no reboot), CUST_ROT1_ROLL read and set by name while unlisted.
UNLISTED = {"CUST_ROT_ENABLE": (*custom_rotation_names(1), *custom_rotation_names(2))}


def _has_custom(current: Params, n: int) -> bool:
    """The vehicle has CUST_ROTn: listed, or behind a listed CUST_ROT_ENABLE (read by name: UNLISTED)."""
    return custom_rotation_names(n)[0] in current or "CUST_ROT_ENABLE" in current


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


def reboot_settles(changed: list[str]) -> bool:
    return any(n.startswith(SETTLE_PREFIXES) for n in changed)


def instances(params: Params, sensor: str) -> list[int]:
    """The instances the vehicle has: their parameters exist and their device id, if listed, is set."""
    return [
        i
        for i in range(MAX_INSTANCES)
        if all(n in params for n in offset_names(sensor, i)) and params.get(id_name(sensor, i), 1) != 0
    ]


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


def driver_step(params: Params, sensor: str, stream_instance: int) -> float:
    """No truncation before the chain that the link would show (0.0)."""
    return 0.0


def self_learned(params: Params) -> list[str]:
    """The declination, with COMPASS_AUTODEC on (the default): the firmware writes COMPASS_DEC from its GPS
    position once it has a fix (SITL: about 46 s after boot, inside a session since the settle waits 40 s).
    No calibration value: INS_GYR_CAL learns the gyro offsets only at boot (mavcal turns it off)."""
    return ["COMPASS_DEC"] if "COMPASS_DEC" in params and params.get("COMPASS_AUTODEC", 1) != 0 else []


def attitude_trim(params: Params) -> np.ndarray:
    """AHRS_TRIM_X/Y as a rotation T: the attitude ArduPilot reports is R_EB @ T.T, vehicle-body vectors are
    T @ autopilot-body ones (from_euler(trim_x, trim_y, 0), autopilot_facts.md §1.4); no sensor stream has it."""
    x, y = params.get("AHRS_TRIM_X", 0.0), params.get("AHRS_TRIM_Y", 0.0)
    return euler_deg_matrix(float(np.degrees(x)), float(np.degrees(y)), 0.0)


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


_ROTATIONS = set(ARDUPILOT_ENUM) | set(CUSTOM_ROTATIONS)
RULES: list[Rule] = [
    (r"INS_ACC\d?SCAL_[XYZ]", between(0.8, 1.2), "0.8..1.2 (documented range; onboard cal accepts the same)"),
    (r"INS_ACC\d?OFFS_[XYZ]", between(-3.5, 3.5), "-3.5..3.5 m/s² (documented range)"),
    (r"INS_GYR\d?OFFS_[XYZ]", between(-math.radians(90), math.radians(90)), "|offset| <= 90 deg/s (sanity)"),
    (r"AHRS_ORIENTATION|COMPASS_ORIENT\d?", lambda v: v in _ROTATIONS, "0..43, 101 or 102 (100 is invalid)"),
    (r"CUST_ROT\d_(ROLL|PITCH|YAW)", between(-180, 180), "-180..180 deg"),
    (r"CUST_ROT_ENABLE", one_of(0, 1), "0 or 1"),
    (r"AHRS_TRIM_[XY]", between(-math.radians(10), math.radians(10)), "-0.1745..0.1745 rad (AP_AHRS_TRIM_LIMIT)"),
    (r"COMPASS_SCALE\d?", lambda v: v == 0 or COMPASS_SCALE_RANGE[0] <= v <= 1.5, "0 or 0.667..1.5"),
    (r"COMPASS_DIA\d?_[XYZ]", lambda v: v == 0 or 0.2 < v < 5.0, "0 (matrix off) or 0.2..5.0 (onboard cal limit)"),
    (r"COMPASS_ODI\d?_[XYZ]", between(-1.0, 1.0), "-1..1 (onboard cal limit)"),
    (r"COMPASS_MOTCT", one_of(0, 1, 2), "0, 1 or 2"),
    (r"INS_TCAL\d_ENABLE", one_of(0, 1, 2), "0, 1 or 2"),
    (r"INS_GYR_CAL", one_of(0, 1), "0 or 1"),
]


def prearm_problems(merged: Params, values: Params) -> list[str]:
    """The pre-arm checks that new values would fail: all-zero accel or compass offsets, too long an offset."""
    found = []
    for i in instances(merged, "acc"):
        names = accel_offset_names(i)
        if any(n in values for n in names) and not any(f32(merged[n]) for n in names):
            found.append(f"{'/'.join(names)} are all exactly 0: the pre-arm check '3D Accel calibration needed' fails")
    limit = merged.get("COMPASS_OFFS_MAX", 1800.0)
    for i in instances(merged, "mag"):
        names = compass_offset_names(i)
        if any(n in values for n in names):
            length = float(np.linalg.norm([merged[n] for n in names]))
            if length > limit:
                found.append(f"{'/'.join(names)} has length {length:.1f} mGauss, above COMPASS_OFFS_MAX={limit:g}")
            if length == 0:
                found.append(f"{'/'.join(names)} are all exactly 0: the pre-arm check 'Compass not calibrated' fails")
    return found


def save_commands(changed: list[str]) -> list[tuple[str, tuple[float, ...], str]]:
    """Force-save accel and compass calibration so the pre-arm checks accept the new values without an
    onboard calibration (MAV_CMD_PREFLIGHT_CALIBRATION param5=76 / param2=76, §3.5)."""
    saves = (
        ("accel", "INS_ACC", (0, 0, 0, 0, 76, 0, 0), "param5"),
        ("compass", "COMPASS_", (0, 76, 0, 0, 0, 0, 0), "param2"),
    )
    return [(what, args, which) for what, prefix, args, which in saves if any(n.startswith(prefix) for n in changed)]


def learner_notes(merged: Params, changed: list[str]) -> list[str]:
    if merged.get("INS_GYR_CAL") == 1 and any(n.startswith("INS_GYR") for n in changed):
        return ["INS_GYR_CAL=1: the autopilot re-learns the gyro offsets at every boot (set 0 to keep these)"]
    return []


# -- holding a fit (mavcal.params.projection) ---------------------------------------------------
def _custom(draft: Draft, n: int, target: np.ndarray) -> None:
    draft.set(custom_rotation_names(n), matrix_euler_deg(target))
    if "CUST_ROT_ENABLE" in draft.current:
        draft.values["CUST_ROT_ENABLE"] = 1.0


def hold_board(draft: Draft, target: np.ndarray) -> None:
    """The nearest enum entry, or CUST_ROT1 (AHRS_ORIENTATION=101) when allowed and the vehicle has it."""
    code, distance = nearest_enum(ARDUPILOT_ENUM, target)
    if distance > ENUM_TOLERANCE and draft.allow_custom_rotation and _has_custom(draft.current, 1):
        _custom(draft, 1, target)
        draft.values["AHRS_ORIENTATION"] = 101.0
    else:
        draft.values["AHRS_ORIENTATION"] = float(code)


def _hold_external_compass(draft: Draft, i: int, target: np.ndarray) -> None:
    """CUST_ROT2 for the first external compass that needs it; any other keeps its nearest enum."""
    code, distance = nearest_enum(ARDUPILOT_ENUM, target)
    free = "CUST_ROT2_ROLL" not in draft.values and _has_custom(draft.current, 2)
    if distance > ENUM_TOLERANCE and draft.allow_custom_rotation and free:
        _custom(draft, 2, target)
        code = 102
    draft.values[compass_orient_name(i)] = float(code)


def imu_rotation(draft: Draft, sensor: str, i: int, target: np.ndarray) -> np.ndarray:
    """Every IMU shares the board rotation."""
    return board_rotation(draft.merged)


def accel_offsets(draft: Draft, i: int, offset: np.ndarray) -> np.ndarray:
    if not any(f32(v) for v in offset):
        offset = offset.copy()
        offset[0] = NONZERO_ACCEL_OFFSET
        draft.notes.append(
            f"accelerometer {i + 1}: X offset set to {NONZERO_ACCEL_OFFSET} m/s², not 0, for the pre-arm check"
        )
    return offset


def hold_mag(draft: Draft, i: int, k: Affine3, truth: np.ndarray, w: np.ndarray | None = None) -> None:
    """``s * M @ (R_O @ x + ofs)``: M symmetric after the rotation, s = COMPASS_SCALE when the diagonal
    strays outside 0.8..1.2."""
    if draft.current.get(compass_external_name(i), 0) != 0:
        _hold_external_compass(draft, i, scipy.linalg.polar(k.A, side="left")[0])
    r = compass_rotation(draft.merged, i)
    s_m = sym(k.A @ r.T)
    why = compass_off_by(k.A, r, "left")
    positive_definite(s_m, "mag", i, why)
    ofs = np.linalg.solve(s_m, refit_constant(k, s_m @ r, truth, w))
    diag = np.diag(s_m)
    lo, hi = COMPASS_SCALE_RANGE
    scale = 0.0 if ((diag >= 0.8) & (diag <= 1.2)).all() else float(diag.mean())
    if scale and not lo <= scale <= hi:
        raise ParamError(
            f"compass {i + 1}: its mean scale {scale:.3g} is outside COMPASS_SCALE's [{lo:.3f}, {hi}] ({why})"
        )
    m = s_m / (scale or 1.0)
    draft.set(compass_offset_names(i), ofs / MGAUSS)
    draft.set(compass_diagonal_names(i), np.diag(m))
    draft.set(compass_offdiagonal_names(i), (m[0, 1], m[0, 2], m[1, 2]))
    draft.values[compass_scale_name(i)] = scale


def keep_after_neutral(draft: Draft, sensors: set[str]) -> None:
    """Neutralising turned COMPASS_MOTCT off: put it back with the compass calibration."""
    if "COMPASS_MOTCT" in draft.current and "mag" in sensors:
        draft.values["COMPASS_MOTCT"] = float(draft.current["COMPASS_MOTCT"])


def rotation_removed(params: Params, sensor: str, i: int, k: np.ndarray) -> np.ndarray:
    if sensor == "mag":
        return k @ compass_rotation(params, i).T
    return board_rotation(params).T @ k


class ArduPilot:
    """ArduPilot as an :class:`mavcal.params.autopilot.Autopilot`: this module's functions."""

    name = "ardupilot"
    label = NAME
    mav_autopilot = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
    sensors = SENSORS
    max_instances = MAX_INSTANCES
    param_encoding = "c_cast"
    imu_sources = IMU_STREAMS
    param_files = ("ardupilot.param", "ardupilot.parm")  # Mission Planner's and MAVProxy's
    boot_learners = ("INS_GYR_CAL",)
    started_params = ("INS_ACC_ID", "INS_GYR_ID")  # written when the IMU registers (read 0 before, on SITL)
    estimator_boot_s = 40.0  # EKF3: moved 3 s after boot 1 deg off for minutes, after 40 s fine (ardupilot_observed)
    unlisted = UNLISTED
    level_trim_names = ("AHRS_TRIM_X", "AHRS_TRIM_Y")  # rad, at the AHRS level: no stream carries them
    rules = RULES
    live_reload_min = 0.0  # every value it takes acts (at once or after the reboot the upload makes)
    live_reload_s = 0.0

    offset_names = staticmethod(offset_names)
    scale_names = staticmethod(scale_names)
    id_name = staticmethod(id_name)
    instances = staticmethod(instances)
    storage_instance = staticmethod(storage_instance)
    chain = staticmethod(chain)
    neutral = staticmethod(neutral)
    needs_reboot = staticmethod(needs_reboot)
    reboot_settles = staticmethod(reboot_settles)
    prearm_problems = staticmethod(prearm_problems)
    save_commands = staticmethod(save_commands)
    learner_notes = staticmethod(learner_notes)
    hold_board = staticmethod(hold_board)
    imu_rotation = staticmethod(imu_rotation)
    accel_offsets = staticmethod(accel_offsets)
    hold_mag = staticmethod(hold_mag)
    keep_after_neutral = staticmethod(keep_after_neutral)
    rotation_removed = staticmethod(rotation_removed)
    driver_step = staticmethod(driver_step)
    self_learned = staticmethod(self_learned)
    attitude_trim = staticmethod(attitude_trim)

    @staticmethod
    def live_vectors(names: list[str]) -> list[list[str]]:
        return []

    @staticmethod
    def stream_chain(params: Params, sensor: str, instance: int, source: str) -> Affine3:
        """Every stream carries the corrected data; compass streams are numbered by priority."""
        return chain(params, sensor, storage_instance(params, sensor, instance))
