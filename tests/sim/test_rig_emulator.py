"""The rig emulator through its pty with the real dynamixel-sdk, as a host talks to three XL330s.

The bench runs in its own process (``mavcal sim`` once it exists, else the emulator alone), so the
SDK's busy-waiting never competes with it for this interpreter. The plate and the truth table are
checked in-process.
"""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import dynamixel_sdk as dxl
import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.conventions import frames
from mavcal.errors import InputError
from mavcal.sim.dxl_protocol import Instruction, instruction_packet
from mavcal.sim.plate import Plate, joint_steps
from mavcal.sim.rig_truth import RigTruth
from mavcal.sim.xl330 import XL330

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from simbench import run_bench  # noqa: E402

IDS = {"yaw": 1, "pitch": 2, "roll": 3}
SPEEDUP = 1.0  # keeps Realtime Tick (wraps at 32.768 s) unwrapped for the module
#: extra ms on the SDK's reply timeout (wire time + 34 ms): this shared 2-core host can stall the
#: bench's process for longer than that, which a real servo never is
SLACK_MS = 100.0


class SlackPort(dxl.PortHandler):
    def setPacketTimeout(self, packet_length):  # noqa: N802 (the SDK's name)
        super().setPacketTimeout(packet_length)
        self.packet_timeout += SLACK_MS


_ALONE = """
import signal, sys, threading, tomllib
from mavcal.sim.clock import SimClock
from mavcal.sim.rig_emulator import RigEmulator
from mavcal.sim.rig_truth import RigTruth
with open(sys.argv[1], "rb") as f:
    truth = RigTruth.from_dict(tomllib.load(f).get("rig", {}))
emulator = RigEmulator(SimClock(float(sys.argv[2])), truth)
emulator.start()
done = threading.Event()
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda *_: done.set())
print(f"serial={emulator.serial_path}", flush=True)
print("ready", flush=True)
done.wait()
emulator.stop()
"""


def _sim_available() -> bool:
    from mavcal.cli import build_parser

    return "sim" in build_parser()._subparsers._group_actions[0].choices


@contextlib.contextmanager
def _emulator_alone(truth: Path, speedup: float) -> Iterator[str]:
    proc = subprocess.Popen([sys.executable, "-c", _ALONE, str(truth), str(speedup)], stdout=subprocess.PIPE, text=True)
    try:
        serial = ""
        for line in proc.stdout:
            if line.startswith("serial="):
                serial = line.strip().split("=", 1)[1]
            if line.strip() == "ready":
                break
        assert serial, "the rig emulator did not start"
        yield serial
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def rig_bench(tmp_path: Path, rig: dict, speedup: float = SPEEDUP) -> Iterator[tuple[SlackPort, object]]:
    """Start the bench with this [rig] truth table; yield an open SDK port and packet handler."""
    truth = tmp_path / "truth.toml"
    truth.write_text(tomli_w.dumps({"rig": rig}))
    bench = run_bench(truth=truth, speedup=speedup) if _sim_available() else None
    with bench if bench else _emulator_alone(truth, speedup) as started:
        serial = started.serial if bench else started
        port = SlackPort(serial)
        assert port.openPort() and port.setBaudRate(57600)
        try:
            yield port, dxl.PacketHandler(2.0)
        finally:
            port.closePort()


@pytest.fixture(scope="module")
def ideal(tmp_path_factory):
    with rig_bench(tmp_path_factory.mktemp("ideal"), {}) as bus:
        yield bus


def ok(result):
    """Unpack an SDK (value..., comm, error) tuple, insisting on success."""
    *value, comm, error = result if isinstance(result, tuple) and len(result) > 2 else (None, *result)
    assert comm == dxl.COMM_SUCCESS, dxl.PacketHandler(2.0).getTxRxResult(comm)
    assert error == 0, f"status error 0x{error:02x}"
    return value[0] if value else None


def tick(port, ph, dxl_id: int) -> float:
    """The servo's Realtime Tick(120) in simulated seconds (wraps at 32.768 s)."""
    return ok(ph.read2ByteTxRx(port, dxl_id, 120)) / 1000.0


# --------------------------------------------------------------------------- through the pty


def test_ping_finds_three_xl330_and_a_wrong_id_times_out(ideal):
    port, ph = ideal
    for dxl_id in IDS.values():
        assert ok(ph.ping(port, dxl_id)) == 1200
    model, comm, _ = ph.ping(port, 9)
    assert comm == dxl.COMM_RX_TIMEOUT


def test_broadcast_ping_answers_in_id_order(ideal):
    port, ph = ideal
    found, comm = ph.broadcastPing(port)
    assert comm == dxl.COMM_SUCCESS
    assert {i: found[i][0] for i in found} == {1: 1200, 2: 1200, 3: 1200}


def test_sync_write_goals_and_sync_read_positions_follow_the_profile(ideal):
    port, ph = ideal
    pv, pa = 150, 40  # 34.35 rpm, t1 = 64 * 150 / 40 = 240 ms
    goals = {1: 3048, 2: 1548, 3: 2848}
    for dxl_id in IDS.values():
        ok(ph.write1ByteTxRx(port, dxl_id, 64, 1))
    profile = dxl.GroupSyncWrite(port, ph, 108, 8)
    for dxl_id in goals:
        profile.addParam(dxl_id, list(pa.to_bytes(4, "little") + pv.to_bytes(4, "little")))
    assert profile.txPacket() == dxl.COMM_SUCCESS
    start = ok(ph.read4ByteTxRx(port, 1, 132))
    write = dxl.GroupSyncWrite(port, ph, 116, 4)
    for dxl_id, goal in goals.items():
        write.addParam(dxl_id, list(goal.to_bytes(4, "little")))
    t_before = tick(port, ph, 1)
    assert write.txPacket() == dxl.COMM_SUCCESS
    t_after = tick(port, ph, 1)

    read = dxl.GroupSyncRead(port, ph, 120, 16)  # Realtime Tick(120) .. Present Position(132)
    for dxl_id in goals:
        read.addParam(dxl_id)
    v = 150 * 0.229 / 60 * 4096  # steps/s
    a = v / (64.03 * 150 / 40 / 1000)
    samples = []
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        assert read.txRxPacket() == dxl.COMM_SUCCESS
        t = read.getData(1, 120, 2) / 1000.0
        pos = {i: read.getData(i, 132, 4) for i in goals}
        moving = [read.getData(i, 122, 1) for i in goals]
        samples.append((t, pos))
        if not any(moving):
            break
    t_end, final = samples[-1]
    assert final == goals
    # the yaw move of 1000 steps: trapezoid of t1 = 240 ms, then 1000 / v cruise: e-manual timing
    duration = 1000 / v + v / a
    assert t_before + duration - 0.05 <= t_end <= t_after + duration + 0.05
    for t, pos in samples[1:-1]:  # mid-move positions match the profile, given when the goal landed
        lo, hi = (_trapezoid(t - t_after, 1000, v, a), _trapezoid(t - t_before, 1000, v, a))
        assert start + lo - 2 <= pos[1] <= start + hi + 2
    assert len(samples) > 10


def _trapezoid(tau: float, dist: float, v: float, a: float) -> float:
    t1, total = v / a, dist / v + v / a
    tau = min(max(tau, 0.0), total)
    if tau < t1:
        return a * tau * tau / 2
    if tau < total - t1:
        return a * t1 * t1 / 2 + v * (tau - t1)
    return dist - a * (total - tau) ** 2 / 2


def test_eeprom_write_is_refused_while_torque_is_on(ideal):
    port, ph = ideal
    ok(ph.write1ByteTxRx(port, 2, 64, 1))
    comm, error = ph.write1ByteTxRx(port, 2, 11, 4)  # Operating Mode is EEPROM
    assert comm == dxl.COMM_SUCCESS and error == 7  # Access Error
    ok(ph.write1ByteTxRx(port, 2, 64, 0))
    ok(ph.write1ByteTxRx(port, 2, 11, 4))
    assert ok(ph.read1ByteTxRx(port, 2, 11)) == 4
    ok(ph.write1ByteTxRx(port, 2, 11, 3))


def test_status_return_level_one_answers_reads_only(ideal):
    port, ph = ideal
    ok(ph.write1ByteTxRx(port, 3, 68, 1))
    comm, _ = ph.write1ByteTxRx(port, 3, 65, 1)
    assert comm == dxl.COMM_RX_TIMEOUT
    assert ok(ph.read1ByteTxRx(port, 3, 65)) == 1
    ph.write1ByteTxOnly(port, 3, 68, 2)  # answered under the old level: no status
    ok(ph.write1ByteTxRx(port, 3, 65, 0))
    assert ok(ph.read1ByteTxRx(port, 3, 68)) == 2


def test_a_port_at_the_wrong_baud_hears_nothing(ideal):
    port, ph = ideal
    assert port.setBaudRate(115200)
    try:
        _, comm, _ = ph.ping(port, 1)
        assert comm == dxl.COMM_RX_TIMEOUT
    finally:
        assert port.setBaudRate(57600)
    assert ok(ph.ping(port, 1)) == 1200


def test_bulk_read_and_bulk_write(ideal):
    port, ph = ideal
    write = dxl.GroupBulkWrite(port, ph)
    assert write.addParam(1, 65, 1, [1]) and write.addParam(3, 68, 1, [2])
    assert write.txPacket() == dxl.COMM_SUCCESS
    read = dxl.GroupBulkRead(port, ph)
    assert read.addParam(1, 65, 1) and read.addParam(2, 0, 2)
    assert read.txRxPacket() == dxl.COMM_SUCCESS
    assert read.getData(1, 65, 1) == 1 and read.getData(2, 0, 2) == 1200
    ok(ph.write1ByteTxRx(port, 1, 65, 0))


def test_fast_sync_read_and_fast_bulk_read(ideal):
    port, ph = ideal
    read = dxl.GroupSyncRead(port, ph, 0, 3)  # Model Number(0) and a byte of Model Information(2)
    for dxl_id in IDS.values():
        read.addParam(dxl_id)
    assert read.fastSyncRead() == dxl.COMM_SUCCESS
    assert [read.getData(i, 0, 2) for i in (1, 2, 3)] == [1200, 1200, 1200]
    bulk = dxl.GroupBulkRead(port, ph)
    assert bulk.addParam(3, 7, 1) and bulk.addParam(1, 132, 4)
    assert bulk.fastBulkRead() == dxl.COMM_SUCCESS
    assert bulk.getData(3, 7, 1) == 3 and 0 <= bulk.getData(1, 132, 4) < 4096


def test_a_corrupted_instruction_gets_a_crc_error(ideal):
    port, ph = ideal
    packet = bytearray(instruction_packet(2, Instruction.READ, bytes([132, 0, 4, 0])))
    packet[-1] ^= 0xFF
    port.clearPort()
    port.setPacketTimeout(11)
    port.writePort(list(packet))
    status, comm = ph.rxPacket(port, False)
    assert comm == dxl.COMM_SUCCESS and status[8] == 3  # CRC Error
    assert ok(ph.ping(port, 2)) == 1200


def test_baud_rate_item_moves_the_servo_to_another_speed(ideal):
    port, ph = ideal
    ok(ph.write1ByteTxRx(port, 1, 64, 0))  # Baud Rate is EEPROM
    ok(ph.write1ByteTxRx(port, 1, 8, 3))  # 1 Mbps; the reply still comes at the old speed
    assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
    assert ok(ph.ping(port, 2)) == 1200
    assert port.setBaudRate(1_000_000)
    try:
        assert ok(ph.ping(port, 1)) == 1200
        ok(ph.write1ByteTxRx(port, 1, 8, 1))
    finally:
        assert port.setBaudRate(57600)
    assert ok(ph.ping(port, 1)) == 1200


def test_reg_write_waits_for_action(ideal):
    port, ph = ideal
    ok(ph.regWriteTxRx(port, 2, 65, 1, [1]))
    assert ok(ph.read1ByteTxRx(port, 2, 65)) == 0 and ok(ph.read1ByteTxRx(port, 2, 69)) == 1
    ph.action(port, 2)  # the SDK sends ACTION without reading its status
    time.sleep(0.05)
    assert ok(ph.read1ByteTxRx(port, 2, 65)) == 1 and ok(ph.read1ByteTxRx(port, 2, 69)) == 0
    ok(ph.write1ByteTxRx(port, 2, 65, 0))


def test_replies_take_their_wire_time_at_57600(ideal):
    port, ph = ideal
    read = dxl.GroupSyncRead(port, ph, 132, 4)
    for dxl_id in IDS.values():
        read.addParam(dxl_id)
    times = []
    for _ in range(10):
        start = time.monotonic()
        assert read.txRxPacket() == dxl.COMM_SUCCESS
        times.append(time.monotonic() - start)
    # request 14 B + 3 replies of 15 B at 10 bits per byte, plus 3 x 500 us Return Delay Time
    assert min(times) >= (14 + 3 * 15) * 10 / 57600 + 3 * 500e-6 - 0.5e-3


def test_an_unknown_instruction_gets_an_instruction_error(ideal):
    port, ph = ideal
    port.clearPort()
    port.setPacketTimeout(11)
    port.writePort(list(instruction_packet(1, 0x33)))
    status, comm = ph.rxPacket(port, False)
    assert comm == dxl.COMM_SUCCESS and status[8] == 2


def test_overload_shows_as_a_hardware_error_until_reboot(tmp_path):
    fault_at = 3.0
    with rig_bench(tmp_path, {"pitch": {"overload_at_s": fault_at}}, speedup=4.0) as (port, ph):
        ok(ph.write1ByteTxRx(port, 2, 64, 1))
        assert tick(port, ph, 2) < fault_at, "the bench started too slowly for this test"
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            _, comm, error = ph.read1ByteTxRx(port, 2, 70)
            if error & 0x80:
                break
        assert comm == dxl.COMM_SUCCESS and error == 0x80, "no Alert bit"
        assert ph.read1ByteTxRx(port, 2, 70)[0] == 0x20  # overload
        assert ph.read1ByteTxRx(port, 2, 64)[0] == 0  # shutdown: torque off
        assert "Hardware error" in ph.getRxPacketError(error)
        assert ok(ph.ping(port, 1)) == 1200  # the others are fine
        assert ph.reboot(port, 2) == (dxl.COMM_SUCCESS, 0x80)  # answered before the reboot
        assert ok(ph.read1ByteTxRx(port, 2, 70)) == 0
        ok(ph.write1ByteTxRx(port, 2, 64, 1))


def test_dropped_and_corrupted_status_packets(tmp_path):
    rig = {"status_drop_probability": 0.2, "status_corrupt_probability": 0.1, "fault_seed": 3}
    with rig_bench(tmp_path, rig) as (port, ph):
        results = [ph.ping(port, 1)[1] for _ in range(100)]
    lost, bad = results.count(dxl.COMM_RX_TIMEOUT), results.count(dxl.COMM_RX_CORRUPT)
    assert lost + bad + results.count(dxl.COMM_SUCCESS) == 100
    assert 8 <= lost <= 32 and 1 <= bad <= 19  # 20 and 10 expected; binomial 3 sigma


def test_status_packets_are_corrupted_only_inside_their_fault_window(tmp_path):
    window = (4.0, 8.0)  # simulated seconds
    rig = {"status_corrupt_probability": 1.0, "status_fault_window": list(window)}
    with rig_bench(tmp_path, rig, speedup=4.0) as (port, ph):
        assert tick(port, ph, 1) < window[0], "the bench started too slowly for this test"
        results = []
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (dxl.COMM_RX_CORRUPT not in results or results[-1] != dxl.COMM_SUCCESS):
            results.append(ph.ping(port, 1)[1])
        assert dxl.COMM_RX_CORRUPT in results and results[-1] == dxl.COMM_SUCCESS, results
        assert tick(port, ph, 1) >= window[1]
        assert set(results[results.index(dxl.COMM_RX_CORRUPT) : -1]) == {dxl.COMM_RX_CORRUPT}  # none got through


# --------------------------------------------------------------------------- plate and truth, in-process


CASES = [  # (roll, pitch, yaw) in degrees
    (0, 0, 0),
    (30, 0, 0),
    (0, -30, 0),
    (0, 0, 90),
    (15, 30, -45),
    (-90, 10, 170),
]


@pytest.mark.parametrize("deg", CASES)
def test_ideal_plate_gives_the_euler_321_attitude(deg):
    truth = RigTruth.default(None)
    plate = Plate(truth, tuple(XL330(j.id) for j in truth.joints))
    angles = np.radians(deg)
    rates = np.radians([10.0, -20.0, 30.0])
    state = plate.pose(angles, rates)
    np.testing.assert_allclose(state.r_be, frames.r_be(angles), atol=1e-12)
    np.testing.assert_allclose(state.omega_b, frames.body_rates(angles, rates), atol=1e-12)
    r_ring = frames.r_be(np.array([0.0, angles[1], angles[2]]))
    np.testing.assert_allclose(state.ring_r_be, r_ring, atol=1e-12)


def test_known_poses_give_known_gravity():
    truth = RigTruth.default(None)
    plate = Plate(truth, tuple(XL330(j.id) for j in truth.joints))
    g = np.array([0.0, 0.0, -frames.G0])
    level = plate.pose(np.zeros(3), np.zeros(3)).r_be @ g
    right_down = plate.pose(np.radians([90.0, 0, 0]), np.zeros(3)).r_be @ g
    nose_up = plate.pose(np.radians([0, 90.0, 0]), np.zeros(3)).r_be @ g
    np.testing.assert_allclose(level, [0, 0, -frames.G0], atol=1e-12)
    np.testing.assert_allclose(right_down, [0, -frames.G0, 0], atol=1e-12)
    np.testing.assert_allclose(nose_up, [frames.G0, 0, 0], atol=1e-12)


def test_servo_goals_drive_the_plate():
    truth = RigTruth.from_dict({"roll": {"offset_steps": 3.0, "direction": -1}})
    servos = tuple(XL330(j.id) for j in truth.joints)
    plate = Plate(truth, servos)
    goal = round(joint_steps(truth.roll, math.radians(-90.0)))  # 2048 + 3 + 1024
    servos[0].write(64, b"\x01", 0.0)
    servos[0].write(116, goal.to_bytes(4, "little"), 0.0)
    state = plate.state(10.0)
    np.testing.assert_allclose(state.joints, [math.radians(-90.0), 0, 0], atol=1e-12)
    np.testing.assert_allclose(state.r_be, frames.r_be(np.radians([-90.0, 0, 0])), atol=1e-12)
    moving = plate.state(0.05)
    assert moving.omega_b[0] < 0 and moving.omega_b[1:] == pytest.approx([0, 0])


def test_axis_errors_tilt_the_plate_slightly():
    truth = RigTruth.default(np.random.default_rng(4))
    plate = Plate(truth, tuple(XL330(j.id) for j in truth.joints))
    angles = np.radians([20.0, 30.0, 40.0])
    r = plate.pose(angles, np.zeros(3)).r_be
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    err = math.degrees(_angle(r, frames.r_be(angles)))
    assert 0.0 < err < 0.5
    np.testing.assert_allclose(plate.pose(np.zeros(3), np.zeros(3)).r_be, np.eye(3), atol=1e-15)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.acos(min(1.0, (np.trace(a @ b.T) - 1) / 2))


def test_truth_round_trips_through_toml_and_rejects_bad_values():
    truth = RigTruth.default(np.random.default_rng(1))
    d = tomllib.loads(tomli_w.dumps({"rig": truth.to_dict()}))["rig"]
    assert RigTruth.from_dict(d) == truth
    ideal = RigTruth.default(None)
    assert all(j.backlash_deg == 0 and j.offset_steps == 0 and j.axis_error_rad == [0, 0] for j in ideal.joints)
    for j in truth.joints:
        assert 0.05 <= j.backlash_deg <= 0.1 and abs(j.offset_steps) <= 4
    for bad, named in [
        ({"roll": {"backlash": 0.1}}, "backlash"),
        ({"pitch": {"direction": 0}}, "rig.pitch.direction"),
        ({"yaw": {"offset_steps": "3"}}, "rig.yaw.offset_steps"),
        ({"status_drop_probability": 1.5}, "rig.status_drop_probability"),
        ({"roll": {"id": 1}}, "ids"),
        ({"wire_timing": 1}, "rig.wire_timing"),
    ]:
        with pytest.raises(InputError, match=named):
            RigTruth.from_dict(bad)


def test_batch_of_plate_states_equals_one_by_one():
    truth = RigTruth.default(np.random.default_rng(2))
    servos = tuple(XL330(j.id) for j in truth.joints)
    plate = Plate(truth, servos)
    for servo in servos:
        servo.write(64, b"\x01", 0.0)
        servo.write(112, (60).to_bytes(4, "little"), 0.0)
        servo.write(116, (2900).to_bytes(4, "little"), 0.0)
    ts = np.linspace(0.0, 2.0, 41)
    batch = plate.states(ts)
    assert batch.r_be.shape == (41, 3, 3) and batch.omega_b.shape == (41, 3)
    for k, t in enumerate(ts):
        one = plate.state(t)
        np.testing.assert_allclose(batch.at(k).r_be, one.r_be, atol=1e-15)
        np.testing.assert_allclose(batch.at(k).omega_b, one.omega_b, atol=1e-15)
    assert np.linalg.norm(batch.omega_b[10]) > 0.1  # moving at 0.5 s


def test_serial_link_points_at_the_pty_until_stop(tmp_path):
    from mavcal.sim.clock import SimClock
    from mavcal.sim.rig_emulator import RigEmulator

    link = tmp_path / "ttyRIG"
    emulator = RigEmulator(SimClock(), RigTruth.default(None), str(link))
    emulator.start()
    try:
        assert emulator.serial_path == str(link) and link.is_symlink()
        assert Path(link.resolve()).name.isdigit() and "pts" in str(link.resolve())
    finally:
        emulator.stop()
        emulator.stop()
    assert not link.exists() and not link.is_symlink()


@settings(max_examples=50, deadline=None)
@given(
    angles=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    rates=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    seed=st.integers(0, 1000),
)
def test_body_rate_is_the_derivative_of_the_attitude(angles, rates, seed):
    truth = RigTruth.default(np.random.default_rng(seed))  # with axis errors
    plate = Plate(truth, tuple(XL330(j.id) for j in truth.joints))
    angles, rates, h = np.array(angles), np.array(rates), 1e-6
    state = plate.pose(angles, rates)
    r_eb = state.r_be.T
    d_r_eb = (plate.pose(angles + h * rates, rates).r_be.T - plate.pose(angles - h * rates, rates).r_be.T) / (2 * h)
    skew = r_eb.T @ d_r_eb  # R_EB' = R_EB [omega_B]x
    np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], state.omega_b, atol=1e-6)
