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

from mavcal.sim.rig_emulator import RigEmulator
from mavcal.sim.truth import Compass, Imu
from mavcal.sim.xl330 import STEPS_PER_REV

RAD_PER_STEP = 2 * math.pi / STEPS_PER_REV


class PlateSampler:
    """The plate's exact truth at every firmware sample, for a whole batch at once.

    Plate.state() builds three scipy Rotations per call (about a millisecond), too slow for 400 Hz at
    a speed-up; this takes the same horn angles from the servos and calls Plate.pose once for the whole
    batch (or once per pose while the plate stands still). tests/sim/test_sensors.py holds it to Plate.state().
    """

    def __init__(self, rig: RigEmulator) -> None:
        self.joints = rig.truth.joints  # (roll, pitch, yaw), as rig.servos
        self.servos = rig.servos
        self.plate = rig.plate
        self._still: tuple | None = None  # (joint angles, pose) of the plate standing still

    def __call__(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N,3,3) R_BE, (N,3) omega_B and (N,3,3) ring attitude at the simulated times ``ts``."""
        n = len(ts)
        angles, rates = np.empty((n, 3)), np.empty((n, 3))
        for i, (joint, servo) in enumerate(zip(self.joints, self.servos, strict=True)):
            k = joint.direction * RAD_PER_STEP
            motion = servo.motion
            horn, horn_rate = servo.horn(ts[0])
            if motion.end <= ts[0] and horn_rate == 0.0:  # at rest on its goal for the whole batch
                angles[:, i] = self.plate.joint_angle(joint, horn)
                rates[:, i] = 0.0
                continue
            for row, t in enumerate(ts.tolist()):
                horn, horn_rate = servo.horn(t)
                angles[row, i] = self.plate.joint_angle(joint, horn)
                rates[row, i] = k * horn_rate  # the servo answers for the past with the goals in force then
        if not rates.any() and (angles == angles[0]).all():  # standing still: one pose for the batch
            key = tuple(angles[0])
            if self._still is None or self._still[0] != key:
                self._still = (key, self._pose(angles[:1], rates[:1]))
            r_be, omega, ring = self._still[1]
            return np.repeat(r_be, n, axis=0), np.repeat(omega, n, axis=0), np.repeat(ring, n, axis=0)
        return self._pose(angles, rates)

    def _pose(self, angles: np.ndarray, rates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        state = self.plate.pose(angles, rates)  # the gimbal kinematics, vectorised over the batch
        return state.r_be, state.omega_b, state.ring_r_be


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


class CompassRead:
    """The firmware's compass read: every ``1/rate_hz`` s the driver publishes the mean of the samples that
    came in since its last read, and everything sent in between carries that reading (ArduPilot reads at
    10 Hz in update_batt_compass and its 100 Hz IMU messages repeat it). Zero until the first read after
    ``start_s`` of boot, as the real compass fields read 0 for the first seconds."""

    def __init__(self, rate_hz: float, start_s: float) -> None:
        self.period = 1.0 / rate_hz
        self.start_s = start_s
        self.reset(0.0)

    def reset(self, t_boot: float) -> None:
        self.next_read = t_boot + max(self.start_s, self.period)
        self.total = np.zeros(0)
        self.count = 0
        self.published: np.ndarray | None = None

    def __call__(self, ts: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The reading each sample time ``ts`` carries, for the batch of fresh samples ``x`` (N, k)."""
        out = np.zeros_like(x)
        if self.total.shape != x.shape[1:]:
            self.total = np.zeros(x.shape[1:])
        start = 0
        while start < len(ts):
            reads = np.flatnonzero(ts[start:] >= self.next_read)
            stop = start + int(reads[0]) + 1 if reads.size else len(ts)
            self.total = self.total + x[start:stop].sum(axis=0)
            self.count += stop - start
            if self.published is not None:
                out[start:stop] = self.published
            if reads.size:  # the read: the sample at ``stop - 1`` already carries it
                self.published = self.total / self.count
                out[stop - 1] = self.published
                self.total, self.count = np.zeros(x.shape[1:]), 0
                self.next_read += self.period * max(1.0, np.floor((ts[stop - 1] - self.next_read) / self.period) + 1)
            start = stop
        return out
