"""The entry points the calibration session calls: cut a run into segments, fit every sensor.

``prepare`` turns a RigLog and the recorded Series into static poses, motions and sweep samples;
``fit_all`` fits each (sensor, instance) with the best method the plan supports and collects the
results and warnings in one CalibrationFit. A sensor that cannot be fitted is reported in the
warnings, not raised, so one bad compass does not lose the accelerometer; fit_all raises
FitQualityError only when nothing at all could be fitted.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from mavcal.calib.accel import fit_accel_hybrid, fit_accel_regression
from mavcal.calib.gyro import fit_gyro, fit_gyro_bias
from mavcal.calib.mag import fit_mag
from mavcal.calib.noise import NoiseReport, allan_noise
from mavcal.calib.results import CalibrationFit, SensorFit
from mavcal.calib.segments import ClockMap, Motion, StaticPose, find_motions, find_statics, sweep_samples
from mavcal.conventions.frames import G0
from mavcal.errors import FitQualityError, MavcalError
from mavcal.samples import RigLog, Series


@dataclass(frozen=True)
class Sweep:
    """Magnetometer samples with the rig's attitude at each, and their per-sample covariance."""

    y: np.ndarray
    euler: np.ndarray
    cov: np.ndarray


@dataclass
class Prepared:
    """Everything the fits need, keyed by (sensor, instance)."""

    statics: dict[tuple[str, int], list[StaticPose]] = field(default_factory=dict)
    motions: dict[int, list[Motion]] = field(default_factory=dict)
    sweeps: dict[int, Sweep] = field(default_factory=dict)
    noise: dict[tuple[str, int], NoiseReport] = field(default_factory=dict)


def prepare(
    rig: RigLog, series: list[Series], fc_to_host: ClockMap, *, sweep_segments: set[int] | None = None
) -> Prepared:
    """Static poses of every series, gyro motions between them, and magnetometer sweep samples.

    ``sweep_segments`` names the plan segments whose moving samples form the magnetometer sweep
    (None: every sample of the mag series). The noise of each sensor comes from its longest pose.
    """
    out = Prepared()
    for s in series:
        key = (s.sensor, s.instance)
        poses = find_statics(rig, s, fc_to_host)
        out.statics[key] = poses
        if poses:
            longest = max(poses, key=lambda p: p.n)
            sel = (s.t_fc >= longest.t_fc[0]) & (s.t_fc <= longest.t_fc[1])
            rate = (longest.n - 1) / max(longest.t_fc[1] - longest.t_fc[0], 1e-9)
            if sel.sum() >= 8:
                out.noise[key] = allan_noise(s.xyz[sel], rate, sensor=s.sensor, instance=s.instance)
        if s.sensor == "gyro":
            out.motions[s.instance] = find_motions(rig, s, poses, fc_to_host)
        if s.sensor == "mag":
            y, euler, seg = sweep_samples(rig, s, fc_to_host)
            if sweep_segments is not None:
                keep = np.isin(seg, list(sweep_segments))
                y, euler = y[keep], euler[keep]
            std = poses[0].std if poses else np.full(3, 1e-3)
            out.sweeps[s.instance] = Sweep(y, euler, np.diag(np.maximum(std, s.quantum / np.sqrt(12)) ** 2))
    return out


def fit_all(
    prepared: Prepared,
    *,
    g: float = G0,
    mag_intensity: float | None = None,
    accel_sigma_ref: float | None = None,
) -> CalibrationFit:
    """Fit every sensor found: accel hybrid (regression if the poses leave the magnitude fit
    singular), gyro from rotations (bias only without motions), magnetometer with the rig."""
    fits: dict[tuple[str, int], SensorFit] = {}
    warnings: list[str] = []

    def attempt(key: tuple[str, int], fn, *args, **kwargs) -> SensorFit | None:
        try:
            fit = fn(*args, **kwargs)
        except MavcalError as exc:
            warnings.append(f"{key[0]} {key[1]}: not fitted: {exc}")
            return None
        fits[key] = fit
        return fit

    for (sensor, inst), poses in prepared.statics.items():
        if sensor != "acc":
            continue
        fit = attempt((sensor, inst), fit_accel_hybrid, poses, g=g, sigma_ref=accel_sigma_ref)
        if fit is not None and fit.warnings:
            regression = attempt((sensor, inst), fit_accel_regression, poses, g=g)
            if regression is not None:
                fits[(sensor, inst)] = _with_warnings(regression, fit.warnings)
    for (sensor, inst), poses in prepared.statics.items():
        if sensor != "gyro":
            continue
        accel = fits.get(("acc", inst)) or fits.get(("acc", 0))
        motions = [m for m in prepared.motions.get(inst, []) if m.single_joint]
        try:
            fits[(sensor, inst)] = fit_gyro(poses, motions, accel=accel)
        except FitQualityError as exc:
            warnings.append(f"gyro {inst}: bias only ({exc})")
            attempt((sensor, inst), fit_gyro_bias, poses)
    for inst, sweep in prepared.sweeps.items():
        poses = prepared.statics.get(("mag", inst), [])
        if len(sweep.y) >= len(poses):
            attempt(("mag", inst), fit_mag, sweep.y, sweep.cov, sweep.euler, intensity=mag_intensity, instance=inst)
        else:
            y = np.array([p.mean for p in poses])
            attempt(
                ("mag", inst),
                fit_mag,
                y,
                np.array([p.cov for p in poses]),
                np.array([p.euler for p in poses]),
                intensity=mag_intensity,
                instance=inst,
            )
    if not fits:
        raise FitQualityError("no sensor could be fitted: " + "; ".join(warnings))
    return CalibrationFit(fits=fits, warnings=tuple(warnings))


def _with_warnings(fit: SensorFit, extra: tuple[str, ...]) -> SensorFit:
    return replace(fit, warnings=fit.warnings + extra + ("accelerometer: fell back to the regression",))
