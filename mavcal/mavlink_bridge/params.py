"""The MAVLink parameter protocol: fetch all, read one, set with a verified echo, set many.

Integer parameters travel in a float field, in one of two encodings (autopilot_facts.md §5.1):
ArduPilot C-casts (65535 is sent as 65535.0), PX4 copies the int32 bytes into the float
("bytewise"). Which one a vehicle uses comes from its AUTOPILOT_VERSION capability bits.
Timeouts and retries follow QGroundControl's ParameterManager (§5.2): up to 5 attempts per read or
write, up to 4 repeats of the list request, missing indices re-requested by index.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable

import numpy as np

from mavcal.errors import InputError, LinkError, ParamError
from mavcal.mavlink_bridge.link import Link, wait_for

REAL32 = 9
#: MAV_PARAM_TYPE -> struct format of the integer it carries
INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
_INT_LIMITS = {
    1: (0, 255),
    2: (-128, 127),
    3: (0, 65535),
    4: (-32768, 32767),
    5: (0, 2**32 - 1),
    6: (-(2**31), 2**31 - 1),
}

CAP_PARAM_ENCODE_BYTEWISE = 16
CAP_PARAM_ENCODE_C_CAST = 131072


def encoding_from_capabilities(capabilities: int) -> str:
    """ "bytewise" if the vehicle says so (PX4), otherwise "c_cast" (ArduPilot advertises neither bit)."""
    if capabilities & CAP_PARAM_ENCODE_BYTEWISE and not capabilities & CAP_PARAM_ENCODE_C_CAST:
        return "bytewise"
    return "c_cast"


def encode_value(value: float, param_type: int, encoding: str) -> float:
    """The float to put in PARAM_SET.param_value."""
    if param_type not in INT_FORMATS:
        return float(value)
    number = int(value)
    if encoding == "c_cast":
        return float(number)
    raw = struct.pack(INT_FORMATS[param_type], number).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_value(wire: float, param_type: int, encoding: str) -> float:
    """The parameter's value from PARAM_VALUE.param_value (integers come back as exact floats)."""
    if param_type not in INT_FORMATS:
        return float(wire)
    if encoding == "c_cast":
        return float(round(wire))
    fmt = INT_FORMATS[param_type]
    return float(struct.unpack(fmt, struct.pack("<f", wire)[: struct.calcsize(fmt)])[0])


def check_value(name: str, value: float, param_type: int) -> float:
    """Refuse what the vehicle would ignore or mangle: NaN/Inf, fractions or out-of-range integers."""
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"parameter {name}: value {value!r} is not a number") from exc
    if not math.isfinite(value):
        raise InputError(f"parameter {name}: value {value} is not finite (autopilots silently ignore it)")
    if param_type in INT_FORMATS:
        low, high = _INT_LIMITS[param_type]
        if value != int(value) or not low <= value <= high:
            raise InputError(f"parameter {name} is an integer in [{low}, {high}]; got {value}")
    elif abs(value) > float(np.finfo(np.float32).max):
        raise InputError(f"parameter {name}: {value} does not fit in a float32")
    return value


def same_value(asked: float, echoed: float, param_type: int) -> bool:
    """Equal as the vehicle stores it (float32 for REAL32, exactly for integers)."""
    if param_type in INT_FORMATS:
        return asked == echoed
    return bool(np.float32(asked) == np.float32(echoed))


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name or len(name) > 16 or not name.isascii():
        raise InputError(f"parameter name {name!r}: must be 1..16 ASCII characters")
    return name


class ParamInterface:
    """What every parameter backend offers; set_many is built on set."""

    def fetch_all(self) -> dict[str, float]:
        raise NotImplementedError

    def get(self, name: str) -> float:
        raise NotImplementedError

    def set(self, name: str, value: float) -> float:
        raise NotImplementedError

    @property
    def types(self) -> dict[str, int]:
        raise NotImplementedError

    def get_many(self, names: list[str], *, missing_ok: bool = False) -> dict[str, float]:
        """Several parameters; LinkError for one that never answers unless ``missing_ok``."""
        found: dict[str, float] = {}
        for name in names:
            try:
                found[name] = self.get(name)
            except LinkError:
                if not missing_ok:
                    raise
        return found

    def set_many(self, values: dict[str, float]) -> None:
        """Set each in order; stop at the first failure, naming it and what was already set."""
        done: list[str] = []
        for name, value in values.items():
            try:
                self.set(name, value)
            except (LinkError, ParamError, InputError) as exc:
                already = f"; already set: {', '.join(done)}" if done else "; nothing was set before it"
                raise type(exc)(f"set_many stopped at {name}: {exc}{already}") from exc
            done.append(name)


class ParamClient(ParamInterface):
    """Parameters of one component, through a :class:`Link`.

    ``attempts`` and ``timeout`` (s per attempt) apply to reads and writes; the defaults are
    QGroundControl's retry count with pymavlink's 1 s wait.
    """

    def __init__(
        self,
        link: Link,
        target: tuple[int, int],
        encoding: Callable[[], str],
        *,
        attempts: int = 5,
        timeout: float = 1.0,
    ) -> None:
        self._link = link
        self._target = target
        self._encoding = encoding
        self.attempts = attempts
        self.timeout = timeout
        self._values: dict[str, float] = {}
        self._types: dict[str, int] = {}
        self.count: int | None = None  #: param_count the vehicle reported

    @property
    def encoding(self) -> str:
        return self._encoding()

    @property
    def types(self) -> dict[str, int]:
        """MAV_PARAM_TYPE of every parameter seen so far."""
        return dict(self._types)

    def _from_vehicle(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self._target

    def _store(self, msg) -> tuple[str, float]:
        name = msg.param_id
        value = decode_value(msg.param_value, msg.param_type, self.encoding)
        self._values[name] = value
        self._types[name] = msg.param_type
        return name, value

    def fetch_all(self, *, timeout: float = 60.0) -> dict[str, float]:
        """Every parameter: PARAM_REQUEST_LIST (repeated up to 4 times if nothing comes back within
        5 s, as QGroundControl), then the indices still missing, ten at a time, by PARAM_REQUEST_READ, until
        ``attempts`` such rounds in a row brought nothing new (a link that loses many answers still brings some)."""
        link, (sysid, compid) = self._link, self._target
        by_index: dict[int, str] = {}
        count: int | None = None
        list_requests = 0
        fruitless = 0  #: re-request rounds since the last new index
        deadline = time.monotonic() + timeout
        with link.subscribe("PARAM_VALUE") as q:
            last_news = -math.inf
            while time.monotonic() < deadline:
                quiet = time.monotonic() - last_news
                if count is None and quiet >= 5.0:
                    if list_requests >= 4:
                        break
                    link.send(link.mav.param_request_list_encode(sysid, compid))
                    list_requests += 1
                    last_news = time.monotonic()
                elif count is not None and quiet >= self.timeout:
                    if fruitless >= self.attempts:
                        break
                    for i in [i for i in range(count) if i not in by_index][:10]:
                        link.send(link.mav.param_request_read_encode(sysid, compid, b"", i))
                    fruitless += 1
                    last_news = time.monotonic()
                got = wait_for(q, self._from_vehicle, min(deadline, time.monotonic() + 0.2))
                if got is None:
                    continue
                msg = got[0]
                name, _ = self._store(msg)
                if msg.param_index >= msg.param_count or name.startswith("_HASH_CHECK"):
                    continue  # a set's echo (index 65535) or PX4's cache hash
                count = self.count = msg.param_count
                if msg.param_index not in by_index:
                    by_index[msg.param_index] = name
                    last_news, fruitless = time.monotonic(), 0
                if len(by_index) >= count:
                    return {by_index[i]: self._values[by_index[i]] for i in sorted(by_index)}
        if count is None:
            raise LinkError(
                f"{link.endpoint.text}: no PARAM_VALUE after {list_requests} PARAM_REQUEST_LIST{link.unanswered_hint()}"
            )
        missing = [i for i in range(count) if i not in by_index]
        raise LinkError(
            f"{link.endpoint.text}: parameter list incomplete, {len(missing)} of {count} missing "
            f"(indices {missing[:10]}{'...' if len(missing) > 10 else ''}) after {self.attempts} unanswered rounds"
        )

    def get(self, name: str) -> float:
        """Read one parameter from the vehicle (PARAM_REQUEST_READ by name)."""
        return self.get_many([name])[name]

    def get_many(self, names: list[str], *, missing_ok: bool = False) -> dict[str, float]:
        """Read several parameters at once; LinkError names those that never answered."""
        link, (sysid, compid) = self._link, self._target
        wanted = {_check_name(n) for n in names}
        found: dict[str, float] = {}
        with link.subscribe("PARAM_VALUE") as q:
            for _ in range(self.attempts):
                for name in sorted(wanted - found.keys()):
                    link.send(link.mav.param_request_read_encode(sysid, compid, name.encode(), -1))
                deadline = time.monotonic() + self.timeout
                while wanted - found.keys():
                    got = wait_for(q, self._from_vehicle, deadline)
                    if got is None:
                        break
                    name, value = self._store(got[0])
                    if name in wanted:
                        found[name] = value
                if not wanted - found.keys():
                    return found
        if missing_ok:
            return found
        missing = sorted(wanted - found.keys())
        raise LinkError(
            f"{link.endpoint.text}: parameter(s) {', '.join(missing)} never answered after "
            f"{self.attempts} PARAM_REQUEST_READ attempts (not on this vehicle?){link.unanswered_hint()}"
        )

    def remember(self, other: ParamClient) -> None:
        """Take over what another client of the same vehicle has read."""
        self._values.update(other._values)
        self._types.update(other._types)

    def cached(self) -> dict[str, float]:
        """The values seen so far, without asking the vehicle."""
        return dict(self._values)

    def set(self, name: str, value: float) -> float:
        """Set and verify: returns the echoed value, equal to ``value`` as the vehicle stores it.

        LinkError if the vehicle never echoes (unknown name, lost link); ParamError if it keeps
        echoing another value (refused, clamped or read-only). A C-cast autopilot ignores the type
        in PARAM_SET, so an unknown type is learnt from the echo; a bytewise one needs it first.
        """
        _check_name(name)
        if name not in self._types and self.encoding == "bytewise":
            self.get(name)
        param_type = self._types.get(name)
        wire_type = REAL32 if param_type is None else param_type
        value = check_value(name, value, wire_type)
        wire = encode_value(value, wire_type, self.encoding)
        link, (sysid, compid) = self._link, self._target
        echoed: float | None = None
        with link.subscribe("PARAM_VALUE") as q:
            for _ in range(self.attempts):
                link.send(link.mav.param_set_encode(sysid, compid, name.encode(), wire, wire_type))
                deadline = time.monotonic() + self.timeout
                while True:
                    got = wait_for(q, lambda m: self._from_vehicle(m) and m.param_id == name, deadline)
                    if got is None:
                        break
                    _, echoed = self._store(got[0])
                    check_value(name, value, got[0].param_type)  # e.g. 1.5 for an integer: say so now
                    if same_value(value, echoed, got[0].param_type):
                        return echoed
        if echoed is None:
            raise LinkError(
                f"{link.endpoint.text}: parameter {name} was never echoed after {self.attempts} PARAM_SET "
                f"attempts of {self.timeout:g} s{link.unanswered_hint()}"
            )
        raise ParamError(f"parameter {name}: asked for {value!r}, the vehicle kept {echoed!r}")
