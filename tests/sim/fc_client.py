"""A small pymavlink client for the sim tests: everything goes through the bench's real UDP port."""

from __future__ import annotations

import math
import os
import socket
import time
from pathlib import Path

import dynamixel_sdk as dxl

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from mavcal.sim.truth import Truth  # noqa: E402

mavlink = mavutil.mavlink


def write_truth(tmp_path: Path, truth: Truth, name: str = "truth.toml") -> Path:
    path = tmp_path / name
    path.write_text(truth.dumps())
    return path


def connect(bench, timeout: float = 20.0):
    conn = mavutil.mavlink_connection(bench.fc, source_system=255, source_component=190)
    # 200 Hz streams at a speed-up outrun the default 208 kB receive buffer while the test is busy
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    if conn.wait_heartbeat(timeout=timeout) is None:
        raise AssertionError("no HEARTBEAT from the sim")
    return conn


def command(conn, cmd: int, *params: float, timeout: float = 10.0, retries: int = 10):
    """COMMAND_LONG, retried until its COMMAND_ACK arrives (a lossy link may eat either)."""
    p = list(params) + [0.0] * (7 - len(params))
    for _ in range(retries):
        conn.mav.command_long_send(1, 1, cmd, 0, *p)
        deadline = time.monotonic() + timeout / retries
        while time.monotonic() < deadline:
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if ack is not None and ack.command == cmd:
                return ack
    raise AssertionError(f"no COMMAND_ACK for command {cmd}")


def set_rate(conn, msg_id: int, hz: float) -> int:
    """MAV_CMD_SET_MESSAGE_INTERVAL; returns the ACK's result."""
    interval = -1 if hz == 0 else 1e6 / hz
    return command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval).result


def drain(conn) -> None:
    """Drop everything already received: what follows was sent after this moment."""
    while conn.recv_match(blocking=False) is not None:
        pass


def collect(conn, kind: str, count: int, timeout: float = 30.0) -> list:
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < count and time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.5)
        if msg is not None:
            out.append(msg)
    return out


def wait_for(conn, kind: str, predicate=lambda m: True, timeout: float = 5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and predicate(msg):
            return msg
    return None


def param_set(conn, name: str, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_REAL32, timeout: float = 2.0):
    """PARAM_SET; returns every PARAM_VALUE that arrived within ``timeout`` (an echo is the first)."""
    conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
    echoes = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
        if msg is not None:
            echoes.append(msg)
            if msg.param_id == name:
                deadline = min(deadline, time.monotonic() + 0.3)  # the rest of a vector's echo
    return echoes


def param_read(conn, name: str, timeout: float = 3.0):
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return wait_for(conn, "PARAM_VALUE", lambda m: m.param_id == name, timeout)


class SlackPort(dxl.PortHandler):
    """The SDK's port with 100 ms more reply timeout: this shared host can stall the bench briefly."""

    def setPacketTimeout(self, packet_length):  # noqa: N802 (the SDK's name)
        super().setPacketTimeout(packet_length)
        self.packet_timeout += 100.0


class RigDriver:
    """Moves the (ideal) rig through its pty with the real dynamixel-sdk: IDs 1 yaw, 2 pitch, 3 roll."""

    IDS = {"roll": 3, "pitch": 2, "yaw": 1}

    def __init__(self, serial: str) -> None:
        self.port = SlackPort(serial)
        assert self.port.openPort() and self.port.setBaudRate(57600)
        self.ph = dxl.PacketHandler(2.0)
        for dxl_id in self.IDS.values():
            self._ok(self.ph.write1ByteTxRx(self.port, dxl_id, 64, 1))  # Torque Enable

    def _ok(self, result):
        *value, comm, error = result if len(result) > 2 else (None, *result)
        assert comm == dxl.COMM_SUCCESS and error == 0, (comm, error)
        return value[0]

    def move(self, roll_deg: float, pitch_deg: float, yaw_deg: float, timeout: float = 20.0) -> tuple:
        """Go to the pose and wait until no servo moves; returns the true joint angles (deg) reached."""
        reached = []
        for name, deg in zip(("roll", "pitch", "yaw"), (roll_deg, pitch_deg, yaw_deg), strict=True):
            steps = round(2048 + deg * 4096 / 360)
            self._ok(self.ph.write4ByteTxRx(self.port, self.IDS[name], 116, steps))  # Goal Position
            reached.append((steps - 2048) * 360 / 4096)
        deadline = time.monotonic() + timeout
        time.sleep(0.05)
        while any(self._ok(self.ph.read1ByteTxRx(self.port, i, 122)) for i in self.IDS.values()):  # Moving
            assert time.monotonic() < deadline, "the rig did not reach its goal"
            time.sleep(0.02)
        return tuple(reached)

    def close(self) -> None:
        self.port.closePort()


def radians(degrees: tuple) -> tuple:
    return tuple(math.radians(d) for d in degrees)
