"""The bench's ArduPilot does what ArduCopter SITL did behind the rig twin (shared/sitl/README.md, issue 11):
its IMU ids read 0 until the sensors register, it reads the compass at 10 Hz and repeats it in the faster
streams, its estimator takes tens of seconds to follow new calibration values unless it is rebooted, and it
lists CUST_ROTn_* only while CUST_ROT_ENABLE is 1 (but reads and sets them by name all the same).
Each test also runs mavcal's answer to it (the bridge's waits, calib.compass_timing) against the bench."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from simbench import run_bench

from mavcal.calib.compass_timing import fresh_compass
from mavcal.mavlink_bridge import connect as mavcal_connect
from mavcal.mavlink_bridge.settle import wait_converged
from mavcal.samples import Series
from mavcal.sim.rotations import euler_matrix
from mavcal.sim.truth import Compass, Truth
from sim.fc_client import (
    RigDriver,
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
HARD_IRON = [0.12, -0.08, 0.06]  # gauss: about 20 deg of heading error at level


def test_imu_ids_read_zero_until_the_sensors_register(tmp_path):
    truth = Truth.ideal()
    truth.fc.sensors_start = 20.0  # s of FC time after the first HEARTBEAT: 4 s of wall at 5x
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP) as bench:
        conn = connect(bench)
        assert param_read(conn, "INS_ACC_ID").param_value == 0  # what a backup taken now would hold
        conn.close()
        vehicle = mavcal_connect(bench.fc)
        try:
            waited = vehicle.wait_started(("INS_ACC_ID", "INS_GYR_ID"), timeout=30.0)
            assert waited > 0.5
            assert vehicle.identity.imus == [imu.accel_id for imu in truth.imu] != []
        finally:
            vehicle.close()


def test_compass_is_read_at_10_hz_and_repeated_in_the_100_hz_stream(tmp_path):
    truth = Truth.ideal()
    truth.compass = [Compass(noise=0.01), Compass(device_id=590114, external=False)]  # 1.6 mG per read
    with run_bench(truth=write_truth(tmp_path, truth), speedup=2) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_RAW_IMU, 100) == mavlink.MAV_RESULT_ACCEPTED
        rig = RigDriver(bench.serial)
        try:
            for dxl_id in RigDriver.IDS.values():  # gentle ramps: only a changing rate shows the latency
                rig._ok(rig.ph.write4ByteTxRx(rig.port, dxl_id, 108, 5))  # Profile Acceleration: 107 deg/s^2
                rig._ok(rig.ph.write4ByteTxRx(rig.port, dxl_id, 112, 44))  # Profile Velocity: about 60 deg/s
            collect(conn, "RAW_IMU", 400)  # past the compass's start after boot
            mover = threading.Thread(target=lambda: (rig.move(0.0, 0.0, 90.0), rig.move(0.0, 30.0, -60.0)))
            mover.start()
            msgs = collect(conn, "RAW_IMU", 800)  # 8 s of FC time
            mover.join()
        finally:
            rig.close()
    t = np.array([m.time_usec for m in msgs]) * 1e-6
    mag = np.array([[m.xmag, m.ymag, m.zmag] for m in msgs]) * 1e-3
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in msgs]) * 1e-3
    fresh_share = np.mean(np.any(mag[1:] != mag[:-1], axis=1))
    assert fresh_share == pytest.approx(0.1, abs=0.02)  # nine messages in ten repeat the last reading
    series = Series("mag", 0, "RAW_IMU", t, t, mag, 1e-3), Series("gyro", 0, "RAW_IMU", t, t, gyro)
    fresh, timing = fresh_compass(*series)
    assert timing.period_s == pytest.approx(0.1, abs=1e-3)
    assert timing.latency_measured
    # the read averages the 40 loop samples since the last one (48.75 ms before the read), then waits for the next
    # message; measured against the gyro, which the firmware's 20 Hz low-pass delays by sqrt(2) / (2 pi 20 Hz)
    lowpass_delay = math.sqrt(2) / (2 * math.pi * 20.0)
    # (8 s with a few ramps measures it to about 10 ms: 43 and 55 ms were seen; no latency model would give 0)
    assert timing.read_delay_s + timing.averaging_s == pytest.approx(0.04875 - lowpass_delay, abs=0.02)
    assert len(fresh) == pytest.approx(len(msgs) / 10, abs=3)


def attitude_deg(conn, count: int = 10) -> np.ndarray:
    return np.degrees([[m.roll, m.pitch, m.yaw] for m in collect(conn, "ATTITUDE", count)])


def test_estimator_follows_new_compass_values_slowly_and_a_reboot_starts_it_afresh(tmp_path):
    truth = Truth.ideal()
    truth.compass = [Compass(o=HARD_IRON), Compass(device_id=590114, external=False)]
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP) as bench:
        vehicle = mavcal_connect(bench.fc)
        try:
            vehicle.wait_started(("INS_ACC_ID", "INS_GYR_ID"), timeout=30.0)
            booted = wait_converged(vehicle)
            assert booted.converged and booted.ekf_flags is not None
            conn = vehicle.link.conn
            while collect(conn, "ATTITUDE", 1)[0].time_boot_ms < 60_000:  # long converged, as after a plan
                pass
            wrong = attitude_deg(conn)[-1, 2]
            assert abs(wrong) > 10.0  # the hard iron turns the heading
            for axis, o in zip("XYZ", HARD_IRON, strict=True):
                vehicle.params.set(f"COMPASS_OFS_{axis}", -1000.0 * o)  # ArduPilot adds COMPASS_OFS (mGauss)
            t0 = collect(conn, "ATTITUDE", 1)[0].time_boot_ms
            yaw_10s = None
            while yaw_10s is None:
                msg = collect(conn, "ATTITUDE", 1)[0]
                if msg.time_boot_ms - t0 >= 10_000:
                    yaw_10s = math.degrees(msg.yaw)
            # 10 s after the change the heading has gone less than half the way (a reboot is the cure)
            assert abs(yaw_10s) > 0.5 * abs(wrong)
            start = time.monotonic()
            vehicle.reboot()
            vehicle.wait_started(("INS_ACC_ID", "INS_GYR_ID"), timeout=30.0)
            rebooted = wait_converged(vehicle)
            assert rebooted.converged and rebooted.waited_s < 30.0
            assert time.monotonic() - start < 60.0
            assert attitude_deg(conn)[-1] == pytest.approx([0.0, 0.0, 0.0], abs=0.5)
        finally:
            vehicle.close()


def test_the_settle_wait_holds_out_until_the_fc_has_been_up_min_boot_s(tmp_path):
    # steady at rest comes seconds after boot; a filter that young still errs in motion (ArduPilot's
    # estimator_boot_s), so the wait can ask for the FC's own time since boot as well
    with run_bench(truth=write_truth(tmp_path, Truth.ideal()), speedup=SPEEDUP) as bench:
        vehicle = mavcal_connect(bench.fc)
        try:
            vehicle.wait_started(("INS_ACC_ID", "INS_GYR_ID"), timeout=30.0)
            steady = wait_converged(vehicle)
            assert steady.converged and steady.boot_s < 20.0
            held = wait_converged(vehicle, min_boot_s=steady.boot_s + 10.0)
            assert held.converged and held.min_boot_s <= held.boot_s < held.min_boot_s + 0.5
        finally:
            vehicle.close()


CUSTOM = [f"CUST_ROT{k}_{a}" for k in (1, 2) for a in ("ROLL", "PITCH", "YAW")]
INT8 = mavlink.MAV_PARAM_TYPE_INT8


def listed(conn) -> dict[str, float]:
    """What PARAM_REQUEST_LIST sends: every index once, up to the count it gives."""
    drain(conn)
    conn.mav.param_request_list_send(1, 1)
    first = wait_for(conn, "PARAM_VALUE", lambda m: m.param_index != 65535)
    seen = {first.param_index: (first.param_id, first.param_value)}
    while len(seen) < first.param_count:
        msg = wait_for(conn, "PARAM_VALUE", lambda m: m.param_index != 65535)
        assert msg is not None, f"the list stopped at {len(seen)} of {first.param_count}"
        assert msg.param_count == first.param_count
        seen[msg.param_index] = (msg.param_id, msg.param_value)
    assert sorted(seen) == list(range(first.param_count))
    return dict(seen.values())


def level_accel(conn) -> np.ndarray:
    """HIGHRES_IMU's accel (m/s²) 0.3 FC s after now: the 20 Hz low-pass has taken any change made before."""
    drain(conn)
    t0 = wait_for(conn, "HIGHRES_IMU").time_usec
    msg = wait_for(conn, "HIGHRES_IMU", lambda m: m.time_usec > t0 + 300_000)
    return np.array([msg.xacc, msg.yacc, msg.zacc])


def test_custom_rotations_are_listed_only_while_enabled_and_take_the_angles_when_built(tmp_path):
    """As ArduCopter SITL (notes/issue-11.md): 1354 parameters listed with CUST_ROT_ENABLE=0, 1360 at once with 1;
    CUST_ROT1_ROLL read and set by name while unlisted; AHRS_ORIENTATION=101 builds the rotation from the angles
    then in force and turns CUST_ROT_ENABLE on; an angle set after that acts only after a reboot."""
    with run_bench(truth=write_truth(tmp_path, Truth.ideal()), speedup=SPEEDUP) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        level = level_accel(conn)
        before = listed(conn)
        assert before["CUST_ROT_ENABLE"] == 0 and not set(CUSTOM) & set(before)
        assert param_read(conn, "CUST_ROT1_ROLL").param_value == 0.0  # unlisted, answered by name
        assert param_set(conn, "CUST_ROT1_ROLL", 10.0)[0].param_value == 10.0
        assert "CUST_ROT1_ROLL" not in listed(conn)
        assert level_accel(conn) == pytest.approx(level, abs=1e-6)  # AHRS_ORIENTATION is still 0

        param_set(conn, "AHRS_ORIENTATION", 101, INT8)
        assert level_accel(conn) == pytest.approx(euler_matrix(10.0, 0.0, 0.0) @ level, abs=1e-4)
        assert param_read(conn, "CUST_ROT_ENABLE").param_value == 1  # turned on by the firmware itself
        enabled = listed(conn)
        assert len(enabled) == len(before) + 6 and enabled["CUST_ROT1_ROLL"] == 10.0

        param_set(conn, "CUST_ROT1_ROLL", 20.0)  # the rotation is built: the new angle waits for a reboot
        assert level_accel(conn) == pytest.approx(euler_matrix(10.0, 0.0, 0.0) @ level, abs=1e-4)
        assert command(conn, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == mavlink.MAV_RESULT_ACCEPTED
        assert wait_for(conn, "HEARTBEAT", timeout=15) is not None
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
        assert level_accel(conn) == pytest.approx(euler_matrix(20.0, 0.0, 0.0) @ level, abs=1e-4)

        param_set(conn, "AHRS_ORIENTATION", 0, INT8)
        param_set(conn, "CUST_ROT_ENABLE", 0, INT8)  # unlisted again at once; the angles stay
        assert listed(conn).keys() == before.keys()
        assert param_read(conn, "CUST_ROT1_ROLL").param_value == 20.0
        assert level_accel(conn) == pytest.approx(level, abs=1e-6)
        conn.close()
