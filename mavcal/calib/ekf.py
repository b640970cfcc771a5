"""The paper's attitude EKF (eqs. 10-14), made robust the way flight firmware is.

State xi = [q, omega]: q the body-to-NED quaternion (scalar first), omega the body rate. Dynamics
q' = 1/2 Q(omega) q, omega' = w (eqs. 11-12); filterpy's ExtendedKalmanFilter propagates them.
Measurements, fused one sensor at a time: the gyro (h = omega), the accelerometer (h = R_BE(q) [0, 0, -g],
eq. 14 in our sign: level reads -g on z) and the compass as a heading only (the azimuth of R_EB(q) m_B
against the field's, as ArduPilot's EKF3 does when it fuses a magnetic yaw): an uncalibrated compass's hard
iron then tilts no roll or pitch. Every fusion is innovation-gated: an innovation beyond ``gate`` sigma of
its predicted spread is fused with its noise inflated (Huber's M-estimate) so that its correction is no
larger than one on the gate: one bad sensor slows the filter down, and a large error still shrinks at a
steady rate instead of being ignored (hard gating) or trusted (no gating) until the filter turns over.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.spatial.transform import Rotation

from mavcal.conventions.frames import G0, euler_from_r_be


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _omega_matrix(w: np.ndarray) -> np.ndarray:
    """Q(omega) of the paper's eq. (12)."""
    x, y, z = w
    return np.array([[0, -x, -y, -z], [x, 0, z, -y], [y, -z, 0, x], [z, y, -x, 0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross for two 3-vectors, without its generic-axis overhead (it dominated the run time)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rotate_to_body(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R_BE(q) @ v and its Jacobian with respect to q (3, 4), for q body-to-NED (scalar first).

    R_BE(q) v = v - 2 w (u x v) + 2 u x (u x v) with q = (w, u).
    """
    w, u = q[0], q[1:]
    uxv = _cross(u, v)
    out = v - 2 * w * uxv + 2 * _cross(u, uxv)
    uv = u @ v
    d_u = 2 * w * _skew(v) + 2 * (uv * np.eye(3) + np.outer(u, v) - 2 * np.outer(v, u))
    return out, np.column_stack([-2 * uxv, d_u])


class _AttitudeEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the quaternion kinematics as its nonlinear prediction."""

    dt = 0.02

    def predict_x(self, u: Any = None) -> None:
        """Propagate q over one step with the step's mean rate (state rate and the next gyro reading).

        Using only the state's rate lags by half a step of angular acceleration per step.
        """
        q = self.x[:4, 0]
        w = self.x[4:, 0] if u is None else 0.5 * (self.x[4:, 0] + u)
        a = np.linalg.norm(w) * self.dt / 2
        phi = np.cos(a) * np.eye(4) + (np.sin(a) / np.linalg.norm(w) * _omega_matrix(w) if a > 0 else 0)
        xi = np.array([[-q[1], -q[2], -q[3]], [q[0], -q[3], q[2]], [q[3], q[0], -q[1]], [-q[2], q[1], q[0]]])
        f = np.eye(7)
        f[:4, :4] = phi
        f[:4, 4:] = (self.dt / 2 if u is None else self.dt / 4) * xi
        self.F = f
        qn = phi @ q
        self.x[:4, 0] = qn / np.linalg.norm(qn)


@dataclass(frozen=True)
class FilterSettings:
    """The filter's tuning; each default says where it comes from."""

    #: local gravity magnitude, m/s² (the one the accelerometer was calibrated against)
    gravity: float = G0
    #: attitude process noise as a rate error, rad/s: EKF3's EK3_GYRO_P_NSE default. It stands for the gyro's
    #: model errors, so the accelerometer and compass keep correcting the attitude
    gyro_process_noise: float = 0.015
    #: angular-acceleration process noise of the rate state, rad/s²/sqrt(Hz) (the rig turns at up to 180 deg/s)
    rate_walk: float = 20.0
    #: measurement noise floors (SI; heading in rad). They stand for what the sensor noise leaves out: an
    #: accelerometer's residual model error and the rig's vibration (5 mg), a compass's residual soft iron and
    #: the servos' fields (2 deg of heading). Measured on the nine maneuvers (synthetic, MPU-6050 class): with
    #: the true calibration 0.06 deg RMS (0.16 max) against 0.08 (0.28) at the noise-only floors of 0.5 mg and
    #: 0.2 deg; uncalibrated 3.9-4.4 deg RMS against 5.9-6.5.
    acc_sigma_floor: float = 0.05
    gyro_sigma_floor: float = 2e-4
    heading_sigma_floor: float = np.deg2rad(2.0)
    #: innovation gate in sigma of the predicted innovation (EKF3's EK3_*_I_GATE defaults are 3-5 sigma)
    gate: float = 5.0


@dataclass(frozen=True)
class Measurements:
    """Calibrated samples on the filter's uniform grid; ``mag_fresh`` marks the steps with a new compass reading."""

    dt: float
    acc: np.ndarray  #: (N, 3) m/s²
    gyro: np.ndarray  #: (N, 3) rad/s
    mag: np.ndarray  #: (N, 3) gauss (only rows with mag_fresh are used)
    mag_fresh: np.ndarray  #: (N,) bool
    sigma_acc: np.ndarray  #: (3,) per-step noise
    sigma_gyro: np.ndarray  #: (3,)
    sigma_mag: float  #: per-reading noise, gauss


@dataclass(frozen=True)
class FilterRun:
    euler: np.ndarray  #: (N, 3) (roll, pitch, yaw) of R_BE
    gated: dict[str, int]  #: per sensor, how many fusions hit the innovation gate


def _gated_update(ekf: ExtendedKalmanFilter, y: np.ndarray, h: np.ndarray, r: np.ndarray, gate: float) -> bool:
    """One Kalman update with innovation y, Jacobian h and noise covariance r (diagonal); True if gated."""
    p = ekf.P
    ph = p @ h.T
    s = h @ ph + r
    ratio = float(np.max(y**2 / (gate**2 * np.diag(s))))
    gated = ratio > 1.0
    if gated:  # Huber: inflate the noise so the correction stays the size of one at the gate, whatever y is
        r = r + np.diag(np.diag(s)) * (np.sqrt(ratio) - 1.0)
        s = h @ ph + r
    k = ph @ np.linalg.inv(s)
    ekf.x = ekf.x + k @ y[:, None]
    ikh = np.eye(len(p)) - k @ h
    ekf.P = ikh @ p @ ikh.T + k @ r @ k.T
    ekf.x[:4, 0] /= np.linalg.norm(ekf.x[:4, 0])
    return gated


def _left_perturbation(q: np.ndarray) -> np.ndarray:
    """d q / d theta (4, 3) for q -> dq(theta) * q, theta a small rotation in the earth frame."""
    w, v = q[0], q[1:]
    return 0.5 * np.vstack([-v, w * np.eye(3) - _skew(v)])


def _heading(q: np.ndarray, mag_b: np.ndarray, field_ned: np.ndarray) -> tuple[float, np.ndarray]:
    """(innovation, Jacobian (1, 4)) of the compass heading: the field's azimuth minus the azimuth of
    R_EB(q) m_B (what the estimate predicts), and the predicted azimuth's derivative by q."""
    r_eb = Rotation.from_quat([q[1], q[2], q[3], q[0]])
    m = r_eb.apply(mag_b)
    x, y = m[0], m[1]
    predicted = np.arctan2(y, x)
    innovation = float(wrap(np.arctan2(field_ned[1], field_ned[0]) - predicted))
    # d(azimuth)/d(theta): m -> m + theta x m, so d m = -[m]x d theta; d theta / d q = pinv(dq/dtheta) = 4 G^T
    d_theta = np.array([-y, x, 0.0]) / (x * x + y * y) @ (-_skew(m))
    return innovation, (d_theta @ (4 * _left_perturbation(q).T))[None, :]


def run_ekf(data: Measurements, field_ned: np.ndarray, q0: np.ndarray, settings: FilterSettings) -> FilterRun:
    """Attitude of every grid step from calibrated measurements, starting at q0 (body-to-NED, scalar first)."""
    n, dt = len(data.acc), data.dt
    gravity = np.array([0.0, 0.0, -settings.gravity])
    ekf = _AttitudeEKF(dim_x=7, dim_z=3)
    ekf.dt = dt
    ekf.x = np.concatenate([q0, data.gyro[0]])[:, None]
    ekf.P = np.diag([1e-4] * 4 + [1e-2] * 3)
    ekf.Q = np.diag([(settings.gyro_process_noise * dt / 2) ** 2] * 4 + [settings.rate_walk**2 * dt] * 3)
    r_gyro = np.diag(np.maximum(data.sigma_gyro, settings.gyro_sigma_floor) ** 2)
    r_acc = np.diag(np.maximum(data.sigma_acc, settings.acc_sigma_floor) ** 2)
    h_gyro = np.hstack([np.zeros((3, 4)), np.eye(3)])
    horizontal = float(np.hypot(field_ned[0], field_ned[1]))
    r_heading = np.array([[max(data.sigma_mag / horizontal, settings.heading_sigma_floor) ** 2]])
    gated = {"acc": 0, "gyro": 0, "mag": 0}
    quats = np.empty((n, 4))
    for k in range(n):
        if k:
            ekf.predict(u=data.gyro[k])
        gated["gyro"] += _gated_update(ekf, data.gyro[k] - ekf.x[4:, 0], h_gyro, r_gyro, settings.gate)
        q = ekf.x[:4, 0]
        a, h_acc = rotate_to_body(q, gravity)
        gated["acc"] += _gated_update(ekf, data.acc[k] - a, np.hstack([h_acc, np.zeros((3, 3))]), r_acc, settings.gate)
        if data.mag_fresh[k]:
            y, h_q = _heading(ekf.x[:4, 0], data.mag[k], field_ned)
            h = np.hstack([h_q, np.zeros((1, 3))])
            gated["mag"] += _gated_update(ekf, np.array([y]), h, r_heading, settings.gate)
        quats[k] = ekf.x[:4, 0]
    r_eb = Rotation.from_quat(quats[:, [1, 2, 3, 0]])
    return FilterRun(euler_from_r_be(r_eb.inv()), gated)


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
