"""The bench's ArduPilot does what ArduCopter SITL did behind the rig twin (shared/sitl/README.md, issue 11):
its IMU ids read 0 until the sensors register, it reads the compass at 10 Hz and repeats it in the faster
streams, and its estimator takes tens of seconds to follow new calibration values unless it is rebooted.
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
from mavcal.sim.truth import Compass, Truth
from sim.fc_client import RigDriver, collect, connect, mavlink, param_read, set_rate, write_truth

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
