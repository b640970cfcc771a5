"""Magnetometer fit: the ellipsoid for hard and soft iron, the rig for the rotation and the field.

The reference-free ellipsoid (squared residual, algebraic start, Levenberg-Marquardt) cannot see
the sensor's rotation against the body; the rig's known attitudes can, together with the local
field's direction in the rig's earth frame (the rig's yaw zero is not magnetic north). Works on
static pose means and on continuous sweep samples alike (one attitude per reading). The fit's RMS
magnitude residual in milligauss is reported as ``fitness``, the number ArduPilot users know.
"""

from __future__ import annotations

import numpy as np

from mavcal.calib.ellipsoid import ELLIPSOID_NAMES, algebraic_start, fit_ellipsoid, sym_to6
from mavcal.calib.linear import floored
from mavcal.calib.referenced import angles_from_field, fit_referenced, kb_from_theta
from mavcal.calib.results import SensorFit
from mavcal.calib.uncertainty import condition_number, kb_covariances, observability_warnings, require_spread
from mavcal.conventions.frames import r_be
from mavcal.conventions.units import MGAUSS
from mavcal.errors import FitQualityError, InputError

MIN_POINTS = 12


def _check(y: np.ndarray, euler: np.ndarray | None) -> None:
    if y.ndim != 2 or y.shape[1] != 3 or len(y) < MIN_POINTS:
        raise FitQualityError(f"magnetometer fit needs at least {MIN_POINTS} readings (N, 3), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise InputError("magnetometer readings contain NaN or inf")
    if euler is not None and euler.shape != y.shape:
        raise InputError(f"magnetometer fit: {len(y)} readings but attitudes of shape {euler.shape}")
    require_spread(y, "magnetometer fit")


def _covs(cov: np.ndarray, n: int) -> np.ndarray:
    cov = np.asarray(cov, float)
    return np.broadcast_to(cov, (n, 3, 3)).copy() if cov.shape == (3, 3) else cov


def raw_intensity(y: np.ndarray) -> float:
    """The raw ellipsoid's geometric-mean radius: the scale kept when no field intensity is given."""
    s, _ = algebraic_start(y, 1.0)
    return float(np.linalg.det(s) ** (-1 / 3))


def fit_mag(
    y: np.ndarray,
    cov: np.ndarray,
    euler: np.ndarray,
    *,
    intensity: float | None = None,
    sigma_ref: float | None = None,
    reject: bool = True,
    instance: int = 0,
) -> SensorFit:
    """Full K, b of the magnetometer in the rig's body frame, and the field vector in the rig's NED.

    ``y`` (N, 3) gauss: pose means or sweep samples; ``cov`` (3, 3) or (N, 3, 3) their covariance;
    ``euler`` (N, 3) the rig's attitude for each. ``intensity`` (gauss, e.g. from WMM) fixes the
    scale; without it the raw ellipsoid's mean radius is kept and said so in a warning.
    """
    y = np.asarray(y, float)
    euler = np.asarray(euler, float)
    _check(y, euler)
    warnings = []
    if intensity is None:
        intensity = raw_intensity(y)
        warnings.append(f"no field intensity given: scale set to the raw mean radius {intensity * 1e3:.1f} mG")
    covs = _covs(cov, len(y))
    start = np.array([intensity, 0.0, 0.0])
    rf = fit_referenced(y, covs, r_be(euler), intensity, start, fit_field=True, sigma_ref=sigma_ref, reject=reject)
    n = len(rf.used)
    cov_kb, crb, chi2 = kb_covariances(kb_from_theta, rf.theta, rf.jac, rf.jac_noise_only, rf.residuals, 3 * n - 14)
    mag_res = np.linalg.norm(y[rf.used] @ rf.K.T + rf.b, axis=1) - intensity
    warnings += observability_warnings(rf.ellipsoid_jac, ELLIPSOID_NAMES, "magnetometer ellipsoid")
    incl, decl = angles_from_field(rf.field)
    return SensorFit(
        sensor="mag",
        instance=instance,
        method="ellipsoid+rig",
        K=rf.K,
        b=rf.b,
        cov=cov_kb,
        crb=crb,
        residual_rms=float(np.sqrt(np.mean(mag_res**2))),
        chi2_red=chi2,
        n_used=n,
        condition=condition_number(rf.jac),
        rejected=tuple(int(i) for i in rf.rejected),
        warnings=tuple(warnings),
        extras={
            "fitness_mgauss": float(np.sqrt(np.mean(mag_res**2)) / MGAUSS),
            "field_ned_gauss": rf.field,
            "inclination_rad": incl,
            "declination_to_rig_yaw_zero_rad": decl,
            "intensity_gauss": intensity,
            "sigma_ref_rad": rf.sigma_ref,
        },
    )


def fit_mag_ellipsoid(
    y: np.ndarray, cov: np.ndarray, *, intensity: float | None = None, instance: int = 0
) -> SensorFit:
    """Reference-free hard/soft iron only (K = S symmetric, b = c): what onboard compass cals find."""
    y = np.asarray(y, float)
    _check(y, None)
    if intensity is None:
        intensity = raw_intensity(y)
    covs = floored(_covs(cov, len(y)), y)
    sigma = np.sqrt(np.einsum("nij->n", covs) / 3)
    ell = fit_ellipsoid(y, sigma, intensity)

    def to_kb(p: np.ndarray) -> np.ndarray:
        return kb_from_theta(np.concatenate([np.zeros(3), p]))

    theta = np.concatenate([sym_to6(ell.S), ell.c])
    cov_kb, crb, chi2 = kb_covariances(to_kb, theta, ell.jac, ell.jac, ell.residuals, len(y) - 9)
    res = np.linalg.norm(y @ ell.S.T + ell.c, axis=1) - intensity
    return SensorFit(
        sensor="mag",
        instance=instance,
        method="ellipsoid",
        K=ell.S,
        b=ell.c,
        cov=cov_kb,
        crb=crb,
        residual_rms=float(np.sqrt(np.mean(res**2))),
        chi2_red=chi2,
        n_used=len(y),
        condition=condition_number(ell.jac),
        warnings=tuple(observability_warnings(ell.jac, ELLIPSOID_NAMES, "magnetometer ellipsoid")),
        extras={"fitness_mgauss": float(np.sqrt(np.mean(res**2)) / MGAUSS), "intensity_gauss": intensity},
    )
