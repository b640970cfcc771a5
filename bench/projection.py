"""What the projection leaves of the primary accelerometer's calibration, over the sphere and over the
flight envelope, fitted for either, before and after the level trim (mavcal.params.projection).

For each of the bench's default truths (MPU-6050 class: cross-axis up to 2 %, which no autopilot holds),
the exact fit K = M^-1, b = -M^-1 o is projected onto ArduPilot's parameters (the sim's defaults) three
ways: offsets and scales fitted over every orientation (``sphere``), over the flight envelope (level and
within 45 deg of it, half the weight on level) without and with the level trim (AHRS_TRIM_X/Y). Printed:
the worst tilt error (deg) the autopilot keeps over the sphere, over the flight envelope, and at level.
Usage: python bench/projection.py [--truths 20] [--flavour ardupilot|px4]
"""

from __future__ import annotations

import argparse

import numpy as np

from mavcal.conventions.sensor_model import Affine3
from mavcal.params.projection import SPHERE, Envelope, project
from mavcal.sim.firmware import FLAVOURS
from mavcal.sim.truth import Truth

LEVEL = np.array([[0.0, 0.0, -9.80665]])


def _tilt_deg(residual: Affine3, truth: np.ndarray) -> float:
    out = residual.apply(truth)
    cross = np.linalg.norm(np.cross(out, truth), axis=1)
    return float(np.degrees(np.arctan2(cross, np.sum(out * truth, axis=1))).max())


def _fit(truth: Truth) -> dict[tuple[str, int], Affine3]:
    fit = {}
    for i, imu in enumerate(truth.imu):
        for sensor, m, o in (("acc", imu.accel_M, imu.accel_o), ("gyro", imu.gyro_M, imu.gyro_o)):
            fit[(sensor, i)] = Affine3(np.asarray(m), np.asarray(o)).inverse()
    for i, c in enumerate(truth.compass):
        fit[("mag", i)] = Affine3(np.asarray(c.M), np.asarray(c.o)).inverse()
    return fit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truths", type=int, default=20)
    ap.add_argument("--flavour", choices=sorted(FLAVOURS), default="ardupilot")
    args = ap.parse_args()
    flight = Envelope.flight()
    ways = {
        "sphere": dict(envelope=Envelope.sphere(), level_trim=False),
        "flight": dict(envelope=flight, level_trim=False),
        "flight+trim": dict(envelope=flight, level_trim=True),
    }
    print(f"{args.flavour}: worst tilt error (deg) of accelerometer 1 over the sphere / the flight envelope / at level")
    print("truth  " + "".join(f"{name:>24s}" for name in ways))
    rows = []
    for seed in range(args.truths):
        truth = Truth.default(seed)
        current = dict(FLAVOURS[args.flavour](truth, None).params.values)
        row = []
        for options in ways.values():
            loss = project(args.flavour, _fit(truth), current, **options).losses[0]
            assert loss.sensor == "acc" and loss.instance == 0
            row += [_tilt_deg(loss.residual, SPHERE.acc), _tilt_deg(loss.residual, flight.acc), loss.level_deg]
        rows.append(row)
        print(f"{seed:5d}  " + "".join(f"{a:8.3f}{b:8.3f}{c:8.3f}" for a, b, c in np.reshape(row, (-1, 3))))
    table = np.array(rows)
    for label, stat in (("median", np.median), ("max", np.max)):
        print(f"{label:>6s} " + "".join(f"{a:8.3f}{b:8.3f}{c:8.3f}" for a, b, c in np.reshape(stat(table, 0), (-1, 3))))


if __name__ == "__main__":
    main()
