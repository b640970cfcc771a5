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


def _hold_accel(ap: Autopilot, draft: Draft, i: int, k: Affine3, truth: np.ndarray) -> None:
    """``R @ D``: the firmware's rotation, scales from ``diag(R.T @ K)``, offsets refitted under them."""
    r = ap.imu_rotation(draft, "acc", i, scipy.linalg.polar(k.A)[0])
    d = np.diag(r.T @ k.A)
    if (d <= 0).any():
        raise ParamError(f"accelerometer {i + 1}: an axis points against the board rotation (scale {d.min():.3g} <= 0)")
    a = r @ np.diag(d)
    offset = ap.accel_offsets(draft, i, -np.linalg.solve(a, refit_constant(k, a, truth)))
    draft.set(ap.offset_names("acc", i), offset)
    draft.set(ap.scale_names("acc", i), d)


def _hold_gyro(ap: Autopilot, draft: Draft, i: int, k: Affine3, truth: np.ndarray) -> None:
    """``R`` only: offsets refitted under the firmware's rotation."""
    r = ap.imu_rotation(draft, "gyro", i, scipy.linalg.polar(k.A)[0])
    draft.set(ap.offset_names("gyro", i), -r.T @ refit_constant(k, r, truth))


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
    ap = autopilot(flavour)
    env = envelope or Envelope.sphere()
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
    draft = Draft(current, allow_custom_rotation)
    imu = {key: scipy.linalg.polar(k.A)[0] for key, k in fit.items() if key[0] == "acc"} or {
        key: scipy.linalg.polar(k.A)[0] for key, k in fit.items() if key[0] == "gyro"
    }
    if imu:
        _check_imus_agree(ap, imu)
        ap.hold_board(draft, _mean_rotation([imu[key] for key in sorted(imu)]))
    hold = {"acc": partial(_hold_accel, ap), "gyro": partial(_hold_gyro, ap), "mag": ap.hold_mag}
    for (sensor, i), k in sorted(fit.items()):
        hold[sensor](draft, slot[(sensor, i)], k, env.of(sensor))
    ap.keep_after_neutral(draft, {s for s, _ in fit})
    merged = draft.merged
    held = {key: ap.chain(merged, key[0], slot[key]) for key in fit}
    counts = {s: sum(1 for (t, _) in fit if t == s) for s in LABEL}
    losses = []
    for s, i in sorted(fit):
        label = f"this {LABEL[s]}" if counts[s] == 1 else f"{LABEL[s]} {i + 1}"
        q = ap.rotation_removed(merged, s, slot[(s, i)], fit[(s, i)].A)
        losses.append(_loss(ap.label, s, i, label, fit[(s, i)], held[(s, i)], q, env.of(s)))
    reboot = tuple(n for n, v in draft.values.items() if ap.needs_reboot(n) and f32(current.get(n, np.nan)) != f32(v))
    values = {n: float(v) for n, v in draft.values.items()}
    return Projection(flavour, values, held, tuple(losses), reboot, tuple(draft.notes))

