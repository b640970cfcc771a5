"""Who is on the other end: autopilot, vehicle type, firmware, board, unique id, IMUs and compasses."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from mavcal.mavlink_bridge._mav import mavlink
from mavcal.params.autopilot import AUTOPILOTS, autopilot

_FIRMWARE_TYPES = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}


@dataclass(frozen=True)
class Identity:
    autopilot: str  #: "ardupilot" or "px4"
    vehicle_type: str  #: MAV_TYPE without its prefix, lower case, e.g. "quadrotor"
    firmware_version: str  #: e.g. "4.6.3" or "1.15.0-beta"; "unknown" without AUTOPILOT_VERSION
    board: str  #: board_version and USB vendor:product from AUTOPILOT_VERSION
    uid: int  #: AUTOPILOT_VERSION.uid (or uid2 folded to an int); 0 if unknown
    param_encoding: str  #: "c_cast" or "bytewise"
    imus: list[int] = field(default_factory=list)  #: accel device ids, in instance order
    compasses: list[int] = field(default_factory=list)  #: compass device ids, in storage order
    capabilities: int = 0  #: AUTOPILOT_VERSION.capabilities (MAV_PROTOCOL_CAPABILITY bits)
    sysid: int = 1
    compid: int = 1

    def to_dict(self) -> dict:
        return asdict(self)


def device_id_params(name: str) -> tuple[list[str], list[str]]:
    """The parameters that hold the device ids of the IMUs (accel) and compasses, in instance order."""
    ap = autopilot(name)
    return tuple([ap.id_name(sensor, i) for i in range(ap.max_instances)] for sensor in ("acc", "mag"))


def autopilot_name(heartbeat) -> str:
    """The autopilot whose MAV_AUTOPILOT the heartbeat carries (Autopilot.mav_autopilot); any other value
    is taken for ArduPilot, as mavcal always has."""
    return next((ap.name for ap in AUTOPILOTS.values() if ap.mav_autopilot == heartbeat.autopilot), "ardupilot")


def vehicle_type_name(mav_type: int) -> str:
    entry = mavlink().enums["MAV_TYPE"].get(mav_type)
    return entry.name.removeprefix("MAV_TYPE_").lower() if entry else str(mav_type)


def firmware_string(flight_sw_version: int) -> str:
    major, minor, patch = flight_sw_version >> 24 & 0xFF, flight_sw_version >> 16 & 0xFF, flight_sw_version >> 8 & 0xFF
    kind = _FIRMWARE_TYPES.get(flight_sw_version & 0xFF, f"-type{flight_sw_version & 0xFF}")
    return f"{major}.{minor}.{patch}{kind}"


def board_string(version_msg) -> str:
    return f"board_version={version_msg.board_version} usb={version_msg.vendor_id:04x}:{version_msg.product_id:04x}"


def uid_of(version_msg) -> int:
    if version_msg.uid:
        return int(version_msg.uid)
    uid2 = bytes(getattr(version_msg, "uid2", b"") or b"")
    return int.from_bytes(uid2, "little") if any(uid2) else 0
