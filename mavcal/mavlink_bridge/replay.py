"""Replay of a .tlog through the same decoding path as a live recording.

Host times in a replay are the tlog's wall-clock stamps (s since the epoch), not monotonic time.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from mavcal.errors import InputError
from mavcal.mavlink_bridge._mav import mavutil
from mavcal.mavlink_bridge.clock import ClockMap, fit_clock
from mavcal.mavlink_bridge.streams import IMU_MESSAGES, SampleStore
from mavcal.mavlink_bridge.vehicle import is_autopilot
from mavcal.samples import Series

_STAMP = struct.Struct(">Q")
_RESYNC_WINDOW_S = 86400.0  #: stamps within a day of the previous one are taken as records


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

    def param_values(self) -> list[tuple[float, str, float]]:
        """(t_host, name, value) of every float PARAM_VALUE the vehicle sent while recording."""
        return list(self._store.param_values)

    def lost(self) -> dict[str, int]:
        return {"link": self._store.link_lost, **self._store.missing_samples()}

    @property
    def clock(self) -> ClockMap:
        """From the sample stream only (the tlog stamps are wall-clock, written on receipt)."""
        stream = max(IMU_MESSAGES, key=lambda m: (m in ("HIGHRES_IMU", "RAW_IMU"), self._store.received.get(m, 0)))
        return fit_clock(*self._store.times(stream))


def replay(tlog_path: str | Path, *, sysid: int | None = None, sources: tuple[str, ...] = IMU_MESSAGES) -> Replay:
    """Decode a .tlog written by the recorder (or MAVProxy, QGC, Mission Planner); ``sources`` as for
    :class:`SampleStore` (the session passes the streams it recorded)."""
    path = Path(tlog_path)
    if not path.is_file():
        raise InputError(f"tlog {path} does not exist")
    messages = _read(path)
    autopilots = {
        (msg.get_srcSystem(), msg.get_srcComponent()): None
        for msg in messages
        if msg.get_type() == "HEARTBEAT" and is_autopilot(msg)
    }  # in order of appearance
    chosen = [a for a in autopilots if sysid is None or a[0] == sysid]
    if not chosen:
        which = "" if sysid is None else f" with sysid {sysid}"
        seen = f" (autopilot sysids: {', '.join(str(a[0]) for a in autopilots)})" if autopilots else ""
        raise InputError(f"tlog {path}: no autopilot heartbeat{which} in {len(messages)} messages{seen}")
    if len({a[0] for a in chosen}) > 1:  # fitting whichever came first fitted the wrong vehicle, exit 0
        ids = ", ".join(str(a[0]) for a in chosen)
        raise InputError(f"tlog {path}: autopilots with sysids {ids} in one recording; choose one (--fc-sysid)")
    target = chosen[0]
    store = SampleStore(sources)
    for msg in messages:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == target:
            store.add(msg, msg._timestamp)
    return Replay(store, target, len(messages))


def _read(path: Path) -> list:
    """Split the file on the packets' own lengths and decode each (about 3x mavutil's reader).

    A torn last record (a crash while writing) is dropped; after bytes that are no record (a flaky
    logger) it resynchronises on the next stamp near the last one followed by a MAVLink magic byte.
    """
    data = path.read_bytes()
    mav = mavutil.mavlink.MAVLink(None)
    mav.robust_parsing = True
    out: list = []
    pos, last = 0, None
    while pos + 10 < len(data):
        stamp = _STAMP.unpack_from(data, pos)[0] * 1e-6
        magic = data[pos + 8]
        if magic not in (0xFD, 0xFE) or (last is not None and abs(stamp - last) > _RESYNC_WINDOW_S):
            pos = _resync(data, pos + 1, last)
            continue
        size = data[pos + 9] + (12 + (13 if data[pos + 10] & 1 else 0) if magic == 0xFD else 8)
        packet = data[pos + 8 : pos + 8 + size]
        if len(packet) < size:
            break
        pos += 8 + size
        try:
            msg = mav.decode(bytearray(packet))
        except mavutil.mavlink.MAVError:
            continue  # a corrupted packet
        msg._timestamp = last = stamp
        out.append(msg)
    return out


def _resync(data: bytes, pos: int, last: float | None) -> int:
    """The next offset that looks like a record: a magic byte after a plausible stamp."""
    while pos + 10 < len(data):
        if data[pos + 8] in (0xFD, 0xFE):
            stamp = _STAMP.unpack_from(data, pos)[0] * 1e-6
            if last is None or abs(stamp - last) <= _RESYNC_WINDOW_S:
                return pos
        pos += 1
    return len(data)
