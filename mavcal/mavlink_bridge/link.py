"""One open MAVLink connection and the receiver thread that owns it.

The thread reads every packet, stamps it with the host's monotonic time, and hands it on: to
listeners (the recorder, the tlog) and to subscription queues (replies a caller is waiting for).
Sending is allowed from any thread. Nothing here blocks on a reply: callers wait on their queue.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator

try:
    import fcntl
except ImportError:  # Windows: host receive times are then taken by our thread
    fcntl = None

from mavcal.errors import LinkError
from mavcal.mavlink_bridge._mav import GCS_COMPID, GCS_SYSID, mavutil
from mavcal.mavlink_bridge.connection import Endpoint

log = logging.getLogger(__name__)

GCS_HEARTBEAT_S = 1.0
SIOCGSTAMPNS = 0x8907  #: Linux ioctl: kernel receive time of the socket's last datagram
Listener = Callable[[object, float], None]  #: called as listener(msg, t_host) on the receiver thread


class Link:
    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        try:
            self.conn = mavutil.mavlink_connection(
                endpoint.device,
                baud=endpoint.baud,
                source_system=GCS_SYSID,
                source_component=GCS_COMPID,
                autoreconnect=True,
            )
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {endpoint.text}: {exc}") from exc
        _enlarge_receive_buffer(self.conn)
        sock = getattr(self.conn, "port", None)
        udp = isinstance(sock, socket.socket) and sock.type == socket.SOCK_DGRAM
        self._stamped = sock if udp and fcntl is not None else None
        self._send_lock = threading.Lock()
        self._subs_lock = threading.Lock()
        self._subs: dict[str, list[queue.Queue]] = {}
        self._listeners: tuple[Listener, ...] = ()
        self._ticks: tuple[Callable[[float], None], ...] = ()
        self.messages = 0
        self._next_heartbeat = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"mavlink-rx {endpoint.text}", daemon=True)
        self._thread.start()

    # -- sending -------------------------------------------------------------------------

    def unanswered_hint(self) -> str:
        """Why a request may have gone unanswered: the vehicle signs its messages and ours carry no signature
        (a firmware with a signing key ignores unsigned packets, except on its USB port)."""
        signing = self.conn.mav.signing
        if signing.secret_key is None and signing.sig_count > 0:
            return " (the vehicle signs its messages and ours are unsigned: give --signing-key or --signing-key-file)"
        return ""
    def send(self, msg) -> None:
        with self._send_lock:
            try:
                self.conn.mav.send(msg)
            except OSError as exc:
                raise LinkError(f"{self.endpoint.text}: send failed: {exc}") from exc

    def write_raw(self, packet: bytes) -> None:
        """Send bytes that are already a MAVLink packet (from another MAVLink stack, e.g. mavsdk)."""
        with self._send_lock:
            try:
                self.conn.write(packet)
            except OSError as exc:
                raise LinkError(f"{self.endpoint.text}: send failed: {exc}") from exc

    @property
    def mav(self):
        """The MAVLink encoder (build messages with ``link.mav.<name>_encode(...)``)."""
        return self.conn.mav

    # -- receiving -----------------------------------------------------------------------
    def add_listener(self, listener: Listener, tick: Callable[[float], None] | None = None) -> None:
        """Call ``listener(msg, t_host)`` for every message, ``tick(t_host)`` on every loop turn."""
        self._listeners = (*self._listeners, listener)
        if tick is not None:
            self._ticks = (*self._ticks, tick)

    def remove_listener(self, listener: Listener, tick: Callable[[float], None] | None = None) -> None:
        self._listeners = tuple(x for x in self._listeners if x != listener)
        self._ticks = tuple(x for x in self._ticks if x != tick)

    @contextlib.contextmanager
    def subscribe(self, *types: str) -> Iterator[queue.Queue]:
        """A queue that receives (msg, t_host) for the given message types while the block runs."""
        q: queue.Queue = queue.Queue()
        with self._subs_lock:
            for t in types:
                self._subs.setdefault(t, []).append(q)
        try:
            yield q
        finally:
            with self._subs_lock:
                for t in types:
                    self._subs[t].remove(q)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_msg()
            except (OSError, ValueError) as exc:  # a vanished serial device, a closed socket
                if self._stop.is_set():
                    return
                log.warning("%s: receive failed: %s", self.endpoint.text, exc)
                time.sleep(0.1)
                continue
            now = time.monotonic()
            if now >= self._next_heartbeat:
                self._heartbeat(now)
            for tick in self._ticks:
                try:
                    tick(now)
                except Exception:  # a tick's bug (or a failed send) must not stop the link
                    log.exception("tick failed")
            if msg is None:
                self.conn.select(0.02)
                continue
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                continue
            now = self._arrival(now)
            self.messages += 1
            for listener in self._listeners:
                try:
                    listener(msg, now)
                except Exception:  # a listener's bug must not stop the link
                    log.exception("listener failed on %s", mtype)
            subs = self._subs.get(mtype)
            if subs:
                with self._subs_lock:
                    for q in list(subs):
                        q.put((msg, now))

    def _arrival(self, now: float) -> float:
        """When the kernel received the datagram just read (UDP on Linux), on the monotonic clock.

        Our own thread may get the packet milliseconds later on a busy machine; the kernel's stamp
        does not wait for it, which is what the clock mapping needs.
        """
        if self._stamped is None:
            return now
        try:
            sec, nsec = struct.unpack("qq", fcntl.ioctl(self._stamped, SIOCGSTAMPNS, bytes(16)))
        except OSError:
            return now
        stamp = sec + nsec * 1e-9 - (time.time() - time.monotonic())
        return min(stamp, now)

    def _heartbeat(self, now: float) -> None:
        """A ground station's 1 Hz heartbeat: a vehicle listening on udpin learns our address from it."""
        self._next_heartbeat = now + GCS_HEARTBEAT_S
        mav = mavutil.mavlink
        try:
            self.send(self.conn.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        except LinkError as exc:  # nobody there yet (udpout before the peer is up): try again later
            log.debug("%s", exc)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        with contextlib.suppress(OSError):
            self.conn.close()


def _enlarge_receive_buffer(conn, size: int = 4 << 20) -> None:
    """Bursts of small datagrams overflow the default UDP buffer (~200 kB holds only ~300 of them)."""
    sock = getattr(conn, "port", None)
    if isinstance(sock, socket.socket):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)


def wait_for(q: queue.Queue, match: Callable[[object], bool], deadline: float) -> tuple[object, float] | None:
    """The first (msg, t_host) from ``q`` for which ``match(msg)`` holds, or None at the deadline."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        try:
            msg, t_host = q.get(timeout=left)
        except queue.Empty:
            return None
        if match(msg):
            return msg, t_host
