"""Frames and attitude: earth NED, body (plate) FRD, Euler 3-2-1.

Every angle triple in mavcal is ordered (roll, pitch, yaw) = (phi, theta, psi), in radians,
like MAVLink's ATTITUDE. ``R_BE`` maps NED vectors into the body frame. Built on scipy's Rotation.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mavcal.conventions.constants import G0


def rotation_be(euler: np.ndarray) -> Rotation:
    """Rotation whose matrix is R_BE for Euler angles (..., 3) = (roll, pitch, yaw).

    R_EB = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic Z-Y-X), and R_BE is its transpose.
    """
    euler = np.asarray(euler, dtype=float)
    return Rotation.from_euler("ZYX", euler[..., ::-1]).inv()


def r_be(euler: np.ndarray) -> np.ndarray:
    """R_BE as a (3, 3) matrix, or (N, 3, 3) for (N, 3) angles."""
    return rotation_be(euler).as_matrix()


def euler_from_r_be(r: np.ndarray | Rotation) -> np.ndarray:
    """(roll, pitch, yaw) from R_BE (a matrix, a stack of them, or a Rotation)."""
    rot = r if isinstance(r, Rotation) else Rotation.from_matrix(r)
    return rot.inv().as_euler("ZYX")[..., ::-1]


def specific_force(euler: np.ndarray, g: float = G0) -> np.ndarray:
    """What a perfect accelerometer at rest reads: f_B = R_BE @ [0, 0, -g] (level reads -g on z)."""
    return r_be(euler) @ np.array([0.0, 0.0, -g])


def body_field(euler: np.ndarray, m_e: np.ndarray) -> np.ndarray:
    """The local earth field seen in the body frame: m_B = R_BE @ m_E."""
    return r_be(euler) @ np.asarray(m_e, dtype=float)


def body_rates(euler: np.ndarray, euler_rates: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) from Euler angles and their rates by the 3-2-1 kinematic matrix.

    Works on (3,) or (N, 3) inputs. For the ideal gimbal the joint angles are the Euler angles.
    """
    e = np.asarray(euler, dtype=float)
    d = np.asarray(euler_rates, dtype=float)
    phi, theta = e[..., 0], e[..., 1]
    dphi, dtheta, dpsi = d[..., 0], d[..., 1], d[..., 2]
    p = dphi - dpsi * np.sin(theta)
    q = dtheta * np.cos(phi) + dpsi * np.sin(phi) * np.cos(theta)
    r = -dtheta * np.sin(phi) + dpsi * np.cos(phi) * np.cos(theta)
    return np.stack([p, q, r], axis=-1)


def field_ned(intensity: float, inclination: float, declination: float = 0.0) -> np.ndarray:
    """Earth field vector in NED from its intensity (gauss), inclination and declination (rad)."""
    h = intensity * np.cos(inclination)
    return np.array([h * np.cos(declination), h * np.sin(declination), intensity * np.sin(inclination)])
