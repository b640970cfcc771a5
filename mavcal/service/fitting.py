"""From one recorded phase to the sensor fits: undo the autopilot's chain, cut segments, fit each sensor.

The session and `mavcal fit` both call :func:`fit_recording` on the same files (the .tlog replayed
through the bridge's decoding path and the saved rig log), so a refit reproduces the session's result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from mavcal.calib import segments
from mavcal.calib.accel import fit_accel_hybrid
from mavcal.calib.gyro import fit_gyro
from mavcal.calib.mag import fit_mag
from mavcal.calib.results import CalibrationFit, SensorFit
from mavcal.calib.segments import StaticPose
from mavcal.conventions.frames import G0
from mavcal.errors import FitQualityError, MavcalError
from mavcal.params.neutral import raw_from_reported
from mavcal.samples import RigLog, Series
from mavcal.service.phase import Phase

MIN_STATIC_POSES = 9
#: still samples a pose needs: a 1 s hold leaves 8 fresh readings of a 10 Hz compass after the trims
MIN_POSE_SAMPLES = {"acc": 10, "gyro": 10, "mag": 5}
SINGLE_JOINT_TOL = np.deg2rad(0.5)
#: 1-sigma of the rig's zeros and axes (rad): a horn set by hand is good to a few encoder steps
RIG_ZERO_SIGMA = np.deg2rad(0.35)


def with_rig_zero_uncertainty(fit: SensorFit, sigma: float) -> SensorFit:
    """Add the rig's zero and axis uncertainty to a fit's covariance.

    The roll joint is the innermost, so an error in its zero is exactly a constant rotation of the
    plate about body x: no data can tell it from the sensor's mounting. The pitch zero and the rings'
    axis errors act almost the same way about the other axes, and differently on each pose, so they
    are not modelled as parameters: they enter as K -> R(theta) K with theta ~ N(0, sigma² I).
    """
    jac = np.zeros((12, 3))
    for k, axis in enumerate(np.eye(3)):
        skew = np.cross(axis, np.eye(3)).T  # [axis]x: d(R K)/d(theta) at theta = 0 is [axis]x @ K
        jac[:9, k] = (skew @ fit.K).ravel()
        jac[9:, k] = skew @ fit.b
    extra = sigma**2 * jac @ jac.T
    return replace(fit, cov=fit.cov + extra, extras={**fit.extras, "rig_zero_sigma_deg": float(np.rad2deg(sigma))})


@dataclass
class FitInput:
    """A phase's data as the fits, the noise report and the plots need it: raw series per (sensor, instance),
    the rig log, the clock map, and each series' still poses (found once, on first use)."""

    series: dict[tuple[str, int], Series]
    rig: RigLog
    fc_to_host: Callable[[np.ndarray], np.ndarray]
    _statics: dict[tuple[str, int], list[StaticPose]] = field(default_factory=dict, repr=False)

    @classmethod
    def from_phase(cls, phase: Phase, flavour: str, params: dict[str, float]) -> FitInput:
        raw = {key: to_raw(s, flavour, params) for key, s in phase.series.items()}
        return cls(raw, phase.rig, phase.fc_to_host)

    def statics(self, key: tuple[str, int]) -> list[StaticPose]:
        if key not in self._statics:
            self._statics[key] = segments.find_statics(
                self.rig, self.series[key], self.fc_to_host, min_samples=MIN_POSE_SAMPLES[key[0]]
            )
        return self._statics[key]


def to_raw(series: Series, flavour: str, params: dict[str, float]) -> Series:
    """The series as the neutral vehicle would have sent it: the int16 truncation undone first (it happens
    after the autopilot's chain), then the chain inverted exactly."""
    reported = segments.truncation_corrected(series.xyz, series.quantum)
    raw = raw_from_reported(flavour, params, series.sensor, series.instance, reported, source=series.source)
    return replace(series, xyz=raw, quantum=0.0)


def fit_recording(
    data: FitInput,
    *,
    gravity: float = G0,
    field_intensity: float | None = None,
    rig_zero_sigma: float = RIG_ZERO_SIGMA,
) -> CalibrationFit:
    """Fit every accelerometer, gyroscope and compass present in the recording."""
    fits: dict[tuple[str, int], SensorFit] = {}
    warnings: list[str] = []
    for sensor in ("acc", "gyro", "mag"):  # the gyro's triad is related to the accelerometer's fit
        for (kind, inst), series in sorted(data.series.items()):
            if kind != sensor or not np.any(series.xyz):
                continue
            try:
                fits[(sensor, inst)] = _fit_one(data, series, fits.get(("acc", inst)), gravity, field_intensity)
            except (MavcalError, ValueError, np.linalg.LinAlgError) as exc:
                if inst == 0:
                    raise FitQualityError(f"{sensor} {inst} ({series.source}): {exc}") from exc
                warnings.append(f"{sensor}{inst} ({series.source}) not fitted, left as it is: {exc}")
    fits = {key: with_rig_zero_uncertainty(f, rig_zero_sigma) for key, f in fits.items()}
    for fit in fits.values():
        warnings += [f"{fit.sensor}{fit.instance}: {w}" for w in fit.warnings]
    return CalibrationFit(fits, tuple(warnings))


def _fit_one(data: FitInput, series: Series, accel: SensorFit | None, gravity: float, intensity: float | None):
    statics = _statics(data, series)
    if series.sensor == "acc":
        return fit_accel_hybrid(statics, g=gravity, instance=series.instance)
    if series.sensor == "gyro":
        motions = [m for m in segments.find_motions(data.rig, series, statics, data.fc_to_host) if _single_joint(m)]
        if not motions:
            raise FitQualityError("the plan gave no single-joint rotations between still poses to fit its scale")
        return fit_gyro(statics, motions, accel=accel, instance=series.instance)
    y = np.array([p.mean for p in statics])
    cov = np.array([p.cov for p in statics])
    euler = np.array([p.euler for p in statics])
    return fit_mag(y, cov, euler, intensity=intensity, instance=series.instance)


def _single_joint(motion) -> bool:
    """Only a motion about one joint has a rig rotation that does not depend on how densely the servos
    were sampled (its body axis is fixed); moves of several joints at once are left out of the gyro fit."""
    return int(np.sum(np.abs(motion.joint_delta) > SINGLE_JOINT_TOL)) == 1


def _statics(data: FitInput, series: Series) -> list[StaticPose]:
    statics = data.statics((series.sensor, series.instance))
    if len(statics) < MIN_STATIC_POSES:
        raise FitQualityError(
            f"{series.sensor} {series.instance} ({series.source}): only {len(statics)} still poses found in the "
            f"recording, {MIN_STATIC_POSES} needed; check the link rate and the plan"
        )
    return statics
