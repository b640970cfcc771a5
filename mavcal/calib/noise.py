"""Noise of a static interval by Allan deviation (allantools): noise density and bias instability.

For white noise ADEV(tau) = N / sqrt(tau), so N (units/sqrt(Hz)) is read at tau = 1 s; the bias
instability is the floor of the ADEV curve divided by 0.664 (IEEE 952). The ADEV at tau is also the
standard deviation of tau-long averages, which is what the EKF needs for block-averaged samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import allantools
import numpy as np

from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError

BIAS_INSTABILITY_FACTOR = 0.664


@dataclass(frozen=True)
class NoiseReport:
    sensor: str
    instance: int
    rate_hz: float
    sample_std: np.ndarray  #: (3,) per-sample standard deviation, SI
    noise_density: np.ndarray  #: (3,) SI per sqrt(Hz), ADEV at 1 s (extrapolated as white if shorter)
    bias_instability: np.ndarray  #: (3,) SI, min ADEV / 0.664
    taus: np.ndarray  #: (M,) s
    adev: np.ndarray  #: (M, 3)

    def std_of_average(self, tau: float) -> np.ndarray:
        """(3,) standard deviation of tau-long averages, from the ADEV curve (white beyond its ends)."""
        if tau <= self.taus[0]:
            return self.adev[0] * np.sqrt(self.taus[0] / tau)
        if tau >= self.taus[-1]:
            return self.adev[-1] * np.sqrt(self.taus[-1] / tau)
        lt = np.log(self.taus)
        return np.exp([np.interp(np.log(tau), lt, np.log(self.adev[:, a])) for a in range(3)])

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "sensor": self.sensor,
                "instance": self.instance,
                "rate_hz": self.rate_hz,
                "sample_std": self.sample_std,
                "noise_density": self.noise_density,
                "bias_instability": self.bias_instability,
                "taus": self.taus,
                "adev": self.adev,
            }
        )


def allan_noise(xyz: np.ndarray, rate_hz: float, *, sensor: str = "", instance: int = 0) -> NoiseReport:
    """Allan deviation per axis of one static interval's samples (N, 3) taken at rate_hz."""
    xyz = np.asarray(xyz, float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < 8:
        raise InputError(f"Allan deviation needs at least 8 samples of shape (N, 3), got {xyz.shape}")
    if not rate_hz > 0:
        raise InputError(f"Allan deviation needs a positive sample rate, got {rate_hz}")
    curves = [allantools.oadev(xyz[:, a], rate=rate_hz, data_type="freq", taus="octave") for a in range(3)]
    taus = curves[0][0]
    adev = np.stack([c[1] for c in curves], axis=1)
    ok = np.all(adev > 0, axis=1)
    taus, adev = taus[ok], adev[ok]
    if taus.size == 0:  # noise-free data
        zeros = np.zeros(3)
        return NoiseReport(sensor, instance, rate_hz, zeros, zeros, zeros, np.array([1.0 / rate_hz]), zeros[None])
    report = NoiseReport(sensor, instance, rate_hz, xyz.std(axis=0, ddof=1), np.zeros(3), np.zeros(3), taus, adev)
    density = report.std_of_average(1.0)  # ADEV at 1 s times sqrt(1 s)
    return NoiseReport(
        sensor,
        instance,
        rate_hz,
        report.sample_std,
        density,
        adev.min(axis=0) / BIAS_INSTABILITY_FACTOR,
        taus,
        adev,
    )
