"""connect(): open a link, find the autopilot among the senders, and talk to it."""

from __future__ import annotations

import collections
import functools
import hashlib
import os
import time
from pathlib import Path

import numpy as np

from mavcal.errors import InputError, LinkError, RebootRefused
from mavcal.mavlink_bridge._mav import mavlink
from mavcal.mavlink_bridge.connection import parse_connection
from mavcal.mavlink_bridge.identity import (
    Identity,
    autopilot_name,
    board_string,
    device_id_params,
    firmware_string,
    uid_of,
    vehicle_type_name,
)
from mavcal.mavlink_bridge.link import Link, wait_for
from mavcal.mavlink_bridge.params import ParamClient, ParamInterface, encoding_from_capabilities
from mavcal.mavlink_bridge.recorder import Recorder
from mavcal.params.autopilot import autopilot

MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5
_RESULT_NAMES = {1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
#: heartbeat types that are not the autopilot even when they claim an autopilot type
_NOT_AUTOPILOT_TYPES = {5, 6, 18, 26, 27, 30, 31, 32, 34, 36, 42}  # tracker, GCS, onboard, gimbal, ADSB, camera...
SIGNING_ENV = "MAVCAL_SIGNING_KEY"


def load_signing_key(source: bytes | str | Path | None = None) -> bytes | None:
    """A 32-byte MAVLink 2 key from bytes, a key file, or $MAVCAL_SIGNING_KEY.

    Text (file or variable) is 64 hex digits, or a passphrase hashed with SHA-256 as MAVProxy does.
    """
    if isinstance(source, bytes):
        if len(source) != 32:
            raise InputError(f"signing key must be 32 bytes, got {len(source)}")
        return source
    if source is not None:
        path = Path(source)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise InputError(f"cannot read signing key file {path}: {exc.strerror}") from exc
        if len(raw) == 32:
            return raw
        text = raw.decode("utf-8", "replace").strip()
    else:
        text = os.environ.get(SIGNING_ENV, "").strip()
        if not text:
            return None
    return key_from_text(text)


def key_from_text(text: str) -> bytes:
    """64 hex digits as the key itself, anything else a passphrase hashed with SHA-256 (as MAVProxy)."""
    text = text.strip()
    if not text:
        raise InputError("the signing key is empty")
    try:
        key = bytes.fromhex(text)
        if len(key) == 32:
            return key
    except ValueError:
        pass
    return hashlib.sha256(text.encode()).digest()


def is_autopilot(heartbeat) -> bool:
    return heartbeat.autopilot != mavlink().MAV_AUTOPILOT_INVALID and heartbeat.type not in _NOT_AUTOPILOT_TYPES


def connect(
    conn: str,
    *,
    sysid: int | None = None,
    timeout: float = 10.0,
    signing_key: bytes | str | Path | None = None,
    backend: str = "pymavlink",
) -> Vehicle:
    """Open ``conn`` and wait for an autopilot's heartbeat (LinkError after ``timeout`` s)."""
    endpoint = parse_connection(conn)
    if backend not in ("pymavlink", "mavsdk"):
        raise InputError(f"unknown backend {backend!r}; expected 'pymavlink' or 'mavsdk'")
    if sysid is not None and not 1 <= sysid <= 255:
        raise InputError(f"sysid must be in 1..255, got {sysid}")
    key = load_signing_key(signing_key)
    link = Link(endpoint)
    try:
        if key is not None:
            link.conn.setup_signing(key, sign_outgoing=True)
        try:
            heartbeat = _wait_for_autopilot(link, sysid, timeout)
        except LinkError as exc:
            if key is None:
                raise
            raise LinkError(f"{exc} (signing is on: packets without our key are not accepted)") from exc
        vehicle = Vehicle(link, heartbeat)
        if backend == "mavsdk":
            from mavcal.mavlink_bridge._mavsdk import MavsdkParamClient

            vehicle.params = MavsdkParamClient(vehicle, timeout=timeout)
        return vehicle
    except BaseException:
        link.close()
        raise


def _wait_for_autopilot(link: Link, sysid: int | None, timeout: float, grace: float = 1.5):
    """The first autopilot heartbeat; one from component 1 (MAV_COMP_ID_AUTOPILOT1) is preferred if it
    comes within ``grace`` s of another component's."""
    seen: set[str] = set()
    deadline = time.monotonic() + timeout
    candidate = None
    with link.subscribe("HEARTBEAT") as q:
        while True:
            got = wait_for(q, lambda m: True, deadline)
            if got is None:
                if candidate is not None:
                    return candidate
                others = f"; heard only {', '.join(sorted(seen))}" if seen else ""
                who = f"sysid {sysid}" if sysid is not None else "an autopilot"
                raise LinkError(f"no heartbeat from {who} on {link.endpoint.text} within {timeout:g} s{others}")
            hb = got[0]
            src = hb.get_srcSystem()
            if is_autopilot(hb) and (sysid is None or src == sysid):
                if hb.get_srcComponent() == 1:
                    return hb
                if candidate is None:
                    candidate = hb
                    deadline = min(deadline, time.monotonic() + grace)
            else:
                seen.add(f"{src}/{hb.get_srcComponent()} type {hb.type}")


class Vehicle:
    """One autopilot on a link: identity, parameters, commands, reboots, recordings."""

    params: ParamInterface  #: ParamClient on pymavlink, or MavsdkParamClient with backend="mavsdk"

    def __init__(self, link: Link, heartbeat) -> None:
        self.link = link
        self.target = (heartbeat.get_srcSystem(), heartbeat.get_srcComponent())
        self.heartbeat = heartbeat
        self.autopilot = autopilot_name(heartbeat)
        self.heartbeats = 0
        self.last_heartbeat = time.monotonic()
        self._recorders: list[Recorder] = []
        self._heartbeat_times: collections.deque[float] = collections.deque(maxlen=6)
        link.add_listener(self._watch)
        self.params = ParamClient(link, self.target, lambda: self.identity.param_encoding)

    def _watch(self, msg, t_host: float) -> None:
        if msg.get_type() == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == self.target:
            self.heartbeat, self.heartbeats, self.last_heartbeat = msg, self.heartbeats + 1, t_host
            self._heartbeat_times.append(t_host)

    @functools.cached_property
    def identity(self) -> Identity:
        """Asked for once: AUTOPILOT_VERSION (requested, not waited for long) and device-id parameters."""
        version = self._autopilot_version()
        capabilities = version.capabilities if version is not None else 0
        if version is not None:
            encoding = encoding_from_capabilities(capabilities)
        else:
            encoding = autopilot(self.autopilot).param_encoding
        imus, compasses = self._device_ids(encoding)
        return Identity(
            autopilot=self.autopilot,
            vehicle_type=vehicle_type_name(self.heartbeat.type),
            firmware_version=firmware_string(version.flight_sw_version) if version is not None else "unknown",
            board=board_string(version) if version is not None else "unknown",
            uid=uid_of(version) if version is not None else 0,
            param_encoding=encoding,
            imus=imus,
            compasses=compasses,
            capabilities=int(capabilities),
            sysid=self.target[0],
            compid=self.target[1],
        )

    def _autopilot_version(self, wait: float = 1.0):
        """AUTOPILOT_VERSION by MAV_CMD_REQUEST_MESSAGE (twice), then the older REQUEST_AUTOPILOT_CAPABILITIES."""
        link = self.link
        msg_id = mavlink().MAVLINK_MSG_ID_AUTOPILOT_VERSION
        requests = [(MAV_CMD_REQUEST_MESSAGE, msg_id)] * 2 + [(MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)]
        with link.subscribe("AUTOPILOT_VERSION") as q:
            for command, param1 in requests:
                link.send(link.mav.command_long_encode(*self.target, command, 0, param1, *[0] * 6))
                got = wait_for(q, self._from_vehicle, time.monotonic() + wait)
                if got is not None:
                    return got[0]
        return None

    def _device_ids(self, encoding: str) -> tuple[list[int], list[int]]:
        acc_names, mag_names = device_id_params(self.autopilot)
        reader = ParamClient(self.link, self.target, lambda: encoding, attempts=3, timeout=0.25)
        found = reader.get_many(acc_names + mag_names, missing_ok=True)  # older firmware lacks some
        self.params.remember(reader)
        return (
            [int(found[n]) for n in acc_names if found.get(n)],
            [int(found[n]) for n in mag_names if found.get(n)],
        )

    def wait_started(self, names: tuple[str, ...], timeout: float = 60.0) -> float:
        """Wait until the firmware has finished starting: every parameter in ``names`` (set once its
        sensors registered) non-zero. Host seconds waited; LinkError after ``timeout``. Read through a
        reader of its own: whether a value is 0 does not depend on the wire encoding, and the identity
        (device ids included) must only be read once this returns."""
        from mavcal.mavlink_bridge.settle import wait_started

        reader = ParamClient(self.link, self.target, lambda: "c_cast", attempts=3, timeout=0.5)
        return wait_started(reader, names, timeout, hint=self.link.unanswered_hint)

    def _from_vehicle(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.target

    @property
    def heartbeat_age(self) -> float:
        """Host seconds since the autopilot's last heartbeat (a silent link shows here first)."""
        return time.monotonic() - self.last_heartbeat

    # -- commands --------------------------------------------------------------------------
    def command_long(self, command: int, *params: float, timeout: float = 3.0, resend: bool = True) -> int:
        """Send COMMAND_LONG (resent each second, confirmation counting up) and return the MAV_RESULT.

        ``resend=False`` for commands the autopilot acknowledges only when done (gyro calibration):
        a resent one would start it again.
        """
        if len(params) > 7:
            raise InputError(f"COMMAND_LONG takes at most 7 parameters, got {len(params)}")
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        link = self.link
        deadline = time.monotonic() + timeout
        with link.subscribe("COMMAND_ACK") as q:
            confirmation = 0
            while time.monotonic() < deadline:
                link.send(link.mav.command_long_encode(*self.target, command, confirmation, *values))
                next_send = min(deadline, time.monotonic() + 1.0) if resend else deadline
                while True:
                    got = wait_for(q, lambda m: self._from_vehicle(m) and m.command == command, next_send)
                    if got is None:
                        break
                    if got[0].result != MAV_RESULT_IN_PROGRESS:
                        return int(got[0].result)
                    next_send = deadline  # in progress: stop resending, wait for the final answer
                confirmation = min(confirmation + 1, 255)
        raise LinkError(
            f"{link.endpoint.text}: no COMMAND_ACK for {_command_name(command)} within {timeout:g} s"
            f"{link.unanswered_hint()}"
        )

    def reboot(self, timeout: float = 30.0) -> None:
        """Reboot the autopilot, wait for it to come back, and re-request the recorded streams.

        "Back" means a heartbeat after either a silence of several heartbeat periods or an FC boot
        clock (SYSTEM_TIME, asked for on each heartbeat) that went backwards.
        """
        link = self.link
        period = self._heartbeat_period()
        boot_before = self.boot_time(wait=max(1.0, 3 * period))
        with link.subscribe("COMMAND_ACK") as acks:
            link.send(link.mav.command_long_encode(*self.target, MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, *[0] * 6))
            self._wait_for_reboot(acks, timeout, period, boot_before)
        for recorder in list(self._recorders):
            recorder.after_reboot()

    def _wait_for_reboot(self, acks, timeout: float, period: float, boot_before: float | None) -> None:
        """Until the FC is back; a refusal in its COMMAND_ACK (PX4 SITL answers DENIED) ends the wait at once."""
        link = self.link
        deadline = time.monotonic() + timeout
        silence = max(2.5 * period, 0.3)
        went_quiet, seen = False, self.heartbeats
        while time.monotonic() < deadline:
            while not acks.empty():
                ack, _ = acks.get_nowait()
                refused = ack.result not in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS)
                if self._from_vehicle(ack) and ack.command == MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and refused:
                    raise RebootRefused(
                        f"{link.endpoint.text}: the autopilot refused to reboot "
                        f"({_RESULT_NAMES.get(ack.result, ack.result)}); restart it by power or process"
                    )
            time.sleep(min(0.05, period / 4))
            if time.monotonic() - self.last_heartbeat >= silence:
                went_quiet = True
            elif self.heartbeats > seen:
                seen = self.heartbeats
                if went_quiet:
                    break
                booted = self.boot_time(wait=min(1.0, period))
                if boot_before is not None and booted is not None and booted < boot_before:
                    break
        else:
            state = "did not come back" if went_quiet else "never showed that it rebooted"
            raise LinkError(f"{link.endpoint.text}: the autopilot {state} within {timeout:g} s of the reboot command")

    def boot_time(self, wait: float) -> float | None:
        """The FC's time since boot (s) from a requested SYSTEM_TIME, or None if none came."""
        link = self.link
        with link.subscribe("SYSTEM_TIME") as q:
            msg_id = mavlink().MAVLINK_MSG_ID_SYSTEM_TIME
            link.send(link.mav.command_long_encode(*self.target, MAV_CMD_REQUEST_MESSAGE, 0, msg_id, *[0] * 6))
            got = wait_for(q, self._from_vehicle, time.monotonic() + wait)
        return None if got is None else got[0].time_boot_ms * 1e-3

    def _heartbeat_period(self) -> float:
        """Host seconds between heartbeats, measured (1 s nominal; shorter under --speedup)."""
        times = list(self._heartbeat_times)
        if len(times) < 3:
            return 1.0
        return max(float(np.median(np.diff(times))), 0.01)

    # -- recording -------------------------------------------------------------------------
    def record(self, rates: dict[str, float], tlog: Path | None = None) -> Recorder:
        """Request the streams and start decoding them (and logging to ``tlog`` if given)."""
        return Recorder(self, rates, tlog)

    def close(self) -> None:
        for recorder in list(self._recorders):
            recorder.stop()
        closer = getattr(self.params, "close", None)
        if closer is not None:
            closer()
        self.link.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _command_name(command: int) -> str:
    entry = mavlink().enums["MAV_CMD"].get(command)
    return entry.name if entry else f"command {command}"
