"""The algebra shared by every autopilot when it holds a fit in its constrained parameters.

A :class:`Draft` is the parameter set being built for one vehicle; the autopilots
(mavcal.params.ardupilot, mavcal.params.px4) write their rotations and soft-iron terms into it and
mavcal.params.projection writes the accel and gyro terms they share.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.spatial.transform import Rotation

from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import ParamError
from mavcal.params.values import Params

LABEL = {"acc": "accelerometer", "gyro": "gyro", "mag": "compass"}
#: Rotations closer than this to an enum entry are that entry (rad).
ENUM_TOLERANCE = 1e-6


@dataclass
class Draft:
    """The values chosen so far for a vehicle whose parameters are ``current``."""

    current: Params
    allow_custom_rotation: bool
    values: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def merged(self) -> dict[str, float]:
        return {**self.current, **self.values}

    def set(self, names: list[str], values) -> None:
        self.values.update(dict(zip(names, values, strict=True)))


def refit_constant(k: Affine3, a_held: np.ndarray, truth: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Best c in ``a_held @ x + c`` over the envelope (weights w summing to 1, default equal): x are the
    raw values the fit maps to the truth."""
    raw = k.inverse().apply(truth)
    w = np.full(len(truth), 1.0 / len(truth)) if w is None else w
    return w @ truth - a_held @ (w @ raw)


def sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle of the rotation between two rotation matrices."""
    return float(np.degrees(Rotation.from_matrix(a.T @ b).magnitude()))


def compass_off_by(k: np.ndarray, r: np.ndarray, side: str) -> str:
    """How far a compass's fitted axes are from the rotation the firmware applies to it, in words."""
    angle = angle_deg(scipy.linalg.polar(k, side=side)[0], r)
    return f"its fitted axes are {angle:.1f} deg from the rotation applied to it"


def positive_definite(s: np.ndarray, sensor: str, instance: int, why: str) -> None:
    if np.linalg.eigvalsh(s).min() <= 0:
        raise ParamError(
            f"{LABEL[sensor]} {instance + 1}: its soft-iron matrix is not positive definite under the chosen "
            f"rotation ({why})"
        )
