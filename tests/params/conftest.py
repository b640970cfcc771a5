"""Parameter sets shaped like the vehicles' own, for the pure tests (the wire tests use the bench)."""

from __future__ import annotations

import pytest

from mavcal.params import ardupilot, px4


def ardupilot_defaults(n_imu: int = 2, n_compass: int = 2) -> dict[str, float]:
    p: dict[str, float] = {"AHRS_ORIENTATION": 0, "INS_GYR_CAL": 1, "COMPASS_MOTCT": 0, "COMPASS_OFFS_MAX": 1800}
    p |= {"CUST_ROT_ENABLE": 0} | {n: 0.0 for k in (1, 2) for n in ardupilot.custom_rotation_names(k)}
    for i in range(n_imu):
        p |= {n: 0.001 for n in ardupilot.accel_offset_names(i)} | {n: 1.001 for n in ardupilot.accel_scale_names(i)}
        p |= {n: 0.0 for n in ardupilot.gyro_offset_names(i)}
        p |= {ardupilot.accel_id_name(i): 2753028 + i, ardupilot.gyro_id_name(i): 2752772 + i}
        p[ardupilot.tcal_enable_name(i)] = 0
    for i in range(n_compass):
        p |= {n: 0.0 for n in ardupilot.compass_offset_names(i) + ardupilot.compass_offdiagonal_names(i)}
        p |= {n: 1.0 for n in ardupilot.compass_diagonal_names(i)}
        p |= {ardupilot.compass_scale_name(i): 0, ardupilot.compass_orient_name(i): 0}
        p |= {ardupilot.compass_external_name(i): float(i > 0), ardupilot.compass_dev_id_name(i): 97539 + i}
    return p


def px4_defaults(n_imu: int = 2, n_mag: int = 2) -> dict[str, float]:
    p: dict[str, float] = {"SENS_BOARD_ROT": 0, "IMU_GYRO_CAL_EN": 1, "SENS_IMU_AUTOCAL": 1, "MBE_ENABLE": 1}
    p |= {n: 0.0 for n in px4.LEVEL_NAMES}
    for sensor, count in (("acc", n_imu), ("gyro", n_imu), ("mag", n_mag)):
        for i in range(count):
            p |= {n: 0.0 for n in px4.offset_names(sensor, i)} | {px4.id_name(sensor, i): 1310988 + i}
            p[px4.rot_name(sensor, i)] = -1.0 if not (sensor == "mag" and i > 0) else 0.0
            if sensor != "gyro":
                p |= {n: 1.0 for n in px4.scale_names(sensor, i)}
            if sensor == "mag":
                p |= {n: 0.0 for n in px4.offdiagonal_names(i) + px4.custom_euler_names(i)}
    return p


@pytest.fixture
def ap_params() -> dict[str, float]:
    return ardupilot_defaults()


@pytest.fixture
def px4_params() -> dict[str, float]:
    return px4_defaults()
