"""The bridge against the virtual autopilot, through real UDP ports (ArduPilot and PX4 flavours).

The mavsdk backend is tested here too, on the same two benches."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from mavcal.errors import InputError, LinkError
from mavcal.mavlink_bridge import connect, replay
from mavcal.mavlink_bridge._mav import mavutil
from mavcal.mavlink_bridge._mavsdk import MavsdkParamClient
from tests.bridge.conftest import IDS, SPEEDUP
from tests.simbench import free_udp_port, run_bench


def _wait(predicate, host_timeout: float) -> bool:
    deadline = time.monotonic() + host_timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.mark.parametrize(
    ("flavour", "firmware", "encoding"), [("ardupilot", "4.6.2", "c_cast"), ("px4", "1.15.2", "bytewise")]
)
def test_connect_and_identify(request, flavour, firmware, encoding):
    bench = request.getfixturevalue("ap" if flavour == "ardupilot" else "px4")
    with connect(bench.fc, timeout=10) as vehicle:
        ident = vehicle.identity
        assert vehicle.heartbeat_age < 2.0 / SPEEDUP + 0.5
    assert ident.autopilot == flavour and ident.vehicle_type == "quadrotor"
    assert ident.firmware_version == firmware and ident.uid == 0x0123456789ABCDEF
    assert ident.board == "board_version=140 usb=1209:008c"
    assert ident.param_encoding == encoding
    assert ident.imus == IDS["imus"] and ident.compasses == IDS["compasses"]
    assert ident.to_dict()["sysid"] == 1


def test_autopilot_is_picked_among_other_senders_and_sysid_chooses_the_vehicle(ap):
    stop = threading.Event()

    def others() -> None:  # a ground station and a gimbal on the same port, as on a real network
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=255, source_component=190)
        gimbal = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=1, source_component=154)
        second = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=2, source_component=1)
        while not stop.is_set():
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            gimbal.mav.heartbeat_send(26, 8, 0, 0, 0)  # MAV_TYPE_GIMBAL
            second.mav.heartbeat_send(2, 3, 0, 0, 3)  # another vehicle: a quadrotor, ArduPilot
            time.sleep(0.02)
        for conn in (gcs, gimbal, second):
            conn.close()

    thread = threading.Thread(target=others, daemon=True)
    thread.start()
    try:
        with connect(ap.fc, sysid=1, timeout=10) as vehicle:
            assert vehicle.target == (1, 1) and vehicle.autopilot == "ardupilot"
            assert vehicle.command_long(31000) == 3  # and it is the bench that answers
        with connect(ap.fc, sysid=2, timeout=10) as vehicle:
            assert vehicle.target == (2, 1)
        with pytest.raises(LinkError, match=r"sysid 7 .*heard only .*255/190 type 6"):
            connect(ap.fc, sysid=7, timeout=1.0)
    finally:
        stop.set()
        thread.join()


def test_no_heartbeat_is_a_quick_link_error():
    start = time.monotonic()
    with pytest.raises(LinkError, match=r"no heartbeat .*udpin:127.0.0.1"):
        connect(f"udpin:127.0.0.1:{free_udp_port()}", timeout=0.5)
    assert time.monotonic() - start < 2.0


def test_a_device_or_server_that_is_not_there_is_a_link_error():
    with pytest.raises(LinkError, match="cannot open /dev/ttyNOPE,57600"):
        connect("/dev/ttyNOPE,57600", timeout=1)
    with pytest.raises(LinkError, match="cannot open tcp:127.0.0.1:1"):
        connect("tcp:127.0.0.1:1", timeout=1)


def test_bad_connection_string_and_backend_are_input_errors():
    with pytest.raises(InputError, match="not understood"):
        connect("carrier-pigeon")
    with pytest.raises(InputError, match="backend"):
        connect("udp:14550", backend="grpc")


def test_the_recording_holds_the_vehicle_s_system_only(own_bench, tmp_path):
    """Another autopilot (sysid 2) and a ground station send on the same port: the .tlog keeps sysid 1's
    messages only (it used to keep all, and a replay had to be told which vehicle to fit). A bench of its own:
    the stream rate it sets would count as missing samples in the next test's faster recording."""
    ap = own_bench()
    stop = threading.Event()

    def others() -> None:
        second = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=2, source_component=1)
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=255, source_component=190)
        while not stop.is_set():
            second.mav.heartbeat_send(2, 3, 0, 0, 3)
            second.mav.raw_imu_send(0, 200, 0, 4096, 0, 0, 0, 0, 0, 0, 0, 25)
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            time.sleep(0.01)
        for conn in (second, gcs):
            conn.close()

    tlog = tmp_path / "two.tlog"
    thread = threading.Thread(target=others, daemon=True)
    thread.start()
    try:
        with connect(ap.fc, sysid=1, timeout=10) as vehicle:
            rec = vehicle.record({"RAW_IMU": 50}, tlog=tlog)
            assert _wait(lambda: rec.count("acc", 0) >= 100, 30.0)
            rec.stop()
    finally:
        stop.set()
        thread.join()
    senders = {msg.get_srcSystem() for msg in _tlog_messages(tlog)}
    assert senders == {1}
    assert replay(tlog).target == (1, 1)


def _tlog_messages(path):
    conn = mavutil.mavlink_connection(str(path))
    while (msg := conn.recv_match()) is not None:
        if msg.get_type() != "BAD_DATA":
            yield msg


def test_record_10_simulated_seconds_at_200_hz_without_loss(ap, tmp_path):
    tlog = tmp_path / "session.tlog"
    with connect(ap.fc) as vehicle:
        seen: list = []

        def tap(msg, t_host):
            seen.append(msg)

        vehicle.link.add_listener(tap)
        rec = vehicle.record({"HIGHRES_IMU": 200, "RAW_IMU": 200, "ATTITUDE": 50}, tlog=tlog)
        first = rec.count("acc")
        assert _wait(lambda: rec.count("acc") >= first + 2000 and rec.count("acc", 0) > 0, 10.0 / SPEEDUP + 15)
        rec.stop()
        vehicle.link.remove_listener(tap)
        report = {s.message: s for s in rec.rate_report()}
        assert all(s.ok for s in report.values()), [str(s) for s in report.values()]
        assert report["HIGHRES_IMU"].achieved_hz == pytest.approx(200, rel=0.02)
        acc = rec.series("acc")
        assert acc.source == "HIGHRES_IMU" and acc.quantum == 0
        assert np.ptp(acc.t_fc) >= 10.0 - 0.01
        assert abs(np.linalg.norm(acc.xyz, axis=1).mean() - 9.8) < 0.3  # resting on the rig: 1 g
        raw = rec.series("acc", source="RAW_IMU")
        assert raw.quantum > 0 and len(raw) >= 1900
        assert rec.lost() == {"link": 0, "HIGHRES_IMU": 0, "RAW_IMU": 0, "ATTITUDE": 0}
        t_fc, t_host, euler = rec.attitude()
        assert euler.shape == (len(t_fc), 3) and len(t_fc) > 400

    # the .tlog holds exactly the vehicle's messages the link received while recording, in order
    log = mavutil.mavlink_connection(str(tlog))
    logged = []
    while (msg := log.recv_msg()) is not None:
        logged.append(msg)
    assert len(logged) == rec.tlog_packets > 4000
    live = [m.get_msgbuf() for m in seen]
    start = live.index(logged[0].get_msgbuf())
    assert [m.get_msgbuf() for m in logged] == live[start : start + len(logged)]
    assert [m.to_dict() for m in logged[:50]] == [m.to_dict() for m in seen[start : start + 50]]
    again = replay(tlog)
    np.testing.assert_array_equal(again.series("acc").xyz, acc.xyz)
    np.testing.assert_array_equal(again.series("acc").t_fc, acc.t_fc)
    # replay host times are the live ones on the wall clock (tlog stamps keep 4 us)
    np.testing.assert_allclose(again.series("acc").t_host - rec.wall_offset, acc.t_host, atol=5e-6, rtol=0)


@pytest.mark.parametrize(
    ("flavour", "float_name", "int_name", "int_value"),
    [("ardupilot", "INS_ACCOFFS_X", "INS_ACC_ID", 65535), ("px4", "CAL_ACC0_XOFF", "SENS_BOARD_ROT", 6)],
)
def test_set_and_verify_float_and_integer_parameters(request, flavour, float_name, int_name, int_value):
    bench = request.getfixturevalue("ap" if flavour == "ardupilot" else "px4")
    with connect(bench.fc) as vehicle:
        params = vehicle.params
        original = params.get_many([float_name, int_name])
        assert params.set(float_name, 0.1234) == pytest.approx(0.1234, rel=1e-7)
        assert params.set(int_name, int_value) == int_value
        before = params.fetch_all()
        assert before[float_name] == float(np.float32(0.1234)) and before[int_name] == int_value
        start = time.monotonic()
        assert params.fetch_all() == before  # a second fetch asks for the list again
        assert time.monotonic() - start < 2.0
        assert params.types[int_name] in (2, 4, 6) and params.types[float_name] == 9
    with connect(bench.fc) as fresh:  # read back by a new client: the vehicle stored the value right
        assert fresh.params.get(int_name) == int_value
        fresh.params.set_many(original)
        assert fresh.params.get(float_name) == original[float_name]


def test_integer_parameter_refuses_a_fraction(ap):
    with connect(ap.fc) as vehicle, pytest.raises(InputError, match="INS_ACC_ID is an integer"):
        vehicle.params.set("INS_ACC_ID", 1.5)


@pytest.mark.parametrize(("flavour", "known"), [("ardupilot", "INS_ACCOFFS_Y"), ("px4", "CAL_ACC0_YOFF")])
def test_a_set_never_echoed_fails_after_the_retries(request, flavour, known):
    bench = request.getfixturevalue("ap" if flavour == "ardupilot" else "px4")
    with connect(bench.fc) as vehicle:
        vehicle.params.timeout = 0.3
        start = time.monotonic()
        with pytest.raises(LinkError, match=r"NO_SUCH_PARAM.* 5 PARAM_"):
            vehicle.params.set("NO_SUCH_PARAM", 1.0)
        assert 1.45 < time.monotonic() - start < 4.0
        with pytest.raises(LinkError, match=f"set_many stopped at NO_SUCH_PARAM.*already set: {known}"):
            vehicle.params.set_many({known: 0.01, "NO_SUCH_PARAM": 1.0, "NEVER_REACHED": 2.0})
        assert vehicle.params.get(known) == pytest.approx(0.01)
        vehicle.params.set(known, 0.0)


@pytest.mark.parametrize(
    ("flavour", "float_name", "int_name"),
    [("px4", "CAL_ACC0_XOFF", "SENS_BOARD_ROT"), ("ardupilot", "INS_ACCOFFS_X", "INS_ACC_ID")],
)
def test_mavsdk_sets_and_verifies_what_pymavlink_reads_back(request, flavour, float_name, int_name):
    bench = request.getfixturevalue("ap" if flavour == "ardupilot" else "px4")
    with connect(bench.fc, backend="mavsdk") as vehicle:
        params = vehicle.params
        assert isinstance(params, MavsdkParamClient)
        original = params.get_many([float_name, int_name])
        assert params.set(float_name, 0.1234) == float(np.float32(0.1234))
        assert params.set(int_name, 6) == 6
        every = params.fetch_all()
        assert every[int_name] == 6 and len(every) > 50
        assert params.types[int_name] == 6 and params.types[float_name] == 9
        start = time.monotonic()
        with pytest.raises(LinkError, match="NO_SUCH_PARAM.*TIMEOUT"):
            params.set("NO_SUCH_PARAM", 1.0)
        assert time.monotonic() - start < 10
        rec = vehicle.record({"HIGHRES_IMU": 50})  # pymavlink keeps recording on the shared link
        deadline = time.monotonic() + 10
        while rec.count("acc") < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rec.count("acc") >= 20
    with connect(bench.fc) as plain:  # the vehicle stored them right (PX4: bytewise int32)
        assert plain.params.get(int_name) == 6
        assert plain.params.get(float_name) == float(np.float32(0.1234))
        plain.params.set_many(original)


def test_a_denied_rate_is_reported_and_bad_rates_are_input_errors(ap):
    with connect(ap.fc) as vehicle:
        with pytest.raises(InputError, match="unknown MAVLink message 'RAW_IMUU'"):
            vehicle.record({"RAW_IMUU": 100})
        with pytest.raises(InputError, match="must be in"):
            vehicle.record({"RAW_IMU": -5})
        rec = vehicle.record({"SCALED_IMU": 400, "SCALED_IMU2": 50})  # 400 Hz: faster than 0.8 x the loop
        assert _wait(lambda: rec.count("acc", 1) >= 20, 10.0)
        report = {s.message: s for s in rec.rate_report()}
        assert report["SCALED_IMU"].result == "denied" and not report["SCALED_IMU"].ok
        assert "denied" in str(report["SCALED_IMU"])
        assert report["SCALED_IMU2"].ok and rec.series("acc", 1).source == "SCALED_IMU2"
        rec.stop()


def test_command_long_returns_the_autopilots_result(ap):
    with connect(ap.fc) as vehicle:
        assert vehicle.command_long(241, 1, timeout=20.0, resend=False) == 0  # gyro cal: ACK when done
        assert vehicle.command_long(31000, 1, 2, 3) == 3  # an unknown command: UNSUPPORTED
        with pytest.raises(InputError, match="at most 7"):
            vehicle.command_long(241, *range(8))


def test_udpout_to_a_listening_vehicle(tmp_path):
    """The vehicle listens (udpin) and learns our address from our ground-station heartbeat."""
    port = free_udp_port()
    with run_bench(speedup=SPEEDUP, extra=["--mavlink", f"udpin:127.0.0.1:{port}"], workdir=tmp_path) as bench:
        assert bench.mavlink == f"udpin:127.0.0.1:{port}"
        with connect(f"udpout:127.0.0.1:{port}", timeout=10) as vehicle:
            assert vehicle.command_long(31000) == 3  # it hears us and answers: UNSUPPORTED
