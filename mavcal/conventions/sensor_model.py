"""The sensor model of the paper's eq. (1) and its forward (truth) counterpart.

Calibration: ``y_cal = K @ y_raw + b`` with K a full 3x3 and b a 3-vector, where y_raw is the
sensor as the FC sends it with its own calibration neutral, in SI. Truth, as the simulator uses it:
``y_raw = M @ x_true + o (+ noise)``. A perfect fit has ``K @ M = I`` and ``K @ o + b = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Affine3:
    """y = A @ x + c on (3,) or (N, 3) inputs; used for both K, b and M, o."""

    A: np.ndarray = field(default_factory=lambda: np.eye(3))
    c: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        a = np.asarray(self.A, dtype=float)
        c = np.asarray(self.c, dtype=float)
        if a.shape != (3, 3) or c.shape != (3,):
            raise ValueError(f"affine model needs a 3x3 matrix and a 3-vector, got {a.shape} and {c.shape}")
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "c", c)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) @ self.A.T + self.c

    def inverse(self) -> Affine3:
        a_inv = np.linalg.inv(self.A)
        return Affine3(a_inv, -a_inv @ self.c)

    def then(self, other: Affine3) -> Affine3:
        """The composition: first self, then other."""
        return Affine3(other.A @ self.A, other.A @ self.c + other.c)


def calibration_error(k: Affine3, truth: Affine3) -> tuple[float, float]:
    """How far a calibration (K, b) is from inverting a forward model (M, o).

    Returns (max |K @ M - I|, max |K @ o + b|): both zero for a perfect fit.
    """
    km = k.A @ truth.A - np.eye(3)
    ko = k.A @ truth.c + k.c
    return float(np.max(np.abs(km))), float(np.max(np.abs(ko)))
