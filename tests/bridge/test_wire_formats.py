"""The bridge's pure parts: connection strings, parameter encodings, decoding, .tlog, signing keys."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavcal.conventions.units import MG, MGAUSS, MRAD_S
from mavcal.errors import InputError
from mavcal.mavlink_bridge import TlogWriter, decode_value, encode_value, load_signing_key, parse_connection, replay
from mavcal.mavlink_bridge._mav import mavutil
from mavcal.mavlink_bridge.params import check_value, encoding_from_capabilities, same_value
from mavcal.mavlink_bridge.streams import SampleStore
from mavcal.params import ardupilot as ardupilot_params
from mavcal.params import px4 as px4_params

INT32, UINT8, INT16, REAL32 = 6, 1, 4, 9


@pytest.mark.parametrize(
    ("text", "device"),
    [
        ("udp:14550", "udpin:0.0.0.0:14550"),
        ("udpin:127.0.0.1:14551", "udpin:127.0.0.1:14551"),
        ("udpout:10.0.0.2:14550", "udpout:10.0.0.2:14550"),
        ("udp:127.0.0.1:14550", "udpin:127.0.0.1:14550"),
        ("tcp:localhost:5760", "tcp:localhost:5760"),
        ("/dev/ttyACM0,921600", "/dev/ttyACM0"),
        ("/dev/ttyUSB0", "/dev/ttyUSB0"),
    ],
)
def test_connection_strings_people_use(text, device):
    assert parse_connection(text).device == device


@pytest.mark.parametrize(
    ("text", "complaint"),
    [
        ("", "empty"),
        ("udp:", "HOST:PORT"),
        ("udpin:127.0.0.1", "HOST:PORT"),
        ("udpin:127.0.0.1:99999", "out of range"),
        ("tcp:host:port", "HOST:PORT"),
        ("/dev/ttyUSB0,fast", "baud"),
        ("/dev/ttyUSB0,12345", "baud"),
        ("bluetooth:aa:bb", "not understood"),
        ("14550", "not understood"),
    ],
)
def test_bad_connection_strings_say_what_is_wrong(text, complaint):
    with pytest.raises(InputError, match=complaint):
        parse_connection(text)


def test_encoding_from_capability_bits():
    assert encoding_from_capabilities(0) == "c_cast"  # ArduPilot advertises only PARAM_FLOAT (2)
    assert encoding_from_capabilities(2) == "c_cast"
    assert encoding_from_capabilities(16 | 2) == "bytewise"  # PX4
    assert encoding_from_capabilities(131072) == "c_cast"


def test_c_cast_sends_the_integer_as_a_float():
    assert encode_value(65535, INT32, "c_cast") == 65535.0
    assert decode_value(65535.0, INT32, "c_cast") == 65535


def test_bytewise_copies_the_int32_bits():
    wire = encode_value(65535, INT32, "bytewise")
    assert struct.pack("<f", wire) == struct.pack("<i", 65535)
    assert wire != 65535.0 and wire < 1e-30  # a denormal: what a C-cast autopilot would store as 0
    assert decode_value(wire, INT32, "bytewise") == 65535


@given(st.integers(min_value=-(2**22), max_value=2**22))
def test_int32_round_trips_in_both_encodings(value):
    for encoding in ("c_cast", "bytewise"):
        assert decode_value(encode_value(value, INT32, encoding), INT32, encoding) == value


@given(st.integers(min_value=0, max_value=255))
def test_uint8_bytewise_round_trip(value):
    assert decode_value(encode_value(value, UINT8, "bytewise"), UINT8, "bytewise") == value


def test_floats_are_the_same_in_both_encodings():
    for encoding in ("c_cast", "bytewise"):
        assert encode_value(0.125, REAL32, encoding) == 0.125
        assert decode_value(0.1, REAL32, encoding) == 0.1


def test_values_the_vehicle_would_mangle_are_refused():
    with pytest.raises(InputError, match="not finite"):
        check_value("INS_ACCOFFS_X", math.nan, REAL32)
    with pytest.raises(InputError, match="integer"):
        check_value("LOG_BITMASK", 1.5, INT32)
    with pytest.raises(InputError, match="integer"):
        check_value("SERIAL0_PROTOCOL", 40000, INT16)
    with pytest.raises(InputError, match="not a number"):
        check_value("X", "abc", REAL32)


def test_echo_matches_within_float32():
    assert same_value(0.1, float(np.float32(0.1)), REAL32)
    assert not same_value(0.1, 0.1001, REAL32)
    assert same_value(3, 3.0, INT32) and not same_value(3, 4.0, INT32)


def _mav():
    return mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _pack(mav, msg) -> bytes:
    """The packet as a sender puts it on the wire (each with the next sequence number)."""
    packet = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return packet


def _wire(mav, msg):
    """The message as the receiver sees it: packed, then parsed."""
    return mav.decode(bytearray(_pack(mav, msg)))


def test_int16_imu_messages_decode_to_si_with_their_quantum():
    mav = _mav()
    store = SampleStore()
    for k in range(5):
        msg = mav.raw_imu_encode(1_000_000 + 5000 * k, 10, -20, -1001, 1, 2, 3, 100, 200, 300, 0, 4500)
        store.add(_wire(mav, msg), 10.0 + 0.005 * k)
    acc = store.series("acc", 0)
    assert acc.source == "RAW_IMU" and acc.quantum == MG
    np.testing.assert_allclose(acc.xyz[0], [10 * MG, -20 * MG, -1001 * MG])
    np.testing.assert_allclose(acc.t_fc, 1.0 + 0.005 * np.arange(5))
    np.testing.assert_allclose(store.series("gyro").xyz[0], [MRAD_S, 2 * MRAD_S, 3 * MRAD_S])
    np.testing.assert_allclose(store.series("mag").xyz[0], [100 * MGAUSS, 200 * MGAUSS, 300 * MGAUSS])
    assert store.count("acc", 0) == 5 and store.count("acc", 1) == 0


def test_highres_is_preferred_and_its_microgauss_bug_undone():
    mav = _mav()
    store = SampleStore(tuple(ardupilot_params.IMU_STREAMS))
    raw = mav.raw_imu_encode(1000, 0, 0, -1000, 0, 0, 0, 200, 0, 400, 0, 0)
    high = mav.highres_imu_encode(1000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2e6, 0.0, 0.4e6, 0, 0, 0, 30, 0x1FF, 0)
    for msg in (raw, high):
        store.add(_wire(mav, msg), 1.0)
    acc = store.series("acc")
    assert acc.source == "HIGHRES_IMU" and acc.quantum == 0.0
    np.testing.assert_allclose(acc.xyz[0], [0.1, 0.2, -9.8], rtol=1e-6)
    np.testing.assert_allclose(store.series("mag").xyz[0], [0.2, 0.0, 0.4], rtol=1e-6)
    assert store.series("acc", source="RAW_IMU").source == "RAW_IMU"
    px4 = SampleStore(tuple(px4_params.IMU_STREAMS))
    for msg in (mav.scaled_imu_encode(1, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0), high):
        px4.add(_wire(mav, msg), 1.0)
    assert px4.series("acc").source == "SCALED_IMU"  # PX4's HIGHRES_IMU has the EKF biases taken out
    assert px4.sources("acc", 0) == ["SCALED_IMU"] and px4.received_types() == ["HIGHRES_IMU", "SCALED_IMU"]
    with pytest.raises(InputError, match="not IMU messages: ATTITUDE"):
        SampleStore(("SCALED_IMU", "ATTITUDE"))


def test_an_all_zero_int16_triple_is_no_sample():
    mav = _mav()
    store = SampleStore()
    store.add(_wire(mav, mav.scaled_imu3_encode(10, 0, 0, 0, 0, 0, 0, 120, -30, 400, 0)), 0.0)
    assert store.count("acc", 2) == 0 and store.count("gyro", 2) == 0 and store.count("mag", 2) == 1
    store.add(_wire(mav, mav.scaled_imu2_encode(10, 5, -3, -1000, 0, 0, 0, 0, 0, 0, 0)), 0.0)
    assert store.count("gyro", 1) == 1 and store.count("mag", 1) == 0  # a gyro at rest truncates to 0
    with pytest.raises(InputError, match="no acc samples for instance 2"):
        store.series("acc", 2)


def test_a_duplicated_packet_is_dropped_and_a_gap_counted():
    mav = _mav()
    store = SampleStore()
    packets = [_pack(mav, mav.raw_imu_encode(k * 5000, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0, 0)) for k in range(6)]
    for packet in packets[:3] + packets[2:3] + packets[4:]:  # #2 twice, #3 lost
        store.add(mav.decode(bytearray(packet)), 0.0)
    assert store.count("acc") == 5 and store.duplicates == 1 and store.link_lost == 1
    assert store.missing_samples() == {"RAW_IMU": 1}


def test_unknown_sensor_and_missing_stream_are_input_errors():
    store = SampleStore()
    with pytest.raises(InputError, match="unknown sensor"):
        store.count("baro")
    with pytest.raises(InputError, match="no acc samples"):
        store.series("acc", 0)


def test_tlog_written_here_is_read_back_by_mavutil(tmp_path):
    mav = _mav()
    path = tmp_path / "t.tlog"
    writer = TlogWriter(path)
    sent = []
    for k in range(20):
        msg = mav.raw_imu_encode(k * 5000, k, -k, -1000, 0, 0, 0, 0, 0, 0, 0, 0)
        if k == 0:
            msg = mav.heartbeat_encode(2, 3, 0, 0, 0)
        writer.write(_pack(mav, msg), 1_700_000_000.0 + k * 0.005)
        sent.append(msg)
    writer.close()
    log = mavutil.mavlink_connection(str(path))
    got = []
    while (m := log.recv_msg()) is not None:
        got.append(m)
    assert [m.to_dict() for m in got] == [m.to_dict() for m in sent]
    assert abs(got[5]._timestamp - (1_700_000_000.0 + 0.025)) < 1e-5
    rep = replay(path)
    assert rep.count("acc") == 19 and rep.series("acc").source == "RAW_IMU"


def test_a_tlog_cut_short_by_a_crash_is_still_readable(tmp_path):
    mav = _mav()
    path = tmp_path / "crash.tlog"
    writer = TlogWriter(path)
    writer.write(_pack(mav, mav.heartbeat_encode(2, 3, 0, 0, 0)))
    for k in range(10):
        writer.write(_pack(mav, mav.raw_imu_encode(k * 5000, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0, 0)))
    # no close(): every packet was flushed as written; now the last one is torn
    path.write_bytes(path.read_bytes()[:-7])
    assert replay(path).count("acc") == 9
    writer.close()


def test_replay_resynchronises_after_garbage_in_a_tlog(tmp_path):
    mav = _mav()
    path = tmp_path / "noisy.tlog"
    writer = TlogWriter(path)
    writer.write(_pack(mav, mav.heartbeat_encode(2, 3, 0, 0, 0)))
    for k in range(10):
        writer.write(_pack(mav, mav.raw_imu_encode(k * 5000, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0, 0)))
        if k == 4:
            writer._file.write(b"\x00garbage")  # what a flaky radio logger might leave
    writer.close()
    assert replay(path).count("acc") == 10


def test_replay_of_a_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        replay(tmp_path / "nope.tlog")


def test_signing_keys_from_bytes_hex_passphrase_and_env(tmp_path, monkeypatch):
    key = bytes(range(32))
    assert load_signing_key(key) == key
    (tmp_path / "k.hex").write_text(key.hex() + "\n")
    assert load_signing_key(tmp_path / "k.hex") == key
    monkeypatch.setenv("MAVCAL_SIGNING_KEY", "correct horse")
    assert len(load_signing_key()) == 32
    monkeypatch.delenv("MAVCAL_SIGNING_KEY")
    assert load_signing_key() is None
    with pytest.raises(InputError, match="32 bytes"):
        load_signing_key(b"short")
    with pytest.raises(InputError, match="cannot read"):
        load_signing_key(tmp_path / "absent")


def test_the_agreed_interface_is_exported():
    import mavcal.mavlink_bridge as bridge
    from mavcal.mavlink_bridge._mavsdk import MavsdkParamClient

    assert all(hasattr(bridge, name) for name in bridge.__all__)
    for name in ("identity", "params", "command_long", "reboot", "record", "close"):
        assert hasattr(bridge.Vehicle, name) or name in bridge.Vehicle.__annotations__, name
    for name in ("count", "series", "attitude", "clock", "stop", "lost", "rate_report"):
        assert hasattr(bridge.Recorder, name), name
        assert hasattr(bridge.Replay, name) or name in ("stop", "rate_report"), name
    for cls in (bridge.ParamClient, MavsdkParamClient):
        for name in ("fetch_all", "get", "set", "set_many", "types"):
            assert hasattr(cls, name), (cls, name)
    assert set(bridge.Identity.__dataclass_fields__) >= {
        "autopilot", "vehicle_type", "firmware_version", "board", "uid", "param_encoding", "imus", "compasses"
    }  # fmt: skip
