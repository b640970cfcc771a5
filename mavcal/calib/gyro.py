"""Gyroscope fit: bias from the static poses, K from the rig's rotations, in the accelerometer's frame.

Each motion between two static poses gives the gyro integrated over FC time against the rotation
the joint angles say the plate made (segments.Motion): mean rate = M @ reference rate + o. The static
poses add rows with zero rate, which pin the bias. Rotations about each axis, in both directions and
at several rates, make all 12 parameters observable. The result maps the gyro into the same rig body
frame as the accelerometer's fit; the residual rotation between the two triads is reported.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.linalg import polar
from scipy.spatial.transform import Rotation

from mavcal.calib.accel import fit_forward_robust, linear_sensor_fit
from mavcal.calib.results import SensorFit
from mavcal.calib.segments import Motion, StaticPose
from mavcal.errors import FitQualityError, InputError

#: Angle error of one encoder reading (4096 steps, uniform quantisation), rad; twice per motion.
ENCODER_SIGMA = 2 * np.pi / 4096 / np.sqrt(12)


def triad_rotation(k: np.ndarray) -> np.ndarray:
    """The rotation part of K (polar decomposition K = R S): sensor triad -> body."""
    return polar(k, side="right")[0]


def fit_gyro(
    statics: list[StaticPose],
    motions: list[Motion],
    *,
    accel: SensorFit | None = None,
    angle_sigma: float = ENCODER_SIGMA,
    reject: bool = True,
    instance: int | None = None,
) -> SensorFit:
    """Full 12-parameter gyro fit from static poses and motions (the paper's eq. 2 on rates).

    ``angle_sigma`` (rad) is the error of each encoder end reading; it enters every motion's weight
    as a reference-rate error of sqrt(2)*angle_sigma/duration along its axis.
    """
    if any(p.sensor != "gyro" for p in statics):
        raise InputError("gyro fit was given static poses of another sensor")
    n_given = len(motions)
    motions = [m for m in motions if m.single_joint]  # multi-joint paths have no fixed axis
    axes = np.array([m.rotation / (np.linalg.norm(m.rotation) or 1.0) for m in motions]).reshape(-1, 3)
    if len(motions) < 3 or np.linalg.matrix_rank(axes, tol=0.2) < 3:
        raise FitQualityError(
            f"gyro fit needs single-joint rotations about three independent axes, got {len(motions)}"
            + (f" spanning {np.linalg.matrix_rank(axes, tol=0.2)} axis direction(s)" if motions else "")
        )
    x = np.array([np.zeros(3) for _ in statics] + [m.reference_rate for m in motions])
    y = np.array([p.mean for p in statics] + [m.mean_rate for m in motions])
    ref_var = [2 * angle_sigma**2 / m.duration**2 * np.outer(a, a) for m, a in zip(motions, axes, strict=True)]
    cov = np.array([p.cov for p in statics] + [m.cov + v for m, v in zip(motions, ref_var, strict=True)])
    if not np.all(np.isfinite(y)):
        raise InputError("gyro data contain NaN or inf")
    fit, used, rejected = fit_forward_robust(x, y, cov, reject, 6)
    extras = {"n_static": len(statics), "n_motions": len(motions), "n_multi_joint_skipped": n_given - len(motions)}
    inst = instance if instance is not None else (motions[0].instance if motions else 0)
    result = linear_sensor_fit("gyro", inst, "rotations", fit, used, rejected, "gyro fit", extras)
    if accel is not None:
        rel = triad_rotation(accel.K).T @ triad_rotation(result.K)
        extras = {**extras, "triad_rotation_to_accel_rad": Rotation.from_matrix(rel).as_rotvec()}
        result = replace(result, extras=extras)
    return result


def fit_gyro_bias(statics: list[StaticPose], *, instance: int | None = None) -> SensorFit:
    """Bias only (what ArduPilot and PX4 store): K = I, b = -mean of the static readings."""
    if not statics:
        raise FitQualityError("gyro bias needs at least one static pose")
    w = np.array([np.linalg.inv(p.cov + np.eye(3) * 1e-30) for p in statics])
    info = w.sum(axis=0)
    mean = np.linalg.solve(info, np.einsum("nij,nj->i", w, np.array([p.mean for p in statics])))
    cov = np.zeros((12, 12))
    cov[9:, 9:] = np.linalg.inv(info)
    spread = np.array([p.mean for p in statics]) - mean
    return SensorFit(
        sensor="gyro",
        instance=statics[0].instance if instance is None else instance,
        method="bias",
        K=np.eye(3),
        b=-mean,
        cov=cov,
        crb=cov.copy(),
        residual_rms=float(np.sqrt(np.mean(spread**2))),
        chi2_red=float(np.einsum("ni,nij,nj->", spread, w, spread) / max(1, 3 * len(statics) - 3)),
        n_used=len(statics),
        condition=1.0,
    )
