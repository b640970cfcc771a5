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

    [level]                        # optional: a level reference measured on the plate at the joints' zero
    pitch_deg = 0.12               # the plate's pitch a (digital) level reads there, nose up positive
    sigma_deg = 0.05               # that level's 1-sigma

The calibration estimates the pitch joint's zero itself (mavcal.calib.rig_model); a level reference
tightens it. The roll and yaw zeros are the sensors' mounting and the heading reference: no data see them.

Angles are in degrees in the file (people write it) and radians in :class:`RigConfig`'s helpers.
At 57600 baud one sync-read of the three servos takes about 17 ms on the wire, so polls top out near
50 Hz; for faster polling set the servos' Baud Rate(8) to 1 Mbps (e.g. with Dynamixel Wizard) and
``baud = 1000000`` here (measured: 97 Hz at 1 Mbps, bench/rig_cpu.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import tomli_w

from mavcal import tomlfile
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
    level_pitch_deg: float | None = None  #: measured plate pitch at the joints' zero (None: not measured)
    level_sigma_deg: float = 0.05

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
        } | (
            {"level": {"pitch_deg": self.level_pitch_deg, "sigma_deg": self.level_sigma_deg}}
            if self.level_pitch_deg is not None
            else {}
        )


def load(path: str | Path) -> RigConfig:
    """Read and check a rig config file; anything wrong is an InputError naming the key and value."""
    return from_dict(tomlfile.load(path, "rig config"), source=str(path))


def save(config: RigConfig, path: str | Path) -> None:
    Path(path).write_text(tomli_w.dumps(config.to_toml()))


def from_dict(data: dict, source: str = "rig config") -> RigConfig:
    """Build a RigConfig from parsed TOML, checking every key, type and range."""
    top = tomlfile.Table(data, source)
    top.only("bus", "motion", "joints", "level")
    bus, motion, joints_t, level = top.table("bus"), top.table("motion"), top.table("joints"), top.table("level")
    bus.only("port", "baud")
    motion.only("profile_velocity_dps", "profile_acceleration_dps2", "settle_tolerance_steps", "poll_rate_hz")
    joints_t.only(*AXES)
    level.only("pitch_deg", "sigma_deg")
    d = RigConfig()
    baud = bus.get("baud", int, d.baud)
    if baud not in BAUD_RATES:
        raise InputError(f"{source}: bus.baud = {baud} is not an XL330 baud rate {BAUD_RATES}")
    joints = {}
    for axis in AXES:
        t = joints_t.table(axis)
        t.only("id", "zero", "sign", "min_deg", "max_deg")
        base = d.joints[axis]
        hard = HARD_LIMITS_DEG[axis]
        jc = JointConfig(
            id=t.get("id", int, base.id, lo=0, hi=252),
            zero=t.get("zero", int, base.zero, lo=-1_048_575, hi=1_048_575),
            sign=t.get("sign", int, base.sign),
            min_deg=t.get("min_deg", float, base.min_deg, lo=-hard, hi=hard),
            max_deg=t.get("max_deg", float, base.max_deg, lo=-hard, hi=hard),
        )
        if jc.sign not in (-1, 1):
            raise InputError(f"{source}: {t.name('sign')} = {jc.sign} must be 1 or -1")
        if not jc.min_deg < 0 < jc.max_deg:
            raise InputError(f"{source}: {t.path}.min_deg/max_deg = {jc.min_deg}/{jc.max_deg} must bracket 0")
        joints[axis] = jc
    ids = [joints[a].id for a in AXES]
    if len(set(ids)) != 3:
        raise InputError(f"{source}: joints.*.id = {ids} must be three different IDs")
    return RigConfig(
        port=bus.get("port", str, d.port),
        baud=baud,
        profile_velocity_dps=motion.get("profile_velocity_dps", float, d.profile_velocity_dps, lo=1.0, hi=600.0),
        profile_acceleration_dps2=motion.get(
            "profile_acceleration_dps2", float, d.profile_acceleration_dps2, lo=10.0, hi=50_000.0
        ),
        settle_tolerance_steps=motion.get("settle_tolerance_steps", int, d.settle_tolerance_steps, lo=0, hi=100),
        poll_rate_hz=motion.get("poll_rate_hz", float, d.poll_rate_hz, lo=1.0, hi=500.0),
        joints=joints,
        level_pitch_deg=level.get("pitch_deg", float, None, lo=-10.0, hi=10.0),
        level_sigma_deg=level.get("sigma_deg", float, d.level_sigma_deg, lo=1e-4, hi=5.0),
    )
