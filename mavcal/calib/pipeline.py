"""The calibration pipeline: one recording in, every sensor's fit out, each decision a documented setting.

The session, `mavcal fit`, the tests and bench/accuracy.py all call :func:`fit_recording` with a
:class:`Recording` (raw series, the rig log, the still poses found once) and a :class:`FitPolicy`; there is
no second path. Per sensor: accelerometer by the hybrid fit (shape from |f| = g, rotation from the rig),
gyroscope from the rig's single-joint rotations in the accelerometer's frame, compass with the rig on its
still poses (or on every sample of a sweep). Before that the rig calibrates itself: its observable errors
(base tilt, pitch zero, two ring axis errors, the roll and pitch gear play: mavcal.calib.rig_model) are
estimated from the primary accelerometer's poses, the yaw joint's gear play from the primary gyro's
turns, and every sensor is fitted against the attitudes they give. A secondary sensor that
cannot be fitted, or whose fit the chi-square says is wrong, is left as it is with a warning; the primary
one failing is a FitQualityError.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from mavcal.calib.accel import fit_accel_hybrid, fit_accel_regression
from mavcal.calib.gyro import fit_gyro, fit_gyro_bias
from mavcal.calib.mag import fit_mag
from mavcal.calib.results import CalibrationFit, SensorFit
from mavcal.calib.rig_model import RigGeometry, estimate_geometry, estimate_yaw_play
from mavcal.calib.segments import Motion, StaticPose, find_motions, find_statics, sweep_samples
from mavcal.conventions.frames import G0
from mavcal.errors import FitQualityError, MavcalError
from mavcal.samples import RigLog, Series

Key = tuple[str, int]

#: Still samples a pose needs: a 1 s hold leaves 8 fresh readings of a 10 Hz compass after the trims.
MIN_POSE_SAMPLES = {"acc": 10, "gyro": 10, "mag": 5}
#: 1-sigma of the rig's zeros and axes (rad): a horn set by hand is good to a few encoder steps.
MOUNTING_SIGMA = np.deg2rad(0.35)


@dataclass(frozen=True)
class FitPolicy:
    """Every choice the pipeline makes, in one place (the defaults are what `mavcal calibrate` runs)."""

    #: local gravity magnitude, m/s² (the accelerometer's scale reference)
    gravity: float = G0
    #: local field intensity, gauss (e.g. from WMM); None keeps the compass's own mean radius, with a warning
    field_intensity: float | None = None
    #: still poses a sensor needs before it is fitted at all (the fast plan gives 33)
    min_static_poses: int = 9
    #: when the poses leave the gravity-magnitude fit singular (only axis-aligned poses), fall back to the
    #: paper's 12-parameter regression against the rig instead of trusting off-diagonal terms from the rig alone
    accel_fallback_to_regression: bool = True
    #: without single-joint rotations about three axes: "fail" (the gyro's scale is unknown) or "bias" only
    gyro_without_rotations: Literal["fail", "bias"] = "fail"
    #: compass data: "statics" (pose means: the attitude is the encoders' at rest) or "sweep" (every sample,
    #: its attitude interpolated between servo polls; only for plans with continuous sweeps)
    compass_data: Literal["statics", "sweep"] = "statics"
    #: 1-sigma (rad) of the rig's zero and axis errors, added to every fit's covariance as a rotation of
    #: K about the body axes: the roll and yaw zeros are indistinguishable from the sensor's mounting
    mounting_sigma: float = MOUNTING_SIGMA
    #: a fit whose reduced chi-square exceeds this is wrong (an unmodelled error far above the noise, e.g. an
    #: int16 stream whose quantisation hides the noise): never projected
    max_chi2_red: float = 1e4
    #: estimate the rig's observable errors (mavcal.calib.rig_model) and fit every sensor through them
    rig_self_calibration: bool = True
    #: the plate's pitch a level read at the joints' zero, (value, 1-sigma) rad (rig config ``[level]``)
    level_pitch: tuple[float, float] | None = None


@dataclass
class Recording:
    """One calibration phase as the fits need it: raw series per (sensor, instance) in SI, the rig log on the
    FC's clock, and each series' still poses and motions (found once, on first use)."""

    series: dict[Key, Series]
    rig: RigLog
    #: still samples a pose needs, per sensor (the poses are found once, so this is the recording's, not the policy's)
    min_pose_samples: dict[str, int] = field(default_factory=lambda: dict(MIN_POSE_SAMPLES))
    _statics: dict[Key, list[StaticPose]] = field(default_factory=dict, repr=False)
    _motions: dict[int, list[Motion]] = field(default_factory=dict, repr=False)

    def statics(self, key: Key) -> list[StaticPose]:
        if key not in self._statics:
            self._statics[key] = find_statics(self.rig, self.series[key], min_samples=self.min_pose_samples[key[0]])
        return self._statics[key]

    def motions(self, instance: int) -> list[Motion]:
        """The gyro's rotations between its still poses, single-joint or not."""
        if instance not in self._motions:
            key = ("gyro", instance)
            self._motions[instance] = find_motions(self.rig, self.series[key], self.statics(key))
        return self._motions[instance]


def fit_recording(recording: Recording, policy: FitPolicy | None = None) -> CalibrationFit:
    """Fit every accelerometer, gyroscope and compass in the recording (accelerometers first: a gyro is
    fitted in its IMU's accelerometer frame)."""
    policy = policy or FitPolicy()
    fits: dict[Key, SensorFit] = {}
    warnings: list[str] = []
    geometry = None
    if policy.rig_self_calibration and ("acc", 0) in recording.series:
        geometry, warning = _self_calibrate(recording, policy)
        warnings += [warning] if warning else []
    for sensor in ("acc", "gyro", "mag"):
        for (kind, inst), series in sorted(recording.series.items()):
            if kind != sensor or not np.any(series.xyz):
                continue
            try:
                fit = _fit_one(recording, (sensor, inst), fits.get(("acc", inst)), policy, geometry)
                _check_chi2(fit, policy)
            except (MavcalError, ValueError, np.linalg.LinAlgError) as exc:
                if inst == 0:
                    raise FitQualityError(f"{sensor} {inst} ({series.source}): {exc}") from exc
                warnings.append(f"{sensor}{inst} ({series.source}) not fitted, left as it is: {exc}")
                continue
            fits[(sensor, inst)] = fit
    fits = {key: with_mounting_uncertainty(f, policy.mounting_sigma) for key, f in fits.items()}
    for fit in fits.values():
        warnings += [f"{fit.sensor}{fit.instance}: {w}" for w in fit.warnings]
    return CalibrationFit(fits, tuple(warnings), rig=geometry)


def _self_calibrate(recording: Recording, policy: FitPolicy) -> tuple[RigGeometry | None, str | None]:
    """The rig's errors from the primary accelerometer (fitted first on the nominal rig: its shape and offset
    do not depend on the rig, only its rotation does)."""
    try:
        nominal = _fit_one(recording, ("acc", 0), None, policy, None)
        geometry = estimate_geometry(recording.statics(("acc", 0)), nominal, level_pitch=policy.level_pitch)
    except (MavcalError, ValueError, np.linalg.LinAlgError) as exc:
        return None, f"rig not self-calibrated, nominal rig assumed: {exc}"
    if ("gyro", 0) not in recording.series:
        return geometry, None
    try:
        return estimate_yaw_play(geometry, recording.statics(("gyro", 0)), recording.motions(0)), None
    except (MavcalError, ValueError, np.linalg.LinAlgError) as exc:
        return geometry, f"the rig's yaw gear play not estimated, 0 assumed: {exc}"


def _fit_one(
    recording: Recording, key: Key, accel: SensorFit | None, policy: FitPolicy, geometry: RigGeometry | None
) -> SensorFit:
    sensor, inst = key
    statics = recording.statics(key)
    if geometry is not None:
        statics = [geometry.pose(p) for p in statics]
    if len(statics) < policy.min_static_poses:
        raise FitQualityError(
            f"only {len(statics)} still poses found in the recording, {policy.min_static_poses} needed; "
            "check the link rate and the plan"
        )
    if sensor == "acc":
        fit = fit_accel_hybrid(statics, g=policy.gravity, instance=inst)
        if fit.warnings and policy.accel_fallback_to_regression:
            regression = fit_accel_regression(statics, g=policy.gravity, instance=inst)
            return replace(regression, warnings=fit.warnings + ("fell back to the paper's regression",))
        return fit
    if sensor == "gyro":
        motions = [m for m in recording.motions(inst) if m.single_joint]
        if geometry is not None:
            motions = [geometry.motion(m) for m in motions]
        try:
            return fit_gyro(statics, motions, accel=accel, instance=inst)
        except FitQualityError as exc:
            if policy.gyro_without_rotations == "fail":
                raise
            bias = fit_gyro_bias(statics, instance=inst)
            return replace(bias, warnings=(f"bias only: {exc}",))
    if policy.compass_data == "sweep":
        y, euler, _ = sweep_samples(recording.rig, recording.series[key])
        euler = geometry.attitude(euler) if geometry is not None else euler
        std = np.median([p.std for p in statics], axis=0)
        cov = np.diag(np.maximum(std, recording.series[key].quantum / np.sqrt(12)) ** 2)
        return fit_mag(y, cov, euler, intensity=policy.field_intensity, instance=inst)
    y = np.array([p.mean for p in statics])
    cov = np.array([p.cov for p in statics])
    euler = np.array([p.euler for p in statics])
    return fit_mag(y, cov, euler, intensity=policy.field_intensity, instance=inst)


def _check_chi2(fit: SensorFit, policy: FitPolicy) -> None:
    if np.isfinite(fit.chi2_red) and fit.chi2_red > policy.max_chi2_red:
        raise FitQualityError(
            f"the fit does not describe the data (reduced chi-square {fit.chi2_red:.3g} > {policy.max_chi2_red:g}; "
            f"residual RMS {fit.residual_rms:.3g} SI)"
        )


def with_mounting_uncertainty(fit: SensorFit, sigma: float) -> SensorFit:
    """Add the rig's zero and axis uncertainty to a fit's covariance.

    The roll joint is the innermost, so an error in its zero is exactly a constant rotation of the plate
    about body x: no data can tell it from the sensor's mounting; the yaw zero likewise is a heading
    reference. They enter as K -> R(theta) K with theta ~ N(0, sigma² I).
    """
    jac = np.zeros((12, 3))
    for k, axis in enumerate(np.eye(3)):
        skew = np.cross(axis, np.eye(3)).T  # [axis]x: d(R K)/d(theta) at theta = 0 is [axis]x @ K
        jac[:9, k] = (skew @ fit.K).ravel()
        jac[9:, k] = skew @ fit.b
    extra = sigma**2 * jac @ jac.T
    return replace(fit, cov=fit.cov + extra, extras={**fit.extras, "rig_zero_sigma_deg": float(np.rad2deg(sigma))})
