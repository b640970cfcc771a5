"""The PX4 flavour: identity, bytewise parameter encoding, type checks and its own formulas."""

from __future__ import annotations

import math
import struct
import time

import pytest
from simbench import run_bench

from mavcal.conventions.frames import G0
from mavcal.sim.truth import Truth
from sim.fc_client import (
    collect,
    command,
    connect,
    drain,
    mavlink,
    param_read,
    param_set,
    set_rate,
    wait_for,
    write_truth,
)

SPEEDUP = 5
INT32, REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


def as_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def as_float(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    truth = Truth.ideal()
    path = write_truth(tmp_path_factory.mktemp("px4"), truth)
    with run_bench(truth=path, speedup=SPEEDUP, flavour="px4") as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        yield truth, conn


def settled(conn, kind: str):
    time.sleep(0.3 / SPEEDUP)
    drain(conn)
    return collect(conn, kind, 3)[-1]


def test_identifies_as_px4_with_bytewise_params(px4):
    truth, conn = px4
    heartbeat = wait_for(conn, "HEARTBEAT")
    assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4
    command(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    version = wait_for(conn, "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.flight_sw_version >> 8 == (1 << 16) | (15 << 8) | 4
    device = param_read(conn, "CAL_ACC0_ID")
    assert device.param_type == INT32 and as_int(device.param_value) == truth.imu[0].accel_id
    assert set_rate(conn, mavlink.MAVLINK_MSG_ID_RAW_IMU, 50) == mavlink.MAV_RESULT_FAILED  # as PX4 SITL answers
    assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU3, 50) == mavlink.MAV_RESULT_ACCEPTED  # never sent


def test_a_type_mismatch_gets_no_reply(px4):
    _, conn = px4
    assert param_set(conn, "CAL_ACC0_XOFF", 0.3, INT32, timeout=0.5) == []
    assert param_set(conn, "SENS_BOARD_ROT", 8.0, REAL32, timeout=0.5) == []
    assert param_set(conn, "NO_SUCH_PARAM", 1.0, REAL32, timeout=0.5) == []
    assert param_read(conn, "CAL_ACC0_XOFF").param_value == 0.0  # nothing was written


def test_accel_offset_and_board_rotation_follow_px4s_formula(px4):
    _, conn = px4
    echo = param_set(conn, "CAL_ACC0_XOFF", 0.3, REAL32)
    assert [e.param_id for e in echo] == ["CAL_ACC0_XOFF"] and echo[0].param_value == pytest.approx(0.3)
    msg = settled(conn, "SCALED_IMU")
    assert msg.xacc == math.trunc(-0.3 * 1000 / G0)  # y = R diag(scale) (x - off), level: x = 0
    echo = param_set(conn, "SENS_BOARD_ROT", as_float(8), INT32)  # ROTATION_ROLL_180, bytewise
    assert as_int(echo[0].param_value) == 8 and echo[0].param_type == INT32
    rotated = settled(conn, "SCALED_IMU")
    param_set(conn, "SENS_BOARD_ROT", as_float(0), INT32)
    assert (rotated.xacc, rotated.zacc) == (msg.xacc, -msg.zacc)


def test_scaled_imu_mag_is_raw_and_highres_mag_calibrated(px4):
    _, conn = px4
    scaled, highres = settled(conn, "SCALED_IMU"), settled(conn, "HIGHRES_IMU")
    param_set(conn, "CAL_MAG0_XOFF", 0.1, REAL32)
    scaled2, highres2 = settled(conn, "SCALED_IMU"), settled(conn, "HIGHRES_IMU")
    assert scaled2.xmag == scaled.xmag
    assert highres2.xmag - highres.xmag == pytest.approx(-0.1, abs=1e-6)


def test_reboot_is_denied_as_on_px4_sitl_and_the_link_stays_up(px4):
    _, conn = px4
    assert command(conn, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == mavlink.MAV_RESULT_DENIED
    assert wait_for(conn, "HEARTBEAT", timeout=2.0) is not None


def test_px4_learns_the_gyro_offsets_itself_after_standing_still(tmp_path):
    """gyro_calibration: more than 5000 still samples (12.5 s at 400 Hz) and 10 s after the last parameter
    change, the still mean becomes CAL_GYRO0_*OFF where it differs by more than 0.01 rad/s; announced."""
    truth = Truth.ideal()
    truth.imu[0].gyro_o = [0.02, -0.015, 0.0]
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP, flavour="px4") as bench:
        conn = connect(bench)
        learned = wait_for(conn, "PARAM_VALUE", lambda m: m.param_id == "CAL_GYRO0_XOFF", timeout=15.0)
        assert learned is not None and learned.param_value == pytest.approx(0.02, abs=1e-6)
        assert param_read(conn, "CAL_GYRO0_YOFF").param_value == pytest.approx(-0.015, abs=1e-6)
        param_set(conn, "CAL_GYRO0_XOFF", 0.025, REAL32)  # within 0.01 rad/s of the still mean: kept
        assert wait_for(conn, "PARAM_VALUE", lambda m: m.param_id == "CAL_GYRO0_XOFF", timeout=6.0) is None
        assert param_read(conn, "CAL_GYRO0_XOFF").param_value == pytest.approx(0.025, abs=1e-6)


def gyro_x(conn) -> float:
    """SCALED_IMU's x gyro at rest, mrad/s (the ideal truth reads 0 there: what is left is -CAL_GYRO0_XOFF)."""
    return float(settled(conn, "SCALED_IMU").xgyro)


def test_a_calibration_vector_reloads_live_only_when_it_moves_by_more_than_pxs_threshold(px4):
    """sensor_calibration's setters (Gyroscope::set_offset): a CAL_GYRO0 vector within 0.01 rad/s of the one
    in force stays out of the gyro, though the parameters read back as set (PX4 SITL, issue 19)."""
    _, conn = px4
    param_set(conn, "CAL_GYRO0_XOFF", 0.005, REAL32)
    assert param_read(conn, "CAL_GYRO0_XOFF").param_value == pytest.approx(0.005)
    assert gyro_x(conn) == 0  # kept: the vector moved by 5 mrad/s
    param_set(conn, "CAL_GYRO0_XOFF", 0.05, REAL32)
    assert gyro_x(conn) == pytest.approx(-50, abs=1)
    param_set(conn, "CAL_GYRO0_XOFF", 0.045, REAL32)
    assert gyro_x(conn) == pytest.approx(-50, abs=1)  # kept again
    param_set(conn, "CAL_GYRO0_XOFF", 0.0, REAL32)
    assert gyro_x(conn) == 0


def test_mavcals_upload_and_restore_make_a_small_gyro_offset_change_act(tmp_path):
    """What mavcal uploads (and restores) is what the gyro then uses, even a change below PX4's 0.01 rad/s live
    reload threshold: on PX4 SITL a 7 mrad/s CAL_GYRO0 upload read back right but never acted, so the verdict
    saw a 0.6 deg heading lag after the upload and called it a mapping mismatch (issue 19)."""
    from mavcal.mavlink_bridge import connect as mavcal_connect
    from mavcal.params.upload import restore, upload

    with run_bench(truth=write_truth(tmp_path, Truth.ideal()), speedup=SPEEDUP, flavour="px4") as bench:
        offsets = {"CAL_GYRO0_XOFF": -0.004, "CAL_GYRO0_YOFF": 0.003, "CAL_GYRO0_ZOFF": 0.005}
        with mavcal_connect(bench.fc, timeout=30) as vehicle:
            report = upload(vehicle, offsets, tmp_path / "session")
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        msg = settled(conn, "SCALED_IMU")
        assert [msg.xgyro, msg.ygyro, msg.zgyro] == pytest.approx([4, -3, -5], abs=1)  # -offset, truncated mrad/s
        conn.close()
        with mavcal_connect(bench.fc, timeout=30) as vehicle:
            restore(vehicle, report.backup)
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        msg = settled(conn, "SCALED_IMU")
        assert (msg.xgyro, msg.ygyro, msg.zgyro) == (0, 0, 0)
