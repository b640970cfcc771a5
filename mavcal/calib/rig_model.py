"""The rig's own errors, estimated from the accelerometer's still poses (the yaw joint's gear play from the
gyro's turns, :func:`estimate_yaw_play`): what the data can see of them.

A three-servo gimbal built with small errors has the attitude
``R_EB = T · Rz(yaw) · Rx(e1) · Ry(pitch + z_p) · Rz(e2) · Rx(roll) · D`` (the ideal 3-2-1 chain with
small rotations between the joints). Of those, only five reach the data: the base tilt ``T`` about north
and east (the yaw axis off the vertical), the pitch joint's zero ``z_p``, and the two ring axis errors: ``e1``
(the pitch axis not square to the yaw axis) and ``e2`` (the roll axis not square to the pitch axis). The
rest cannot be told from something else: the roll zero and any body-side rotation ``D`` are the sensor's
mounting (every fit has its own rotation), the yaw zero and a base turn about the vertical are the heading
reference (the compass fit finds the field's direction in the rig's frame). Those stay a documented
mounting uncertainty (FitPolicy.mounting_sigma).

The accelerometer's shape and offset come from the gravity magnitude alone (the hybrid fit), so the
readings' directions against the rig's gravity direction see only the sensor's rotation and the rig:
:func:`estimate_geometry` fits both (8 parameters) by weighted least squares on the pose means.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.linalg import polar
from scipy.optimize import least_squares, minimize_scalar
from scipy.spatial.transform import Rotation

from mavcal.calib.gyro import fit_gyro
from mavcal.calib.results import SensorFit, jsonable
from mavcal.calib.segments import Motion, StaticPose, last_move_signs
from mavcal.calib.uncertainty import information_inverse, mad_outliers, numeric_jacobian
from mavcal.conventions.frames import euler_from_r_be
from mavcal.errors import FitQualityError
from mavcal.samples import RigLog

NAMES = (
    "base_tilt_north",
    "base_tilt_east",
    "pitch_zero",
    "pitch_axis",
    "roll_axis",
    "roll_backlash",
    "pitch_backlash",
    "yaw_backlash",
)
#: Angle error of one encoder reading (4096 steps, uniform quantisation), rad.
ENCODER_SIGMA = 2 * np.pi / 4096 / np.sqrt(12)


@dataclass(frozen=True)
class RigGeometry:
    """The observable rig errors (rad, NAMES order) and their covariance. A joint's backlash is its whole gear
    play: at rest the horn sits half of it behind the encoder, on the side it was last moved from."""

    params: np.ndarray = field(default_factory=lambda: np.zeros(len(NAMES)))
    cov: np.ndarray = field(default_factory=lambda: np.zeros((len(NAMES), len(NAMES))))
    chi2_red: float = float("nan")
    n_poses: int = 0
    rejected: tuple[int, ...] = ()  #: poses (indices into those given) dropped as outliers

    def r_eb(self, joints: np.ndarray) -> Rotation:
        """The plate's attitude (body to NED) for joint angles (..., 3) = (roll, pitch, yaw)."""
        tn, te, zp, e1, e2 = self.params[:5]
        j = np.asarray(joints, float)
        base = Rotation.from_rotvec([tn, te, 0.0])
        yaw = Rotation.from_rotvec(j[..., 2:3] * np.array([0.0, 0.0, 1.0]))
        pitch = Rotation.from_rotvec((j[..., 1:2] + zp) * np.array([0.0, 1.0, 0.0]))
        roll = Rotation.from_rotvec(j[..., 0:1] * np.array([1.0, 0.0, 0.0]))
        return base * yaw * Rotation.from_rotvec([e1, 0.0, 0.0]) * pitch * Rotation.from_rotvec([0.0, 0.0, e2]) * roll

    def true_joints(self, joints: np.ndarray, approach: np.ndarray | None) -> np.ndarray:
        """Joint readings at rest with the gear play taken out (``approach``: the last move's sign per joint)."""
        if approach is None:
            return np.asarray(joints, float)
        play = np.asarray(self.params[5:8], float) / 2
        return np.asarray(joints, float) - play * np.asarray(approach, float)

    def attitude(self, joints: np.ndarray, approach: np.ndarray | None = None) -> np.ndarray:
        """The plate's true Euler angles (roll, pitch, yaw) for joint angles, yaw kept unwrapped as given."""
        j = self.true_joints(joints, approach)
        euler = euler_from_r_be(self.r_eb(j).inv())
        return euler + 2 * np.pi * np.round((j - euler) / (2 * np.pi))

    def body_axis(self, joint: int, joints: np.ndarray) -> np.ndarray:
        """The unit axis of ``joint`` (0 roll, 1 pitch, 2 yaw) in the body frame at ``joints``."""
        _, _, zp, e1, e2 = self.params[:5]
        r, p = joints[0], joints[1]
        after = Rotation.from_rotvec([r, 0.0, 0.0])
        if joint >= 1:
            after = Rotation.from_rotvec([0.0, 0.0, e2]) * after
        if joint == 2:
            after = Rotation.from_rotvec([e1, 0.0, 0.0]) * Rotation.from_rotvec([0.0, p + zp, 0.0]) * after
        return after.inv().apply(np.eye(3)[joint])

    def plate_attitude(self, rig: RigLog) -> RigLog:
        """The rig log with its joint readings turned into the plate's attitude through this rig's errors,
        each joint's gear play on the side it last moved from (0.25 deg of play left up to 0.125 deg per joint
        in a reference without it)."""
        joints = np.asarray(rig.joints, float)
        return replace(rig, joints=self.attitude(joints, last_move_signs(np.unwrap(joints, axis=0))))

    def pose(self, pose: StaticPose) -> StaticPose:
        return replace(pose, euler=self.attitude(pose.euler, pose.approach))

    def motion(self, motion: Motion) -> Motion:
        """A single-joint motion with its body rotation through this rig's axes and gear play: a turn that
        reverses a joint first takes up its play, which the encoder counts and the plate does not."""
        joint = int(np.argmax(np.abs(motion.joint_delta)))
        start = self.true_joints(motion.euler_start, motion.approach_start)
        end = self.true_joints(motion.euler_end, motion.approach_end)
        rotation = (end - start)[joint] * self.body_axis(joint, start)
        return replace(
            motion,
            rotation=rotation,
            euler_start=self.attitude(motion.euler_start, motion.approach_start),
            euler_end=self.attitude(motion.euler_end, motion.approach_end),
        )

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "model": "R_EB = T Rz(yaw) Rx(pitch_axis) Ry(pitch + pitch_zero) Rz(roll_axis) Rx(roll) D; "
                "each joint: reading - backlash/2 * sign(last move)",
                "estimated_deg": dict(zip(NAMES, np.rad2deg(self.params), strict=True)),
                "sigma_deg": dict(zip(NAMES, np.rad2deg(self.sigma), strict=True)),
                "chi2_red": self.chi2_red,
                "n_poses": self.n_poses,
                "rejected_poses": list(self.rejected),
                "unobservable": "roll and yaw zeros: the sensors' mounting and the heading reference",
                "yaw_backlash": "from the gyro's yaw turns (the accelerometer cannot see it), 0 without reversals",
            }
        )


def estimate_geometry(
    poses: list[StaticPose], accel: SensorFit, *, level_pitch: tuple[float, float] | None = None
) -> RigGeometry:
    """The rig's errors from the accelerometer's still poses and its fit (whose shape and offset are kept).

    ``level_pitch`` (value, 1-sigma) rad: the plate's pitch a level read at the joints' zero, one more
    measurement of the pitch zero (with the base's tilt).
    """
    if len(poses) < 6:
        raise FitQualityError(f"rig self-calibration needs at least 6 still poses, got {len(poses)}")
    means = np.array([p.mean for p in poses])

    def directions(kb: np.ndarray) -> np.ndarray:
        """The readings' directions through the accelerometer's shape S and offset c (K = R S, b = R c)."""
        k = kb[:9].reshape(3, 3)
        rot, _ = polar(k, side="right")
        shaped = means @ (rot.T @ k).T + rot.T @ kb[9:]
        return shaped / np.linalg.norm(shaped, axis=1)[:, None]

    accel_kb = np.concatenate([accel.K.ravel(), accel.b])
    rot, _ = polar(accel.K, side="right")
    norm = np.linalg.norm(means @ accel.K.T + accel.b, axis=1)
    direction = directions(accel_kb)
    cov_cal = np.einsum("ij,njk,lk->nil", accel.K, np.array([p.cov for p in poses]), accel.K)
    sigma = np.sqrt(np.trace(cov_cal, axis1=1, axis2=2) / 3 / norm**2 + 2 * ENCODER_SIGMA**2)
    joints = np.array([p.euler for p in poses])
    approach = np.array([np.zeros(3) if p.approach is None else p.approach for p in poses])
    # a joint's play is seen only if its poses were reached from both sides (else it is a constant: a zero)
    free = np.ones(3 + len(NAMES), bool)
    free[3 + 5] = bool(np.any(approach[:, 0] > 0) and np.any(approach[:, 0] < 0))
    free[3 + 6] = bool(np.any(approach[:, 1] > 0) and np.any(approach[:, 1] < 0))
    free[3 + 7] = False  # gravity does not turn with the yaw joint: its play is the gyro's (estimate_yaw_play)
    levels = [level_pitch] if level_pitch is not None else []
    down = np.array([0.0, 0.0, -1.0])
    full = np.concatenate([Rotation.from_matrix(rot).as_rotvec(), np.zeros(len(NAMES))])
    x = full[free]
    used = np.arange(len(poses))

    def residuals(x_free: np.ndarray, idx: np.ndarray, direction: np.ndarray = direction) -> np.ndarray:
        x = full.copy()
        x[free] = x_free
        geometry = RigGeometry(x[3:])
        predicted = geometry.r_eb(geometry.true_joints(joints[idx], approach[idx])).inv().apply(down)
        measured = Rotation.from_rotvec(x[:3]).apply(direction[idx])
        rows = ((measured - predicted) / sigma[idx, None]).ravel()
        pitch = geometry.attitude(np.zeros(3))[1]
        return np.concatenate([rows, [(pitch - v) / s for v, s in levels]])

    for _ in range(3):  # a pose the rig log and the IMU disagree on (a stalled host) is dropped, not fitted
        sol = least_squares(residuals, x, args=(used,), method="lm", xtol=1e-14, ftol=1e-14)
        x = sol.x
        scores = np.sqrt(np.mean(sol.fun[: 3 * len(used)].reshape(-1, 3) ** 2, axis=1))
        out = mad_outliers(scores)
        if out.size == 0 or len(used) - out.size < 6:
            break
        used = np.delete(used, out)
    jac = numeric_jacobian(lambda t: residuals(t, used), x)
    dof = 2 * len(used) + len(levels) - int(free.sum())  # each direction residual has two free components
    chi2 = float(np.sum(sol.fun**2) / dof) if dof > 0 else float("nan")
    cov_free = information_inverse(jac) * max(1.0, chi2 if np.isfinite(chi2) else 1.0)
    # the accelerometer's shape and offset are an estimate too (from the magnitudes, so independent of the
    # directions): their covariance moves the rig's errors by d(x)/d(kb) = -pinv(J_x) J_kb (a two-step
    # estimator). Left out, the pitch zero's sigma was half its scatter (4x MPU-6050 noise, 1 s holds)
    moved = numeric_jacobian(lambda kb: residuals(x, used, directions(kb)), accel_kb)
    gain = -np.linalg.pinv(jac) @ moved
    cov_free = cov_free + gain @ accel.cov[:12, :12] @ gain.T
    cov = np.zeros((len(full), len(full)))
    cov[np.ix_(free, free)] = cov_free
    if not np.all(np.isfinite(np.diag(cov))):
        raise FitQualityError("rig self-calibration: the poses leave the rig's errors unobservable")
    full[free] = x
    rejected = tuple(sorted(set(range(len(poses))) - set(used.tolist())))
    return RigGeometry(full[3:], cov[3:, 3:], chi2, len(used), rejected)


#: The largest yaw gear play searched, rad (an XL330 horn has about 0.3 deg; a worn one less than 1 deg).
MAX_YAW_PLAY = np.deg2rad(1.0)
#: Above this reduced chi-square the gyro fit's turns carry errors the rig model does not have, and a play
#: fitted to them is no play (ArduCopter SITL's rig twin with backlash: 294-325; the bench 1.1-1.5, PX4 SITL < 0.1)
MAX_PLAY_CHI2_RED = 10.0


def estimate_yaw_play(geometry: RigGeometry, statics: list[StaticPose], motions: list[Motion]) -> RigGeometry:
    """The yaw joint's gear play from the gyro: a yaw turn that reverses the joint first takes up the play,
    which the encoder counts and the gyro does not.

    Turns of one size see the play exactly as a z scale error (play / 360 deg: 694 ppm for 0.25 deg), so the
    fast plan ends each axis with a half turn. The play is the value that makes the gyro fit (fit_gyro, without
    rejection) explain the turns best: its chi-square's minimum, the sigma from its curvature (inflated by the
    reduced chi-square above 1). Without reversing yaw turns of two sizes it stays 0 with no sigma; turns that
    fit no play (a reduced chi-square above MAX_PLAY_CHI2_RED, or the search's bound) are a FitQualityError.
    Gravity does not see it, so estimate_geometry leaves it out.
    """
    single = [m for m in motions if m.single_joint]
    sizes = {
        round(float(np.rad2deg(abs(m.joint_delta[2]))))
        for m in single
        if int(np.argmax(np.abs(m.joint_delta))) == 2
        and m.approach_start is not None
        and m.approach_end is not None
        and m.approach_start[2] * m.approach_end[2] < 0
    }
    if len(sizes) < 2:
        return geometry
    poses = [geometry.pose(p) for p in statics]
    dof = 3 * (len(poses) + len(single)) - 12

    def with_play(play: float) -> RigGeometry:
        return replace(geometry, params=np.concatenate([geometry.params[:7], [play]]))

    def chi2(play: float) -> float:
        g = with_play(play)
        return fit_gyro(poses, [g.motion(m) for m in single], reject=False).chi2_red * dof

    best = minimize_scalar(chi2, bounds=(0.0, MAX_YAW_PLAY), method="bounded", options={"xatol": 1e-7})
    play, h = float(best.x), np.deg2rad(0.01)
    if best.fun / dof > MAX_PLAY_CHI2_RED or play > MAX_YAW_PLAY - h:
        raise FitQualityError(
            f"the gyro's yaw turns fit no gear play (reduced chi-square {best.fun / dof:.3g}, "
            f"best play {np.rad2deg(play):.2f} deg of at most {np.rad2deg(MAX_YAW_PLAY):g})"
        )
    at = max(play, h)  # the turns' rotations are linear in the play: near its minimum the chi-square is a parabola
    curvature = (chi2(at + h) - 2 * chi2(at) + chi2(at - h)) / h**2
    variance = 2.0 / curvature * max(1.0, best.fun / dof) if curvature > 0 else np.inf
    cov = geometry.cov.copy()
    cov[7, 7] = variance
    return replace(with_play(play), cov=cov)
