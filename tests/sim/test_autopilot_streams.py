"""Stream rules through real UDP: rates asked for arrive gap-free in FC time; faults show as faults."""

from __future__ import annotations

import time

import numpy as np
import pytest
from simbench import run_bench

from mavcal.sim.truth import Link, Truth
from sim.fc_client import command, connect, mavlink, set_rate, wait_for, write_truth

SPEEDUP = 10


def raw_imu_times(conn, sim_seconds: float, timeout: float = 20.0) -> np.ndarray:
    """time_usec of every RAW_IMU over ``sim_seconds`` of FC time (duplicates kept)."""
    times: list[int] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="RAW_IMU", blocking=True, timeout=0.5)
        if msg is None:
            continue
        times.append(msg.time_usec)
        if times[-1] - times[0] >= sim_seconds * 1e6:
            break
    return np.array(times)


def missing(times: np.ndarray, hz: float) -> int:
    steps = np.round(np.diff(np.unique(times)) * hz / 1e6).astype(int)
    return int(np.sum(steps - 1))


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    with run_bench(truth=write_truth(tmp_path_factory.mktemp("clean"), Truth.ideal()), speedup=SPEEDUP) as b:
        yield connect(b)


def test_only_heartbeat_until_asked(clean):
    assert wait_for(clean, "RAW_IMU", timeout=0.5) is None
    assert wait_for(clean, "HEARTBEAT", timeout=2.0) is not None


@pytest.mark.parametrize("hz", [100, 200])
def test_raw_imu_has_no_gap_without_loss(clean, hz):
    assert set_rate(clean, mavlink.MAVLINK_MSG_ID_RAW_IMU, hz) == mavlink.MAV_RESULT_ACCEPTED
    times = raw_imu_times(clean, 10.0)
    assert times[-1] - times[0] >= 10e6
    assert missing(times, hz) == 0
    assert np.all(np.diff(times) == pytest.approx(1e6 / hz, abs=2))


def test_too_fast_a_rate_is_denied_and_the_old_rate_kept(clean):
    assert set_rate(clean, mavlink.MAVLINK_MSG_ID_RAW_IMU, 50) == mavlink.MAV_RESULT_ACCEPTED
    clean.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 27, 2500, 0, 0, 0, 0, 0)
    seen = {}
    deadline = time.monotonic() + 3.0
    while len(seen) < 2 and time.monotonic() < deadline:
        msg = clean.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
        if msg is not None:
            seen[msg.get_type()] = msg
    assert seen["COMMAND_ACK"].result == mavlink.MAV_RESULT_DENIED
    assert "too fast" in seen["STATUSTEXT"].text
    times = raw_imu_times(clean, 2.0)
    assert np.median(np.diff(times)) == pytest.approx(20000, abs=2)


def test_request_data_stream_raw_sensors_gives_raw_imu_and_scaled_imu2(clean):
    set_rate(clean, mavlink.MAVLINK_MSG_ID_RAW_IMU, 0)
    clean.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_RAW_SENSORS, 10, 1)
    assert wait_for(clean, "RAW_IMU", timeout=3.0) is not None
    assert wait_for(clean, "SCALED_IMU", timeout=1.0) is None  # not in RAW_SENSORS
    clean.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_RAW_SENSORS, 0, 0)


def test_autopilot_version_and_timesync(clean):
    ack = command(clean, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = wait_for(clean, "AUTOPILOT_VERSION")
    assert version.uid == int(Truth.ideal().fc.uid, 16)
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.flight_sw_version >> 8 == (4 << 16) | (6 << 8) | 2
    command(clean, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME)
    system_time = wait_for(clean, "SYSTEM_TIME")
    assert system_time is not None and system_time.time_boot_ms > 0 and system_time.time_unix_usec > 1.6e15
    clean.mav.timesync_send(0, 123456789)
    reply = wait_for(clean, "TIMESYNC", lambda m: m.ts1 == 123456789)
    assert reply is not None and reply.tc1 > 0


def test_lossy_link_drops_about_the_injected_share(tmp_path):
    truth = Truth.ideal()
    truth.link = Link(loss=0.1, duplicate=0.05, latency=0.002, jitter=0.001, clock_offset=100.0, clock_drift_ppm=2000)
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_RAW_IMU, 200) == mavlink.MAV_RESULT_ACCEPTED
        times = raw_imu_times(conn, 10.0)
    assert times[0] > 100e6  # FC time = (simulated time since boot) * (1 + drift) + offset
    assert np.median(np.diff(np.unique(times))) == pytest.approx(5000 * 1.002, abs=1.5)
    expected = len(np.unique(times)) + missing(times, 200)
    lost = missing(times, 200) / expected
    dups = (len(times) - len(np.unique(times))) / len(times)
    # binomial with n ~ 2000: sigma of the share ~ 0.007 (loss), 0.005 (duplicates)
    assert 0.07 < lost < 0.13
    assert 0.03 < dups < 0.07
    assert np.all(np.diff(times) >= 0)  # jitter delays but never reorders


def test_outage_window_silences_the_link(tmp_path):
    truth = Truth.ideal()
    truth.link = Link(outage=[10.0, 11.0])
    with run_bench(truth=write_truth(tmp_path, truth), speedup=SPEEDUP) as bench:
        conn = connect(bench)
        assert set_rate(conn, mavlink.MAVLINK_MSG_ID_RAW_IMU, 100) == mavlink.MAV_RESULT_ACCEPTED
        times = raw_imu_times(conn, 12.0 - wait_for(conn, "RAW_IMU").time_usec / 1e6)
    gaps = np.diff(times)
    assert gaps.max() == pytest.approx(1.0e6, abs=2e4)  # boot at t=0: FC time = simulated time
    assert np.sum(gaps > 15000) == 1
