"""The autopilots' fixed-rotation enums and their custom Euler rotations, as matrices.

Both firmwares build a rotation from (roll, pitch, yaw) in degrees as the Z-Y-X matrix
``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` and apply it as ``v' = R @ v`` (ArduPilot ``Matrix3::from_euler``,
PX4 ``Dcmf(Eulerf)``; autopilot_facts.md §1.4, §4.1). The enum tables list each entry's
(roll, pitch, yaw) from ArduPilot ``AP_Math/rotations.h`` and PX4 ``conversion/rotation.h``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

_COMMON = [
    (0, 0, 0), (0, 0, 45), (0, 0, 90), (0, 0, 135), (0, 0, 180), (0, 0, 225), (0, 0, 270), (0, 0, 315),
    (180, 0, 0), (180, 0, 45), (180, 0, 90), (180, 0, 135), (0, 180, 0), (180, 0, 225), (180, 0, 270),
    (180, 0, 315), (90, 0, 0), (90, 0, 45), (90, 0, 90), (90, 0, 135), (270, 0, 0), (270, 0, 45),
    (270, 0, 90), (270, 0, 135), (0, 90, 0), (0, 270, 0), (0, 180, 90), (0, 180, 270), (90, 90, 0),
    (180, 90, 0), (270, 90, 0), (90, 180, 0), (270, 180, 0), (90, 270, 0), (180, 270, 0), (270, 270, 0),
    (90, 180, 90), (90, 0, 270),
]  # fmt: skip

#: ArduPilot ``enum Rotation`` 0..43 (38 is Roll90 Pitch68.8 Yaw293.3 as in its rotation tests).
ARDUPILOT_ENUM = {
    i: rpy
    for i, rpy in enumerate(
        _COMMON + [(90, 68.8, 293.3), (0, 315, 0), (90, 315, 0), (0, 7, 0), (45, 0, 0), (315, 0, 0)]
    )
}
#: PX4 ``enum Rotation`` 0..47 (``rot_lookup``); SENS_BOARD_ROT and CAL_*_ROT accept 0..40.
PX4_ENUM = {
    i: rpy
    for i, rpy in enumerate(
        _COMMON
        + [(90, 68, 293), (0, 315, 0), (90, 315, 0), (270, 0, 180), (270, 0, 270), (0, 90, 180), (0, 9, 180)]
        + [(0, 45, 0), (270, 0, 225), (270, 0, 315)]
    )
}


def euler_deg_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The firmware's rotation matrix for Euler angles in degrees: Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()


def matrix_euler_deg(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees of a rotation matrix, inverse of :func:`euler_deg_matrix`."""
    yaw, pitch, roll = Rotation.from_matrix(r).as_euler("ZYX", degrees=True)
    return float(roll), float(pitch), float(yaw)


def enum_matrix(table: dict[int, tuple[float, float, float]], code: int) -> np.ndarray:
    return euler_deg_matrix(*table[code])


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in rad of the rotation taking matrix b to matrix a."""
    return float(Rotation.from_matrix(a @ b.T).magnitude())


def nearest_enum(
    table: dict[int, tuple[float, float, float]], r: np.ndarray, codes: range | None = None
) -> tuple[int, float]:
    """The enum entry closest to rotation r, and its distance in rad."""
    candidates = codes if codes is not None else table.keys()
    best = min(candidates, key=lambda c: angle_between(r, enum_matrix(table, c)))
    return best, angle_between(r, enum_matrix(table, best))
