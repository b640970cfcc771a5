"""The small data types the rooms hand each other (calib imports nothing of ours but these)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Series:
    """Timestamped 3-axis samples of one sensor from one MAVLink stream, in SI.

    ``quantum`` is the int16 step the firmware truncated toward zero to (0.0 for float streams such
    as HIGHRES_IMU): calib uses it to undo the truncation bias. ``resolution`` is the step of readings whose
    truncation was already undone (0.0: none): a mean of samples whose noise does not dither across the
    steps keeps an error of about step/sqrt(12), which calib counts in its covariance.
    """

    sensor: str  #: "acc", "gyro" or "mag"
    instance: int  #: 0 for the primary IMU/compass
    source: str  #: the MAVLink message it came from, e.g. "HIGHRES_IMU", "RAW_IMU", "SCALED_IMU2"
    t_fc: np.ndarray  #: (N,) s, the FC's own timestamp
    t_host: np.ndarray  #: (N,) s, host monotonic receive time
    xyz: np.ndarray  #: (N, 3) m/s², rad/s or gauss
    quantum: float = 0.0
    resolution: float = 0.0

    def __len__(self) -> int:
        return len(self.t_fc)


@dataclass(frozen=True)
class RigLog:
    """Every joint sample of a plan run.

    Angles are ordered (roll, pitch, yaw) in rad, as every angle triple in mavcal. ``t_host`` is the
    host's monotonic receive time; ``t_fc`` the same instant on the FC clock where the session mapped
    it (NaN until then). ``segment`` is the plan segment index the sample belongs to (-1: between).
    """

    t_host: np.ndarray  #: (N,)
    joints: np.ndarray  #: (N, 3) measured joint angles, rad
    joint_rates: np.ndarray  #: (N, 3) rad/s from the servos' present velocity
    moving: np.ndarray  #: (N,) bool, any servo reports moving
    segment: np.ndarray  #: (N,) int
    t_fc: np.ndarray | None = None
    t_servo: np.ndarray | None = None  #: (N,) s on the servos' own clock (Realtime Tick, unwrapped)

    def __len__(self) -> int:
        return len(self.t_host)
