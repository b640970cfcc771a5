"""ArduPilot's parameter protocol and correction chain through real UDP, and persistence across restarts."""

from __future__ import annotations

import math
import time

import pytest
from simbench import run_bench

from mavcal.conventions.frames import G0
from mavcal.sim.truth import Imu, Truth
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
GYRO_O = [0.01, 0.02, -0.03]


def truth() -> Truth:
    t = Truth.ideal()
    t.imu = [Imu(gyro_o=GYRO_O)]
    t.fc.highres_mag_bug = True
    return t


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("state")


@pytest.fixture(scope="module")
def bench(workdir):
    with run_bench(truth=write_truth(workdir, truth()), speedup=SPEEDUP, workdir=workdir) as b:
        conn = connect(b)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        yield b, conn


def settled_scaled_imu(conn):
    """A SCALED_IMU sent after the 20 Hz low-pass has taken a parameter change (0.3 simulated s)."""
    time.sleep(0.3 / SPEEDUP)
    drain(conn)
    return collect(conn, "SCALED_IMU", 3)[-1]


def test_param_set_of_an_accel_offset_changes_scaled_imu_as_the_formula_says(bench):
    _, conn = bench
    echoes = param_set(conn, "INS_ACCOFFS_Z", 0.5)
    assert [e.param_id for e in echoes[:3]] == ["INS_ACCOFFS_X", "INS_ACCOFFS_Y", "INS_ACCOFFS_Z"]
    assert all(e.param_index == 65535 and e.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for e in echoes[:3])
    param_set(conn, "INS_ACCSCAL_Z", 1.05)
    param_set(conn, "INS_ACCOFFS_X", -0.2)
    msg = settled_scaled_imu(conn)
    # a = R_board @ (INS_ACCSCAL * (x - INS_ACCOFFS)); level ideal plate: x = (0, 0, -g)
    assert msg.xacc == math.trunc((0.0 + 0.2) * 1.001 * 1000 / G0)
    assert msg.yacc == math.trunc((0.0 - 0.001) * 1.001 * 1000 / G0)
    assert msg.zacc == math.trunc((-G0 - 0.5) * 1.05 * 1000 / G0)


def test_compass_offset_is_added(bench):
    _, conn = bench
    before = settled_scaled_imu(conn)
    param_set(conn, "COMPASS_OFS_X", 100.0)
    after = settled_scaled_imu(conn)
    assert after.xmag - before.xmag == 100
    param_set(conn, "COMPASS_OFS_X", 0.0)


def test_board_orientation_rotates_the_reported_accel(bench):
    _, conn = bench
    before = settled_scaled_imu(conn)
    param_set(conn, "AHRS_ORIENTATION", 8.0)  # ROLL_180: y and z change sign
    after = settled_scaled_imu(conn)
    param_set(conn, "AHRS_ORIENTATION", 0.0)
    assert (after.xacc, after.yacc, after.zacc) == (before.xacc, -before.yacc, -before.zacc)


def test_integer_parameter_is_c_cast_and_unknown_name_gets_no_echo(bench):
    _, conn = bench
    echoes = param_set(conn, "COMPASS_ORIENT", 2.4)
    assert (echoes[0].param_value, echoes[0].param_type) == (2.0, mavlink.MAV_PARAM_TYPE_INT8)
    param_set(conn, "COMPASS_ORIENT", 0.0)
    assert param_set(conn, "NO_SUCH_PARAM", 1.0, timeout=1.0) == []


def test_param_request_list_sends_every_parameter_once(bench):
    _, conn = bench
    drain(conn)
    conn.mav.param_request_list_send(1, 1)
    first = wait_for(conn, "PARAM_VALUE")
    seen = {first.param_index: first.param_id}
    for msg in collect(conn, "PARAM_VALUE", first.param_count - 1, timeout=10):
        seen[msg.param_index] = msg.param_id
    assert sorted(seen) == list(range(first.param_count))
    assert {"INS_ACCOFFS_X", "INS_GYR_CAL", "COMPASS_DIA_X", "AHRS_ORIENTATION"} <= set(seen.values())


def test_gyro_calibration_command_measures_the_offset(bench):
    _, conn = bench
    param_set(conn, "INS_GYROFFS_Y", 0.0)
    ack = command(conn, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1, timeout=10)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert param_read(conn, "INS_GYROFFS_Y").param_value == pytest.approx(GYRO_O[1], abs=1e-6)
    for p2, p5 in ((0, 76), (76, 0)):  # force-save accel and compass calibration
        ack = command(conn, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, p2, 0, 0, p5)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED


def test_highres_imu_has_floats_and_the_snapshots_microgauss_mag_when_asked_for(bench):
    _, conn = bench
    command(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)
    msg = wait_for(conn, "HIGHRES_IMU")
    field = Truth.ideal().earth.field_ned  # level ideal plate: m_B = m_E
    assert msg.xmag == pytest.approx(field[0] * 1e6, rel=1e-6)
    assert msg.zacc == pytest.approx((-G0 - 0.5) * 1.05, abs=1e-4)  # INS_ACCOFFS_Z / INS_ACCSCAL_Z set above


def test_reboot_goes_quiet_restarts_boot_time_and_clears_streams(bench):
    _, conn = bench
    before = wait_for(conn, "SCALED_IMU")
    ack = command(conn, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    t0 = time.monotonic()
    heartbeat = wait_for(conn, "HEARTBEAT", timeout=15)
    quiet = (time.monotonic() - t0) * SPEEDUP
    assert heartbeat is not None and 4.0 < quiet < 8.0
    assert wait_for(conn, "SCALED_IMU", timeout=0.5) is None  # rates are back to none
    assert set_rate(conn, mavlink.MAVLINK_MSG_ID_SCALED_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
    after = wait_for(conn, "SCALED_IMU")
    assert after.time_boot_ms < before.time_boot_ms
    assert param_read(conn, "INS_ACCOFFS_Z").param_value == pytest.approx(0.5)


def test_a_reset_at_the_nth_parameter_set_keeps_that_value_goes_quiet_and_answers_nothing(tmp_path):
    t = Truth.ideal()
    t.fc.reset_at_param_set = 2
    with run_bench(truth=write_truth(tmp_path, t), speedup=SPEEDUP, workdir=tmp_path) as b:
        conn = connect(b)
        assert param_set(conn, "INS_ACCOFFS_X", 0.25)  # the first is answered
        t0 = time.monotonic()
        assert not param_set(conn, "INS_ACCOFFS_Y", -0.5, timeout=0.5)  # the second resets the FC before its echo
        drain(conn)
        assert wait_for(conn, "HEARTBEAT", timeout=15) is not None
        assert 4.0 < (time.monotonic() - t0) * SPEEDUP < 8.0  # fc.reboot_time
        assert param_read(conn, "INS_ACCOFFS_Y").param_value == pytest.approx(-0.5)
        assert param_set(conn, "INS_ACCOFFS_Z", 0.125)  # once only


def test_values_survive_a_restart_of_the_sim(bench, workdir):
    b, _ = bench
    b.process.send_signal(2)
    assert b.process.wait(timeout=10) == 0  # SIGINT: a clean exit
    with run_bench(truth=workdir / "truth.toml", speedup=SPEEDUP, workdir=workdir) as again:
        conn = connect(again)
        assert param_read(conn, "INS_ACCOFFS_Z").param_value == pytest.approx(0.5)
        assert param_read(conn, "INS_ACCSCAL_Z").param_value == pytest.approx(1.05)
