"""Accelerometer fits on static poses: y_cal = K @ y_raw + b in the rig's body frame.

- ``fit_accel_regression``: the paper's linear regression (eq. 2), 12 parameters, against the
  gravity direction the rig's encoders give; weighted by each pose's own covariance.
- ``fit_accel_hybrid``: scale, non-orthogonality and bias from the reference-free gravity-magnitude
  fit, only the rotation from the rig (shared/reference/anchors.md §4.1); our default.
- ``fit_accel_offset_scale``: ArduPilot's own six-pose model (offset and diagonal scale), a baseline.
All reject outlier poses by MAD on their whitened residuals and report which.
"""

from __future__ import annotations

import numpy as np

from mavcal.calib.ellipsoid import ELLIPSOID_NAMES, fit_ellipsoid
from mavcal.calib.linear import FORWARD_NAMES, fit_forward, floored
from mavcal.calib.referenced import fit_referenced, kb_from_theta
from mavcal.calib.results import SensorFit
from mavcal.calib.segments import StaticPose
from mavcal.calib.uncertainty import (
    condition_number,
    information_inverse,
    kb_covariances,
    mad_outliers,
    observability_warnings,
    propagate,
    require_spread,
)
from mavcal.conventions.frames import G0, r_be, specific_force
from mavcal.errors import FitQualityError, InputError

MIN_POSES = 4


def _arrays(poses: list[StaticPose], minimum: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if len(poses) < minimum:
        raise FitQualityError(f"accelerometer fit needs at least {minimum} static poses, got {len(poses)}")
    if any(p.sensor != "acc" for p in poses):
        raise InputError("accelerometer fit was given poses of another sensor")
    means = np.array([p.mean for p in poses])
    if not np.all(np.isfinite(means)):
        raise InputError("accelerometer poses contain NaN or inf readings")
    require_spread(means, "accelerometer fit")
    return means, np.array([p.cov for p in poses]), np.array([p.euler for p in poses])


def _inverse_kb(theta: np.ndarray) -> np.ndarray:
    """(M, o) of the forward model -> (K, b) = (inv(M), -inv(M) o)."""
    k = np.linalg.inv(theta[:9].reshape(3, 3))
    return np.concatenate([k.ravel(), -k @ theta[9:]])


def fit_forward_robust(x, y, cov, reject: bool, min_points: int):
    """Forward GLS with MAD rejection of points; returns (fit, used indices, rejected indices)."""
    used = np.arange(len(x))
    rejected: list[int] = []
    while True:
        fit = fit_forward(x[used], y[used], cov[used])
        if not reject:
            return fit, used, rejected
        out = mad_outliers(np.sqrt(np.mean(fit.residuals**2, axis=1)))
        keep = np.delete(used, out)
        if out.size == 0 or len(keep) < min_points or len(rejected) + out.size > len(x) // 4:
            return fit, used, rejected
        if np.linalg.matrix_rank(fit_forward(x[keep], y[keep], cov[keep]).design) < 12:
            return fit, used, rejected  # never reject what makes the model unobservable
        rejected.extend(int(i) for i in used[out])
        used = keep


def linear_sensor_fit(sensor, instance, method, fit, used, rejected, what, extras=None) -> SensorFit:
    """SensorFit from a forward linear fit y = M x + o."""
    theta = np.concatenate([fit.M.ravel(), fit.o])
    dof = fit.residuals.size - 12
    noise_only = information_inverse(fit.jac)
    chi2 = float(np.sum(fit.residuals**2) / dof) if dof > 0 else float("nan")
    crb = propagate(_inverse_kb, theta, noise_only)
    cov = crb * max(1.0, chi2 if np.isfinite(chi2) else 1.0)
    kb = _inverse_kb(theta)
    return SensorFit(
        sensor=sensor,
        instance=instance,
        method=method,
        K=kb[:9].reshape(3, 3),
        b=kb[9:],
        cov=cov,
        crb=crb,
        residual_rms=float(np.sqrt(np.mean(fit.raw_residuals**2))),
        chi2_red=chi2,
        n_used=len(used),
        condition=condition_number(fit.design),
        rejected=tuple(sorted(rejected)),
        warnings=tuple(observability_warnings(fit.design, FORWARD_NAMES, what)),
        extras=extras or {},
    )


def fit_accel_regression(
    poses: list[StaticPose], *, g: float = G0, reject: bool = True, instance: int | None = None
) -> SensorFit:
    """The paper's eq. (2): 12 parameters against the rig's gravity direction, weighted LS."""
    means, covs, euler = _arrays(poses, MIN_POSES)
    fit, used, rejected = fit_forward_robust(specific_force(euler, g), means, covs, reject, MIN_POSES)
    return linear_sensor_fit(
        "acc",
        poses[0].instance if instance is None else instance,
        "regression",
        fit,
        used,
        rejected,
        "accel regression",
    )


def fit_accel_hybrid(
    poses: list[StaticPose],
    *,
    g: float = G0,
    sigma_ref: float | None = None,
    reject: bool = True,
    instance: int | None = None,
) -> SensorFit:
    """Shape and bias from |y_cal| = g, rotation from the rig; ``sigma_ref`` (rad) the encoders' error.

    With sigma_ref None the rig's direction error is estimated from the data. A plan whose poses leave
    the gravity-magnitude fit singular (e.g. only the six axis-aligned poses) is flagged: then the
    off-diagonal terms come from the rig alone.
    """
    means, covs, euler = _arrays(poses, 6)
    rf = fit_referenced(means, covs, r_be(euler), g, np.array([0.0, 0.0, -g]), sigma_ref=sigma_ref, reject=reject)
    n = len(rf.used)
    cov, crb, chi2 = kb_covariances(kb_from_theta, rf.theta, rf.jac, rf.jac_noise_only, rf.residuals, 3 * n - 12)
    mag_res = (np.linalg.norm(means[rf.used] @ rf.K.T + rf.b, axis=1)) - g
    warnings = observability_warnings(rf.ellipsoid_jac, ELLIPSOID_NAMES, "gravity-magnitude fit")
    if warnings:
        warnings.append("gravity-magnitude fit: off-diagonal terms then rest on the rig's encoders")
    return SensorFit(
        sensor="acc",
        instance=poses[0].instance if instance is None else instance,
        method="hybrid",
        K=rf.K,
        b=rf.b,
        cov=cov,
        crb=crb,
        residual_rms=float(np.sqrt(np.mean(mag_res**2))),
        chi2_red=chi2,
        n_used=n,
        condition=condition_number(rf.jac),
        rejected=tuple(int(i) for i in rf.rejected),
        warnings=tuple(warnings),
        extras={"sigma_ref_rad": rf.sigma_ref, "ellipsoid_condition": condition_number(rf.ellipsoid_jac)},
    )


def fit_accel_offset_scale(poses: list[StaticPose], *, g: float = G0, instance: int | None = None) -> SensorFit:
    """ArduPilot's onboard model: |diag(s) (y + c)| = g, 6 parameters, no rig reference."""
    means, covs, _ = _arrays(poses, 6)
    cov = floored(covs, means)
    sigma = np.sqrt(np.einsum("ni,nij,nj->n", means, cov, means)) / np.linalg.norm(means, axis=1)
    ell = fit_ellipsoid(means, sigma, g, diagonal=True)

    def to_kb(p: np.ndarray) -> np.ndarray:
        return np.concatenate([np.diag(p[:3]).ravel(), p[3:]])

    theta = np.concatenate([np.diag(ell.S), ell.c])
    cov_kb, crb, chi2 = kb_covariances(to_kb, theta, ell.jac, ell.jac, ell.residuals, len(means) - 6)
    return SensorFit(
        sensor="acc",
        instance=poses[0].instance if instance is None else instance,
        method="offset_scale",
        K=ell.S,
        b=ell.c,
        cov=cov_kb,
        crb=crb,
        residual_rms=float(np.sqrt(np.mean((ell.residuals * sigma) ** 2))),
        chi2_red=chi2,
        n_used=len(means),
        condition=condition_number(ell.jac),
    )
