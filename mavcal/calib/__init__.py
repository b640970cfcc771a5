"""mavcal.calib: the calibration math. Pure functions on arrays, SI units, the frames of DESIGN.md §3.

The session's path: ``prepare(rig_log, series, fc_to_host)`` -> ``fit_all(prepared)`` -> a
CalibrationFit of SensorFit (K, b, 1-sigma, Cramér-Rao bound, residuals, rejected poses, warnings);
then ``verify_attitude(...)`` runs the EKF check with any calibration and scores it per maneuver.
"""

from mavcal.calib.accel import fit_accel_hybrid, fit_accel_offset_scale, fit_accel_regression
from mavcal.calib.calibrate import Prepared, Sweep, fit_all, prepare
from mavcal.calib.ekf import AttitudeCheck, ManeuverError, check_attitude, run_ekf, verify_attitude
from mavcal.calib.gyro import fit_gyro, fit_gyro_bias
from mavcal.calib.mag import fit_mag, fit_mag_ellipsoid
from mavcal.calib.noise import NoiseReport, allan_noise
from mavcal.calib.results import CalibrationFit, SensorFit
from mavcal.calib.segments import (
    Motion,
    StaticPose,
    find_motions,
    find_statics,
    sweep_samples,
    truncation_corrected,
)

__all__ = [
    "AttitudeCheck",
    "CalibrationFit",
    "ManeuverError",
    "Motion",
    "NoiseReport",
    "Prepared",
    "SensorFit",
    "StaticPose",
    "Sweep",
    "allan_noise",
    "check_attitude",
    "find_motions",
    "find_statics",
    "fit_accel_hybrid",
    "fit_accel_offset_scale",
    "fit_accel_regression",
    "fit_all",
    "fit_gyro",
    "fit_gyro_bias",
    "fit_mag",
    "fit_mag_ellipsoid",
    "prepare",
    "run_ekf",
    "sweep_samples",
    "truncation_corrected",
    "verify_attitude",
]
