"""Shared helpers for the calibration-math tests: truths, errors against the truth."""

from __future__ import annotations

import numpy as np

from mavcal.calib.results import SensorFit
from mavcal.conventions.sensor_model import Affine3, calibration_error


def true_kb(truth: Affine3) -> np.ndarray:
    k = np.linalg.inv(truth.A)
    return np.concatenate([k.ravel(), -k @ truth.c])


def z_scores(fit: SensorFit, truth: Affine3) -> np.ndarray:
    """(estimate - truth) / reported sigma for the 12 parameters."""
    est = np.concatenate([fit.K.ravel(), fit.b])
    return (est - true_kb(truth)) / np.sqrt(np.diag(fit.cov))


def assert_exact(fit: SensorFit, truth: Affine3, tol: float = 1e-9) -> None:
    km, ko = calibration_error(fit.affine, truth)
    assert km < tol and ko < tol, (km, ko)
