"""The autopilots' fixed-rotation enum (AHRS_ORIENTATION, COMPASS_ORIENT, SENS_BOARD_ROT, CAL_MAGn_ROT).

Values 0..40 are MAV_SENSOR_ORIENTATION (ArduPilot's rotations.h and PX4's rot_lookup share them):
each is Euler (roll, pitch, yaw) in degrees, applied to a vector as v' = Rz(yaw) Ry(pitch) Rx(roll) v,
as ArduPilot's Matrix3::from_euler and PX4's Dcm(Euler) build it.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

_EULER_DEG: dict[int, tuple[float, float, float]] = {
    0: (0, 0, 0), 1: (0, 0, 45), 2: (0, 0, 90), 3: (0, 0, 135), 4: (0, 0, 180), 5: (0, 0, 225),
    6: (0, 0, 270), 7: (0, 0, 315), 8: (180, 0, 0), 9: (180, 0, 45), 10: (180, 0, 90),
    11: (180, 0, 135), 12: (0, 180, 0), 13: (180, 0, 225), 14: (180, 0, 270), 15: (180, 0, 315),
    16: (90, 0, 0), 17: (90, 0, 45), 18: (90, 0, 90), 19: (90, 0, 135), 20: (270, 0, 0),
    21: (270, 0, 45), 22: (270, 0, 90), 23: (270, 0, 135), 24: (0, 90, 0), 25: (0, 270, 0),
    26: (0, 180, 90), 27: (0, 180, 270), 28: (90, 90, 0), 29: (180, 90, 0), 30: (270, 90, 0),
    31: (90, 180, 0), 32: (270, 180, 0), 33: (90, 270, 0), 34: (180, 270, 0), 35: (270, 270, 0),
    36: (90, 180, 90), 37: (90, 0, 270), 38: (90, 68.8, 293.3), 39: (0, 315, 0), 40: (90, 315, 0),
}  # fmt: skip


@lru_cache(maxsize=256)
def euler_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll): the 3-2-1 matrix both autopilots build from Euler angles (cached:
    the firmware asks for its rotations on every batch; treat the result as read-only)."""
    return Rotation.from_euler("ZYX", [yaw_deg, pitch_deg, roll_deg], degrees=True).as_matrix()


def rotation_matrix(value: int) -> np.ndarray | None:
    """The matrix of a fixed rotation enum value, or None if the value names no fixed rotation."""
    euler = _EULER_DEG.get(int(value))
    return None if euler is None else euler_matrix(*(float(a) for a in euler))
