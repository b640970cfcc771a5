"""The autopilot's own calibration chain and parameter semantics, per flavour (ArduPilot, PX4).

Written from shared/reference/autopilot_facts.md and ardupilot_observed.md, in the sim's own code
(never mavcal.params). All vectors are SI: m/s², rad/s, gauss; arrays are (N, 3) batches of samples.

ArduPilot (AP_InertialSensor_Backend, AP_Compass_Backend):
    accel  y = R_board @ (INS_ACCSCAL * (x - INS_ACCOFFS))
    gyro   y = R_board @ (x - INS_GYROFFS)
    mag    y = M(DIA, ODI) @ (s * (R_o @ x + COMPASS_OFS))      (mGauss; OFS is ADDED; s = SCALE if in
           [1/1.5, 1.5] else 1; M skipped if DIA is all zero; R_o = COMPASS_ORIENT if external else R_board)
PX4 (sensor_calibration):
    accel  y = R @ (CAL_ACCn_SCALE * (x - CAL_ACCn_OFF))   R = Euler(SENS_BOARD_*_OFF) @ R(SENS_BOARD_ROT)
    gyro   y = R @ (x - CAL_GYROn_OFF)
    mag    y = R @ (S @ (x - CAL_MAGn_OFF))                S symmetric from SCALE/ODIAG (gauss)
    a slot n is used only if CAL_*n_ID equals the sensor's device id, else identity (and board rotation).
    MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN is DENIED, as PX4 SITL answers it; CAL_* apply at once, but each
    vector only if it moved by more than LIVE_RELOAD_MIN (sensor_calibration's set_offset/set_scale/
    set_offdiagonal), or at boot: PX4 SITL kept a 7 mrad/s CAL_GYRO0_*OFF upload out of its gyro (issue 19).

ArduPilot's custom rotations, as ArduCopter SITL showed (notes/issue-11.md, difference 8): CUST_ROT1_*/CUST_ROT2_*
are left out of the parameter list (and its count) while CUST_ROT_ENABLE is 0, at once when it changes, yet
read and set by name; a custom rotation takes the angles in force when it is first built (at boot when enabled,
else at the first use of AHRS_ORIENTATION 101/102, which turns CUST_ROT_ENABLE on), so later angles need a reboot.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from mavcal.sim.attitude import Learning
from mavcal.sim.parameters import INT8, INT16, INT32, REAL32, ParamDef, ParamStore, clamp_int
from mavcal.sim.rotations import euler_matrix, rotation_matrix
from mavcal.sim.truth import Truth

MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
CAP_MISSION_FLOAT, CAP_PARAM_FLOAT, CAP_MISSION_INT, CAP_COMMAND_INT = 1, 2, 4, 8
CAP_PARAM_ENCODE_BYTEWISE, CAP_FTP, CAP_SET_ATTITUDE_TARGET, CAP_MAVLINK2 = 16, 32, 64, 8192
CAP_COMPASS_CALIBRATION, CAP_PARAM_ENCODE_C_CAST = 4096, 131072

_XYZ = "XYZ"
#: what ArduCopter SITL's barometer measured at its home (584 m), Pa
GROUND_PRESSURE_PA = 94503.82
IDENTITY = np.eye(3)  #: no attitude trim (compared by identity: the hot path of every ATTITUDE message)


def _vec_defs(prefix: str, default: float, suffix: str = "") -> list[ParamDef]:
    return [ParamDef(f"{prefix}{a}{suffix}", REAL32, default) for a in _XYZ]


class Firmware:
    """What both flavours share: a parameter store and the hooks the autopilot calls."""

    flavour = ""
    autopilot = 0
    capabilities = 0
    vehicle_name = ""
    default_firmware = ""
    #: messages this flavour can stream (RAW_IMU only exists on ArduPilot)
    streamable: frozenset[str] = frozenset()
    #: how often the firmware reads its compass, Hz (None: with every IMU sample)
    compass_hz: float | None = None
    #: how the onboard estimator's gains shrink after boot (None: constant gains)
    learning: Learning | None = None
    #: the answer to MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: 0 accepted (ArduPilot), 2 denied (PX4 SITL)
    reboot_result = 0
    #: the answer to SET_MESSAGE_INTERVAL for a message it cannot stream: 2 denied, 4 failed (PX4 SITL, RAW_IMU)
    unstreamable_result = 2

    def __init__(self, truth: Truth, state_dir: Path | None) -> None:
        self.truth = truth
        self.registered = True  #: the sensors have registered (the autopilot clears it while it boots)
        path = None if state_dir is None else state_dir / f"params-{self.flavour}.json"
        self.params = ParamStore(self.param_defs(truth), path)
        self.on_boot()

    def param_defs(self, truth: Truth) -> list[ParamDef]:
        raise NotImplementedError

    def on_boot(self) -> None:
        """Read the parameters the real firmware reads only at boot."""

    def parameters_changed(self) -> None:
        """A parameter was set (over the link or by an onboard learner): reload what the firmware reloads."""

    def tick(self, t: float) -> None:
        """The sensor tasks run at FC time ``t`` (before a batch of samples is corrected)."""

    def listed(self) -> list[str]:
        """The parameters PARAM_REQUEST_LIST sends, in order (their positions are the indices)."""
        return [d.name for d in self.params.defs]

    # --- the parameter protocol -------------------------------------------------------------------
    def wire_value(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) as PARAM_VALUE carries them."""
        raise NotImplementedError

    def handle_set(self, name: str, raw4: bytes, ptype: int) -> list[str] | None:
        """Apply a PARAM_SET; returns the names to echo, or None for no reply at all."""
        raise NotImplementedError

    # --- the correction chain ---------------------------------------------------------------------
    def correct_accel(self, i: int, x: np.ndarray, *, estimator: bool = False) -> np.ndarray:
        """``estimator``: as the attitude estimator takes it (differs from the streams only by a chain fault)."""
        raise NotImplementedError

    def correct_gyro(self, i: int, x: np.ndarray, *, calibrating: bool = False) -> np.ndarray:
        """``calibrating``: a gyro calibration is running, so the stored offsets are left out."""
        raise NotImplementedError

    def correct_mag(self, i: int, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def attitude_trim(self) -> np.ndarray:
        """T with the reported attitude R_EB @ T.T (IDENTITY: the flavour levels the board in its sensor chain)."""
        return IDENTITY

    def offset_sign(self, i: int, estimator: bool = False) -> float:
        """-1 for the accel offset of IMU 1 when the truth injects fc.chain_fault="accel_offset_sign" (and in the
        estimator's path only, "estimator_accel_offset_sign")."""
        fault = self.truth.fc.chain_fault
        flipped = fault == "accel_offset_sign" or estimator and fault == "estimator_accel_offset_sign"
        return -1.0 if i == 0 and flipped else 1.0

    def estimator_accel_error(self, i: int) -> np.ndarray | None:
        """What the estimator's accel of IMU i differs from its streams' by (body frame, m/s²; None: nothing).
        The chain is affine, so the difference of a wrong offset sign is the same for every sample."""
        if i != 0 or self.truth.fc.chain_fault != "estimator_accel_offset_sign":
            return None
        zero = np.zeros((1, 3))
        return (self.correct_accel(i, zero, estimator=True) - self.correct_accel(i, zero))[0]

    def scaled_imu_mag(self, i: int, raw: np.ndarray, corrected: np.ndarray) -> np.ndarray:
        """The mag that SCALED_IMU/SCALED_IMU2 carry."""
        return corrected


class ArduPilot(Firmware):
    flavour = "ardupilot"
    autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    capabilities = (
        CAP_MISSION_FLOAT
        | CAP_PARAM_FLOAT
        | CAP_MISSION_INT
        | CAP_COMMAND_INT
        | CAP_SET_ATTITUDE_TARGET
        | CAP_MAVLINK2
        | CAP_COMPASS_CALIBRATION
        | CAP_PARAM_ENCODE_C_CAST
    )
    vehicle_name = "ArduCopter"
    default_firmware = "4.6.2"
    compass_hz = 10.0  # update_batt_compass in ArduCopter's scheduler table
    learning = Learning()  # EKF3: tens of seconds to re-converge after new calibration values
    streamable = frozenset(
        {"RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "HIGHRES_IMU", "ATTITUDE", "ATTITUDE_QUATERNION", "SYSTEM_TIME"}
        | {"EKF_STATUS_REPORT"}
    )
    #: vector parameters: setting one element echoes X, Y and Z (AP_Param::send_parameter)
    VECTORS = (
        "INS_ACCOFFS_", "INS_ACCSCAL_", "INS_ACC2OFFS_", "INS_ACC2SCAL_", "INS_GYROFFS_", "INS_GYR2OFFS_",
        "COMPASS_OFS_", "COMPASS_DIA_", "COMPASS_ODI_", "COMPASS_MOT_",
        "COMPASS_OFS2_", "COMPASS_DIA2_", "COMPASS_ODI2_", "COMPASS_MOT2_", "AHRS_TRIM_",
    )  # fmt: skip

    @staticmethod
    def imu_names(i: int) -> dict[str, str]:
        n = "" if i == 0 else str(i + 1)
        return {
            "accoffs": f"INS_ACC{n}OFFS_" if n else "INS_ACCOFFS_",
            "accscal": f"INS_ACC{n}SCAL_" if n else "INS_ACCSCAL_",
            "gyroffs": f"INS_GYR{n}OFFS_" if n else "INS_GYROFFS_",
            "acc_id": f"INS_ACC{n}_ID",
            "gyr_id": f"INS_GYR{n}_ID",
            "use": f"INS_USE{n}",
            "acc_caltemp": f"INS_ACC{i + 1}_CALTEMP",
            "gyr_caltemp": f"INS_GYR{i + 1}_CALTEMP",
        }

    @staticmethod
    def compass_names(i: int) -> dict[str, str]:
        n = "" if i == 0 else str(i + 1)
        return {
            "ofs": f"COMPASS_OFS{n}_",
            "dia": f"COMPASS_DIA{n}_",
            "odi": f"COMPASS_ODI{n}_",
            "mot": f"COMPASS_MOT{n}_",
            "scale": f"COMPASS_SCALE{n}",
            "orient": f"COMPASS_ORIENT{n}",
            "external": "COMPASS_EXTERNAL" if i == 0 else f"COMPASS_EXTERN{n}",
            "dev_id": f"COMPASS_DEV_ID{n}",
            "use": f"COMPASS_USE{n}",
        }

    def param_defs(self, truth: Truth) -> list[ParamDef]:
        d = [
            ParamDef("FORMAT_VERSION", INT16, 120),
            ParamDef("SYSID_THISMAV", INT16, 1),
            ParamDef("AHRS_EKF_TYPE", INT8, 3),
            ParamDef("AHRS_ORIENTATION", INT8, 0),
            *_vec_defs("AHRS_TRIM_", 0.0),
            ParamDef("ARMING_ACCTHRESH", REAL32, 0.75),
            ParamDef("CUST_ROT_ENABLE", INT8, 0),
            ParamDef("BARO1_GND_PRESS", REAL32, GROUND_PRESSURE_PA),
        ]
        for k in (1, 2):
            d += [ParamDef(f"CUST_ROT{k}_{a}", REAL32, 0.0) for a in ("ROLL", "PITCH", "YAW")]
        d += [
            ParamDef("INS_GYR_CAL", INT8, 1),
            ParamDef("INS_ACCEL_FILTER", INT16, 20),
            ParamDef("INS_GYRO_FILTER", INT16, 20),
        ]
        for i, imu in enumerate(truth.imu):
            n = self.imu_names(i)
            d += [
                *_vec_defs(n["accoffs"], 0.001),
                *_vec_defs(n["accscal"], 1.001),
                *_vec_defs(n["gyroffs"], 0.0),
                ParamDef(n["acc_id"], INT32, imu.accel_id),
                ParamDef(n["gyr_id"], INT32, imu.gyro_id),
                ParamDef(n["use"], INT8, 1),
                ParamDef(n["acc_caltemp"], REAL32, -300.0),
                ParamDef(n["gyr_caltemp"], REAL32, -300.0),
                ParamDef(f"INS_TCAL{i + 1}_ENABLE", INT8, 0),
            ]
        d += [
            ParamDef("COMPASS_ENABLE", INT8, 1),
            ParamDef("COMPASS_AUTODEC", INT8, 1),
            ParamDef("COMPASS_DEC", REAL32, 0.0),
            ParamDef("COMPASS_LEARN", INT8, 0),
            ParamDef("COMPASS_OFFS_MAX", INT16, 1800),
            ParamDef("COMPASS_MOTCT", INT8, 0),
            ParamDef("COMPASS_CAL_FIT", REAL32, 16.0),
            ParamDef("COMPASS_AUTO_ROT", INT8, 2),
        ]
        for i, comp in enumerate(truth.compass):
            n = self.compass_names(i)
            d += [
                *_vec_defs(n["ofs"], 0.0),
                *_vec_defs(n["dia"], 1.0),
                *_vec_defs(n["odi"], 0.0),
                *_vec_defs(n["mot"], 0.0),
                ParamDef(n["scale"], REAL32, 0.0),
                ParamDef(n["orient"], INT8, 0),
                ParamDef(n["external"], INT8, 1 if comp.external else 0),
                ParamDef(n["dev_id"], INT32, comp.device_id),
                ParamDef(n["use"], INT8, 1),
                ParamDef(f"COMPASS_PRIO{i + 1}_ID", INT32, comp.device_id),
            ]
        return d

    CUSTOM = tuple(f"CUST_ROT{k}_{a}" for k in (1, 2) for a in ("ROLL", "PITCH", "YAW"))
    #: AP_PARAM_FLAG_INTERNAL_USE_ONLY: the firmware writes them, a PARAM_SET is refused
    INTERNAL_USE_ONLY = frozenset({"BARO1_GND_PRESS"})
    _boots = -1  #: boots so far (the first is 0)

    def on_boot(self) -> None:
        """AP_CustomRotations::init: every custom rotation is built now if enabled, else at its first use. The
        barometer measures the ground pressure afresh (never quite the same twice: here 0.5 Pa more each boot)."""
        self._boots += 1
        self.params.set("BARO1_GND_PRESS", GROUND_PRESSURE_PA + 0.5 * self._boots)
        self._custom: dict[int, np.ndarray] = {}
        if self.params["CUST_ROT_ENABLE"]:
            for k in (1, 2):
                self._build_custom(k)

    def _build_custom(self, k: int) -> np.ndarray:
        roll, pitch, yaw = (float(self.params[f"CUST_ROT{k}_{a}"]) for a in ("ROLL", "PITCH", "YAW"))
        self._custom[k] = euler_matrix(roll, pitch, yaw)
        return self._custom[k]

    def listed(self) -> list[str]:
        """AP_Param hides the rest of a group whose enable is 0 from the list (not from reads by name)."""
        names = super().listed()
        return names if self.params["CUST_ROT_ENABLE"] else [n for n in names if n not in self.CUSTOM]

    def rotation(self, value: float) -> np.ndarray:
        """A rotation enum value as a matrix (101/102: the custom rotation as it was built; building one turns
        CUST_ROT_ENABLE on, as AP_CustomRotations::get_rotation does)."""
        v = int(value)
        if v in (101, 102):
            found = self._custom.get(v - 100)
            if found is None:
                found = self._build_custom(v - 100)
                if not self.params["CUST_ROT_ENABLE"]:
                    self.params.set("CUST_ROT_ENABLE", 1)
            return found
        r = rotation_matrix(v)
        return np.eye(3) if r is None else r  # AP flags a bad rotation and leaves the vector alone

    @property
    def board(self) -> np.ndarray:
        return self.rotation(self.params["AHRS_ORIENTATION"])

    def attitude_trim(self) -> np.ndarray:
        """AHRS_TRIM_X/Y (rad): the AHRS reports the vehicle body, R_EB @ T.T with T = from_euler(x, y, 0)
        (AP_AHRS update_trim_rotation_matrices); the IMU streams never carry it."""
        p = self.params
        if p["AHRS_TRIM_X"] == 0 and p["AHRS_TRIM_Y"] == 0:
            return IDENTITY
        return euler_matrix(math.degrees(p["AHRS_TRIM_X"]), math.degrees(p["AHRS_TRIM_Y"]), 0.0)

    # wire encoding: C-cast floats, the type code says how to read them
    def wire_value(self, name: str) -> tuple[float, int]:
        if not self.registered and name in self._registration_ids():  # the IMU has not registered yet
            return 0.0, self.params.definition(name).type
        return float(self.params[name]), self.params.definition(name).type

    def _registration_ids(self) -> set[str]:
        """INS_ACCn_ID / INS_GYRn_ID: written when the IMU registers at the end of boot (SITL reads 0 before)."""
        return {self.imu_names(i)[k] for i in range(len(self.truth.imu)) for k in ("acc_id", "gyr_id")}

    def handle_set(self, name: str, raw4: bytes, ptype: int) -> list[str] | None:
        if name not in self.params:
            return None  # unknown names are silently ignored
        if name in self.INTERNAL_USE_ONLY:
            return [name]  # "Param write denied": the value in force is echoed
        value = struct.unpack("<f", raw4)[0]
        if not math.isfinite(value):
            return None
        d = self.params.definition(name)
        if d.type == REAL32:
            self.params.set(name, value)
        else:  # AP_Param::set_float: +/-0.01 rounding, clamp to the type, C cast
            v = value + (0.01 if value >= 0 else -0.01)
            self.params.set(name, clamp_int(v, d.type))
        for prefix in self.VECTORS:
            if name.startswith(prefix) and name[len(prefix) :] in _XYZ:
                return [f"{prefix}{a}" for a in _XYZ]
        return [name]

    # the correction chain
    def correct_accel(self, i: int, x: np.ndarray, *, estimator: bool = False) -> np.ndarray:
        n = self.imu_names(i)
        offs = np.asarray(self.params.vec(n["accoffs"])) * self.offset_sign(i, estimator)
        scal = np.asarray(self.params.vec(n["accscal"]))
        return ((x - offs) * scal) @ self.board.T

    def correct_gyro(self, i: int, x: np.ndarray, *, calibrating: bool = False) -> np.ndarray:
        n = self.imu_names(i)
        offs = 0.0 if calibrating else np.asarray(self.params.vec(n["gyroffs"]))
        return (x - offs) @ self.board.T

    def correct_mag(self, i: int, x: np.ndarray) -> np.ndarray:
        n = self.compass_names(i)
        p = self.params
        r = self.rotation(p[n["orient"]]) if p[n["external"]] else self.board
        mg = x * 1000.0 @ r.T + np.asarray(p.vec(n["ofs"]))
        s = p[n["scale"]]
        if 1 / 1.5 <= s <= 1.5:
            mg = mg * s
        dia, odi = p.vec(n["dia"]), p.vec(n["odi"])
        if any(dia):
            m = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
            mg = mg @ m.T
        return mg / 1000.0


#: PX4's sensor_calibration setters take a reloaded CAL_* vector only when it differs from the one in force by
#: more than this (Gyroscope::set_offset 0.01 rad/s; Accelerometer offset/scale, Magnetometer scale/offdiagonal
#: 0.01; Magnetometer offset 0.005 gauss in PX4 main: the larger is emulated), or when none was loaded yet (boot)
LIVE_RELOAD_MIN = 0.01
#: ... and they look at parameter_update at most once a second (VehicleIMU, VehicleMagnetometer: a
#: uORB::SubscriptionInterval of 1 s): on PX4 SITL a value set and set back 84 ms later never reached the gyro
PARAM_CHECK_S = 1.0
_LIVE_VECTORS = {"ACC": ("OFF", "SCALE"), "GYRO": ("OFF",), "MAG": ("OFF", "SCALE", "ODIAG")}


class Px4(Firmware):
    flavour = "px4"
    autopilot = MAV_AUTOPILOT_PX4
    capabilities = (
        CAP_MISSION_FLOAT
        | CAP_PARAM_FLOAT
        | CAP_MISSION_INT
        | CAP_COMMAND_INT
        | CAP_PARAM_ENCODE_BYTEWISE
        | CAP_FTP
        | CAP_SET_ATTITUDE_TARGET
        | CAP_MAVLINK2
    )
    vehicle_name = "PX4"
    default_firmware = "1.15.4"
    reboot_result = 2
    unstreamable_result = 4
    streamable = frozenset(
        {"SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "HIGHRES_IMU", "ATTITUDE", "ATTITUDE_QUATERNION", "SYSTEM_TIME"}
    )
    SLOTS = 4

    def param_defs(self, truth: Truth) -> list[ParamDef]:
        d = [
            ParamDef("MAV_SYS_ID", INT32, 1),
            ParamDef("SYS_AUTOSTART", INT32, 4001),
            ParamDef("IMU_GYRO_CAL_EN", INT32, 1),  # the online gyro calibration (mavcal.sim.px4_gyro_cal)
            ParamDef("SENS_IMU_AUTOCAL", INT32, 1),  # learns from the EKF's biases only armed or uncalibrated
            ParamDef("SENS_BOARD_ROT", INT32, 0),
            ParamDef("SENS_BOARD_X_OFF", REAL32, 0.0),
            ParamDef("SENS_BOARD_Y_OFF", REAL32, 0.0),
            ParamDef("SENS_BOARD_Z_OFF", REAL32, 0.0),
        ]
        for kind in ("ACC", "GYRO", "MAG"):
            ids = (
                [imu.accel_id for imu in truth.imu]
                if kind == "ACC"
                else [imu.gyro_id for imu in truth.imu]
                if kind == "GYRO"
                else [c.device_id for c in truth.compass]
            )
            for n in range(self.SLOTS):
                base = f"CAL_{kind}{n}_"
                dev = ids[n] if n < len(ids) else 0
                rot = -1
                if kind == "MAG" and n < len(truth.compass) and truth.compass[n].external:
                    rot = 0
                d += [
                    ParamDef(base + "ID", INT32, dev),
                    ParamDef(base + "PRIO", INT32, 50 if dev else -1),
                    ParamDef(base + "ROT", INT32, rot),
                    *_vec_defs(base, 0.0, "OFF"),
                ]
                if kind != "GYRO":
                    d += _vec_defs(base, 1.0, "SCALE")
                if kind == "MAG":
                    d += _vec_defs(base, 0.0, "ODIAG") + _vec_defs(base, 0.0, "COMP")
        return d

    def on_boot(self) -> None:
        """Every CAL_* vector loaded, whatever its size."""
        self._in_force: dict[tuple[str, str], np.ndarray] = {}
        self._reload(boot=True)
        self._changed, self._checked = False, -math.inf

    def parameters_changed(self) -> None:
        self._changed = True

    def tick(self, t: float) -> None:
        """A parameter change is seen at the first sensor cycle PARAM_CHECK_S after the last one seen."""
        if self._changed and t >= self._checked + PARAM_CHECK_S:
            self._reload()
            self._changed, self._checked = False, t

    def _reload(self, boot: bool = False) -> None:
        """ParametersUpdate of each sensor's calibration: a vector that moved by LIVE_RELOAD_MIN or less stays."""
        for kind, suffixes in _LIVE_VECTORS.items():
            for n in range(self.SLOTS):
                for suffix in suffixes:
                    key = (f"CAL_{kind}{n}_", suffix)
                    new = np.asarray(self.params.vec(*key), float)
                    if boot or np.linalg.norm(new - self._in_force[key]) > LIVE_RELOAD_MIN:
                        self._in_force[key] = new

    def _vec(self, slot: str, suffix: str) -> np.ndarray:
        """A CAL_* vector as the running calibration holds it (not necessarily as the parameters say)."""
        return self._in_force[(slot, suffix)]

    def wire_value(self, name: str) -> tuple[float, int]:
        d = self.params.definition(name)
        v = self.params[name]
        if d.type == REAL32:
            return float(v), REAL32
        return struct.unpack("<f", struct.pack("<i", int(v)))[0], d.type  # bytewise

    def handle_set(self, name: str, raw4: bytes, ptype: int) -> list[str] | None:
        if name not in self.params:
            return None
        d = self.params.definition(name)
        if ptype != d.type:
            return None  # PX4 prints an error on its console and sends nothing
        if d.type == REAL32:
            value = struct.unpack("<f", raw4)[0]
            if not math.isfinite(value):
                return None
            self.params.set(name, value)
        else:
            self.params.set(name, struct.unpack("<i", raw4)[0])
        self.parameters_changed()
        return [name]

    def _level(self) -> np.ndarray:
        p = self.params
        return euler_matrix(float(p["SENS_BOARD_X_OFF"]), float(p["SENS_BOARD_Y_OFF"]), float(p["SENS_BOARD_Z_OFF"]))

    def _rot(self, value: float) -> np.ndarray:
        r = rotation_matrix(int(value))
        return np.eye(3) if r is None else r

    def _slot(self, kind: str, device_id: int) -> str | None:
        for n in range(self.SLOTS):
            if device_id and self.params[f"CAL_{kind}{n}_ID"] == device_id:
                return f"CAL_{kind}{n}_"
        return None

    def _board(self) -> np.ndarray:
        return self._level() @ self._rot(self.params["SENS_BOARD_ROT"])

    def correct_accel(self, i: int, x: np.ndarray, *, estimator: bool = False) -> np.ndarray:
        slot = self._slot("ACC", self.truth.imu[i].accel_id)
        if slot is None:
            return x @ self._board().T
        off = self._vec(slot, "OFF") * self.offset_sign(i, estimator)
        scale = self._vec(slot, "SCALE")
        return ((x - off) * scale) @ self._board().T

    def correct_gyro(self, i: int, x: np.ndarray, *, calibrating: bool = False) -> np.ndarray:
        slot = self._slot("GYRO", self.truth.imu[i].gyro_id)
        off = 0.0 if slot is None else self._vec(slot, "OFF")
        return (x - off) @ self._board().T

    def correct_mag(self, i: int, x: np.ndarray) -> np.ndarray:
        slot = self._slot("MAG", self.truth.compass[i].device_id)
        if slot is None:
            return x @ self._board().T
        p = self.params
        rot = p[slot + "ROT"]  # -1: internal, rotated with the board
        r = self._level() @ self._rot(rot) if rot >= 0 else self._board()
        sx, sy, sz = self._vec(slot, "SCALE")
        ox, oy, oz = self._vec(slot, "ODIAG")
        s = np.array([[sx, ox, oy], [ox, sy, oz], [oy, oz, sz]])
        off = self._vec(slot, "OFF")
        return (x - off) @ s.T @ r.T

    def scaled_imu_mag(self, i: int, raw: np.ndarray, corrected: np.ndarray) -> np.ndarray:
        return raw  # PX4's SCALED_IMUn mag is the driver's sensor_mag, uncalibrated

    def gyro_offsets(self, i: int) -> tuple[list[str], np.ndarray]:
        """The CAL_GYROn_*OFF names of IMU i's slot (none if no slot matches) and the offsets in force."""
        slot = self._slot("GYRO", self.truth.imu[i].gyro_id)
        if slot is None:
            return [], np.zeros(3)
        return [f"{slot}{a}OFF" for a in _XYZ], self._vec(slot, "OFF")


FLAVOURS: dict[str, type[Firmware]] = {"ardupilot": ArduPilot, "px4": Px4}
