"""PX4's online gyro calibration (the gyro_calibration module, started at boot when IMU_GYRO_CAL_EN = 1).

After GyroCalibration::Run() (PX4 main, 2026): while disarmed it averages each gyro's raw samples and
starts over whenever an accel moves more than 0.5 m/s² from where the average began or reads above 1.3 g,
the gyro variance exceeds 0.001 (checked every 100 samples), or any parameter changes. With more than 5000
samples and at least 10 s after the last parameter change it takes the means as the new offsets, but only
where they differ from the offsets in force by more than 0.01 rad/s (Gyroscope::set_offset), saves them to
CAL_GYROn_*OFF and announces the change. Seen on PX4 SITL: "gyro 0 (1310988) updating offsets
[0.000, 0.000, 0.000]->[0.010, -0.019, 0.014]" after about 10 s still.
"""

from __future__ import annotations

import numpy as np

MIN_SAMPLES = 5000
ACCEL_CHANGE = 0.5  #: m/s² from the accel at the start of the average
MAX_ACCEL = 1.3 * 9.80665
MAX_VARIANCE = 0.001  #: length of the per-axis variance vector, (rad/s)²
VARIANCE_EVERY = 100
QUIET_AFTER_PARAMS_S = 10.0
MIN_OFFSET_CHANGE = 0.01  #: rad/s


class OnlineGyroCal:
    def __init__(self, n_imus: int) -> None:
        self.n = n_imus
        self.last_param_change = -np.inf
        self._reset(None)

    def _reset(self, accel_ref: list[np.ndarray] | None) -> None:
        self.count = 0
        self.sum = np.zeros((self.n, 3))
        self.sum_sq = np.zeros((self.n, 3))
        self.accel_ref = accel_ref

    def parameters_changed(self, t: float) -> None:
        self.last_param_change = t
        self._reset(None)

    def feed(self, t: float, gyro_raw: list[np.ndarray], accel_raw: list[np.ndarray], offsets: list[np.ndarray]):
        """One batch of raw samples per IMU (the last at time ``t``); the new offsets per IMU (None: keep)."""
        if self.accel_ref is None:
            self.accel_ref = [a[0] for a in accel_raw]
        moved = any(
            np.any(np.linalg.norm(a - ref, axis=1) > ACCEL_CHANGE) or np.any(np.linalg.norm(a, axis=1) > MAX_ACCEL)
            for a, ref in zip(accel_raw, self.accel_ref, strict=True)
        )
        if moved:  # start over from the batch's end (a batch is a few ms: 5000 samples take seconds)
            self._reset([a[-1] for a in accel_raw])
            return [None] * self.n
        self._add(gyro_raw)
        if self.count <= MIN_SAMPLES or t - self.last_param_change < QUIET_AFTER_PARAMS_S:
            return [None] * self.n
        means = self.sum / self.count
        new = [m if np.linalg.norm(m - o) > MIN_OFFSET_CHANGE else None for m, o in zip(means, offsets, strict=True)]
        self._reset(None)
        return new

    def _add(self, gyro: list[np.ndarray]) -> None:
        if len(gyro[0]) == 0:
            return
        before = self.count // VARIANCE_EVERY
        self.count += len(gyro[0])
        self.sum += np.array([g.sum(axis=0) for g in gyro])
        self.sum_sq += np.array([(g**2).sum(axis=0) for g in gyro])
        if self.count // VARIANCE_EVERY > before and self.count > 1:
            mean = self.sum / self.count
            variance = self.sum_sq / self.count - mean**2
            if np.any(np.linalg.norm(variance, axis=1) > MAX_VARIANCE):
                self._reset(None)
