"""The virtual FC's UDP endpoint, with the link faults of the truth file applied in simulated time.

`udpout:HOST:PORT` sends to HOST:PORT from an ephemeral port (and answers whoever talks back);
`udpin:HOST:PORT` (or `udp:HOST:PORT`) binds there and sends to the last peer heard from. Faults:
loss (both directions), latency + uniform jitter (order kept: no reordering), duplicates, and an
outage window [t0, t1] in which nothing gets through. Nothing else is lost: when the socket buffer is
full (a burst after the host stalled the sim) the rest waits for the next tick.
"""

from __future__ import annotations

import collections
import random
import select
import socket

import numpy as np

from mavcal.errors import InputError
from mavcal.sim.truth import Link


def parse_endpoint(endpoint: str) -> tuple[str, str, int]:
    """('out'|'in', host, port) from udpout:HOST:PORT / udpin:HOST:PORT / udp:HOST:PORT."""
    try:
        scheme, host, port_s = endpoint.split(":")
        port = int(port_s)
    except ValueError:
        raise InputError(f"--mavlink: expected udpout:HOST:PORT or udpin:HOST:PORT, got {endpoint!r}") from None
    mode = {"udpout": "out", "udpin": "in", "udp": "in"}.get(scheme)
    if mode is None or not 0 < port < 65536:
        raise InputError(f"--mavlink: expected udpout:HOST:PORT or udpin:HOST:PORT, got {endpoint!r}")
    return mode, host or "127.0.0.1", port


class UdpLink:
    def __init__(self, endpoint: str, faults: Link, rng: np.random.Generator) -> None:
        mode, host, port = parse_endpoint(endpoint)
        self.endpoint = endpoint
        self.faults = faults
        self.rng = random.Random(int(rng.integers(2**63)))  # one draw per datagram: the fast generator
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.peer: tuple[str, int] | None = None
        self.listening = mode == "in"
        try:
            if self.listening:
                self.sock.bind((host, port))
            else:
                self.sock.bind(("", 0))
                self.peer = (host, port)
        except OSError as exc:
            raise InputError(f"--mavlink {endpoint}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self._out: collections.deque[tuple[float, bytes]] = collections.deque()
        self._in: collections.deque[tuple[float, bytes]] = collections.deque()
        self._last_out = self._last_in = 0.0
        self.sent = self.dropped = 0  #: datagrams put on the wire / lost to the truth's faults

    def _blocked(self, t: float) -> bool:
        f = self.faults
        if f.outage and f.outage[0] <= t <= f.outage[1]:
            return True
        return f.loss > 0 and self.rng.random() < f.loss

    def _delay(self, t: float, last: float) -> float:
        f = self.faults
        jitter = self.rng.random() * f.jitter if f.jitter > 0 else 0.0
        return max(last, t + f.latency + jitter)

    def send(self, t: float, data: bytes) -> None:
        """Queue a datagram sent at simulated time t."""
        if self._blocked(t):
            self.dropped += 1
            return
        self._last_out = self._delay(t, self._last_out)
        self._out.append((self._last_out, data))
        if self.faults.duplicate > 0 and self.rng.random() < self.faults.duplicate:
            self._out.append((self._last_out, data))

    def flush(self, t: float) -> None:
        """Put on the wire every datagram due by simulated time t."""
        while self._out and self._out[0][0] <= t:
            if self.peer is None:
                self._out.popleft()
                continue
            try:
                self.sock.sendto(self._out[0][1], self.peer)
                self.sent += 1
            except BlockingIOError:
                return  # the socket buffer is full (a burst after the host stalled us): next tick
            except OSError:
                pass  # nobody listening yet (ICMP port unreachable): UDP does not care
            self._out.popleft()

    def wait(self, timeout: float) -> None:
        """Sleep on the host clock until a datagram arrives or timeout passes (pacing only)."""
        select.select([self.sock], [], [], max(timeout, 0.0))

    def receive(self, t: float) -> list[bytes]:
        """Datagrams that reached the FC by simulated time t."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, ConnectionRefusedError):
                break
            except OSError:
                break
            if self.listening:
                self.peer = addr
            if self._blocked(t):
                continue
            self._last_in = self._delay(t, self._last_in)
            self._in.append((self._last_in, data))
        out = []
        while self._in and self._in[0][0] <= t:
            out.append(self._in.popleft()[1])
        return out

    def close(self) -> None:
        self.sock.close()
