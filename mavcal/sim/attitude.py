"""The virtual FC's onboard attitude estimate: a Mahony complementary filter on the corrected sensors.

It stands in for the EKF so that uploaded calibration parameters change ATTITUDE as on a real
autopilot. Gravity and the horizontal field direction pull the gyro integration; an integral term
learns the remaining gyro bias; ki = kp²/4 makes the loop critically damped (time constant
2/kp s, no slow bias mode). The earth field reference is the truth's (the real FC gets it from
its world magnetic model). Plain floats: it runs at 100 Hz on gyro averages, where numpy calls cost more
than the arithmetic.

With a :class:`Learning` schedule it converges the way ArduPilot's EKF3 does on SITL: like a Kalman
filter whose covariance shrinks, it learns fast after a boot and ever more slowly afterwards, so new
calibration values without a reboot meet stale learned states (a gyro bias learned on the old offsets,
a heading held against the old compass) and take tens of seconds to be unlearned (the heading swings,
roll and pitch carry degrees meanwhile), where a reboot starts afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Learning:
    """Gains that shrink from their boot values to a floor over ``settle_s`` (a covariance converging)."""

    kp: float = 1.0  #: tilt gain, 1/s (roll and pitch carry a gyro bias error of b/kp rad)
    ki_boot: float = 0.25  #: bias learning gain right after boot (kp²/4: critically damped)
    ki_floor: float = 0.01  #: once converged: a changed bias takes about kp/ki = 100 s to unlearn
    kp_mag_boot: float = 1.0  #: heading gain after boot, 1/s
    kp_mag_floor: float = 0.05  #: once converged: a changed compass takes about 20 s to be followed
    settle_s: float = 10.0  #: time constant of the shrinking, s since boot

    def gains(self, age: float) -> tuple[float, float, float]:
        """(kp, ki, kp_mag) ``age`` s after boot."""
        decay = math.exp(-age / self.settle_s)
        return (
            self.kp,
            self.ki_floor + (self.ki_boot - self.ki_floor) * decay,
            self.kp_mag_floor + (self.kp_mag_boot - self.kp_mag_floor) * decay,
        )


class Mahony:
    def __init__(
        self,
        field_ned: np.ndarray,
        kp: float = 1.0,
        ki: float = 0.25,
        kp_mag: float = 1.0,
        learning: Learning | None = None,
    ) -> None:
        mx, my, _ = (float(v) for v in field_ned)
        h = math.hypot(mx, my) or 1.0
        self.ref_n, self.ref_e = mx / h, my / h  # horizontal field direction in NED
        self.kp, self.ki, self.kp_mag = kp, ki, kp_mag
        self.learning = learning
        self.q: list[float] | None = None  # body-to-earth (R_EB) quaternion w, x, y, z
        self.bias = [0.0, 0.0, 0.0]
        self.rate = (0.0, 0.0, 0.0)
        self.age = 0.0  #: s of updates since the reset
        self.heading_error = 0.0  #: low-passed |sin| of the compass's heading innovation
        self.mag_seen = False  #: a compass reading has been fused since the reset

    def reset(self) -> None:
        self.q = None
        self.bias = [0.0, 0.0, 0.0]
        self.age = 0.0
        self.heading_error = 0.0
        self.mag_seen = False

    def _init(self, acc: tuple, mag: tuple) -> None:
        """Attitude from one accel (specific force) and mag sample: TRIAD with down = -f."""
        down = -np.asarray(acc, dtype=float)
        down /= np.linalg.norm(down) or 1.0
        m = np.asarray(mag, dtype=float)
        east = np.cross(down, m)
        if np.linalg.norm(east) < 1e-9:
            east = np.cross(down, [1.0, 0.0, 0.0])
        east /= np.linalg.norm(east)
        north = np.cross(east, down)
        r_be_meas = np.column_stack([north, east, down])  # columns: earth axes in body
        decl = math.atan2(self.ref_e, self.ref_n)
        r_be = r_be_meas @ Rotation.from_euler("z", -decl).as_matrix()  # magnetic north -> true north
        x, y, z, w = Rotation.from_matrix(r_be.T).as_quat()
        self.q = [w, x, y, z]

    def update(self, acc: tuple, gyro: tuple, mag: tuple, dt: float) -> None:
        if self.q is None or (not self.mag_seen and any(mag)):  # the first compass reading: yaw alignment
            self._init(acc, mag)
        if self.learning is not None:
            self.kp, self.ki, self.kp_mag = self.learning.gains(self.age)
        self.age += dt
        w, x, y, z = self.q
        # earth down and the field direction predicted in body (rows of R_BE = columns of R_EB)
        r11, r12, r13 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r21, r22, r23 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r31, r32, r33 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        vx, vy, vz = r31, r32, r33  # predicted down in body
        ax, ay, az = -acc[0], -acc[1], -acc[2]  # measured down in body
        n = math.sqrt(ax * ax + ay * ay + az * az)
        ex = ey = ez = 0.0
        if n > 1e-6:
            ax, ay, az = ax / n, ay / n, az / n
            ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
        mx, my, mz = mag
        if mx or my or mz:  # heading: the measured field's horizontal direction in earth vs the reference
            self.mag_seen = True
            hn = r11 * mx + r12 * my + r13 * mz
            he = r21 * mx + r22 * my + r23 * mz
            hh = math.hypot(hn, he)
            if hh > 1e-9:
                err = (hn * self.ref_e - he * self.ref_n) / hh  # sin of the heading error about earth z
                self.heading_error += (abs(err) - self.heading_error) * min(dt, 1.0)
                k = self.kp_mag / self.kp
                ex, ey, ez = ex + k * err * r31, ey + k * err * r32, ez + k * err * r33
        b = self.bias
        b[0] -= self.ki * ex * dt
        b[1] -= self.ki * ey * dt
        b[2] -= self.ki * ez * dt
        gx = gyro[0] - b[0]
        gy = gyro[1] - b[1]
        gz = gyro[2] - b[2]
        self.rate = (gx, gy, gz)
        px, py, pz = gx + self.kp * ex, gy + self.kp * ey, gz + self.kp * ez
        h = 0.5 * dt
        w, x, y, z = (
            w + h * (-x * px - y * py - z * pz),
            x + h * (w * px + y * pz - z * py),
            y + h * (w * py - x * pz + z * px),
            z + h * (w * pz + x * py - y * px),
        )
        n = math.sqrt(w * w + x * x + y * y + z * z)
        self.q = [w / n, x / n, y / n, z / n]

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad, 3-2-1, yaw in (-pi, pi]."""
        w, x, y, z = self.q or (1.0, 0.0, 0.0, 0.0)
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return roll, pitch, yaw
