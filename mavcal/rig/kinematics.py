"""Gimbal kinematics, the one place for it: encoder steps <-> joint angles <-> Euler 3-2-1 <-> R_BE <-> quaternion.

The rig is the paper's ideal gimbal: yaw servo on the base, pitch on the first ring, roll on the second
ring carrying the plate, so the joint angles *are* the 3-2-1 Euler angles of the plate (body FRD relative
to earth NED). Every triple is (roll, pitch, yaw) in rad. Going forward (joints -> attitude) is always
defined; going back from an attitude to joints is not at pitch +-90 deg (gimbal lock: roll and yaw turn
about the same axis), so the inverse conversions refuse poses within ``lock_margin`` of it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mavcal.conventions import frames
from mavcal.errors import InputError

#: Encoder resolution of the XL330 (and every X-series servo).
STEPS_PER_REV = 4096
#: Radians per encoder step.
RAD_PER_STEP = 2.0 * np.pi / STEPS_PER_REV
#: Default refusal band around pitch +-90 deg for attitude -> joints.
LOCK_MARGIN = np.deg2rad(0.5)


def joints_from_steps(steps: np.ndarray, zero: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """Joint angles (rad) from present positions in steps, per axis: sign * (steps - zero) * 2 pi / 4096."""
    return np.asarray(sign, dtype=float) * (np.asarray(steps, dtype=float) - np.asarray(zero)) * RAD_PER_STEP


def steps_from_joints(joints: np.ndarray, zero: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """Nearest goal positions in steps (int64) for joint angles (rad); inverse of :func:`joints_from_steps`."""
    raw = np.asarray(zero) + np.asarray(joints, dtype=float) / RAD_PER_STEP * np.asarray(sign)
    return np.rint(raw).astype(np.int64)


def euler_from_joints(joints: np.ndarray) -> np.ndarray:
    """Euler angles (roll, pitch, yaw) of the plate: the ideal gimbal's joint angles themselves."""
    return np.array(joints, dtype=float)


def joints_from_euler(euler: np.ndarray, lock_margin: float = LOCK_MARGIN) -> np.ndarray:
    """Joint angles that put the plate at ``euler``; refuses pitch within ``lock_margin`` of +-90 deg."""
    euler = np.array(euler, dtype=float)
    _check_lock(euler, lock_margin)
    return euler


def near_gimbal_lock(joints: np.ndarray, margin: float = LOCK_MARGIN) -> np.ndarray:
    """True where |pitch| is within ``margin`` of 90 deg (bool, shape of the leading axes)."""
    pitch = np.asarray(joints, dtype=float)[..., 1]
    return np.abs(pitch) > np.pi / 2 - margin


def r_be_from_joints(joints: np.ndarray) -> np.ndarray:
    """R_BE (maps NED vectors into the plate frame) for (3,) or (N, 3) joint angles."""
    return frames.r_be(euler_from_joints(joints))


def joints_from_r_be(r_be: np.ndarray, lock_margin: float = LOCK_MARGIN) -> np.ndarray:
    """Joint angles for a plate attitude given as R_BE; refuses attitudes near gimbal lock."""
    r_be = np.asarray(r_be, dtype=float)
    pitch = -np.arcsin(np.clip(r_be[..., 0, 2], -1.0, 1.0))  # R_BE[0, 2] = -sin(pitch)
    _check_lock(np.stack([np.zeros_like(pitch), pitch, np.zeros_like(pitch)], axis=-1), lock_margin)
    return frames.euler_from_r_be(r_be)


def quaternion_from_joints(joints: np.ndarray) -> np.ndarray:
    """Plate attitude quaternion (w, x, y, z), body to NED, as MAVLink's ATTITUDE_QUATERNION has it."""
    xyzw = frames.rotation_be(euler_from_joints(joints)).inv().as_quat()
    return np.roll(xyzw, 1, axis=-1)


def joints_from_quaternion(q_wxyz: np.ndarray, lock_margin: float = LOCK_MARGIN) -> np.ndarray:
    """Joint angles for an attitude quaternion (w, x, y, z), body to NED; refuses near gimbal lock."""
    r_eb = Rotation.from_quat(np.roll(np.asarray(q_wxyz, dtype=float), -1, axis=-1))
    return joints_from_r_be(r_eb.inv().as_matrix(), lock_margin)


def body_rates_from_joints(joints: np.ndarray, joint_rates: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) in rad/s from joint angles and joint rates (3-2-1 kinematic matrix)."""
    return frames.body_rates(euler_from_joints(joints), joint_rates)


def _check_lock(euler: np.ndarray, margin: float) -> None:
    if margin > 0 and np.any(near_gimbal_lock(euler, margin)):
        pitch = np.rad2deg(np.max(np.abs(np.asarray(euler)[..., 1])))
        raise InputError(
            f"pitch {pitch:.3f} deg is within {np.rad2deg(margin):g} deg of gimbal lock (+-90 deg): "
            "roll and yaw cannot be told apart there"
        )
