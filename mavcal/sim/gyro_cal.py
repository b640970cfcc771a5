"""ArduPilot's boot-time gyro calibration (INS_GYR_CAL = 1), after AP_InertialSensor::_init_gyro().

While it runs the gyro offsets are not applied. It averages the raw gyro over half-second windows,
skips windows whose mean accel moved more than 0.2 m/s² from the previous one, and converges when two consecutive
window means agree within 0.1 deg/s; after 30 s it settles for the best pair it saw. The result is
written to INS_GYROFFS / INS_GYR2OFFS.
"""

from __future__ import annotations

import math

import numpy as np

WINDOW_S = 0.5
TIMEOUT_S = 30.0
MAX_DIFF = math.radians(0.1)
ACCEL_STILL = 0.2


class BootGyroCal:
    def __init__(self, n_imus: int, rate_hz: float) -> None:
        self.window = max(int(round(WINDOW_S * rate_hz)), 1)
        self.max_windows = int(TIMEOUT_S / WINDOW_S)
        self.n_imus = n_imus
        self._gyro: list[list[np.ndarray]] = [[] for _ in range(n_imus)]
        self._accel: list[list[np.ndarray]] = [[] for _ in range(n_imus)]
        self._last: list[np.ndarray | None] = [None] * n_imus
        self._last_accel: list[np.ndarray | None] = [None] * n_imus
        self._best: list[tuple[float, np.ndarray] | None] = [None] * n_imus
        self._done: list[np.ndarray | None] = [None] * n_imus
        self.windows = 0
        self.result: list[np.ndarray] | None = None
        self.converged = False

    def feed(self, gyro_raw: list[np.ndarray], accel_raw: list[np.ndarray]) -> None:
        """One batch of raw samples per IMU; sets ``result`` once every IMU has an offset."""
        for i in range(self.n_imus):
            self._gyro[i].append(gyro_raw[i])
            self._accel[i].append(accel_raw[i])
        while self.result is None and sum(len(g) for g in self._gyro[0]) >= self.window:
            self._window()

    def _take(self, chunks: list[np.ndarray]) -> np.ndarray:
        data = np.concatenate(chunks)
        chunks[:] = [data[self.window :]] if len(data) > self.window else []
        return data[: self.window]

    def _window(self) -> None:
        self.windows += 1
        for i in range(self.n_imus):
            gyro = self._take(self._gyro[i])
            accel = self._take(self._accel[i])
            if self._done[i] is not None:
                continue
            accel_mean, last_accel = accel.mean(axis=0), self._last_accel[i]
            self._last_accel[i] = accel_mean
            if last_accel is not None and np.linalg.norm(accel_mean - last_accel) > ACCEL_STILL:
                self._last[i] = None  # moving: start over
                continue
            mean = gyro.mean(axis=0)
            last = self._last[i]
            if last is not None:
                diff = float(np.linalg.norm(mean - last))
                best = self._best[i]
                if best is None or diff < best[0]:
                    self._best[i] = (diff, (mean + last) / 2)
                if diff < MAX_DIFF:
                    self._done[i] = (mean + last) / 2
            self._last[i] = mean
        if all(d is not None for d in self._done):
            self.converged = True
            self.result = list(self._done)
        elif self.windows >= self.max_windows:
            self.result = [
                d if d is not None else (b[1] if b is not None else np.zeros(3))
                for d, b in zip(self._done, self._best, strict=True)
            ]
