"""Recording a session: request the streams, decode them as they arrive, log a .tlog, sync clocks."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mavcal.errors import InputError, LinkError
from mavcal.mavlink_bridge._mav import mavlink
from mavcal.mavlink_bridge.clock import ClockMap, fit_clock
from mavcal.mavlink_bridge.streams import IMU_MESSAGES, SampleStore
from mavcal.mavlink_bridge.tlog import TlogWriter
from mavcal.samples import Series

if TYPE_CHECKING:
    from mavcal.mavlink_bridge.vehicle import Vehicle

MAV_CMD_SET_MESSAGE_INTERVAL = 511
#: the legacy REQUEST_DATA_STREAM group carrying a message, where one does (ArduPilot's grouping)
DATA_STREAM_OF = {"RAW_IMU": 1, "SCALED_IMU2": 1, "SCALED_IMU3": 1, "ATTITUDE": 10}
_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress"}
TIMESYNC_PERIOD_S = 0.2  #: host seconds between our TIMESYNC requests
SHORTFALL = 0.9  #: an achieved rate below this fraction of the request is reported


@dataclass(frozen=True)
class StreamStatus:
    message: str
    requested_hz: float
    achieved_hz: float | None  #: in FC time; None until enough samples arrived
    result: str  #: the vehicle's answer: accepted, denied, unsupported, no ack, ...
    method: str  #: SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM

    @property
    def ok(self) -> bool:
        got = self.achieved_hz
        return self.result == "accepted" and got is not None and got >= SHORTFALL * self.requested_hz

    def __str__(self) -> str:
        got = "no data" if self.achieved_hz is None else f"{self.achieved_hz:.1f} Hz"
        return f"{self.message}: asked {self.requested_hz:g} Hz via {self.method} ({self.result}), got {got}"


def check_rates(rates: dict[str, float]) -> dict[str, float]:
    known = mavlink().mavlink_map
    names = {cls.msgname for cls in known.values()}
    for name, hz in rates.items():
        if name not in names:
            raise InputError(f"unknown MAVLink message {name!r} in the stream rates")
        if not isinstance(hz, int | float) or not 0 < hz <= 1000:
            raise InputError(f"stream rate for {name} must be in (0, 1000] Hz, got {hz!r}")
    return {name: float(hz) for name, hz in rates.items()}


class Recorder:
    """Live samples of one vehicle; the receiver thread fills it, any thread may read it."""

    def __init__(self, vehicle: Vehicle, rates: dict[str, float], tlog: Path | None = None) -> None:
        self._vehicle = vehicle
        self.rates = check_rates(rates)
        #: the IMU messages among the requested streams, in the order asked: the sources a series may come from
        self._store = SampleStore(tuple(m for m in self.rates if m in IMU_MESSAGES))
        self._tlog = TlogWriter(tlog) if tlog is not None else None
        #: tlog stamps are wall-clock; one fixed offset keeps them equal to t_host + wall_offset
        self.wall_offset = time.time() - time.monotonic()
        self._requests: dict[str, tuple[str, str]] = {}
        self._sync: list[tuple[float, float, float]] = []  # (host midpoint, fc, round trip)
        self._pending_sync: set[int] = set()
        self._next_sync = 0.0
        self._running = True
        vehicle.link.add_listener(self._on_message, self._tick)
        vehicle._recorders.append(self)
        self.request_streams()

    # -- the receiver thread's side ---------------------------------------------------------
    def _on_message(self, msg, t_host: float) -> None:
        if msg.get_srcSystem() != self._vehicle.target[0]:
            return  # another vehicle or a ground station on the link: not this session's (its components are)
        if self._tlog is not None:
            self._tlog.write(msg.get_msgbuf(), t_host + self.wall_offset)
        if msg.get_srcComponent() != self._vehicle.target[1]:
            return
        if msg.get_type() == "TIMESYNC":
            self._on_timesync(msg, t_host)
        self._store.add(msg, t_host)

    def _on_timesync(self, msg, t_host: float) -> None:
        link = self._vehicle.link
        if msg.tc1 == 0:  # the vehicle asks us: answer as a ground station does
            link.send(link.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        elif msg.ts1 in self._pending_sync:
            self._pending_sync.discard(msg.ts1)
            sent = msg.ts1 * 1e-9
            self._sync.append(((sent + t_host) / 2, msg.tc1 * 1e-9, t_host - sent))

    def _tick(self, now: float) -> None:
        if now < self._next_sync:
            return
        self._next_sync = now + TIMESYNC_PERIOD_S
        ts1 = time.monotonic_ns()
        if len(self._pending_sync) > 100:  # unanswered requests: forget the oldest
            self._pending_sync = set(sorted(self._pending_sync)[-50:])
        self._pending_sync.add(ts1)
        link = self._vehicle.link
        link.send(link.mav.timesync_encode(0, ts1))

    # -- stream requests -------------------------------------------------------------------
    def after_reboot(self) -> None:
        self._store.restart_sequence()
        self.request_streams()

    def request_streams(self) -> None:
        """Ask for every stream (again after a reboot); answers go into rate_report()."""
        for name, hz in self.rates.items():
            self._requests[name] = self._request(name, hz)

    def _request(self, name: str, hz: float) -> tuple[str, str]:
        vehicle = self._vehicle
        msg_id = getattr(mavlink(), f"MAVLINK_MSG_ID_{name}")
        try:
            result = vehicle.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, 0, 0, 0, 0, 0, timeout=1.5)
        except LinkError:  # no ack at all: try the legacy request below
            result = None
        if result is not None and result not in (3, 4):
            return _RESULTS.get(result, f"result {result}"), "SET_MESSAGE_INTERVAL"
        stream = DATA_STREAM_OF.get(name)
        first = "no ack" if result is None else _RESULTS[result]
        if stream is None:
            return f"{first}; no data stream carries it", "SET_MESSAGE_INTERVAL"
        link = vehicle.link
        link.send(link.mav.request_data_stream_encode(*vehicle.target, stream, max(1, round(hz)), 1))
        return f"{first} -> sent", "REQUEST_DATA_STREAM"

    def catch_up(self, quiet_s: float = 10.0, most_s: float = 180.0) -> float:
        """Wait until the samples the FC took before now have arrived; return the FC seconds still missing (0 when
        the newest sample is within :attr:`catch_up_slack` of the FC's time).

        On a host short of CPU a stream backs up and is seconds behind when the rig stops. The FC's time now is
        asked (SYSTEM_TIME, asked again if lost); the wait goes on while samples keep coming, however long the
        backlog, and ends after ``quiet_s`` without a new one or ``most_s`` in all (inf: the vehicle went silent).
        """
        store, start = self._store, time.monotonic()
        target = None
        while target is None:
            before = store.latest_fc
            target = self._vehicle.boot_time(wait=min(quiet_s, 2.0))
            silent = store.latest_fc == before and time.monotonic() - start >= quiet_s
            if target is None and (silent or time.monotonic() - start > most_s):
                return math.inf
        seen, progress = store.latest_fc, time.monotonic()
        while store.latest_fc < target - self.catch_up_slack:
            now = time.monotonic()
            if store.latest_fc > seen:
                seen, progress = store.latest_fc, now
            elif now - progress > quiet_s or now - start > most_s:
                break
            time.sleep(0.02)
        behind = target - store.latest_fc
        return behind if behind > self.catch_up_slack else 0.0

    @property
    def catch_up_slack(self) -> float:
        """FC seconds by which the newest sample may precede the FC's time and still be the last one sent."""
        imu_rates = [hz for name, hz in self.rates.items() if name in IMU_MESSAGES]
        return max(0.1, 2.0 / min(imu_rates, default=10.0))

    def rate_report(self) -> list[StreamStatus]:
        """Each requested stream: what the vehicle answered and the rate achieved so far."""
        out = []
        for name, hz in self.rates.items():
            result, method = self._requests.get(name, ("not requested", "-"))
            if result.endswith("-> sent"):
                result = "accepted" if self._store.received.get(name) else result
            out.append(StreamStatus(name, hz, self._store.rate_hz(name), result, method))
        return out

    # -- queries ---------------------------------------------------------------------------
    def count(self, sensor: str = "acc", instance: int = 0) -> int:
        """Samples received so far from the preferred stream (the rig holds poses on this)."""
        return self._store.count(sensor, instance)

    def series(self, sensor: str, instance: int = 0, source: str | None = None) -> Series:
        return self._store.series(sensor, instance, source)

    def sources(self, sensor: str, instance: int = 0) -> list[str]:
        return self._store.sources(sensor, instance)

    def attitude(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._store.attitude()

    def received_types(self) -> list[str]:
        """Every message type received so far (also those not asked for)."""
        return self._store.received_types()

    @property
    def clock(self) -> ClockMap:
        """FC clock vs host clock, from the µs-stamped stream and TIMESYNC since the last reboot."""
        stream = max(IMU_MESSAGES, key=lambda m: (m in ("HIGHRES_IMU", "RAW_IMU"), self._store.received.get(m, 0)))
        t_fc, t_host = self._store.times(stream)
        order = np.argsort(t_host, kind="stable")
        t_fc, t_host = t_fc[order], t_host[order]
        resets = np.flatnonzero(np.diff(t_fc) < -0.5)
        since = t_host[resets[-1] + 1] if len(resets) else -np.inf
        keep = t_host >= since
        sync = np.array([s for s in self._sync if s[0] >= since]).reshape(-1, 3)
        if len(sync) < 3:
            return fit_clock(t_fc[keep], t_host[keep])
        return fit_clock(t_fc[keep], t_host[keep], sync[:, 0], sync[:, 1], sync[:, 2])

    def lost(self) -> dict[str, int]:
        """ "link": packets missing from the sequence numbers; per stream: samples missing in time."""
        return {"link": self._store.link_lost, **self._store.missing_samples()}

    @property
    def tlog_packets(self) -> int:
        return 0 if self._tlog is None else self._tlog.packets

    def stop(self) -> None:
        """Stop recording (the data stay readable); the streams keep flowing from the vehicle."""
        if not self._running:
            return
        self._running = False
        self._vehicle.link.remove_listener(self._on_message, self._tick)
        self._vehicle._recorders.remove(self)
        if self._tlog is not None:
            self._tlog.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
