"""Raw sensor data two ways: neutralise the autopilot's calibration, or undo it in software.

Neutralising writes identity values (some need a reboot); inverting leaves the vehicle untouched
and maps each reported sample back through the exact inverse of the chain now in force:
``raw = chain.inverse().apply(reported)``. Both give the same raw data (tests/params).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavcal.conventions.sensor_model import Affine3
from mavcal.params.autopilot import autopilot
from mavcal.params.values import Params, f32


@dataclass(frozen=True)
class NeutralPlan:
    """The parameter changes that neutralise a vehicle, and those among them that need a reboot."""

    values: dict[str, float]
    reboot: tuple[str, ...]


def neutral_plan(flavour: str, current: Params) -> NeutralPlan:
    """Only the values that differ from the vehicle's current ones (compared as float32)."""
    ap = autopilot(flavour)
    changes = {n: v for n, v in ap.neutral(current).items() if n in current and f32(current[n]) != f32(v)}
    return NeutralPlan(changes, tuple(n for n in changes if ap.needs_reboot(n)))


def stream_chain(flavour: str, params: Params, sensor: str, instance: int, source: str = "SCALED_IMU") -> Affine3:
    """What turns raw data into the numbers a stream carries; ``instance`` is the stream's (for
    ArduPilot compasses the priority slot, mapped to its parameter block by device id). Some streams
    cannot be inverted (PX4's HIGHRES_IMU): InputError.
    """
    return autopilot(flavour).stream_chain(params, sensor, instance, source)


def raw_from_reported(
    flavour: str, params: Params, sensor: str, instance: int, reported: np.ndarray, source: str = "SCALED_IMU"
) -> np.ndarray:
    """(N, 3) reported samples back to the raw samples the neutral vehicle would have sent; where the driver
    truncated toward zero before the chain (PX4's simulated FIFO), by the mean of that step, not its floor:
    the half step toward zero is added back, tapered to nothing across the zero step, where the truncation
    of noisy samples is unbiased."""
    raw = stream_chain(flavour, params, sensor, instance, source).inverse().apply(reported)
    step = autopilot(flavour).driver_step(params, sensor, instance)
    if step <= 0:
        return raw
    return raw + np.sign(raw) * np.minimum(np.abs(raw), step) / 2
