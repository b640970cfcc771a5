"""ATTITUDE comes from the FC's own filter on its corrected sensors: it follows the rig, and it is off
exactly by what the uncalibrated accelerometer makes it believe."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from simbench import run_bench

from mavcal.conventions.frames import euler_from_r_be, r_be
from mavcal.sim.truth import Truth
from sim.fc_client import RigDriver, collect, connect, drain, mavlink, set_rate, write_truth

SPEEDUP = 5


def believed_roll_pitch(truth: Truth, euler_deg) -> tuple[float, float]:
    """Roll and pitch (deg) that the stock-calibrated primary accelerometer implies at rest."""
    imu = truth.imu[0]
    f = r_be(np.radians(euler_deg)) @ [0.0, 0.0, -truth.earth.gravity]
    a = (np.asarray(imu.accel_M) @ f + imu.accel_o - 0.001) * 1.001
    return math.degrees(math.atan2(-a[1], -a[2])), math.degrees(math.atan2(a[0], math.hypot(a[1], a[2])))


def test_attitude_follows_a_commanded_30_deg_roll(tmp_path):
    truth = Truth.default()
    truth.rig = {}  # an ideal rig: the commanded joint angles are the true attitude
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_ATTITUDE, 50) == mavlink.MAV_RESULT_ACCEPTED
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50) == mavlink.MAV_RESULT_ACCEPTED
        rig = RigDriver(bench.serial)
        try:
            time.sleep(3.0 / SPEEDUP)  # from the first (noisy) sample the filter needs a few seconds
            drain(conn)
            level = collect(conn, "ATTITUDE", 5)[-1]
            reached = rig.move(30.0, 0.0, 0.0)
            time.sleep(3.0 / SPEEDUP)  # the filter's time constant is 1 simulated s
            drain(conn)
            rolled = collect(conn, "ATTITUDE", 5)[-1]
            quaternion = collect(conn, "ATTITUDE_QUATERNION", 1)[-1]
        finally:
            rig.close()
    for msg, pose in ((level, (0.0, 0.0, 0.0)), (rolled, reached)):
        roll, pitch = believed_roll_pitch(truth, pose)
        assert math.degrees(msg.roll) == pytest.approx(roll, abs=0.5)
        assert math.degrees(msg.pitch) == pytest.approx(pitch, abs=0.5)
    assert math.degrees(rolled.roll - level.roll) == pytest.approx(30.0, abs=3.0)  # errors of a few deg
    q = Rotation.from_quat([quaternion.q2, quaternion.q3, quaternion.q4, quaternion.q1])  # body -> NED
    assert np.degrees(euler_from_r_be(q.inv())) == pytest.approx(
        np.degrees([rolled.roll, rolled.pitch, rolled.yaw]), abs=0.3
    )


def test_gyro_integrates_to_the_encoder_move(tmp_path):
    """Noise-free, error-free gyro: the FC's HIGHRES_IMU rate summed over a profiled 30 deg roll equals
    the servo's move (the 20 Hz low-pass keeps the integral)."""
    with run_bench(truth=write_truth(tmp_path, Truth.ideal()), speedup=SPEEDUP) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 200) == mavlink.MAV_RESULT_ACCEPTED
        rig = RigDriver(bench.serial)
        try:
            rig._ok(rig.ph.write4ByteTxRx(rig.port, 3, 108, 50))  # Profile Acceleration
            rig._ok(rig.ph.write4ByteTxRx(rig.port, 3, 112, 44))  # Profile Velocity: about 60 deg/s
            drain(conn)
            reached = rig.move(30.0, 0.0, 0.0)
            time.sleep(0.5 / SPEEDUP)
            msgs = []  # everything sent since the drain: before, during and after the move
            while (msg := conn.recv_match(blocking=False)) is not None:
                if msg.get_type() == "HIGHRES_IMU":
                    msgs.append(msg)
        finally:
            rig.close()
    times = np.array([m.time_usec for m in msgs])
    assert np.all(np.diff(times) == 5000), np.unique(np.diff(times))  # every sample of the move is there
    rates = np.array([m.xgyro for m in msgs])
    assert rates.max() == pytest.approx(math.radians(60), rel=0.05)
    assert rates[-1] == pytest.approx(0.0, abs=1e-6)  # at rest again
    assert math.degrees(rates.sum() * 0.005) == pytest.approx(reached[0], abs=0.05)


def test_ahrs_trim_rotates_the_reported_attitude_not_the_imu_streams(tmp_path):
    """ArduPilot reports the vehicle body, R_EB @ T.T with T = from_euler(AHRS_TRIM_X, AHRS_TRIM_Y, 0); RAW_IMU
    has no trim (autopilot_facts.md §1.4)."""
    truth = Truth.default()
    truth.rig = {}
    state = tmp_path / "state"
    state.mkdir()
    trim = (0.05, -0.03)  # rad
    (state / "params-ardupilot.json").write_text(json.dumps({"AHRS_TRIM_X": trim[0], "AHRS_TRIM_Y": trim[1]}))
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP, workdir=state) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_ATTITUDE, 50) == mavlink.MAV_RESULT_ACCEPTED
        time.sleep(3.0 / SPEEDUP)
        drain(conn)
        level = collect(conn, "ATTITUDE", 5)[-1]
    roll, pitch = believed_roll_pitch(truth, (0.0, 0.0, 0.0))
    autopilot_body = Rotation.from_euler("ZYX", [level.yaw, 0.0, 0.0]) * Rotation.from_euler(
        "ZYX", [0.0, math.radians(pitch), math.radians(roll)]
    )
    vehicle = autopilot_body * Rotation.from_euler("ZYX", [0.0, trim[1], trim[0]]).inv()
    expected = np.degrees(vehicle.as_euler("ZYX")[::-1])
    assert math.degrees(level.roll) == pytest.approx(expected[0], abs=0.5)
    assert math.degrees(level.pitch) == pytest.approx(expected[1], abs=0.5)
    assert abs(math.degrees(level.roll) - roll) > 2.0  # the 2.9 deg trim shows
