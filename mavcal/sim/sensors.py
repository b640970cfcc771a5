"""Forward models of the FC's sensors: what the chips put out for the plate's true motion.

    accel  y_raw = M @ f_B + o + b(t) + w     f_B = R_BE @ [0, 0, -g] (the plate's centre does not accelerate)
    gyro   y_raw = M @ omega_B + o + b(t) + w
    mag    y_raw = M @ (R_BE @ m_E + R_B,ring @ d_ring) + o + w

w is white noise with one-sided density N: per-sample sigma = N * sqrt(rate / 2), so the mean of T
seconds has sigma N / sqrt(2 T). b(t) is a random walk: b += walk * sqrt(dt) * N(0, 1) each sample.
The firmware's 20 Hz low-pass (LowPass) comes after its correction chain, as on the real autopilot.
Everything works on batches: one host tick's samples at once.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from mavcal.sim.truth import Compass, Imu


class PlateSampler:
    """The plate's truth at every firmware sample, from states taken every ``1/rate_hz`` s.

    Evaluating the plate costs about half a millisecond, too much for 400 Hz at a speed-up, so it is
    sampled at 50 Hz and interpolated: attitudes by Slerp (exact for one joint turning at a constant
    rate), the body rate linearly (exact for the servos' trapezoidal profiles between their corners).
    A plate that stands still between two states is reproduced exactly.
    """

    def __init__(self, plate, rate_hz: float = 50.0) -> None:
        self.plate = plate
        self.step = 1.0 / rate_hz
        self._t: list[float] = []
        self._states: list = []

    def _state_at(self, k: int):
        t = k * self.step
        if self._t and self._t[-1] == t:
            return self._states[-1]
        return t, self.plate.state(t)

    def __call__(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N,3,3) R_BE, (N,3) omega_B and (N,3,3) ring attitude at the simulated times ``ts``."""
        k0, k1 = int(np.floor(ts[0] / self.step)), int(np.floor(ts[-1] / self.step)) + 1
        knots = [self._state_at(k) for k in range(k0, k1 + 1)]
        self._t, self._states = [knots[-1][0]], [knots[-1]]
        tk = np.array([t for t, _ in knots])
        states = [s for _, s in knots]
        r = np.stack([s.r_be for s in states])
        ring = np.stack([s.ring_r_be for s in states])
        w = np.stack([s.omega_b for s in states])
        omega = np.stack([np.interp(ts, tk, w[:, i]) for i in range(3)], axis=1)
        return self._slerp(tk, r, ts), omega, self._slerp(tk, ring, ts)

    @staticmethod
    def _slerp(tk: np.ndarray, mats: np.ndarray, ts: np.ndarray) -> np.ndarray:
        if np.all(mats == mats[0]):
            return np.broadcast_to(mats[0], (len(ts), 3, 3))
        return Slerp(tk, Rotation.from_matrix(mats))(ts).as_matrix()


class ImuModel:
    def __init__(self, imu: Imu, gravity: float, rate_hz: float, rng: np.random.Generator) -> None:
        self.accel_m = np.asarray(imu.accel_M)
        self.accel_o = np.asarray(imu.accel_o)
        self.gyro_m = np.asarray(imu.gyro_M)
        self.gyro_o = np.asarray(imu.gyro_o)
        self.g = np.array([0.0, 0.0, -gravity])
        dt = 1.0 / rate_hz
        self.accel_sigma = imu.accel_noise_density * np.sqrt(rate_hz / 2)
        self.gyro_sigma = imu.gyro_noise_density * np.sqrt(rate_hz / 2)
        self.accel_step = imu.accel_bias_walk * np.sqrt(dt)
        self.gyro_step = imu.gyro_bias_walk * np.sqrt(dt)
        self.accel_bias = np.zeros(3)
        self.gyro_bias = np.zeros(3)
        self.rng = rng

    def _walk(self, bias: np.ndarray, step: float, n: int) -> np.ndarray:
        if step == 0:
            return np.broadcast_to(bias, (n, 3))
        path = bias + np.cumsum(self.rng.normal(0.0, step, (n, 3)), axis=0)
        bias[:] = path[-1]
        return path

    def _noise(self, sigma: float, n: int) -> np.ndarray | float:
        return self.rng.normal(0.0, sigma, (n, 3)) if sigma > 0 else 0.0

    def sample(self, r_be: np.ndarray, omega_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw accel (m/s²) and gyro (rad/s) for a batch of plate states."""
        n = len(r_be)
        f_b = r_be @ self.g
        accel = f_b @ self.accel_m.T + self.accel_o + self._walk(self.accel_bias, self.accel_step, n)
        gyro = omega_b @ self.gyro_m.T + self.gyro_o + self._walk(self.gyro_bias, self.gyro_step, n)
        return accel + self._noise(self.accel_sigma, n), gyro + self._noise(self.gyro_sigma, n)


class CompassModel:
    def __init__(self, compass: Compass, field_ned: np.ndarray, rng: np.random.Generator) -> None:
        self.m = np.asarray(compass.M)
        self.o = np.asarray(compass.o)
        self.sigma = compass.noise
        self.m_e = np.asarray(field_ned)
        self.ring = np.asarray(compass.ring_disturbance)
        self.rng = rng

    def sample(self, r_be: np.ndarray, ring_r_be: np.ndarray) -> np.ndarray:
        """Raw field (gauss) for a batch of plate states."""
        m_b = r_be @ self.m_e
        if np.any(self.ring):
            # a vector fixed in the ring frame, seen from the plate: R_BE @ R_ring,E^T @ d
            m_b = m_b + np.einsum("nij,nkj,k->ni", r_be, ring_r_be, self.ring)
        y = m_b @ self.m.T + self.o
        if self.sigma > 0:
            y = y + self.rng.normal(0.0, self.sigma, y.shape)
        return y


class LowPass:
    """The firmware's 2nd-order Butterworth low-pass on 3 axes: ArduPilot's LowPassFilter2p.

    Coefficients and the direct form II of DigitalBiquadFilter; the first sample sets the delay line
    to its steady state, as the firmware does, so a static pose reads settled from the start.
    """

    def __init__(self, cutoff_hz: float, rate_hz: float) -> None:
        self.enabled = 0 < cutoff_hz < rate_hz / 2
        if self.enabled:
            ohm = math.tan(math.pi * cutoff_hz / rate_hz)
            c = 1.0 + 2.0 * math.cos(math.pi / 4) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4) * ohm + ohm * ohm) / c
        self.d1: list[float] | None = None
        self.d2: list[float] = []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if not self.enabled:
            return x
        rows = x.tolist()
        if self.d1 is None:
            gain = self.b0 + self.b1 + self.b0
            self.d1 = [v / gain for v in rows[0]]
            self.d2 = list(self.d1)
        b0, b1, a1, a2 = self.b0, self.b1, self.a1, self.a2
        d1, d2 = self.d1, self.d2
        out = []
        for row in rows:
            y = []
            for axis in range(3):
                d0 = row[axis] - d1[axis] * a1 - d2[axis] * a2
                y.append(d0 * b0 + d1[axis] * b1 + d2[axis] * b0)
                d2[axis] = d1[axis]
                d1[axis] = d0
            out.append(y)
        return np.array(out)
