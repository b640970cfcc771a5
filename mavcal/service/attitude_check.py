"""mavcal's own EKF attitude over a recorded phase (mavcal.calib.ekf), on the sensors as sent or fully fitted."""

from __future__ import annotations

import numpy as np

from mavcal.calib.ekf import run_ekf
from mavcal.service.fitting import to_raw
from mavcal.service.phase import Phase


def ekf_attitude(phase: Phase, fit, flavour: str, params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """(t_host, euler) of the EKF over the phase's primary IMU and compass.

    With ``fit`` None the sensors are used as the FC sent them; with a fit they are first taken back to
    raw through the exact inverse of the chain ``params`` describe, then calibrated with the full fit.
    """
    series = {k: phase.series[(k, 0)] for k in ("acc", "gyro", "mag") if (k, 0) in phase.series}
    if fit is not None:
        series = {k: _calibrated(s, fit, flavour, params) for k, s in series.items()}
    t_fc, euler = run_ekf(series["acc"], series["gyro"], series.get("mag"))
    return np.asarray(phase.fc_to_host(t_fc)), euler


def _calibrated(series, fit, flavour: str, params: dict[str, float]):
    from dataclasses import replace

    raw = to_raw(series, flavour, params)
    sensor_fit = fit.get(series.sensor, series.instance)
    return replace(raw, xyz=sensor_fit.affine.apply(raw.xyz)) if sensor_fit is not None else raw
