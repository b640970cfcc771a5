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
from functools import partial

import numpy as np
import scipy.linalg
from scipy.spatial.transform import Rotation

from mavcal.conventions.frames import G0, body_field, specific_force
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import ParamError
from mavcal.params.autopilot import Autopilot, autopilot
from mavcal.params.hold import LABEL, Draft, angle_deg, refit_constant, sym
from mavcal.params.values import Params, f32

Key = tuple[str, int]
#: Below this worst-case error (deg) a sensor counts as held exactly.
EXACT_DEG = 1e-6
#: Largest angle between two IMUs' fitted axes that one shared board rotation may hold (deg): the angle at
#: which two accelerometers at 1 g differ by ArduPilot's "Accels inconsistent" limit, ARMING_ACCTHRESH
#: 0.75 m/s² (autopilot_facts.md §6). Beyond it a stream, a driver orientation or the board is wrong.
IMU_DISAGREEMENT_DEG = float(np.degrees(2 * np.arcsin(0.75 / (2 * G0))))


#: The field the flight envelope assumes (gauss, NED): 0.5 G at 60 deg inclination (mid latitudes).
FLIGHT_FIELD_NED = 0.5 * np.array([np.cos(np.radians(60.0)), 0.0, np.sin(np.radians(60.0))])
#: Tilts (deg) the flight envelope spans, and the share of its weight on the level pose.
FLIGHT_TILTS_DEG = (15.0, 30.0, 45.0)
LEVEL_WEIGHT = 0.5
ENVELOPES = ("flight", "sphere")


@dataclass(frozen=True)
class Envelope:
    """True values the vehicle will see: specific force (m/s²), rates (rad/s), field (gauss), (N, 3) each.

    ``weights`` (one per acc/mag row, None = equal) weight the offsets' and scales' refit and nothing else;
    ``level`` marks the rows at level (where the level trim is taken)."""

    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    weights: np.ndarray | None = None
    name: str = "sphere"

    @classmethod
    def sphere(cls, n: int = 400, g: float = G0, rate_rad_s: float = 1.0, field_gauss: float = 0.5) -> Envelope:
        """Every orientation: n directions spread evenly (Fibonacci) over the sphere, in antipodal pairs
        so that the mean is zero and a refitted offset is the zero-input reading."""
        u = _fibonacci(n)
        return cls(g * u, rate_rad_s * u, field_gauss * u)

    @classmethod
    def from_attitudes(
        cls,
        euler: np.ndarray,
        field_ned_gauss: np.ndarray,
        g: float = G0,
        rate_rad_s: float = 1.0,
        weights: np.ndarray | None = None,
        name: str = "attitudes",
    ) -> Envelope:
        """The attitudes (N, 3) (roll, pitch, yaw) the vehicle will hold, e.g. the rig's poses or a
        flight envelope: specific force and field there; rates over every direction."""
        euler = np.atleast_2d(np.asarray(euler, dtype=float))
        rates = rate_rad_s * _fibonacci(max(2 * len(euler), 100))
        return cls(specific_force(euler, g), rates, body_field(euler, field_ned_gauss), weights, name)

    @classmethod
    def flight(
        cls, max_tilt_deg: float = 45.0, field_ned_gauss: np.ndarray = FLIGHT_FIELD_NED, g: float = G0
    ) -> Envelope:
        """What a vehicle sees in flight: level and tilted up to ``max_tilt_deg`` (rings of FLIGHT_TILTS_DEG
        scaled to it, 8 tilt directions), each at 12 headings; LEVEL_WEIGHT of the weight on level."""
        yaws = np.radians(np.arange(0.0, 360.0, 30.0))
        tilts = np.radians(np.asarray(FLIGHT_TILTS_DEG) * max_tilt_deg / FLIGHT_TILTS_DEG[-1])
        directions = np.radians(np.arange(0.0, 360.0, 45.0))
        level = [Rotation.from_euler("z", psi) for psi in yaws]
        tilted = [
            Rotation.from_euler("z", psi) * Rotation.from_rotvec(t * np.array([np.cos(a), np.sin(a), 0.0]))
            for psi in yaws
            for t in tilts
            for a in directions
        ]
        r_eb = Rotation.concatenate(level + tilted)
        euler = r_eb.as_euler("ZYX")[:, ::-1]  # (roll, pitch, yaw)
        weights = np.concatenate(
            [np.full(len(level), LEVEL_WEIGHT / len(level)), np.full(len(tilted), (1 - LEVEL_WEIGHT) / len(tilted))]
        )
        return cls.from_attitudes(
            euler,
            field_ned_gauss,
            g,
            weights=weights,
            name=f"flight envelope (level and tilts to {max_tilt_deg:g} deg)",
        )

    @classmethod
    def named(cls, name: str) -> Envelope:
        """``flight`` (the default) or ``sphere``."""
        if name not in ENVELOPES:
            raise ParamError(f"unknown projection envelope {name!r} (one of {', '.join(ENVELOPES)})")
        return cls.flight() if name == "flight" else cls.sphere()

    def of(self, sensor: str) -> np.ndarray:
        return getattr(self, sensor)

    def weights_of(self, sensor: str) -> np.ndarray:
        n = len(self.of(sensor))
        if sensor == "gyro" or self.weights is None:
            return np.full(n, 1.0 / n)
        return np.asarray(self.weights, float) / np.sum(self.weights)


def _fibonacci(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere, in antipodal pairs."""
    k = np.arange(n // 2) + 0.5
    polar = np.arccos(1 - k / (n // 2))
    azimuth = np.pi * (1 + 5**0.5) * k
    half = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)
    return np.concatenate([half, -half])


@dataclass(frozen=True)
class Loss:
    """What the autopilot cannot hold of one sensor's fit (messages number instances from 1).

    ``residual`` maps the fully calibrated value to what the autopilot will output instead
    (identity when nothing is lost; the level trim included); ``worst_deg`` is its largest angle error
    over the projection's envelope, ``sphere_deg`` over every orientation (for the gyro both are the
    attitude error accumulated over a 90 deg turn); ``level_deg`` the accelerometer's tilt error at level.
    """

    sensor: str
    instance: int
    residual: Affine3
    worst_deg: float
    lost: str
    message: str
    sphere_deg: float = float("nan")
    level_deg: float = float("nan")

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
    envelope: str = "sphere"  #: the orientations the offsets and scales were fitted for
    trim: np.ndarray = field(default_factory=lambda: np.eye(3))  #: attitude trim (vehicle <- autopilot body)
    level_untrimmed_deg: float = float("nan")  #: the primary accelerometer's tilt error at level before the trim

    def summary(self) -> str:
        return "\n".join([loss.message for loss in self.losses] + list(self.notes))


def _mean_rotation(matrices: list[np.ndarray]) -> np.ndarray:
    return Rotation.from_matrix(np.stack(matrices)).mean().as_matrix()


def _check_imus_agree(ap: Autopilot, rotations: dict[Key, np.ndarray]) -> None:
    """Refuse one shared board rotation for IMUs whose axes disagree by more than IMU_DISAGREEMENT_DEG,
    naming the pair and the angle (the mean rotation would be wrong for every one of them, and for
    each internal compass that shares it)."""
    keys = sorted(rotations)
    worst = max(
        ((angle_deg(rotations[a], rotations[b]), a, b) for n, a in enumerate(keys) for b in keys[n + 1 :]),
        default=(0.0, None, None),
    )
    angle, a, b = worst
    if angle > IMU_DISAGREEMENT_DEG:
        raise ParamError(
            f"{LABEL[a[0]]} {a[1] + 1} and {LABEL[b[0]]} {b[1] + 1} disagree in orientation by {angle:.1f} deg "
            f"(at most {IMU_DISAGREEMENT_DEG:.1f} deg, ARMING_ACCTHRESH at 1 g): {ap.label} applies one "
            "board rotation to every IMU and internal compass, so no parameter set can hold both; check the "
            "driver orientation of each IMU and which stream carries which IMU"
        )


def _refit_scales(k: Affine3, r: np.ndarray, truth: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best (d, c) in ``r @ (d * x + c)`` over the envelope: a weighted line per axis of r.T @ truth on x.
    An axis the envelope does not move keeps diag(r.T @ K)."""
    raw = k.inverse().apply(truth)
    z = truth @ r
    xm, zm = w @ raw, w @ z
    var = w @ (raw - xm) ** 2
    cov = w @ ((raw - xm) * (z - zm))
    moved = var > 1e-9 * np.maximum(w @ raw**2, 1e-12)
    d = np.where(moved, cov / np.where(moved, var, 1.0), np.diag(r.T @ k.A))
    return d, zm - d * xm


def _hold_accel(ap: Autopilot, draft: Draft, i: int, k: Affine3, truth: np.ndarray, w: np.ndarray) -> None:
    """``R @ D``: the firmware's rotation; scales and offsets the weighted least squares over the envelope."""
    r = ap.imu_rotation(draft, "acc", i, scipy.linalg.polar(k.A)[0])
    d, c = _refit_scales(k, r, truth, w)
    if (d <= 0).any():
        raise ParamError(f"accelerometer {i + 1}: an axis points against the board rotation (scale {d.min():.3g} <= 0)")
    offset = ap.accel_offsets(draft, i, -c / d)
    draft.set(ap.offset_names("acc", i), offset)
    draft.set(ap.scale_names("acc", i), d)


def _hold_gyro(ap: Autopilot, draft: Draft, i: int, k: Affine3, truth: np.ndarray, w: np.ndarray) -> None:
    """``R`` only: offsets refitted under the firmware's rotation."""
    r = ap.imu_rotation(draft, "gyro", i, scipy.linalg.polar(k.A)[0])
    draft.set(ap.offset_names("gyro", i), -r.T @ refit_constant(k, r, truth, w))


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
    sym_c = sym(q / np.outer(d, d))
    size = {
        "scale": (np.abs(np.diag(q) - 1).max() * 100, "% scale", 1e-3),
        "cross": (np.abs(sym_c - np.diag(np.diag(sym_c))).max() * 100, "% cross-axis", 1e-3),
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


#: What a level accelerometer reads (m/s²), and ArduPilot's limit on AHRS_TRIM_X/Y (rad, AP_AHRS_TRIM_LIMIT).
F_LEVEL = np.array([[0.0, 0.0, -G0]])
AHRS_TRIM_LIMIT = np.radians(10.0)
SPHERE = Envelope.sphere()


def _errors_deg(sensor: str, residual: Affine3, truth: np.ndarray) -> np.ndarray:
    out = residual.apply(truth)
    if sensor == "gyro":
        return np.linalg.norm(out - truth, axis=1) / np.linalg.norm(truth, axis=1) * 90.0
    return _angles_deg(out, truth)


def _loss(
    name: str, sensor: str, instance: int, label: str, k: Affine3, held: Affine3, q: np.ndarray, env: Envelope,
    trim: np.ndarray,
) -> Loss:  # fmt: skip
    residual = k.inverse().then(held).then(Affine3(trim, np.zeros(3)))
    worst = float(_errors_deg(sensor, residual, env.of(sensor)).max())
    sphere = float(_errors_deg(sensor, residual, SPHERE.of(sensor)).max())
    level = float(_errors_deg(sensor, residual, F_LEVEL)[0]) if sensor == "acc" else float("nan")
    if worst < EXACT_DEG:
        return Loss(sensor, instance, residual, worst, "", f"{name} holds {label}'s calibration exactly", sphere, level)
    kind = {"gyro": "attitude error per 90 deg turn", "acc": "tilt error", "mag": "heading error"}[sensor]
    lost = _lost_parts(sensor, q)
    where = (
        "" if env.name == "sphere" or sensor == "gyro" else f" in the {env.name}, {_fmt(sphere)} over every orientation"
    )
    message = f"{name} cannot hold {label}'s {lost}: up to {_fmt(worst)} deg of {kind} remains{where}"
    return Loss(sensor, instance, residual, worst, lost, message, sphere, level)


def _level_reading(held: Affine3, k: Affine3) -> np.ndarray:
    """What the autopilot's accelerometer reads with the vehicle level."""
    return k.inverse().then(held).apply(F_LEVEL)[0]


def _roll_pitch(y: np.ndarray) -> tuple[float, float]:
    """The roll and pitch (rad) an accelerometer reading y at rest says the vehicle has."""
    return float(np.arctan2(-y[1], -y[2])), float(np.arctan2(y[0], np.hypot(y[1], y[2])))


def project(
    flavour: str,
    fit: Mapping[Key, Affine3],
    current: Params,
    *,
    envelope: Envelope | None = None,
    allow_custom_rotation: bool = True,
    level_trim: bool = True,
) -> Projection:
    """The best parameter set for ``fit`` (keys ("acc"|"gyro"|"mag", instance)) on this vehicle.

    Instances are those of the streams (a Series' instance); ArduPilot's compass streams follow the
    priority order, mapped here to the parameter blocks by device id. ``current`` is the vehicle's
    parameter set (which instances exist, which compasses are external).
    A custom rotation (ArduPilot CUST_ROTn, PX4 CAL_MAGn_ROT=100) holds any misalignment but needs a
    reboot; with ``allow_custom_rotation=False`` the nearest fixed rotation is kept and the rest is lost.
    Offsets and accel scales are fitted for ``envelope`` (default: the flight envelope, level and within
    45 deg of it); with ``level_trim`` the primary accelerometer's tilt error at level is then zeroed by the
    level trim (ArduPilot AHRS_TRIM_X/Y, PX4 SENS_BOARD_X/Y_OFF), and the losses include it.
    """
    ap = autopilot(flavour)
    env = envelope or Envelope.flight()
    for sensor, _ in fit:
        if sensor not in LABEL:
            raise ParamError(f"unknown sensor {sensor!r} in the fit (acc, gyro, mag)")
    slot = {key: ap.storage_instance(current, *key) for key in fit}  #: the parameter block of each stream
    for (sensor, i), k in fit.items():
        if slot[(sensor, i)] not in ap.instances(current, sensor):
            raise ParamError(f"{ap.label} has no {LABEL[sensor]} {i + 1} (its calibration parameters are missing)")
        if not (np.isfinite(k.A).all() and np.isfinite(k.c).all()):
            raise ParamError(f"{LABEL[sensor]} {i + 1}: the fit has non-finite numbers (K or b)")
        if np.linalg.det(k.A) <= 0:
            raise ParamError(
                f"{LABEL[sensor]} {i + 1}: the fit is a reflection (det K = {np.linalg.det(k.A):.3g}); no rotation and "
                "positive scales can hold it: fix the driver orientation or the data frame upstream"
            )
    imu = {key: scipy.linalg.polar(k.A)[0] for key, k in fit.items() if key[0] == "acc"} or {
        key: scipy.linalg.polar(k.A)[0] for key, k in fit.items() if key[0] == "gyro"
    }
    target = None
    if imu:
        _check_imus_agree(ap, imu)
        target = _mean_rotation([imu[key] for key in sorted(imu)])

    hold = {"acc": partial(_hold_accel, ap), "gyro": partial(_hold_gyro, ap), "mag": ap.hold_mag}

    def build(board: np.ndarray | None) -> tuple[Draft, dict[Key, Affine3]]:
        draft = Draft(current, allow_custom_rotation)
        if board is not None:
            ap.hold_board(draft, board)
        for (sensor, i), k in sorted(fit.items()):
            hold[sensor](draft, slot[(sensor, i)], k, env.of(sensor), env.weights_of(sensor))
        ap.keep_after_neutral(draft, {s for s, _ in fit})
        return draft, {key: ap.chain(draft.merged, key[0], slot[key]) for key in fit}

    b, held = build(target)
    trim = np.eye(3)
    primary = min((key for key in fit if key[0] == "acc"), default=None)
    untrimmed = float("nan")
    if primary is not None:
        untrimmed = float(_angles_deg(_level_reading(held[primary], fit[primary])[None], F_LEVEL)[0])
    if level_trim and primary is not None:
        if not ap.level_trim_names:  # the level offsets are the board rotation's: turn every sensor with it
            y = _level_reading(held[primary], fit[primary])
            correction, _ = Rotation.align_vectors(F_LEVEL, y[None])
            ap.hold_board(b, correction.as_matrix() @ target)
            held = {key: ap.chain(b.merged, key[0], slot[key]) for key in fit}
        elif all(n in current for n in ap.level_trim_names):
            roll, pitch = _roll_pitch(_level_reading(held[primary], fit[primary]))
            if max(abs(roll), abs(pitch)) > AHRS_TRIM_LIMIT:
                raise ParamError(
                    f"the level trim would be {np.degrees(roll):.2f} deg roll, {np.degrees(pitch):.2f} deg pitch: "
                    f"beyond {ap.level_trim_names[0]}'s {np.degrees(AHRS_TRIM_LIMIT):.0f} deg"
                )
            b.set(list(ap.level_trim_names), [roll, pitch])
            trim = ap.attitude_trim(b.merged)
    merged = b.merged
    counts = {s: sum(1 for (t, _) in fit if t == s) for s in LABEL}
    losses = []
    for s, i in sorted(fit):
        label = f"this {LABEL[s]}" if counts[s] == 1 else f"{LABEL[s]} {i + 1}"
        q = ap.rotation_removed(merged, s, slot[(s, i)], fit[(s, i)].A)
        losses.append(_loss(ap.label, s, i, label, fit[(s, i)], held[(s, i)], q, env, trim))
    reboot = tuple(n for n, v in b.values.items() if ap.needs_reboot(n) and f32(current.get(n, np.nan)) != f32(v))
    values = {n: float(v) for n, v in b.values.items()}
    return Projection(flavour, values, held, tuple(losses), reboot, tuple(b.notes), env.name, trim, untrimmed)
