"""The ``[rig]`` table of the truth file: how the simulated rig really is (the client never reads it).

Schema (TOML; every key optional, the defaults are those of an ideal rig)::

    [rig]
    baud_check = true                # answer only if the port's speed equals the servo's Baud Rate(8)
    wire_timing = true               # deliver replies after their wire time: bytes * 10 / baud (simulated s)
    status_drop_probability = 0.0    # chance that a status packet is lost
    status_corrupt_probability = 0.0 # chance that a status packet arrives with a bad CRC
    status_fault_window = []         # [t0, t1] simulated s: the drop/corrupt chances apply only then ([] = always)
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

from mavcal.errors import brief
from mavcal.tomlfile import Table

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
    def from_dict(cls, t: Table) -> JointTruth:
        """One joint's table ``rig.<name>``; InputError naming the bad key or value."""
        t.only(*(f.name for f in fields(cls)))
        name = t.path.rsplit(".", 1)[-1]

        def num(key: str, lo: float | None = None, hi: float | None = None) -> float:
            return t.get(key, float, 0.0, lo=lo, hi=hi)

        errs = t.data.get("axis_error_rad", [0.0, 0.0])
        if not isinstance(errs, list | tuple) or len(errs) != 2:
            raise t.fail(f"{t.name('axis_error_rad')} must be a list of two angles in rad, got {errs!r}")
        return cls(
            id=t.get("id", int, DEFAULT_IDS[name], lo=0, hi=252),
            offset_steps=num("offset_steps", -4096.0, 4096.0),
            direction=t.get("direction", int, 1, choices=(1, -1)),
            backlash_deg=num("backlash_deg", 0.0, 10.0),
            encoder_nonlinearity_deg=num("encoder_nonlinearity_deg", 0.0, 5.0),
            encoder_nonlinearity_phase_rad=num("encoder_nonlinearity_phase_rad"),
            axis_error_rad=[
                Table({"axis_error_rad": e}, t.source, t.path).get("axis_error_rad", float, lo=-0.1, hi=0.1)
                for e in errs
            ],
            initial_deg=num("initial_deg", -360.0, 360.0),
            overload_at_s=num("overload_at_s", 0.0) if "overload_at_s" in t else None,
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
    status_fault_window: list[float] = field(default_factory=list)
    fault_seed: int = 0

    @property
    def joints(self) -> tuple[JointTruth, JointTruth, JointTruth]:
        """(roll, pitch, yaw)."""
        return (self.roll, self.pitch, self.yaw)

    @classmethod
    def from_dict(cls, d: dict) -> RigTruth:
        """The [rig] table; InputError naming the bad key or value."""
        t = Table(d, "truth", "rig")
        t.only(*(f.name for f in fields(cls)))
        truth = cls(**{name: JointTruth.from_dict(t.table(name)) for name in JOINT_NAMES})
        for name in ("baud_check", "wire_timing"):
            setattr(truth, name, t.get(name, bool, True))
        for name in ("status_drop_probability", "status_corrupt_probability"):
            setattr(truth, name, t.get(name, float, 0.0, lo=0.0, hi=1.0))
        if truth.status_drop_probability + truth.status_corrupt_probability > 1.0:
            raise t.fail("rig.status_drop_probability + rig.status_corrupt_probability must not exceed 1")
        window = t.data.get("status_fault_window", [])
        if not isinstance(window, list) or len(window) not in (0, 2):
            raise t.fail(f"rig.status_fault_window must be [t0, t1] in simulated seconds, got {brief(window)}")
        key = "status_fault_window"
        truth.status_fault_window = [Table({key: v}, t.source, t.path).get(key, float, lo=0.0) for v in window]
        if window and truth.status_fault_window[1] < truth.status_fault_window[0]:
            raise t.fail(f"rig.status_fault_window must have t1 >= t0, got {brief(window)}")
        truth.fault_seed = t.get("fault_seed", int, 0, lo=0, hi=2**63 - 1)
        ids = [j.id for j in truth.joints]
        if len(set(ids)) != 3:
            raise t.fail(f"rig.roll/pitch/yaw ids must differ, got {ids}")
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
            status_fault_window=self.status_fault_window,
            fault_seed=self.fault_seed,
        )
        return d
