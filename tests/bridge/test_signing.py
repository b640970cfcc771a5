"""MAVLink 2 signing, against a pymavlink peer that enforces it (the virtual bench does not sign)."""

from __future__ import annotations

import threading
import time

import pytest

from mavcal.errors import LinkError
from mavcal.mavlink_bridge import connect
from mavcal.mavlink_bridge._mav import mavutil
from tests.simbench import free_udp_port

KEY = bytes(range(32))


class SignedAutopilot:
    """Sends signed autopilot heartbeats and counts the COMMAND_LONGs whose signature checked out."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
        self.commands = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_beat:
                self.conn.mav.heartbeat_send(2, 3, 0, 0, 3)  # quadrotor, ArduPilot
                next_beat = time.monotonic() + 0.1
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() == "COMMAND_LONG":
                self.commands += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.conn.close()


@pytest.fixture
def signed_peer():
    port = free_udp_port()
    peer = SignedAutopilot(port)
    yield port, peer
    peer.close()


def test_with_the_key_both_directions_are_accepted(signed_peer):
    port, peer = signed_peer
    with connect(f"udpin:127.0.0.1:{port}", signing_key=KEY, timeout=5) as vehicle:
        assert vehicle.autopilot == "ardupilot"
        with pytest.raises(LinkError):
            vehicle.command_long(31000, timeout=1.5)  # the peer never ACKs, but it did verify our packets
    assert peer.commands >= 1
    assert peer.conn.mav.signing.goodsig_count >= 1


def test_with_a_wrong_key_nothing_gets_through(signed_peer):
    port, peer = signed_peer
    with pytest.raises(LinkError, match="no heartbeat.*signing is on"):
        connect(f"udpin:127.0.0.1:{port}", signing_key=bytes(32 * [7]), timeout=1.0)
