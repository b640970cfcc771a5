"""mavcal's own EKF attitude (mavcal.calib.ekf) over a recorded phase, on the sensors as sent or fully fitted."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from mavcal.calib.ekf import SIGMA_FLOOR, run_ekf
from mavcal.calib.segments import truncation_corrected
from mavcal.conventions.frames import G0, rotation_be
from mavcal.errors import InputError
from mavcal.service.fitting import to_raw
from mavcal.service.phase import Phase

RATE_HZ = 50.0
ALIGN_S = 1.0  #: the phase opens still at level: heading and field direction are fixed there


def ekf_attitude(
    phase: Phase, fit, flavour: str, params: dict[str, float], noise: dict | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(t on the phase's clock, euler (N, 3)) of the EKF over the primary IMU and compass.

    With ``fit`` None the sensors are used as the FC sent them; with a fit they are first taken back to
    raw through the exact inverse of the chain ``params`` describe, then calibrated with the full fit.
    ``noise`` (Allan reports per sensor) sets the measurement noise; the floors of calib.ekf bound it.
    """
    series = {k: phase.series.get((k, 0)) for k in ("acc", "gyro", "mag")}
    if any(s is None for s in series.values()):
        raise InputError(f"{phase.name}: the EKF check needs the primary accelerometer, gyroscope and compass")
    if fit is not None:
        series = {k: _calibrated(s, fit, flavour, params) for k, s in series.items()}
    t0 = max(s.t_fc[0] for s in series.values())
    t1 = min(s.t_fc[-1] for s in series.values())
    grid = np.arange(t0, t1, 1.0 / RATE_HZ)
    if len(grid) < 2 * RATE_HZ * ALIGN_S:
        raise InputError(f"{phase.name}: too short for the EKF check ({t1 - t0:.1f} s)")
    data = {
        k: np.column_stack([np.interp(grid, s.t_fc, truncation_corrected(s.xyz, s.quantum)[:, a]) for a in range(3)])
        for k, s in series.items()
    }
    m = int(RATE_HZ * ALIGN_S)
    rig = phase.rig
    ref0 = np.column_stack([np.interp(grid[:m], rig.t_host, np.unwrap(rig.joints[:, a])) for a in range(3)])
    field_ned = rotation_be(ref0.mean(axis=0)).inv().apply(data["mag"][:m].mean(axis=0))
    gravity = np.array([0.0, 0.0, -G0])
    r_eb, _ = Rotation.align_vectors(
        [gravity, field_ned], [data["acc"][:m].mean(axis=0), data["mag"][:m].mean(axis=0)], weights=[100.0, 1.0]
    )
    x, y, z, w = r_eb.as_quat()
    dt = 1.0 / RATE_HZ
    sigma = {
        k: np.maximum(noise[k].std_of_average(dt), SIGMA_FLOOR[k])
        if noise and k in noise
        else np.full(3, SIGMA_FLOOR[k])
        for k in data
    }
    est = run_ekf(dt, data["acc"], data["gyro"], data["mag"], field_ned, sigma, q0=np.array([w, x, y, z]))
    return grid, est


def _calibrated(series, fit, flavour: str, params: dict[str, float]):
    raw = to_raw(series, flavour, params)
    sensor_fit = fit.get(series.sensor, series.instance)
    return replace(raw, xyz=sensor_fit.affine.apply(raw.xyz)) if sensor_fit is not None else raw
