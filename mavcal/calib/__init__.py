"""mavcal.calib: the calibration math. Pure functions on arrays, SI units, the frames of DESIGN.md §3.

The one path everything runs: ``fit_recording(Recording(series, rig_log), FitPolicy(...))`` -> a
CalibrationFit of SensorFit (K, b, 1-sigma, Cramér-Rao bound, residuals, rejected poses, warnings);
then ``check_attitude(...)`` runs the EKF check with any calibration and scores it per maneuver.
"""

from mavcal.calib.accel import fit_accel_hybrid, fit_accel_offset_scale, fit_accel_regression
from mavcal.calib.attitude import AttitudeCheck, AttitudeSettings, ManeuverError, check_attitude, score
from mavcal.calib.gyro import fit_gyro, fit_gyro_bias
from mavcal.calib.mag import fit_mag, fit_mag_ellipsoid
from mavcal.calib.noise import NoiseReport, allan_noise
from mavcal.calib.pipeline import FitPolicy, Recording, fit_recording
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
    "AttitudeSettings",
    "CalibrationFit",
    "ManeuverError",
    "Motion",
    "NoiseReport",
    "FitPolicy",
    "SensorFit",
    "StaticPose",
    "allan_noise",
    "check_attitude",
    "find_motions",
    "find_statics",
    "fit_accel_hybrid",
    "fit_accel_offset_scale",
    "fit_accel_regression",
    "fit_gyro",
    "fit_gyro_bias",
    "fit_mag",
    "fit_mag_ellipsoid",
    "fit_recording",
    "Recording",
    "score",
    "sweep_samples",
    "truncation_corrected",
]
