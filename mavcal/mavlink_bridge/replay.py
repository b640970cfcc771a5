"""Replay of a .tlog through the same decoding path as a live recording.

Host times in a replay are the tlog's wall-clock stamps (s since the epoch), not monotonic time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavcal.errors import InputError
from mavcal.mavlink_bridge._mav import mavutil
from mavcal.mavlink_bridge.clock import ClockMap, fit_clock
from mavcal.mavlink_bridge.identity import autopilot_name
from mavcal.mavlink_bridge.streams import IMU_MESSAGES, SampleStore
from mavcal.mavlink_bridge.vehicle import is_autopilot
from mavcal.samples import Series


class Replay:
    """A finished recording read back: series(), attitude(), count(), lost(), clock."""

    def __init__(self, store: SampleStore, target: tuple[int, int], messages: int) -> None:
        self._store = store
        self.target = target
        self.messages = messages

    def count(self, sensor: str = "acc", instance: int = 0) -> int:
        return self._store.count(sensor, instance)

    def series(self, sensor: str, instance: int = 0, source: str | None = None) -> Series:
        return self._store.series(sensor, instance, source)

    def sources(self, sensor: str, instance: int = 0) -> list[str]:
        return self._store.sources(sensor, instance)

    def attitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._store.attitude()

    def lost(self) -> dict[str, int]:
        return {"link": self._store.link_lost, **self._store.missing_samples()}

    @property
    def clock(self) -> ClockMap:
        """From the sample stream only (the tlog stamps are wall-clock, written on receipt)."""
        stream = max(IMU_MESSAGES, key=lambda m: (m in ("HIGHRES_IMU", "RAW_IMU"), self._store.received.get(m, 0)))
        return fit_clock(*self._store.times(stream))


def replay(tlog_path: str | Path, *, sysid: int | None = None) -> Replay:
    """Decode a .tlog written by the recorder (or MAVProxy, QGC, Mission Planner)."""
    path = Path(tlog_path)
    if not path.is_file():
        raise InputError(f"tlog {path} does not exist")
    log = mavutil.mavlogfile(str(path), notimestamps=False)
    messages: list = []
    target = None
    try:
        while True:
            msg = log.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            messages.append(msg)
            if target is None and msg.get_type() == "HEARTBEAT" and is_autopilot(msg):
                if sysid is None or msg.get_srcSystem() == sysid:
                    target = (msg.get_srcSystem(), msg.get_srcComponent())
                    autopilot = autopilot_name(msg)
    finally:
        log.close()
    if target is None:
        raise InputError(f"tlog {path}: no autopilot heartbeat in {len(messages)} messages")
    store = SampleStore(autopilot)
    for msg in messages:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == target:
            store.add(msg, msg._timestamp)
    return Replay(store, target, len(messages))
