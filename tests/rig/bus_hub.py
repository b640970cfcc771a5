"""A Dynamixel bus made of separate one-servo emulators (../shared/sitl/dxl_emu.py), plugged in and out by hand.

Factory servos are all ID 1: three on one bus cannot be told apart, so a person sets them up one at a
time. To test that, each servo here is its own `dxl_emu.py --pty --ids 1 --check-baud` process (the
independent emulator, nothing of mavcal.sim) and the hub is the wire: the host opens :attr:`BusHub.path`,
what it sends goes to every plugged servo at the host's termios speed (a servo at another Baud Rate(8)
hears nothing), a sync read's status packets come back in its ID order, as servos on a real bus wait
for their turn, and two servos answering as one ID collide: the host gets garbage, as on a wire.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import termios
import threading
import time
import tty
from pathlib import Path

DXL_EMU = Path(__file__).resolve().parents[2] / ".." / "shared" / "sitl" / "dxl_emu.py"
SYNC_READ = 0x82
WINDOW_S = 0.005  #: how long the hub waits for the other servos' replies to one request


def _packets(buf: bytearray) -> list[bytes]:
    """Complete Protocol 2.0 packets taken off the front of ``buf``."""
    out = []
    while True:
        start = buf.find(b"\xff\xff\xfd\x00")
        if start < 0 or len(buf) < start + 7:
            return out
        del buf[:start]
        total = 7 + int.from_bytes(buf[5:7], "little")
        if len(buf) < total:
            return out
        out.append(bytes(buf[:total]))
        del buf[:total]


class BusHub:
    def __init__(self, names: list[str]) -> None:
        self._procs: dict[str, subprocess.Popen] = {}
        self._fds: dict[str, int] = {}
        for name in names:
            proc = subprocess.Popen(
                [sys.executable, str(DXL_EMU), "--pty", "--ids", "1", "--check-baud"],
                stdout=subprocess.PIPE,
                text=True,
            )
            self._procs[name] = proc
            fd = os.open(proc.stdout.readline().strip(), os.O_RDWR | os.O_NOCTTY)
            tty.setraw(fd)
            self._fds[name] = fd
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.plugged: set[str] = set()
        self._order: list[int] = []  #: a sync read's IDs, in the order they answer
        self._listeners: set[str] = set()  #: the servos that heard the last request
        self._replies: list[tuple[str, bytes]] = []
        self._deadline: float | None = None  #: when the replies to the last request are all in
        self._stop_r, self._stop_w = os.pipe()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def connect_only(self, *names: str) -> None:
        """Just these servos on the bus now (none: the adapter alone)."""
        unknown = set(names) - set(self._fds)
        if unknown:
            raise ValueError(f"no servo named {sorted(unknown)}")
        self.plugged = set(names)

    def close(self) -> None:
        os.write(self._stop_w, b"x")
        self._thread.join(timeout=2)
        for proc in self._procs.values():
            proc.kill()
            proc.wait()
        for fd in (*self._fds.values(), self._master, self._slave, self._stop_r, self._stop_w):
            os.close(fd)

    def _serve(self) -> None:
        host, servos = bytearray(), {name: bytearray() for name in self._fds}
        by_fd = {fd: name for name, fd in self._fds.items()}
        while True:
            wait = None if self._deadline is None else max(0.0, self._deadline - time.monotonic())
            ready, _, _ = select.select([self._master, self._stop_r, *by_fd], [], [], wait)
            if self._stop_r in ready:
                return
            if self._master in ready:
                data = os.read(self._master, 4096)
                host += data
                speed = termios.tcgetattr(self._slave)
                for name in self.plugged:
                    attrs = termios.tcgetattr(self._fds[name])
                    attrs[4:6] = speed[4:6]
                    termios.tcsetattr(self._fds[name], termios.TCSANOW, attrs)
                    os.write(self._fds[name], data)
                for request in _packets(host):
                    self._flush()
                    self._order = list(request[12:-2]) if request[7] == SYNC_READ else []
                    self._listeners = set(self.plugged)
            for fd in ready:
                if fd in by_fd:
                    name = by_fd[fd]
                    servos[name] += os.read(fd, 4096)
                    for reply in _packets(servos[name]) if name in self._listeners else []:
                        self._replies.append((name, reply))
                        self._deadline = self._deadline or time.monotonic() + WINDOW_S
                    servos[name].clear()
            answered = {name for name, _ in self._replies}
            if self._deadline is not None and (answered >= self._listeners or time.monotonic() >= self._deadline):
                self._flush()

    def _flush(self) -> None:
        """The replies to one request onto the wire: two with one ID collide (garbled, as on a wire), a sync
        read's come in its ID order and stop where one is missing (the next servo waits for its turn)."""
        by_id: dict[int, list[bytes]] = {}
        for _name, reply in self._replies:
            by_id.setdefault(reply[4], []).append(reply)
        if self._order:
            for dxl_id in self._order:
                if len(by_id.get(dxl_id, [])) != 1:
                    break
                os.write(self._master, by_id[dxl_id][0])
        else:
            for replies in by_id.values():
                os.write(self._master, replies[0] if len(replies) == 1 else bytes(b ^ 0x5A for b in replies[0]))
        self._replies, self._deadline = [], None
