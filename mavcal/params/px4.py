"""PX4's calibration parameters per instance and the correction chain the firmware applies.

From ``src/lib/sensor_calibration`` (autopilot_facts.md §4.1): accel ``y = R @ diag(SCALE) @ (x - OFF)``,
gyro ``y = R @ (x - OFF)``, mag ``y = R @ S @ (x - OFF)`` with S symmetric (XSCALE.., XODIAG = S[0,1],
YODIAG = S[0,2], ZODIAG = S[1,2]). R = Euler(SENS_BOARD_X/Y/Z_OFF) @ R(rot), where rot is SENS_BOARD_ROT
for an internal sensor (CAL_*_ROT = -1) or CAL_*n_ROT for an external one (mag 100 = custom Euler
CAL_MAGn_ROLL/PITCH/YAW). Power compensation (CAL_MAGn_*COMP) is zero at rest and not modelled.
Instance numbers are the CAL slot numbers 0..3.
"""

from __future__ import annotations

import math
import re

import numpy as np
import scipy.linalg

from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.params.hold import Draft, compass_off_by, positive_definite, refit_constant, sym
from mavcal.params.rotations import PX4_ENUM, enum_matrix, euler_deg_matrix, matrix_euler_deg, nearest_enum
from mavcal.params.rules import Rule, between, one_of
from mavcal.params.values import Params, need, vector

NAME = "PX4"
SENSORS = ("acc", "gyro", "mag")
MAX_INSTANCES = 4
AXES = "XYZ"
ROTATION_CODES = range(0, 41)
CUSTOM_EULER = 100
LEVEL_NAMES = ["SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF", "SENS_BOARD_Z_OFF"]

#: The IMU streams a calibration records, most preferred first. SCALED_IMU/2/3 carry each vehicle_imu's
#: accel and gyro through the chain below and the driver's raw mag; HIGHRES_IMU has the EKF's bias
#: estimates subtracted, which nothing on the link tells (autopilot_facts.md §4.4), so it is never used.
IMU_STREAMS = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
NOT_INVERTIBLE = {"HIGHRES_IMU": "its accel and gyro have the EKF's bias estimates subtracted"}

#: PX4's simulator hands accel 0 and gyro 0 to the drivers as a simulated FIFO of int16 samples, each a C
#: float->int16 conversion, so truncated toward zero, at these steps (SimulatorMavlink.cpp: ACCEL_FIFO_SCALE
#: = g/2048, GYRO_FIFO_SCALE = radians(2000/32768)); it names them by device id: bus type SIMULATION (4), bus 1,
#: devtype DRV_IMU_DEVTYPE_SIM (0x14). The steps are undone before the fit like the message's own (fitting.to_raw).
SIMULATED_FIFO_STEP = {"acc": 9.80665 / 2048, "gyro": np.radians(2000 / 32768)}
_SIM_FIFO_DEVICE = (4, 1, 0x14)

#: Tagged @reboot_required (autopilot_facts.md §4.2-4.3); calibration values reload live.
REBOOT_REQUIRED = {"SENS_BOARD_ROT", "IMU_GYRO_CAL_EN", "MBE_ENABLE"}

_STEM = {"acc": "CAL_ACC", "gyro": "CAL_GYRO", "mag": "CAL_MAG"}

#: sensor_calibration reloads CAL_* live, but each setter (Gyroscope::set_offset, Accelerometer::set_offset/
#: set_scale, Magnetometer::set_scale/set_offdiagonal: 0.01; Magnetometer::set_offset 0.005 gauss) takes a
#: vector only when it differs from the one in force by more than this, or at boot (which PX4 SITL refuses):
#: PX4 SITL kept a 7 mrad/s CAL_GYRO0_*OFF upload out of its gyro, the parameters read back as uploaded (issue 19)
LIVE_RELOAD_MIN = 0.01
#: ... and VehicleIMU / VehicleMagnetometer look at parameter_update at most once a second (a
#: uORB::SubscriptionInterval of 1 s): a nudge set back 84 ms later never reached the gyro on PX4 SITL
LIVE_RELOAD_S = 1.0
_LIVE_VECTOR = re.compile(r"(CAL_(?:ACC|GYRO|MAG)\d_)[XYZ](OFF|SCALE|ODIAG)")


def _stem(sensor: str, i: int) -> str:
    try:
        return f"{_STEM[sensor]}{i}"
    except KeyError:
        raise InputError(f"unknown sensor {sensor!r} (acc, gyro, mag)") from None


def offset_names(sensor: str, i: int) -> list[str]:
    return [f"{_stem(sensor, i)}_{a}OFF" for a in AXES]


def scale_names(sensor: str, i: int) -> list[str]:
    """Accel and mag; [] for the gyro: PX4 has no gyro scale."""
    stem = _stem(sensor, i)
    return [] if sensor == "gyro" else [f"{stem}_{a}SCALE" for a in AXES]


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


def live_vectors(names: list[str]) -> list[list[str]]:
    """The CAL_* vectors (X, Y, Z names) that hold one of ``names`` and reload live only by more than
    LIVE_RELOAD_MIN."""
    found = {(m[1], m[2]) for n in names if (m := _LIVE_VECTOR.fullmatch(n))}
    return [[f"{stem}{a}{suffix}" for a in AXES] for stem, suffix in sorted(found)]


def needs_reboot(name: str) -> bool:
    return name in REBOOT_REQUIRED


def reboot_settles(changed: list[str]) -> bool:
    """PX4 applies calibration values live and its estimator resets on them: no reboot."""
    return False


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


def driver_step(params: Params, sensor: str, stream_instance: int) -> float:
    """The step of a truncation toward zero the driver applies before the calibration chain (0: none)."""
    if sensor not in SIMULATED_FIFO_STEP:
        return 0.0
    device = int(params.get(id_name(sensor, storage_instance(params, sensor, stream_instance)), 0))
    if (device & 0x7, (device >> 3) & 0x1F, (device >> 16) & 0xFF) != _SIM_FIFO_DEVICE:
        return 0.0
    return float(SIMULATED_FIFO_STEP[sensor])


def stream_chain(params: Params, sensor: str, stream_instance: int, source: str) -> Affine3:
    """What turns raw data into the numbers ``source`` carries; SCALED_IMUn's mag is the raw driver output."""
    if source in NOT_INVERTIBLE:
        raise InputError(f"PX4's {source} cannot be inverted: {NOT_INVERTIBLE[source]}; record SCALED_IMU instead")
    if sensor == "mag":
        return Affine3()
    return chain(params, sensor, storage_instance(params, sensor, stream_instance))


def self_learned(params: Params) -> list[str]:
    """What PX4 writes on its own while the vehicle stands still: with IMU_GYRO_CAL_EN the gyro offsets."""
    if params.get("IMU_GYRO_CAL_EN", 0) != 1:
        return []
    return [n for i in instances(params, "gyro") for n in offset_names("gyro", i)]


def attitude_trim(params: Params) -> np.ndarray:
    """PX4 levels the board with SENS_BOARD_X/Y_OFF inside the sensor chain: no attitude trim on top."""
    return np.eye(3)


def neutral(params: Params) -> dict[str, float]:
    """Identity calibration (autopilot_facts.md §4.4), with the learners that would overwrite it off."""
    values: dict[str, float] = {"SENS_BOARD_ROT": 0.0} | {n: 0.0 for n in LEVEL_NAMES}
    for sensor in SENSORS:
        for i in instances(params, sensor):
            values.update({n: 0.0 for n in offset_names(sensor, i)} | {n: 1.0 for n in scale_names(sensor, i)})
            if sensor == "mag":
                values.update({n: 0.0 for n in offdiagonal_names(i)})
            if params.get(rot_name(sensor, i), -1) >= 0:
                values[rot_name(sensor, i)] = 0.0
    for name in ("IMU_GYRO_CAL_EN", "SENS_IMU_AUTOCAL", "MBE_ENABLE"):
        if name in params:
            values[name] = 0.0
    return values


RULES: list[Rule] = [
    (r"CAL_(ACC|MAG)\d_[XYZ]SCALE", between(0.1, 3.0), "0.1..3.0 (PX4 metadata)"),
    (r"CAL_ACC\d_[XYZ]OFF", between(-35.0, 35.0), "-35..35 m/s² (sanity)"),
    (r"CAL_GYRO\d_[XYZ]OFF", between(-math.radians(90), math.radians(90)), "|offset| <= 90 deg/s (sanity)"),
    (r"CAL_MAG\d_[XYZ]OFF", between(-5.0, 5.0), "-5..5 gauss (sanity)"),
    (r"CAL_MAG\d_[XYZ]ODIAG", between(-1.0, 1.0), "-1..1 (sanity)"),
    (r"SENS_BOARD_ROT", lambda v: v in ROTATION_CODES or v == -1, "-1..40"),
    (r"CAL_(ACC|GYRO)\d_ROT", lambda v: v in ROTATION_CODES or v == -1, "-1..40"),
    (r"CAL_MAG\d_ROT", lambda v: v in ROTATION_CODES or v in (-1, CUSTOM_EULER), "-1..40 or 100"),
    (r"SENS_BOARD_[XYZ]_OFF|CAL_MAG\d_(ROLL|PITCH|YAW)", between(-180, 180), "-180..180 deg"),
    (r"IMU_GYRO_CAL_EN|SENS_IMU_AUTOCAL|MBE_ENABLE", one_of(0, 1), "0 or 1"),
]


def prearm_problems(merged: Params, values: Params) -> list[str]:
    """A CAL slot is used only if its device id matches a sensor (§4.2): a slot with id 0 is ignored."""
    found = []
    for sensor in SENSORS:
        for i in range(MAX_INSTANCES):
            stem = id_name(sensor, i).removesuffix("_ID")
            if any(n.startswith(stem + "_") for n in values) and merged.get(id_name(sensor, i), 1) == 0:
                found.append(f"{id_name(sensor, i)}=0: PX4 ignores this calibration slot (no device id)")
    return found


def save_commands(changed: list[str]) -> list[tuple[str, tuple[float, ...], str]]:
    """PX4 uses calibration values as soon as they are set: nothing to force-save."""
    return []


def learner_notes(merged: Params, changed: list[str]) -> list[str]:
    if merged.get("IMU_GYRO_CAL_EN") == 1 and any(n.startswith("CAL_GYRO") for n in changed):
        return [
            "IMU_GYRO_CAL_EN=1: PX4 keeps learning the gyro offsets while still and replaces these where they "
            "drift by more than 0.01 rad/s"
        ]
    return []


# -- holding a fit (mavcal.params.projection) ---------------------------------------------------
def hold_board(draft: Draft, target: np.ndarray) -> None:
    """The nearest SENS_BOARD_ROT, the rest in the level adjustment SENS_BOARD_X/Y/Z_OFF."""
    code, _ = nearest_enum(PX4_ENUM, target, ROTATION_CODES)
    draft.values["SENS_BOARD_ROT"] = float(code)
    draft.set(LEVEL_NAMES, matrix_euler_deg(target @ enum_matrix(PX4_ENUM, code).T))


def _hold_external(draft: Draft, sensor: str, i: int, target: np.ndarray) -> None:
    relative = level_adjustment(draft.merged).T @ target
    if sensor == "mag" and draft.allow_custom_rotation and custom_euler_names(i)[0] in draft.current:
        draft.values[rot_name(sensor, i)] = float(CUSTOM_EULER)
        draft.set(custom_euler_names(i), matrix_euler_deg(relative))
    else:
        draft.values[rot_name(sensor, i)] = float(nearest_enum(PX4_ENUM, relative, ROTATION_CODES)[0])


def imu_rotation(draft: Draft, sensor: str, i: int, target: np.ndarray) -> np.ndarray:
    """The board rotation, or the sensor's own CAL_*n_ROT for an external one."""
    if draft.current.get(rot_name(sensor, i), -1) >= 0:
        _hold_external(draft, sensor, i, target)
    return sensor_rotation(draft.merged, sensor, i)


def accel_offsets(draft: Draft, i: int, offset: np.ndarray) -> np.ndarray:
    return offset


def hold_mag(draft: Draft, i: int, k: Affine3, truth: np.ndarray, w: np.ndarray | None = None) -> None:
    """``R @ S @ (x - OFF)``: S symmetric before the rotation."""
    if draft.current.get(rot_name("mag", i), -1) >= 0:
        _hold_external(draft, "mag", i, scipy.linalg.polar(k.A)[0])
    r = sensor_rotation(draft.merged, "mag", i)
    s = sym(r.T @ k.A)
    positive_definite(s, "mag", i, compass_off_by(k.A, r, "right"))
    offset = -np.linalg.solve(r @ s, refit_constant(k, r @ s, truth, w))
    draft.set(offset_names("mag", i), offset)
    draft.set(scale_names("mag", i), np.diag(s))
    draft.set(offdiagonal_names(i), (s[0, 1], s[0, 2], s[1, 2]))


def keep_after_neutral(draft: Draft, sensors: set[str]) -> None:
    """Nothing neutralised needs putting back."""


def rotation_removed(params: Params, sensor: str, i: int, k: np.ndarray) -> np.ndarray:
    return sensor_rotation(params, sensor, i).T @ k


class PX4:
    """PX4 as an :class:`mavcal.params.autopilot.Autopilot`: this module's functions."""

    name = "px4"
    label = NAME
    mav_autopilot = 12  # MAV_AUTOPILOT_PX4
    sensors = SENSORS
    max_instances = MAX_INSTANCES
    param_encoding = "bytewise"
    imu_sources = IMU_STREAMS
    param_files = ("px4.params",)  # QGroundControl's
    #: none to switch off: gyro_calibration (IMU_GYRO_CAL_EN) replaces offsets only where the still mean differs
    #: by more than 0.01 rad/s (Gyroscope::set_offset), so good ones stay, and the switch acts only at the boot
    #: that PX4 SITL refuses over MAVLink; what it learns meanwhile is read per phase (self_learned)
    boot_learners = ()
    started_params = ()  # not measured on PX4: nothing to wait for
    estimator_boot_s = 0.0  # not measured on PX4 (never rebooted by a session): steadiness alone decides
    unlisted: dict[str, tuple[str, ...]] = {}  # PX4 lists every parameter it has
    level_trim_names = ()  # SENS_BOARD_X/Y_OFF level the board inside the sensor chain (hold_board)
    rules = RULES
    live_reload_min = LIVE_RELOAD_MIN
    live_reload_s = LIVE_RELOAD_S

    offset_names = staticmethod(offset_names)
    scale_names = staticmethod(scale_names)
    id_name = staticmethod(id_name)
    instances = staticmethod(instances)
    storage_instance = staticmethod(storage_instance)
    chain = staticmethod(chain)
    stream_chain = staticmethod(stream_chain)
    driver_step = staticmethod(driver_step)
    self_learned = staticmethod(self_learned)
    neutral = staticmethod(neutral)
    needs_reboot = staticmethod(needs_reboot)
    reboot_settles = staticmethod(reboot_settles)
    live_vectors = staticmethod(live_vectors)
    prearm_problems = staticmethod(prearm_problems)
    save_commands = staticmethod(save_commands)
    learner_notes = staticmethod(learner_notes)
    hold_board = staticmethod(hold_board)
    imu_rotation = staticmethod(imu_rotation)
    accel_offsets = staticmethod(accel_offsets)
    hold_mag = staticmethod(hold_mag)
    keep_after_neutral = staticmethod(keep_after_neutral)
    rotation_removed = staticmethod(rotation_removed)
    attitude_trim = staticmethod(attitude_trim)
