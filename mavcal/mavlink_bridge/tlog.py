"""The .tlog format: per packet an 8-byte big-endian µs wall-clock stamp, then the raw MAVLink bytes.

This is what mavutil and MAVExplorer read (deps.md §4). Each packet is flushed as it is written, so a
crash leaves a readable file.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

from mavcal.errors import InputError

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise InputError(f"cannot write tlog {self.path}: {exc.strerror}") from exc
        self._lock = threading.Lock()
        self.packets = 0

    def write(self, packet: bytes, wall_time: float | None = None) -> None:
        """Append one raw packet stamped with ``wall_time`` (s since the epoch; now if None)."""
        usec = int((time.time() if wall_time is None else wall_time) * 1e6) & ~3  # low bits: mavutil's link id
        with self._lock:
            if self._file.closed:
                return
            self._file.write(_STAMP.pack(usec) + packet)
            self._file.flush()
            self.packets += 1

    def close(self) -> None:
        with self._lock:
            self._file.close()
