"""The attitude check: the paper's EKF (eqs. 10-14) over a recording, against the rig's encoders.

State xi = [q, omega]: q the body-to-NED quaternion (scalar first), omega the body rate. Dynamics
q' = 1/2 Q(omega) q, omega' = w (eqs. 11-12). Measurements z = [accelerometer, magnetometer, gyro]
with h = [R_BE(q) [0, 0, -g], R_BE(q) m_E, omega] (eq. 14 in our sign: level reads -g on z).
filterpy's ExtendedKalmanFilter does the algebra; the samples are block-averaged to about 50 Hz so
a minute of data takes about a second. The heading reference is aligned first: the earth field m_E
is taken in the rig's frame from the first still second (the rig's yaw zero is not magnetic north).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.spatial.transform import Rotation

from mavcal.calib.noise import NoiseReport
from mavcal.calib.segments import truncation_corrected
from mavcal.conventions.frames import G0, euler_from_r_be, rotation_be
from mavcal.conventions.jsonable import jsonable
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.samples import RigLog, Series

AXES = ("roll", "pitch", "yaw")
#: Measurement noise floors (SI): keep the filter sane when a sensor reads noise-free.
SIGMA_FLOOR = {"acc": 0.005, "gyro": 2e-4, "mag": 1e-3}
#: Angular-acceleration process noise of the rate state, rad/s^2/sqrt(Hz).
RATE_WALK = 20.0
#: Attitude process noise as a rate error, rad/s: ArduPilot EKF3's EK3_GYRO_P_NSE default. It stands for
#: the gyro's model errors, so that accelerometer and compass keep correcting the attitude instead of
#: the filter integrating an uncalibrated gyro's scale error without bound.
GYRO_PROCESS_NOISE = 0.015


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


def run_ekf(
    dt: float,
    acc: np.ndarray,
    gyro: np.ndarray,
    mag: np.ndarray,
    field_ned: np.ndarray,
    sigma: dict[str, np.ndarray],
    *,
    g: float = G0,
    q0: np.ndarray | None = None,
) -> np.ndarray:
    """Euler (N, 3) (roll, pitch, yaw) of R_BE estimated from calibrated samples on a uniform grid."""
    n = len(acc)
    gravity = np.array([0.0, 0.0, -g])
    if q0 is None:
        r_eb, _ = Rotation.align_vectors([gravity, field_ned], [acc[0], mag[0]], weights=[100.0, 1.0])
        x, y, z, w = r_eb.as_quat()
        q0 = np.array([w, x, y, z])
    ekf = _AttitudeEKF(dim_x=7, dim_z=9)
    ekf.dt = dt
    ekf.x = np.concatenate([q0, gyro[0]])[:, None]
    ekf.P = np.diag([1e-2] * 4 + [1e-2] * 3)
    ekf.Q = np.diag([(GYRO_PROCESS_NOISE * dt / 2) ** 2] * 4 + [RATE_WALK**2 * dt] * 3)
    ekf.R = np.diag(np.concatenate([sigma["acc"] ** 2, sigma["mag"] ** 2, sigma["gyro"] ** 2]))

    h_jac = np.zeros((9, 7))
    h_jac[6:, 4:] = np.eye(3)
    h_val = np.zeros((9, 1))

    def jac(x: np.ndarray) -> np.ndarray:  # filterpy calls jac then hx at the same prior state
        q = x[:4, 0]
        a, h_jac[:3, :4] = rotate_to_body(q, gravity)
        m, h_jac[3:6, :4] = rotate_to_body(q, field_ned)
        h_val[:3, 0], h_val[3:6, 0], h_val[6:, 0] = a, m, x[4:, 0]
        return h_jac

    def hx(x: np.ndarray) -> np.ndarray:
        return h_val

    z = np.concatenate([acc, mag, gyro], axis=1)
    quats = np.empty((n, 4))
    for k in range(n):
        if k:
            ekf.predict(u=gyro[k])
        ekf.update(z[k][:, None], jac, hx)
        ekf.x[:4, 0] /= np.linalg.norm(ekf.x[:4, 0])
        quats[k] = ekf.x[:4, 0]
    r_eb = Rotation.from_quat(quats[:, [1, 2, 3, 0]])
    return euler_from_r_be(r_eb.inv())


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class ManeuverError:
    """Attitude error (estimate - encoders) over one maneuver, degrees."""

    segment: int
    axis: str  #: the joint that moved most
    amplitude_deg: float  #: signed peak excursion of that joint
    max_deg: np.ndarray  #: (3,) roll, pitch, yaw
    rms_deg: np.ndarray  #: (3,)
    cross_axis_deg: float  #: largest error of the two axes that were not commanded


@dataclass(frozen=True)
class AttitudeCheck:
    label: str
    maneuvers: list[ManeuverError]
    max_deg: np.ndarray  #: (3,) over every plan segment (the still lead-in excluded)
    rms_deg: np.ndarray
    field_ned: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def worst_max_deg(self) -> float:
        return float(np.max(self.max_deg))

    @property
    def worst_rms_deg(self) -> float:
        return float(np.max(self.rms_deg))

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "label": self.label,
                "max_deg": self.max_deg,
                "rms_deg": self.rms_deg,
                "field_ned_gauss": self.field_ned,
                "maneuvers": [
                    {
                        "segment": m.segment,
                        "axis": m.axis,
                        "amplitude_deg": m.amplitude_deg,
                        "max_deg": m.max_deg,
                        "rms_deg": m.rms_deg,
                        "cross_axis_deg": m.cross_axis_deg,
                    }
                    for m in self.maneuvers
                ],
                **self.extras,
            }
        )


def _bin_mean(t: np.ndarray, xyz: np.ndarray, t0: float, dt: float, n: int) -> np.ndarray:
    """Block averages on the blocks [t0 + k dt, t0 + (k+1) dt), k < n, and their mean sample times.

    Values are interpolated to the block centres from the blocks' mean times, so every sensor
    lands on the same instants (empty blocks included).
    """
    k = np.floor((t - t0) / dt).astype(int)
    ok = (k >= 0) & (k < n)
    counts = np.bincount(k[ok], minlength=n)
    have = counts > 0
    if have.sum() < 2:
        raise InputError("attitude check: a sensor has fewer than 2 samples in the recording")
    t_mean = np.bincount(k[ok], weights=t[ok], minlength=n)[have] / counts[have]
    sums = np.stack([np.bincount(k[ok], weights=xyz[ok, a], minlength=n) for a in range(3)], axis=1)
    mean = sums[have] / counts[have, None]
    centres = t0 + (np.arange(n) + 0.5) * dt
    return np.stack([np.interp(centres, t_mean, mean[:, a]) for a in range(3)], axis=1)


def check_attitude(
    euler_est: np.ndarray,
    euler_ref: np.ndarray,
    segment: np.ndarray,
    *,
    label: str = "",
    field_ned: np.ndarray | None = None,
    min_excursion: float = np.radians(2.0),
) -> AttitudeCheck:
    """Per-maneuver max/RMS error and cross-axis error of an estimate against the encoder attitude."""
    err = np.degrees(wrap(euler_est - euler_ref))
    maneuvers = []
    for s in np.unique(segment[segment >= 0]):
        sel = segment == s
        excursion = wrap(euler_ref[sel] - euler_ref[sel][0])
        peak = np.abs(excursion).max(axis=0)
        if peak.max() < min_excursion:
            continue
        axis = int(np.argmax(peak))
        e = err[sel]
        others = [a for a in range(3) if a != axis]
        maneuvers.append(
            ManeuverError(
                segment=int(s),
                axis=AXES[axis],
                amplitude_deg=float(np.degrees(excursion[np.argmax(np.abs(excursion[:, axis])), axis])),
                max_deg=np.abs(e).max(axis=0),
                rms_deg=np.sqrt(np.mean(e**2, axis=0)),
                cross_axis_deg=float(np.abs(e[:, others]).max()),
            )
        )
    scored = err[segment >= 0] if np.any(segment >= 0) else err  # the still lead-in is the filter's settling
    return AttitudeCheck(
        label=label,
        maneuvers=maneuvers,
        max_deg=np.abs(scored).max(axis=0),
        rms_deg=np.sqrt(np.mean(scored**2, axis=0)),
        field_ned=field_ned if field_ned is not None else np.full(3, np.nan),
    )


def verify_attitude(
    acc: Series,
    gyro: Series,
    mag: Series,
    rig: RigLog,
    fc_to_host: Callable[[np.ndarray], np.ndarray],
    calibration: dict[str, Affine3],
    *,
    noise: dict[str, NoiseReport] | None = None,
    label: str = "",
    rate_hz: float = 50.0,
    align_seconds: float = 1.0,
    g: float = G0,
) -> AttitudeCheck:
    """Run the EKF over a recording of the verify maneuvers with the given calibration and score it.

    ``calibration`` maps "acc", "gyro", "mag" to the Affine3 (K, b) to apply (missing: identity, the
    sensor as the FC sent it). ``noise`` gives the EKF its measurement noise (Allan step); without it
    the noise floors are used. The first ``align_seconds`` must be still: they fix the heading.
    """
    series = {"acc": acc, "gyro": gyro, "mag": mag}
    t0 = max(s.t_fc[0] for s in series.values())
    t1 = min(s.t_fc[-1] for s in series.values())
    dt = 1.0 / rate_hz
    n = int((t1 - t0) / dt)
    if n < 10:
        raise InputError(f"attitude check: the three sensors overlap for only {max(t1 - t0, 0):.2f} s")
    data = {}
    for name, s in series.items():
        y = _bin_mean(np.asarray(s.t_fc, float), truncation_corrected(s.xyz, s.quantum), t0, dt, n)
        data[name] = calibration.get(name, Affine3()).apply(y)
    grid_host = np.asarray(fc_to_host(t0 + (np.arange(n) + 0.5) * dt), float)
    joints = np.unwrap(np.asarray(rig.joints, float), axis=0)
    ref = np.stack([np.interp(grid_host, rig.t_host, joints[:, a]) for a in range(3)], axis=1)
    idx = np.clip(np.searchsorted(rig.t_host, grid_host), 0, len(rig) - 1)
    segment = np.asarray(rig.segment)[idx]
    m = max(2, int(align_seconds * rate_hz))
    field_ned = rotation_be(ref[:m].mean(axis=0)).inv().apply(data["mag"][:m].mean(axis=0))
    sigma = {}
    for name in series:
        floor = np.full(3, SIGMA_FLOOR[name])
        measured = noise[name].std_of_average(dt) if noise and name in noise else floor
        sigma[name] = np.maximum(measured, floor)
    gravity = np.array([0.0, 0.0, -g])
    r_eb, _ = Rotation.align_vectors(
        [gravity, field_ned], [data["acc"][:m].mean(axis=0), data["mag"][:m].mean(axis=0)], weights=[100.0, 1.0]
    )
    x, y, z, w = r_eb.as_quat()
    est = run_ekf(dt, data["acc"], data["gyro"], data["mag"], field_ned, sigma, g=g, q0=np.array([w, x, y, z]))
    return check_attitude(est, ref, segment, label=label, field_ned=field_ned)
