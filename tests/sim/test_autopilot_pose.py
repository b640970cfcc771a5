"""With a noise-free truth, a static pose gives RAW_IMU = forward model + ArduPilot's correction chain.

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
from sim.fc_client import RigDriver, collect, connect, drain, mavlink, param_read, set_rate, write_truth

ACCEL_M = [[1.02, 0.01, -0.015], [-0.012, 0.985, 0.02], [0.018, -0.01, 1.01]]
ACCEL_O = [0.3, -0.25, 0.4]
GYRO_O = [0.05, -0.03, 0.02]
MAG_M = [[1.05, 0.02, 0.0], [0.02, 0.95, -0.03], [0.0, -0.03, 1.0]]
MAG_O = [0.12, -0.08, 0.05]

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
    truth.imu = [Imu(accel_M=ACCEL_M, accel_o=ACCEL_O, gyro_o=GYRO_O)]
    truth.compass = [Compass(M=MAG_M, o=MAG_O)]
    return truth


def expected_raw_imu(truth: Truth, euler_deg: tuple[float, float, float]) -> list[int]:
    r = r_be(np.radians(euler_deg))
    f_raw = np.asarray(ACCEL_M) @ (r @ [0.0, 0.0, -truth.earth.gravity]) + ACCEL_O
    f_reported = (f_raw - 0.001) * 1.001  # stock INS_ACCOFFS / INS_ACCSCAL, AHRS_ORIENTATION 0
    m_raw = np.asarray(MAG_M) @ (r @ truth.earth.field_ned) + MAG_O  # COMPASS_OFS 0, DIA 1, ODI 0
    mg = [math.trunc(v * 1000 / G0) for v in f_reported]
    mgauss = [math.trunc(v * 1000) for v in m_raw]
    return mg + [0, 0, 0] + mgauss  # the boot gyro calibration removed the gyro offset


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    truth = noise_free_truth()
    with run_bench(truth=write_truth(tmp_path_factory.mktemp("pose"), truth), speedup=5) as b:
        conn = connect(b)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_RAW_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        rig = RigDriver(b.serial)
        yield truth, conn, rig
        rig.close()


def test_boot_gyro_calibration_measured_the_gyro_offset(bench):
    _, conn, _ = bench
    offs = [param_read(conn, f"INS_GYROFFS_{a}").param_value for a in "XYZ"]
    assert offs == pytest.approx(GYRO_O, abs=1e-6)


@pytest.mark.parametrize("euler", CASES)
def test_static_pose_raw_imu_is_forward_model_plus_correction(bench, euler):
    truth, conn, rig = bench
    reached = rig.move(*euler)
    time.sleep(0.1)  # 0.5 simulated s: the 20 Hz low-pass settles
    drain(conn)
    msgs = collect(conn, "RAW_IMU", 10)
    msg = msgs[-1]
    got = [msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro, msg.xmag, msg.ymag, msg.zmag]
    want = expected_raw_imu(truth, reached)
    assert np.max(np.abs(np.subtract(got, want))) <= 1, (got, want)
