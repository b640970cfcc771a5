"""Project a full fit onto the parameters an autopilot can hold, and say what is lost.

A fit gives per (sensor, instance) ``y_cal = K @ y_raw + b`` on raw (neutral) data. The firmware holds
less (autopilot_facts.md §6): accel ``R @ D`` with ONE board rotation R shared by all IMUs, gyro ``R``
only, compass a symmetric soft-iron matrix after (ArduPilot) or before (PX4) a rotation. The rotation
comes from the polar decomposition of K, scales from ``diag(R.T @ K)``, and the offsets are refitted
under the constrained matrix over the orientation envelope. A reflection (det K < 0) is refused.
What remains is reported as the residual model and its worst-case angle error over the envelope.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.spatial.transform import Rotation

from mavcal.conventions.frames import G0, body_field, specific_force
from mavcal.conventions.sensor_model import Affine3
from mavcal.conventions.units import MGAUSS
from mavcal.errors import ParamError
from mavcal.params import ardupilot, px4
from mavcal.params.firmware import firmware
from mavcal.params.rotations import ARDUPILOT_ENUM, PX4_ENUM, enum_matrix, matrix_euler_deg, nearest_enum
from mavcal.params.values import Params, f32

Key = tuple[str, int]
LABEL = {"acc": "accelerometer", "gyro": "gyro", "mag": "compass"}
#: Rotations closer than this to an enum entry are that entry (rad).
ENUM_TOLERANCE = 1e-6
#: Below this worst-case error (deg) a sensor counts as held exactly.
EXACT_DEG = 1e-6
#: Stand-in for an exactly zero ArduPilot accel offset, which fails the pre-arm check (m/s², §1.5).
NONZERO_ACCEL_OFFSET = 1e-6
#: Largest angle between two IMUs' fitted axes that one shared board rotation may hold (deg): the angle at
#: which two accelerometers at 1 g differ by ArduPilot's "Accels inconsistent" limit, ARMING_ACCTHRESH
#: 0.75 m/s² (autopilot_facts.md §6). Beyond it a stream, a driver orientation or the board is wrong.
IMU_DISAGREEMENT_DEG = float(np.degrees(2 * np.arcsin(0.75 / (2 * G0))))


@dataclass(frozen=True)
class Envelope:
    """True values the vehicle will see: specific force (m/s²), rates (rad/s), field (gauss), (N, 3) each."""

    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray

    @classmethod
    def sphere(cls, n: int = 400, g: float = G0, rate_rad_s: float = 1.0, field_gauss: float = 0.5) -> Envelope:
        """Every orientation: n directions spread evenly (Fibonacci) over the sphere, in antipodal pairs
        so that the mean is zero and a refitted offset is the zero-input reading."""
        k = np.arange(n // 2) + 0.5
        polar = np.arccos(1 - k / (n // 2))
        azimuth = np.pi * (1 + 5**0.5) * k
        half = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)
        u = np.concatenate([half, -half])
        return cls(g * u, rate_rad_s * u, field_gauss * u)

    @classmethod
    def from_attitudes(
        cls, euler: np.ndarray, field_ned_gauss: np.ndarray, g: float = G0, rate_rad_s: float = 1.0
    ) -> Envelope:
        """The attitudes (N, 3) (roll, pitch, yaw) the vehicle will hold, e.g. the rig's poses or a
        flight envelope: specific force and field there; rates over every direction."""
        euler = np.atleast_2d(np.asarray(euler, dtype=float))
        sphere = cls.sphere(n=max(2 * len(euler), 100), rate_rad_s=rate_rad_s)
        return cls(specific_force(euler, g), body_field(euler, field_ned_gauss), sphere.gyro)

    def of(self, sensor: str) -> np.ndarray:
        return getattr(self, sensor)


@dataclass(frozen=True)
class Loss:
    """What the autopilot cannot hold of one sensor's fit (messages number instances from 1).

    ``residual`` maps the fully calibrated value to what the autopilot will output instead
    (identity when nothing is lost); ``worst_deg`` is its largest angle error over the envelope
    (for the gyro: attitude error accumulated over a 90 deg turn).
    """

    sensor: str
    instance: int
    residual: Affine3
    worst_deg: float
    lost: str
    message: str

    @property
    def exact(self) -> bool:
        return self.worst_deg < EXACT_DEG


@dataclass(frozen=True)
class Projection:
    flavour: str
    values: dict[str, float]  #: the parameters to upload
    held: dict[Key, Affine3]  #: the chain the autopilot will apply to raw data with those values
    losses: tuple[Loss, ...]
    reboot: tuple[str, ...]  #: changed parameters that act only after a reboot
    notes: tuple[str, ...] = field(default=())

    def summary(self) -> str:
        return "\n".join([loss.message for loss in self.losses] + list(self.notes))


def _mean_rotation(matrices: list[np.ndarray]) -> np.ndarray:
    return Rotation.from_matrix(np.stack(matrices)).mean().as_matrix()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle of the rotation between two rotation matrices."""
    return float(np.degrees(Rotation.from_matrix(a.T @ b).magnitude()))


def _check_imus_agree(flavour: str, rotations: dict[Key, np.ndarray]) -> None:
    """Refuse one shared board rotation for IMUs whose axes disagree by more than IMU_DISAGREEMENT_DEG,
    naming the pair and the angle (the mean rotation would be wrong for every one of them, and for
    each internal compass that shares it)."""
    keys = sorted(rotations)
    worst = max(
        ((_angle_deg(rotations[a], rotations[b]), a, b) for n, a in enumerate(keys) for b in keys[n + 1 :]),
        default=(0.0, None, None),
    )
    angle, a, b = worst
    if angle > IMU_DISAGREEMENT_DEG:
        raise ParamError(
            f"{LABEL[a[0]]} {a[1] + 1} and {LABEL[b[0]]} {b[1] + 1} disagree in orientation by {angle:.1f} deg "
            f"(at most {IMU_DISAGREEMENT_DEG:.1f} deg, ARMING_ACCTHRESH at 1 g): {firmware(flavour).NAME} applies one "
            "board rotation to every IMU and internal compass, so no parameter set can hold both; check the "
            "driver orientation of each IMU and which stream carries which IMU"
        )


def _refit_constant(k: Affine3, a_held: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Best c in ``a_held @ x + c`` over the envelope: x are the raw values the fit maps to the truth."""
    raw = k.inverse().apply(truth)
    return truth.mean(axis=0) - a_held @ raw.mean(axis=0)


def _sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def _compass_off_by(k: np.ndarray, r: np.ndarray, side: str) -> str:
    """How far a compass's fitted axes are from the rotation the firmware applies to it, in words."""
    angle = _angle_deg(scipy.linalg.polar(k, side=side)[0], r)
    return f"its fitted axes are {angle:.1f} deg from the rotation applied to it"


def _positive_definite(s: np.ndarray, sensor: str, instance: int, why: str) -> None:
    if np.linalg.eigvalsh(s).min() <= 0:
        raise ParamError(
            f"{LABEL[sensor]} {instance + 1}: its soft-iron matrix is not positive definite under the chosen "
            f"rotation ({why})"
        )


class _Builder:
    def __init__(self, flavour: str, current: Params, allow_custom_rotation: bool) -> None:
        self.flavour = flavour
        self.current = current
        self.custom = allow_custom_rotation
        self.values: dict[str, float] = {}
        self.notes: list[str] = []

    @property
    def merged(self) -> dict[str, float]:
        return {**self.current, **self.values}

    # --- rotations -------------------------------------------------------------------------
    def board(self, target: np.ndarray) -> None:
        """Choose the shared board rotation closest to ``target`` that the firmware can hold."""
        if self.flavour == "px4":
            code, _ = nearest_enum(PX4_ENUM, target, px4.ROTATION_CODES)
            level = matrix_euler_deg(target @ enum_matrix(PX4_ENUM, code).T)
            self.values["SENS_BOARD_ROT"] = float(code)
            self.values.update(dict(zip(px4.LEVEL_NAMES, level, strict=True)))
            return
        code, distance = nearest_enum(ARDUPILOT_ENUM, target)
        if distance > ENUM_TOLERANCE and self.custom and "CUST_ROT1_ROLL" in self.current:
            self._custom_ardupilot(1, target)
            self.values["AHRS_ORIENTATION"] = 101.0
        else:
            self.values["AHRS_ORIENTATION"] = float(code)

    def _custom_ardupilot(self, n: int, target: np.ndarray) -> None:
        names = ardupilot.custom_rotation_names(n)
        self.values.update(dict(zip(names, matrix_euler_deg(target), strict=True)))
        if "CUST_ROT_ENABLE" in self.current:
            self.values["CUST_ROT_ENABLE"] = 1.0

    def external_ardupilot_compass(self, i: int, target: np.ndarray) -> None:
        """CUST_ROT2 for the first external compass that needs it; any other keeps its nearest enum."""
        code, distance = nearest_enum(ARDUPILOT_ENUM, target)
        free = "CUST_ROT2_ROLL" not in self.values and "CUST_ROT2_ROLL" in self.current
        if distance > ENUM_TOLERANCE and self.custom and free:
            self._custom_ardupilot(2, target)
            code = 102
        self.values[ardupilot.compass_orient_name(i)] = float(code)

    def external_px4(self, sensor: str, i: int, target: np.ndarray) -> None:
        relative = px4.level_adjustment(self.merged).T @ target
        if sensor == "mag" and self.custom and px4.custom_euler_names(i)[0] in self.current:
            self.values[px4.rot_name(sensor, i)] = float(px4.CUSTOM_EULER)
            self.values.update(dict(zip(px4.custom_euler_names(i), matrix_euler_deg(relative), strict=True)))
        else:
            self.values[px4.rot_name(sensor, i)] = float(nearest_enum(PX4_ENUM, relative, px4.ROTATION_CODES)[0])

    def imu_rotation(self, sensor: str, i: int, target: np.ndarray) -> np.ndarray:
        if self.flavour == "ardupilot":
            return ardupilot.board_rotation(self.merged)
        if self.current.get(px4.rot_name(sensor, i), -1) >= 0:
            self.external_px4(sensor, i, target)
        return px4.sensor_rotation(self.merged, sensor, i)

    # --- sensors ---------------------------------------------------------------------------
    def accel(self, i: int, k: Affine3, truth: np.ndarray) -> None:
        r = self.imu_rotation("acc", i, scipy.linalg.polar(k.A)[0])
        d = np.diag(r.T @ k.A)
        if (d <= 0).any():
            raise ParamError(
                f"accelerometer {i + 1}: an axis points against the board rotation (scale {d.min():.3g} <= 0)"
            )
        a = r @ np.diag(d)
        offset = -np.linalg.solve(a, _refit_constant(k, a, truth))
        if self.flavour == "ardupilot":
            if not any(f32(v) for v in offset):
                offset[0] = NONZERO_ACCEL_OFFSET
                self.notes.append(
                    f"accelerometer {i + 1}: X offset set to {NONZERO_ACCEL_OFFSET} m/s², not 0, for the pre-arm check"
                )
            names = ardupilot.accel_offset_names(i), ardupilot.accel_scale_names(i)
        else:
            names = px4.offset_names("acc", i), px4.scale_names("acc", i)
        self.values.update(dict(zip(names[0], offset, strict=True)) | dict(zip(names[1], d, strict=True)))

    def gyro(self, i: int, k: Affine3, truth: np.ndarray) -> None:
        r = self.imu_rotation("gyro", i, scipy.linalg.polar(k.A)[0])
        offset = -r.T @ _refit_constant(k, r, truth)
        names = ardupilot.gyro_offset_names(i) if self.flavour == "ardupilot" else px4.offset_names("gyro", i)
        self.values.update(dict(zip(names, offset, strict=True)))

    def mag_ardupilot(self, i: int, k: Affine3, truth: np.ndarray) -> None:
        if self.current.get(ardupilot.compass_external_name(i), 0) != 0:
            self.external_ardupilot_compass(i, scipy.linalg.polar(k.A, side="left")[0])
        r = ardupilot.compass_rotation(self.merged, i)
        s_m = _sym(k.A @ r.T)
        why = _compass_off_by(k.A, r, "left")
        _positive_definite(s_m, "mag", i, why)
        ofs = np.linalg.solve(s_m, _refit_constant(k, s_m @ r, truth))
        diag = np.diag(s_m)
        lo, hi = ardupilot.COMPASS_SCALE_RANGE
        scale = 0.0 if ((diag >= 0.8) & (diag <= 1.2)).all() else float(diag.mean())
        if scale and not lo <= scale <= hi:
            raise ParamError(
                f"compass {i + 1}: its mean scale {scale:.3g} is outside COMPASS_SCALE's [{lo:.3f}, {hi}] ({why})"
            )
        m = s_m / (scale or 1.0)
        self.values.update(dict(zip(ardupilot.compass_offset_names(i), ofs / MGAUSS, strict=True)))
        self.values.update(dict(zip(ardupilot.compass_diagonal_names(i), np.diag(m), strict=True)))
        self.values.update(dict(zip(ardupilot.compass_offdiagonal_names(i), (m[0, 1], m[0, 2], m[1, 2]), strict=True)))
        self.values[ardupilot.compass_scale_name(i)] = scale

    def mag_px4(self, i: int, k: Affine3, truth: np.ndarray) -> None:
        if self.current.get(px4.rot_name("mag", i), -1) >= 0:
            self.external_px4("mag", i, scipy.linalg.polar(k.A)[0])
        r = px4.sensor_rotation(self.merged, "mag", i)
        s = _sym(r.T @ k.A)
        _positive_definite(s, "mag", i, _compass_off_by(k.A, r, "right"))
        offset = -np.linalg.solve(r @ s, _refit_constant(k, r @ s, truth))
        self.values.update(dict(zip(px4.offset_names("mag", i), offset, strict=True)))
        self.values.update(dict(zip(px4.scale_names("mag", i), np.diag(s), strict=True)))
        self.values.update(dict(zip(px4.offdiagonal_names(i), (s[0, 1], s[0, 2], s[1, 2]), strict=True)))


def _fmt(x: float) -> str:
    return np.format_float_positional(x, precision=2, unique=False, fractional=False, trim="-")


#: What each sensor's held model cannot represent (autopilot_facts.md §6).
LOST_PARTS = {"acc": ("cross", "misalignment"), "gyro": ("scale", "cross", "misalignment"), "mag": ("misalignment",)}


def _lost_parts(sensor: str, q: np.ndarray) -> str:
    """Name the unrepresentable parts of q, the fit's matrix with the held rotation taken out.

    Normalised ``C = diag(q)^-1/2 q diag(q)^-1/2``: its symmetric off-diagonal is cross-axis coupling;
    the rotation in q's polar decomposition is what the shared/fixed rotation does not follow;
    ``diag(q) - 1`` is scale.
    """
    d = np.sqrt(np.abs(np.diag(q)))
    sym = _sym(q / np.outer(d, d))
    size = {
        "scale": (np.abs(np.diag(q) - 1).max() * 100, "% scale", 1e-3),
        "cross": (np.abs(sym - np.diag(np.diag(sym))).max() * 100, "% cross-axis", 1e-3),
        "misalignment": (
            np.degrees(Rotation.from_matrix(scipy.linalg.polar(q)[0]).magnitude()),
            "deg misalignment",
            1e-4,
        ),
    }
    parts = [f"{_fmt(size[p][0])} {size[p][1]}" for p in LOST_PARTS[sensor] if size[p][0] > size[p][2]]
    return " and ".join(parts) or "offset"


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between row vectors, well conditioned near zero (atan2 of cross and dot)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


def _loss(
    name: str, sensor: str, instance: int, label: str, k: Affine3, held: Affine3, q: np.ndarray, truth: np.ndarray
) -> Loss:
    residual = k.inverse().then(held)
    out = residual.apply(truth)
    if sensor == "gyro":
        errors = np.linalg.norm(out - truth, axis=1) / np.linalg.norm(truth, axis=1) * 90.0
        kind = "attitude error per 90 deg turn"
    else:
        errors = _angles_deg(out, truth)
        kind = "tilt error" if sensor == "acc" else "heading error"
    worst = float(errors.max())
    if worst < EXACT_DEG:
        return Loss(sensor, instance, residual, worst, "", f"{name} holds {label}'s calibration exactly")
    lost = _lost_parts(sensor, q)
    message = f"{name} cannot hold {label}'s {lost}: up to {_fmt(worst)} deg of {kind} remains"
    return Loss(sensor, instance, residual, worst, lost, message)


def project(
    flavour: str,
    fit: Mapping[Key, Affine3],
    current: Params,
    *,
    envelope: Envelope | None = None,
    allow_custom_rotation: bool = True,
) -> Projection:
    """The best parameter set for ``fit`` (keys ("acc"|"gyro"|"mag", instance)) on this vehicle.

    Instances are those of the streams (a Series' instance); ArduPilot's compass streams follow the
    priority order, mapped here to the parameter blocks by device id. ``current`` is the vehicle's
    parameter set (which instances exist, which compasses are external).
    A custom rotation (ArduPilot CUST_ROTn, PX4 CAL_MAGn_ROT=100) holds any misalignment but needs a
    reboot; with ``allow_custom_rotation=False`` the nearest fixed rotation is kept and the rest is lost.
    """
    fw = firmware(flavour)
    env = envelope or Envelope.sphere()
    for sensor, _ in fit:
        if sensor not in LABEL:
            raise ParamError(f"unknown sensor {sensor!r} in the fit (acc, gyro, mag)")
    slot = {key: fw.storage_instance(current, *key) for key in fit}  #: the parameter block of each stream
    for (sensor, i), k in fit.items():
        if slot[(sensor, i)] not in fw.instances(current, sensor):
            raise ParamError(f"{fw.NAME} has no {LABEL[sensor]} {i + 1} (its calibration parameters are missing)")
        if not (np.isfinite(k.A).all() and np.isfinite(k.c).all()):
            raise ParamError(f"{LABEL[sensor]} {i + 1}: the fit has non-finite numbers (K or b)")
        if np.linalg.det(k.A) <= 0:
            raise ParamError(
                f"{LABEL[sensor]} {i + 1}: the fit is a reflection (det K = {np.linalg.det(k.A):.3g}); no rotation and "
                "positive scales can hold it: fix the driver orientation or the data frame upstream"
            )
    b = _Builder(flavour, current, allow_custom_rotation)
    imu = {key: scipy.linalg.polar(k.A)[0] for key, k in fit.items() if key[0] == "acc"} or {
        key: scipy.linalg.polar(k.A)[0] for key, k in fit.items() if key[0] == "gyro"
    }
    if imu:
        _check_imus_agree(flavour, imu)
        b.board(_mean_rotation([imu[key] for key in sorted(imu)]))
    for (sensor, i), k in sorted(fit.items()):
        truth, j = env.of(sensor), slot[(sensor, i)]
        if sensor == "acc":
            b.accel(j, k, truth)
        elif sensor == "gyro":
            b.gyro(j, k, truth)
        elif flavour == "ardupilot":
            b.mag_ardupilot(j, k, truth)
        else:
            b.mag_px4(j, k, truth)
    if flavour == "ardupilot" and "COMPASS_MOTCT" in current and any(s == "mag" for s, _ in fit):
        b.values["COMPASS_MOTCT"] = float(current["COMPASS_MOTCT"])  # neutralising turned it off: put it back
    merged = b.merged
    held = {key: fw.chain(merged, key[0], slot[key]) for key in fit}
    counts = {s: sum(1 for (t, _) in fit if t == s) for s in LABEL}
    losses = []
    for s, i in sorted(fit):
        label = f"this {LABEL[s]}" if counts[s] == 1 else f"{LABEL[s]} {i + 1}"
        q = _rotation_removed(flavour, merged, s, slot[(s, i)], fit[(s, i)].A)
        losses.append(_loss(fw.NAME, s, i, label, fit[(s, i)], held[(s, i)], q, env.of(s)))
    reboot = tuple(n for n, v in b.values.items() if fw.needs_reboot(n) and f32(current.get(n, np.nan)) != f32(v))
    values = {n: float(v) for n, v in b.values.items()}
    return Projection(flavour, values, held, tuple(losses), reboot, tuple(b.notes))


def _rotation_removed(flavour: str, params: Params, sensor: str, i: int, k: np.ndarray) -> np.ndarray:
    """K with the rotation the firmware will apply taken out, on the side the firmware applies it."""
    if flavour == "ardupilot":
        if sensor == "mag":
            return k @ ardupilot.compass_rotation(params, i).T
        return ardupilot.board_rotation(params).T @ k
    return px4.sensor_rotation(params, sensor, i).T @ k
