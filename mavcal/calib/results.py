"""Result objects of the fits: what the session stores in calibration.json (``to_dict()``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavcal.conventions.jsonable import jsonable
from mavcal.conventions.sensor_model import Affine3


@dataclass(frozen=True)
class SensorFit:
    """One sensor's calibration y_cal = K @ y_raw + b, with its 1-sigma and the noise-only bound.

    ``cov`` and ``crb`` are 12x12 over (K row-major, b) in SI; ``crb`` is the Cramér-Rao bound of the
    known-reference model for the same poses and noise, so ``sigma / crb_sigma`` reads as "x times the
    bound". ``rejected`` holds the indices of poses (or samples) dropped as outliers.
    """

    sensor: str
    instance: int
    method: str
    K: np.ndarray
    b: np.ndarray
    cov: np.ndarray
    crb: np.ndarray
    residual_rms: float  #: SI units of the sensor
    chi2_red: float
    n_used: int
    condition: float
    rejected: tuple[int, ...] = ()
    warnings: tuple[str, ...] = ()
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def affine(self) -> Affine3:
        return Affine3(self.K, self.b)

    @property
    def sigma_K(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov)[:9]).reshape(3, 3)

    @property
    def sigma_b(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov)[9:])

    @property
    def crb_sigma_K(self) -> np.ndarray:
        return np.sqrt(np.diag(self.crb)[:9]).reshape(3, 3)

    @property
    def crb_sigma_b(self) -> np.ndarray:
        return np.sqrt(np.diag(self.crb)[9:])

    @property
    def crb_ratio(self) -> float:
        """Largest sigma / bound over the 12 parameters (1 means the fit is at the noise bound)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.sqrt(np.diag(self.cov) / np.diag(self.crb))
        r = r[np.isfinite(r)]
        return float(r.max()) if r.size else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "sensor": self.sensor,
                "instance": self.instance,
                "method": self.method,
                "K": self.K,
                "b": self.b,
                "sigma_K": self.sigma_K,
                "sigma_b": self.sigma_b,
                "crb_sigma_K": self.crb_sigma_K,
                "crb_sigma_b": self.crb_sigma_b,
                "crb_ratio": self.crb_ratio,
                "residual_rms": self.residual_rms,
                "chi2_red": self.chi2_red,
                "n_used": self.n_used,
                "condition": self.condition,
                "rejected": list(self.rejected),
                "warnings": list(self.warnings),
                **self.extras,
            }
        )


@dataclass(frozen=True)
class CalibrationFit:
    """Every sensor fit of one calibration run, keyed by (sensor, instance), and the rig's own errors
    (a mavcal.calib.rig_model.RigGeometry, None when the rig was taken as nominal)."""

    fits: dict[tuple[str, int], SensorFit]
    warnings: tuple[str, ...] = ()
    rig: Any = None

    def get(self, sensor: str, instance: int = 0) -> SensorFit | None:
        return self.fits.get((sensor, instance))

    def to_dict(self) -> dict[str, Any]:
        return {
            "fits": [f.to_dict() for f in self.fits.values()],
            "warnings": list(self.warnings),
            "rig": self.rig.to_dict() if self.rig is not None else None,
        }
