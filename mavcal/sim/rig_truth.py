"""The ``[rig]`` table of the truth file: how the simulated rig really is (the client never reads it).

Schema (TOML; every key optional, the defaults are those of an ideal rig)::

    [rig]
    baud_check = true                # answer only if the port's speed equals the servo's Baud Rate(8)
    wire_timing = true               # deliver replies after their wire time: bytes * 10 / baud (host s)
    status_drop_probability = 0.0    # chance that a status packet is lost
    status_corrupt_probability = 0.0 # chance that a status packet arrives with a bad CRC
    fault_seed = 0                   # seed of the drop/corrupt draws

    [rig.roll]                       # likewise [rig.pitch] and [rig.yaw]
    id = 3                           # servo ID: yaw 1 (base), pitch 2 (first ring), roll 3 (plate)
    offset_steps = 0.0               # the true plate-level angle sits at encoder 2048 + offset_steps
    direction = 1                    # +1: joint angle grows with the encoder, -1: against it
    backlash_deg = 0.0               # total gear play between shaft and horn
    encoder_nonlinearity_deg = 0.0   # amplitude of the once-per-turn encoder error
    encoder_nonlinearity_phase_rad = 0.0
    axis_error_rad = [0.0, 0.0]      # tilt of the joint axis off nominal (see below)
    initial_deg = 0.0                # true joint angle at power-on
    overload_at_s = 12.5             # optional: overload hardware error at this simulated time

Joint angle (rad) = direction * (horn - 2048 - offset_steps) * 2 pi / 4096, with ``horn`` the true horn
angle in encoder steps. Axis errors: the nominal axis n of a joint (roll x, pitch y, yaw z) becomes
unit(n + e0 u + e1 w), where (n, u, w) is (x, y, z), (y, z, x) or (z, x, y); the yaw axis is given in
the base (earth) frame, the pitch axis in the yaw ring, the roll axis in the pitch ring.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

JOINT_NAMES = ("roll", "pitch", "yaw")  #: the order of every angle triple in mavcal
DEFAULT_IDS = {"roll": 3, "pitch": 2, "yaw": 1}


@dataclass
class JointTruth:
    id: int
    offset_steps: float = 0.0
    direction: int = 1
    backlash_deg: float = 0.0
    encoder_nonlinearity_deg: float = 0.0
    encoder_nonlinearity_phase_rad: float = 0.0
    axis_error_rad: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_deg: float = 0.0
    overload_at_s: float | None = None

    @classmethod
    def from_dict(cls, name: str, d: dict) -> JointTruth:
        _no_unknown_keys(f"rig.{name}", d, cls)

        def num(key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
            return _num(d.get(key, 0.0), f"rig.{name}.{key}", lo, hi)

        direction = _integer(d.get("direction", 1), f"rig.{name}.direction", -1, 1)
        if direction == 0:
            raise ValueError(f"rig.{name}.direction must be +1 or -1, got 0")
        errs = d.get("axis_error_rad", [0.0, 0.0])
        if not isinstance(errs, list | tuple) or len(errs) != 2:
            raise ValueError(f"rig.{name}.axis_error_rad must be a list of two angles in rad, got {errs!r}")
        return cls(
            id=_integer(d.get("id", DEFAULT_IDS[name]), f"rig.{name}.id", 0, 252),
            offset_steps=num("offset_steps", -4096.0, 4096.0),
            direction=direction,
            backlash_deg=num("backlash_deg", 0.0, 10.0),
            encoder_nonlinearity_deg=num("encoder_nonlinearity_deg", 0.0, 5.0),
            encoder_nonlinearity_phase_rad=num("encoder_nonlinearity_phase_rad"),
            axis_error_rad=[_num(e, f"rig.{name}.axis_error_rad", -0.1, 0.1) for e in errs],
            initial_deg=num("initial_deg", -360.0, 360.0),
            overload_at_s=num("overload_at_s", 0.0) if "overload_at_s" in d else None,
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["overload_at_s"] is None:
            del d["overload_at_s"]
        return d


@dataclass
class RigTruth:
    roll: JointTruth = field(default_factory=lambda: JointTruth(DEFAULT_IDS["roll"]))
    pitch: JointTruth = field(default_factory=lambda: JointTruth(DEFAULT_IDS["pitch"]))
    yaw: JointTruth = field(default_factory=lambda: JointTruth(DEFAULT_IDS["yaw"]))
    baud_check: bool = True
    wire_timing: bool = True
    status_drop_probability: float = 0.0
    status_corrupt_probability: float = 0.0
    fault_seed: int = 0

    @property
    def joints(self) -> tuple[JointTruth, JointTruth, JointTruth]:
        """(roll, pitch, yaw)."""
        return (self.roll, self.pitch, self.yaw)

    @classmethod
    def from_dict(cls, d: dict) -> RigTruth:
        """The [rig] table; raises ValueError naming the bad key or value."""
        if not isinstance(d, dict):
            raise ValueError(f"[rig] must be a table, got {type(d).__name__}")
        _no_unknown_keys("rig", d, cls)
        truth = cls(**{name: JointTruth.from_dict(name, _table(d, name)) for name in JOINT_NAMES})
        for name in ("baud_check", "wire_timing"):
            value = d.get(name, True)
            if not isinstance(value, bool):
                raise ValueError(f"rig.{name} must be true or false, got {value!r}")
            setattr(truth, name, value)
        for name in ("status_drop_probability", "status_corrupt_probability"):
            setattr(truth, name, _num(d.get(name, 0.0), f"rig.{name}", 0.0, 1.0))
        if truth.status_drop_probability + truth.status_corrupt_probability > 1.0:
            raise ValueError("rig.status_drop_probability + rig.status_corrupt_probability must not exceed 1")
        truth.fault_seed = _integer(d.get("fault_seed", 0), "rig.fault_seed", 0, 2**63 - 1)
        ids = [j.id for j in truth.joints]
        if len(set(ids)) != 3:
            raise ValueError(f"rig.roll/pitch/yaw ids must differ, got {ids}")
        return truth

    @classmethod
    def default(cls, rng: np.random.Generator | None) -> RigTruth:
        """A plausible real rig drawn from ``rng``; ``None`` gives the ideal rig (all errors zero)."""
        truth = cls()
        if rng is None:
            return truth
        for j in truth.joints:
            j.offset_steps = round(float(rng.uniform(-4.0, 4.0)), 3)
            j.backlash_deg = round(float(rng.uniform(0.05, 0.1)), 4)
            j.encoder_nonlinearity_deg = round(float(rng.uniform(0.03, 0.07)), 4)
            j.encoder_nonlinearity_phase_rad = round(float(rng.uniform(-math.pi, math.pi)), 4)
            j.axis_error_rad = [round(float(e), 7) for e in rng.normal(0.0, math.radians(0.05), 2)]
        return truth

    def to_dict(self) -> dict:
        """Plain dict (no None) that round-trips through TOML and :meth:`from_dict`."""
        d = {name: getattr(self, name).to_dict() for name in JOINT_NAMES}
        d.update(
            baud_check=self.baud_check,
            wire_timing=self.wire_timing,
            status_drop_probability=self.status_drop_probability,
            status_corrupt_probability=self.status_corrupt_probability,
            fault_seed=self.fault_seed,
        )
        return d


def _no_unknown_keys(where: str, d: dict, cls: type) -> None:
    unknown = sorted(set(d) - {f.name for f in fields(cls)})
    if unknown:
        raise ValueError(f"unknown key(s) in [{where}]: {', '.join(unknown)}")


def _table(d: dict, name: str) -> dict:
    value = d.get(name, {})
    if not isinstance(value, dict):
        raise ValueError(f"rig.{name} must be a table, got {value!r}")
    return value


def _num(value: object, key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{key} must be a number, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{key} = {value} is outside [{lo}, {hi}]")
    return float(value)


def _integer(value: object, key: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{key} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{key} = {value} is outside [{lo}, {hi}]")
    return value
