"""Helpers for the wire tests: a noise-free truth with real sensor errors, and settled stream means.

The truth has no noise and no low-pass, so at rest every sample of a stream is the same number and a
mean of a few samples is exact (up to the int16 truncation of the SCALED_IMU messages).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mavcal.conventions.units import INT16_QUANTUM

TRUTH = """
[[imu]]
accel_id = 2753028
gyro_id = 2752772
accel_M = [[1.02, 0.01, 0.0], [0.0, 0.98, 0.005], [0.0, 0.0, 1.01]]
accel_o = [0.35, -0.2, 0.15]
gyro_o = [0.02, -0.01, 0.015]
lpf_hz = 0.0

[[imu]]
accel_id = 2818564
gyro_id = 2818308
accel_M = [[0.99, 0.0, 0.0], [0.0, 1.03, 0.0], [0.0, 0.0, 0.97]]
accel_o = [-0.1, 0.25, -0.3]
gyro_o = [-0.015, 0.02, 0.01]
lpf_hz = 0.0

[[compass]]
device_id = 97539
external = true
M = [[1.1, 0.03, 0.0], [0.03, 0.95, 0.0], [0.0, 0.0, 1.02]]
o = [0.08, -0.05, 0.12]

[[compass]]
device_id = 590114
external = false
M = [[0.97, 0.0, 0.0], [0.0, 1.04, 0.02], [0.0, 0.02, 1.0]]
o = [-0.06, 0.1, -0.04]

[fc]
boot_delay = 0.5
reboot_time = 2.0
reboot = "accept"    # a PX4 board reboots on command (PX4 SITL denies it: tests/sitl)
compass_start = 0.0  # these tests are about the chains, not the start-up (tests/sim/test_ardupilot_like_sitl.py)
sensors_start = 0.0
"""

SPEEDUP = 5.0
#: (sensor, instance, MAVLink message) recorded by the wire tests
STREAMS = [(s, i, m) for i, m in ((0, "SCALED_IMU"), (1, "SCALED_IMU2")) for s in ("acc", "gyro", "mag")] + [
    (s, 0, "HIGHRES_IMU") for s in ("acc", "gyro", "mag")
]
RATES = {"SCALED_IMU": 50, "SCALED_IMU2": 50, "HIGHRES_IMU": 50}


def write_truth(folder: Path) -> Path:
    path = folder / "truth.toml"
    path.write_text(TRUTH)
    return path


def settled_means(rec, n: int = 8, skip: int = 25, timeout: float = 15.0) -> dict[tuple[str, int, str], np.ndarray]:
    """The mean of ``n`` samples per stream, taken after ``skip`` more samples arrived from now on.

    Dwell is counted in FC samples, never in host time; ``timeout`` only stops a dead link hanging. ``skip``
    spans two reads of ArduPilot's 10 Hz compass (repeated in the 100 Hz streams): a read averages what came
    since the previous one, so the first after a parameter change may still hold samples from before it (4
    failed 1 run in 4: mag0 0.0145 off)."""
    start = {key: len(rec.series(key[0], key[1], key[2])) for key in STREAMS}
    deadline = time.monotonic() + timeout
    while True:
        series = {key: rec.series(key[0], key[1], key[2]) for key in STREAMS}
        if all(len(series[k]) >= start[k] + skip + n for k in STREAMS):
            return {k: series[k].xyz[start[k] + skip : start[k] + skip + n].mean(axis=0) for k in STREAMS}
        if time.monotonic() > deadline:
            short = [f"{k}: {len(series[k]) - start[k]}" for k in STREAMS if len(series[k]) < start[k] + skip + n]
            raise AssertionError(f"streams did not deliver {skip + n} samples: {short}")
        time.sleep(0.02)


def tolerance(sensor: str, source: str) -> float:
    """How far two numbers of a stream may differ: float32 rounding of HIGHRES_IMU, or the int16
    truncation toward zero (one quantum on each side, and the chain's gain of about 1.1 on top)."""
    return 2e-5 if source == "HIGHRES_IMU" else 2.5 * INT16_QUANTUM[sensor]
