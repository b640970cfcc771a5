"""With a noise-free truth, a static pose gives RAW_IMU (IMU 0, compass 0) and SCALED_IMU2 (IMU 1,
compass 1) = forward model + ArduPilot's correction chain.

The plate is put at known attitudes by driving the (ideal) rig's servos through the pty with the
real dynamixel-sdk. The expected numbers are computed here from the conventions, independently of
the sim's code, and must match within one int16 step.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from simbench import run_bench

from mavcal.conventions.frames import G0, r_be
from mavcal.sim.truth import Compass, Imu, Truth
from sim.fc_client import RigDriver, collect, connect, drain, mavlink, param_read, set_rate, wait_for, write_truth

ACCEL_M = [[1.02, 0.01, -0.015], [-0.012, 0.985, 0.02], [0.018, -0.01, 1.01]]
ACCEL_O = [0.3, -0.25, 0.4]
GYRO_O = [0.05, -0.03, 0.02]
MAG_M = [[1.05, 0.02, 0.0], [0.02, 0.95, -0.03], [0.0, -0.03, 1.0]]
MAG_O = [0.12, -0.08, 0.05]
ACCEL2_M = [[0.99, -0.02, 0.0], [0.015, 1.03, -0.01], [0.0, 0.02, 0.97]]
ACCEL2_O = [-0.2, 0.1, -0.3]
MAG2_M = [[0.9, 0.0, 0.05], [0.0, 1.1, 0.0], [0.05, 0.0, 1.02]]
MAG2_O = [-0.05, 0.1, -0.2]

CASES = [  # (roll, pitch, yaw) deg, signs included
    (0.0, 0.0, 0.0),
    (30.0, 0.0, 0.0),
    (0.0, -45.0, 0.0),
    (20.0, 10.0, 90.0),
    (-60.0, 30.0, -135.0),
    (170.0, 0.0, 0.0),
]


def noise_free_truth() -> Truth:
    truth = Truth.ideal()
    truth.imu = [
        Imu(accel_M=ACCEL_M, accel_o=ACCEL_O, gyro_o=GYRO_O),
        Imu(accel_id=2818564, gyro_id=2818308, accel_M=ACCEL2_M, accel_o=ACCEL2_O),
    ]
    truth.compass = [Compass(M=MAG_M, o=MAG_O), Compass(device_id=590114, external=False, M=MAG2_M, o=MAG2_O)]
    return truth


def expected_imu(truth: Truth, euler_deg, accel_m, accel_o, mag_m, mag_o) -> list[int]:
    r = r_be(np.radians(euler_deg))
    f_raw = np.asarray(accel_m) @ (r @ [0.0, 0.0, -truth.earth.gravity]) + accel_o
    f_reported = (f_raw - 0.001) * 1.001  # stock INS_ACCnOFFS / INS_ACCnSCAL, AHRS_ORIENTATION 0
    m_raw = np.asarray(mag_m) @ (r @ truth.earth.field_ned) + mag_o  # COMPASS_OFSn 0, DIAn 1, ODIn 0
    mg = [math.trunc(v * 1000 / G0) for v in f_reported]
    mgauss = [math.trunc(v * 1000) for v in m_raw]
    return mg + [0, 0, 0] + mgauss  # the boot gyro calibration removed the gyro offsets


def fields(msg) -> list[int]:
    return [msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro, msg.xmag, msg.ymag, msg.zmag]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    truth = noise_free_truth()
    with run_bench(truth=write_truth(tmp_path_factory.mktemp("pose"), truth), speedup=5) as b:
        conn = connect(b)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_RAW_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU2, 50) == mavlink.MAV_RESULT_ACCEPTED
        # ArduPilot's compass fields read 0 for the first seconds after boot, as on SITL
        assert wait_for(conn, "RAW_IMU", lambda m: m.xmag or m.ymag or m.zmag, timeout=10.0) is not None
        rig = RigDriver(b.serial)
        yield truth, conn, rig
        rig.close()


def test_boot_gyro_calibration_measured_the_gyro_offset(bench):
    _, conn, _ = bench
    offs = [param_read(conn, f"INS_GYROFFS_{a}").param_value for a in "XYZ"]
    assert offs == pytest.approx(GYRO_O, abs=1e-6)


@pytest.mark.parametrize("euler", CASES)
def test_static_pose_imu_messages_are_forward_model_plus_correction(bench, euler):
    truth, conn, rig = bench
    reached = rig.move(*euler)
    time.sleep(0.1)  # 0.5 simulated s: the 20 Hz low-pass settles
    drain(conn)
    raw_imu = collect(conn, "RAW_IMU", 10)[-1]
    scaled_imu2 = collect(conn, "SCALED_IMU2", 1)[-1]
    want = expected_imu(truth, reached, ACCEL_M, ACCEL_O, MAG_M, MAG_O)
    assert np.max(np.abs(np.subtract(fields(raw_imu), want))) <= 1, (fields(raw_imu), want)
    want2 = expected_imu(truth, reached, ACCEL2_M, ACCEL2_O, MAG2_M, MAG2_O)
    assert np.max(np.abs(np.subtract(fields(scaled_imu2), want2))) <= 1, (fields(scaled_imu2), want2)
