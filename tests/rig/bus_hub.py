"""A Dynamixel bus made of separate one-servo emulators (../shared/sitl/dxl_emu.py), plugged in and out by hand.

Factory servos are all ID 1: three on one bus cannot be told apart, so a person sets them up one at a
time. To test that, each servo here is its own `dxl_emu.py --pty --ids 1 --check-baud` process (the
independent emulator, nothing of mavcal.sim) and the hub is the wire: the host opens :attr:`BusHub.path`,
what it sends goes to every plugged servo at the host's termios speed (a servo at another Baud Rate(8)
hears nothing), and a sync read's status packets come back in its ID order, as servos on a real bus
wait for their turn. Not modelled: two servos answering at once (a collision garbles both on a wire).
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import termios
import threading
import tty
from pathlib import Path

DXL_EMU = Path(__file__).resolve().parents[2] / ".." / "shared" / "sitl" / "dxl_emu.py"
SYNC_READ = 0x82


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
        self._order: list[int] = []  #: IDs whose replies the last request expects, in bus order
        self._held: dict[int, bytes] = {}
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
            ready, _, _ = select.select([self._master, self._stop_r, *by_fd], [], [])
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
                    self._expect(request)
            for fd in ready:
                if fd in by_fd:
                    servos[by_fd[fd]] += os.read(fd, 4096)
                    if by_fd[fd] in self.plugged:
                        for reply in _packets(servos[by_fd[fd]]):
                            self._deliver(reply)
                    servos[by_fd[fd]].clear()

    def _expect(self, request: bytes) -> None:
        self._order = list(request[12:-2]) if request[7] == SYNC_READ else []
        self._held = {}

    def _deliver(self, reply: bytes) -> None:
        """A sync read's replies in its ID order (a servo whose turn never comes holds up the rest, as on
        a bus); anything else as it comes."""
        if reply[4] not in self._order:
            os.write(self._master, reply)
            return
        self._held[reply[4]] = reply
        while self._order and self._order[0] in self._held:
            os.write(self._master, self._held.pop(self._order.pop(0)))
