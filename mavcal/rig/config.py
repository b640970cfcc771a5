"""The rig configuration file (TOML): which port and servos, where zero is, how far and how fast to move.

Schema (every key optional; the values shown are the defaults)::

    [bus]
    port = "/dev/ttyUSB0"          # serial device of the U2D2 (or the bench's pty)
    baud = 57600                   # the servos' Baud Rate(8); the XL330 default is 57600

    [motion]
    profile_velocity_dps = 90.0    # joint speed for moves between poses, deg/s
    profile_acceleration_dps2 = 360.0  # joint acceleration of the trapezoid profile, deg/s^2
    settle_tolerance_steps = 4     # |present - goal| (encoder steps) that counts as standing still
    poll_rate_hz = 50.0            # servo status reads per second while a plan runs

    [joints.roll]                  # likewise [joints.pitch] and [joints.yaw]
    id = 3                         # Dynamixel ID (defaults: yaw 1, pitch 2, roll 3)
    zero = 2048                    # encoder steps at which the joint is at 0
    sign = 1                       # +1 or -1: joint angle = sign * (steps - zero) * 360/4096 deg
    min_deg = -180.0               # joint limits (pitch defaults to +-90); cables may need less
    max_deg = 180.0

Angles are in degrees in the file (people write it) and radians in :class:`RigConfig`'s helpers.
At 57600 baud one sync-read of the three servos takes about 17 ms on the wire, so polls top out near
50 Hz; for faster polling set the servos' Baud Rate(8) to 1 Mbps (e.g. with Dynamixel Wizard) and
``baud = 1000000`` here (measured: 97 Hz at 1 Mbps, bench/rig_cpu.py).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import tomli_w

from mavcal.errors import InputError

#: Joint names in mavcal's angle order.
AXES = ("roll", "pitch", "yaw")
#: Baud rates the XL330 supports (Baud Rate(8) values 0..6).
BAUD_RATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
#: The physical joint range of the gimbal: roll and yaw a whole turn, pitch half of one.
HARD_LIMITS_DEG = {"roll": 180.0, "pitch": 90.0, "yaw": 180.0}
DEFAULT_IDS = {"roll": 3, "pitch": 2, "yaw": 1}


@dataclass(frozen=True)
class JointConfig:
    id: int
    zero: int = 2048
    sign: int = 1
    min_deg: float = -180.0
    max_deg: float = 180.0


def _default_joints() -> dict[str, JointConfig]:
    return {
        axis: JointConfig(DEFAULT_IDS[axis], min_deg=-HARD_LIMITS_DEG[axis], max_deg=HARD_LIMITS_DEG[axis])
        for axis in AXES
    }


@dataclass(frozen=True)
class RigConfig:
    port: str = "/dev/ttyUSB0"
    baud: int = 57600
    profile_velocity_dps: float = 90.0
    profile_acceleration_dps2: float = 360.0
    settle_tolerance_steps: int = 4
    poll_rate_hz: float = 50.0
    joints: dict[str, JointConfig] = field(default_factory=_default_joints)

    def ids(self) -> np.ndarray:
        """Servo IDs in (roll, pitch, yaw) order."""
        return np.array([self.joints[a].id for a in AXES])

    def zeros(self) -> np.ndarray:
        return np.array([self.joints[a].zero for a in AXES])

    def signs(self) -> np.ndarray:
        return np.array([self.joints[a].sign for a in AXES])

    def limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) joint limits in rad, (roll, pitch, yaw) order."""
        lo = np.deg2rad([self.joints[a].min_deg for a in AXES])
        hi = np.deg2rad([self.joints[a].max_deg for a in AXES])
        return lo, hi

    def with_port(self, port: str) -> RigConfig:
        return replace(self, port=port)

    def to_toml(self) -> dict:
        return {
            "bus": {"port": self.port, "baud": self.baud},
            "motion": {
                "profile_velocity_dps": self.profile_velocity_dps,
                "profile_acceleration_dps2": self.profile_acceleration_dps2,
                "settle_tolerance_steps": self.settle_tolerance_steps,
                "poll_rate_hz": self.poll_rate_hz,
            },
            "joints": {a: vars(self.joints[a]).copy() for a in AXES},
        }


def load(path: str | Path) -> RigConfig:
    """Read and check a rig config file; anything wrong is an InputError naming the key and value."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"rig config {path}: cannot read ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"rig config {path}: not valid TOML: {exc}") from exc
    return from_dict(data, source=str(path))


def save(config: RigConfig, path: str | Path) -> None:
    Path(path).write_text(tomli_w.dumps(config.to_toml()))


def from_dict(data: dict, source: str = "rig config") -> RigConfig:
    """Build a RigConfig from parsed TOML, checking every key, type and range."""
    reader = _Reader(source)
    reader.no_extra(data, "", {"bus", "motion", "joints"})
    bus = reader.table(data, "bus")
    motion = reader.table(data, "motion")
    joints_t = reader.table(data, "joints")
    reader.no_extra(bus, "bus.", {"port", "baud"})
    reader.no_extra(
        motion,
        "motion.",
        {"profile_velocity_dps", "profile_acceleration_dps2", "settle_tolerance_steps", "poll_rate_hz"},
    )
    reader.no_extra(joints_t, "joints.", set(AXES))
    d = RigConfig()
    baud = reader.get(bus, "bus.baud", int, d.baud)
    if baud not in BAUD_RATES:
        raise InputError(f"{source}: bus.baud = {baud} is not an XL330 baud rate {BAUD_RATES}")
    joints = {}
    for axis in AXES:
        t = reader.table(joints_t, axis, prefix="joints.")
        key = f"joints.{axis}."
        reader.no_extra(t, key, {"id", "zero", "sign", "min_deg", "max_deg"})
        base = d.joints[axis]
        hard = HARD_LIMITS_DEG[axis]
        jc = JointConfig(
            id=reader.get(t, key + "id", int, base.id, 0, 252),
            zero=reader.get(t, key + "zero", int, base.zero, -1_048_575, 1_048_575),
            sign=reader.get(t, key + "sign", int, base.sign),
            min_deg=reader.get(t, key + "min_deg", float, base.min_deg, -hard, hard),
            max_deg=reader.get(t, key + "max_deg", float, base.max_deg, -hard, hard),
        )
        if jc.sign not in (-1, 1):
            raise InputError(f"{source}: {key}sign = {jc.sign} must be 1 or -1")
        if not jc.min_deg < 0 < jc.max_deg:
            raise InputError(f"{source}: {key}min_deg/max_deg = {jc.min_deg}/{jc.max_deg} must bracket 0")
        joints[axis] = jc
    ids = [joints[a].id for a in AXES]
    if len(set(ids)) != 3:
        raise InputError(f"{source}: joints.*.id = {ids} must be three different IDs")
    return RigConfig(
        port=reader.get(bus, "bus.port", str, d.port),
        baud=baud,
        profile_velocity_dps=reader.get(
            motion, "motion.profile_velocity_dps", float, d.profile_velocity_dps, 1.0, 600.0
        ),
        profile_acceleration_dps2=reader.get(
            motion, "motion.profile_acceleration_dps2", float, d.profile_acceleration_dps2, 10.0, 50_000.0
        ),
        settle_tolerance_steps=reader.get(
            motion, "motion.settle_tolerance_steps", int, d.settle_tolerance_steps, 0, 100
        ),
        poll_rate_hz=reader.get(motion, "motion.poll_rate_hz", float, d.poll_rate_hz, 1.0, 500.0),
        joints=joints,
    )


@dataclass
class _Reader:
    source: str

    def table(self, data: dict, key: str, prefix: str = "") -> dict:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise InputError(f"{self.source}: [{prefix}{key}] must be a table, got {value!r}")
        return value

    def no_extra(self, data: dict, prefix: str, known: set[str]) -> None:
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{self.source}: unknown key {prefix}{unknown[0]} (known: {', '.join(sorted(known))})")

    def get(self, data: dict, key: str, kind: type, default, lo: float | None = None, hi: float | None = None):
        name = key.rsplit(".", 1)[-1]
        value = data.get(name, default)
        ok = isinstance(value, kind) and not isinstance(value, bool)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            raise InputError(f"{self.source}: {key} = {value!r} must be {kind.__name__}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise InputError(f"{self.source}: {key} = {value!r} is outside [{lo}, {hi}]")
        return value
