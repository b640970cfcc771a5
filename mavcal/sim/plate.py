"""The gimbal: true horn angles of the three servos -> true attitude and body rate of the plate.

The plate attitude is ``R_EB = Rot(a_yaw, yaw) Rot(a_pitch, pitch) Rot(a_roll, roll)`` (3-2-1), with
each joint axis ``a`` as built (nominal z, y, x tilted by the truth's axis errors); ``R_BE`` is its
transpose. For an ideal rig the joint angles are exactly the Euler angles of
:mod:`mavcal.conventions.frames`. The body rate comes from the joint rates through the same axes:
``omega_E = yaw' a_yaw + pitch' R_yaw a_pitch + roll' R_yaw R_pitch a_roll``, ``omega_B = R_BE omega_E``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mavcal.sim.rig_truth import JointTruth, RigTruth
from mavcal.sim.xl330 import STEPS_PER_REV, XL330

_CENTRE = STEPS_PER_REV // 2
_RAD_PER_STEP = 2 * math.pi / STEPS_PER_REV
_EYE = np.eye(3)
#: (nominal axis, first and second perpendicular) for roll, pitch, yaw
_AXIS_BASES = ((0, 1, 2), (1, 2, 0), (2, 0, 1))


@dataclass(frozen=True)
class PlateState:
    r_be: np.ndarray  #: (3, 3) true plate attitude, NED -> body FRD
    omega_b: np.ndarray  #: (3,) true body rate of the plate, rad/s, FRD
    ring_r_be: np.ndarray  #: (3, 3) attitude of the roll servo's ring (where its motor magnet sits)
    joints: np.ndarray  #: (3,) true joint angles (roll, pitch, yaw), rad
    joint_rates: np.ndarray  #: (3,) their rates, rad/s

    def at(self, k: int) -> PlateState:
        """Sample ``k`` of a batch from :meth:`Plate.states`."""
        return PlateState(self.r_be[k], self.omega_b[k], self.ring_r_be[k], self.joints[k], self.joint_rates[k])


def joint_axis(index: int, axis_error_rad: list[float]) -> np.ndarray:
    """Unit axis of joint ``index`` (0 roll, 1 pitch, 2 yaw) tilted by its two axis errors."""
    n, u, w = _AXIS_BASES[index]
    axis = _EYE[n] + axis_error_rad[0] * _EYE[u] + axis_error_rad[1] * _EYE[w]
    return axis / np.linalg.norm(axis)


def joint_steps(joint: JointTruth, angle: float) -> float:
    """Horn angle in encoder steps for a true joint angle (rad): the inverse of :meth:`Plate.joint_angle`."""
    return _CENTRE + joint.offset_steps + joint.direction * angle / _RAD_PER_STEP


class Plate:
    """The simulated plate, driven by the three servos; :meth:`state` is thread-safe."""

    def __init__(self, truth: RigTruth, servos: tuple[XL330, XL330, XL330]) -> None:
        """``servos`` in (roll, pitch, yaw) order."""
        self._joints = truth.joints
        self._servos = servos
        self._axes = tuple(joint_axis(i, j.axis_error_rad) for i, j in enumerate(self._joints))

    def joint_angle(self, joint: JointTruth, horn_steps: float) -> float:
        return joint.direction * (horn_steps - _CENTRE - joint.offset_steps) * _RAD_PER_STEP

    def state(self, t: float) -> PlateState:
        """True plate attitude and body rate at simulated time ``t``."""
        return self.states(np.array([t])).at(0)

    def states(self, ts: np.ndarray) -> PlateState:
        """The same for a batch of times: every field gains a leading axis of len(ts)."""
        angles, rates = np.empty((len(ts), 3)), np.empty((len(ts), 3))
        for i, (joint, servo) in enumerate(zip(self._joints, self._servos, strict=True)):
            for row, t in enumerate(np.asarray(ts, dtype=float).tolist()):
                horn, horn_rate = servo.horn(t)
                angles[row, i] = self.joint_angle(joint, horn)
                rates[row, i] = joint.direction * horn_rate * _RAD_PER_STEP
        return self.pose(angles, rates)

    def pose(self, angles: np.ndarray, rates: np.ndarray) -> PlateState:
        """Attitude and body rate for true joint angles and rates (roll, pitch, yaw): (3,) or (N, 3)."""
        angles, rates = np.asarray(angles, dtype=float), np.asarray(rates, dtype=float)
        a_roll, a_pitch, a_yaw = self._axes
        r_yaw = Rotation.from_rotvec(angles[..., 2:3] * a_yaw)
        r_ring = r_yaw * Rotation.from_rotvec(angles[..., 1:2] * a_pitch)
        r_eb = r_ring * Rotation.from_rotvec(angles[..., 0:1] * a_roll)
        roll_rate, pitch_rate, yaw_rate = rates[..., 0:1], rates[..., 1:2], rates[..., 2:3]
        omega_e = yaw_rate * a_yaw + pitch_rate * r_yaw.apply(a_pitch) + roll_rate * r_ring.apply(a_roll)
        r_be = r_eb.inv().as_matrix()
        omega_b = np.einsum("...ij,...j->...i", r_be, omega_e)
        return PlateState(r_be, omega_b, r_ring.inv().as_matrix(), angles.copy(), rates.copy())
