"""Motion plans as data: a plan is a list of segments the rig runs one after the other.

Segments
  StaticPose(euler, samples)      go to a pose (roll, pitch, yaw rad) and hold it for ``samples`` FC samples
  Rotation(axis, rate_dps, angle_deg)  turn one joint by ``angle_deg`` (sign = direction) at ``rate_dps``
  Sweep(poses, rate_dps)          move continuously through poses, the joint that moves most at ``rate_dps``

Plan file (TOML) that users write; angles in degrees, one ``[[segments]]`` table per segment::

    name = "my-plan"

    [[segments]]
    type = "static"
    euler_deg = [0.0, 0.0, 0.0]    # roll, pitch, yaw
    samples = 200                  # FC samples to hold, counted once the servos stand still

    [[segments]]
    type = "rotation"
    axis = "yaw"                   # the joint: roll | pitch | yaw
    rate_dps = 30.0
    angle_deg = -360.0

    [[segments]]
    type = "sweep"
    rate_dps = 20.0
    poses_deg = [[0, 0, 0], [90, 30, 0], [180, 0, 90]]

Named plans: ``paper`` (section III of the paper as written), ``fast`` (ours, the fewest segments that
keep every parameter observable), ``fast-hold`` (``fast`` opening with a 2 min still hold at level: the
report's Allan deviation, noise densities and bias instability), ``precise`` (``fast``'s moves with 4 s holds:
the still poses' noise-limited sigmas halve, for noisy boards), ``verify`` (the paper's section IV
maneuvers, twice). Any plan file gets the same from a long static segment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from mavcal import tomlfile
from mavcal.errors import InputError, brief
from mavcal.rig.config import AXES, RigConfig
from mavcal.rig.driver import DPS2_PER_ACCELERATION_UNIT, DPS_PER_VELOCITY_UNIT, acceleration_units, velocity_units
from mavcal.rig.kinematics import near_gimbal_lock

#: Fastest joint rate a plan may ask for (the XL330's no-load speed is about 600 deg/s at 5 V).
MAX_RATE_DPS = 600.0
LEVEL = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class StaticPose:
    euler: tuple[float, float, float]  #: (roll, pitch, yaw) rad
    samples: int  #: FC samples to hold once the servos stand still


@dataclass(frozen=True)
class Rotation:
    axis: str  #: joint: "roll", "pitch" or "yaw"
    rate_dps: float  #: joint speed, deg/s (> 0)
    angle_deg: float  #: how far, deg; the sign is the direction


@dataclass(frozen=True)
class Sweep:
    poses: tuple[tuple[float, float, float], ...]  #: (roll, pitch, yaw) rad each
    rate_dps: float  #: speed of the joint that moves most on each leg, deg/s


Segment = StaticPose | Rotation | Sweep


@dataclass(frozen=True)
class Plan:
    name: str
    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        for i, seg in enumerate(self.segments):
            _check_segment(i, seg)


def _check_segment(i: int, seg: Segment) -> None:
    def bad(what: str) -> InputError:
        return InputError(f"plan segment {i} ({type(seg).__name__}): {what}")

    if isinstance(seg, StaticPose):
        if not _is_pose(seg.euler):
            raise bad(f"euler {brief(seg.euler)} must be three finite angles")
        if not isinstance(seg.samples, int) or isinstance(seg.samples, bool) or seg.samples < 1:
            raise bad(f"samples = {brief(seg.samples)} must be a positive integer")
    elif isinstance(seg, Rotation):
        if seg.axis not in AXES:
            raise bad(f"axis {brief(seg.axis)} must be one of {', '.join(AXES)}")
        if not 0 < seg.rate_dps <= MAX_RATE_DPS:
            raise bad(f"rate_dps = {brief(seg.rate_dps)} must be in (0, {MAX_RATE_DPS:g}]")
        if not np.isfinite(seg.angle_deg) or seg.angle_deg == 0:
            raise bad(f"angle_deg = {brief(seg.angle_deg)} must be a non-zero number")
    elif isinstance(seg, Sweep):
        if len(seg.poses) < 2 or not all(_is_pose(p) for p in seg.poses):
            raise bad("poses must be two or more triples of finite angles")
        if not 0 < seg.rate_dps <= MAX_RATE_DPS:
            raise bad(f"rate_dps = {brief(seg.rate_dps)} must be in (0, {MAX_RATE_DPS:g}]")
    else:
        raise bad("unknown segment type")


def _is_pose(p) -> bool:
    try:
        return len(p) == 3 and bool(np.all(np.isfinite(np.asarray(p, dtype=float))))
    except (TypeError, ValueError):
        return False


def _deg(*angles: float) -> tuple[float, float, float]:
    return tuple(float(a) for a in np.deg2rad(angles))


# -- where a plan takes the joints ------------------------------------------------------------------
def joint_targets(plan: Plan, start: np.ndarray | None = None) -> list[list[np.ndarray]]:
    """For each segment, the joint angles (rad) it commands in order, starting from ``start`` (zero)."""
    current = np.zeros(3) if start is None else np.asarray(start, dtype=float)
    out = []
    for seg in plan.segments:
        if isinstance(seg, StaticPose):
            targets = [np.array(seg.euler)]
        elif isinstance(seg, Rotation):
            end = current.copy()
            end[AXES.index(seg.axis)] += np.deg2rad(seg.angle_deg)
            targets = [end]
        else:
            targets = [np.array(p) for p in seg.poses]
        out.append(targets)
        current = targets[-1]
    return out


# -- timing -----------------------------------------------------------------------------------------
def trapezoid_time(distance_deg: float, velocity_dps: float, acceleration_dps2: float) -> float:
    """Seconds a velocity-based profile needs for a move (trapezoid; triangle when v is never reached)."""
    d = abs(distance_deg)
    if d == 0:
        return 0.0
    if d >= velocity_dps**2 / acceleration_dps2:
        return d / velocity_dps + velocity_dps / acceleration_dps2
    return 2.0 * np.sqrt(d / acceleration_dps2)


def servo_velocity(dps: float) -> float:
    """The speed the servo really runs at for a requested deg/s (Profile Velocity is in 0.229 rpm steps)."""
    return velocity_units(dps) * DPS_PER_VELOCITY_UNIT


def servo_acceleration(dps2: float) -> float:
    return acceleration_units(dps2) * DPS2_PER_ACCELERATION_UNIT


def rig_time(plan: Plan, config: RigConfig, imu_rate_hz: float) -> float:
    """Seconds the plan needs on the rig: profile moves (from zero) plus holds at ``imu_rate_hz`` FC samples/s.

    Settling and bus latency are not included; moves between poses run all joints at the configured
    profile velocity and acceleration, as the servos do.
    """
    if imu_rate_hz <= 0:
        raise InputError(f"imu_rate_hz = {brief(imu_rate_hz)} must be positive")
    v = servo_velocity(config.profile_velocity_dps)
    a = servo_acceleration(config.profile_acceleration_dps2)
    total = 0.0
    current = np.zeros(3)
    for seg, targets in zip(plan.segments, joint_targets(plan), strict=True):
        if isinstance(seg, StaticPose):
            total += _move_time(current, targets[0], v, a) + seg.samples / imu_rate_hz
        elif isinstance(seg, Rotation):
            total += trapezoid_time(seg.angle_deg, servo_velocity(seg.rate_dps), a)
        else:
            total += _move_time(current, targets[0], v, a)
            legs = np.diff(np.rad2deg(np.array(targets)), axis=0)
            total += float(np.sum(np.max(np.abs(legs), axis=1))) / seg.rate_dps + seg.rate_dps / a
        current = targets[-1]
    return total


def _move_time(start: np.ndarray, end: np.ndarray, v: float, a: float) -> float:
    return max(trapezoid_time(d, v, a) for d in np.rad2deg(np.asarray(end) - np.asarray(start)))


# -- named plans ------------------------------------------------------------------------------------
#: how far below its first pose a named plan starts each joint, deg
APPROACH_DEG = 3.0


def _approach(pose: tuple[float, float, float]) -> StaticPose:
    """A touch below ``pose`` on every joint, so that the plan's first pose is reached moving up: each joint's
    gear play then rests on a known side from the first sample (a phase that starts where the last one ended
    moves nothing, and its first poses' play would be unknown: half the play off until the joint moves)."""
    return StaticPose(tuple(float(v) for v in np.asarray(pose) - np.deg2rad(APPROACH_DEG)), 1)


def paper_plan(hold_samples: int = 200, sphere_samples: int = 10) -> Plan:
    """Section III as written: 6 static poses, 2 rotations of 2 s per axis (20 and 50 deg/s), the 10 deg sphere."""
    statics = [_deg(0, 0, 0), _deg(180, 0, 0), _deg(90, 0, 0), _deg(-90, 0, 0), _deg(0, 90, 0), _deg(0, -90, 0)]
    segs: list[Segment] = [StaticPose(e, hold_samples) for e in statics]
    for axis in AXES:  # each rotation ends in a still pose: a turn back to the start would integrate to nothing
        at = np.array(AXES) == axis
        segs += [StaticPose(LEVEL, hold_samples // 4), Rotation(axis, 20.0, 40.0)]
        segs += [StaticPose(_deg(*np.where(at, 40.0, 0.0)), hold_samples // 4), Rotation(axis, 50.0, -100.0)]
        segs += [StaticPose(_deg(*np.where(at, -60.0, 0.0)), hold_samples // 4)]
    for k, pitch in enumerate(range(-90, 91, 10)):
        rolls = range(-180, 181, 10) if k % 2 == 0 else range(180, -181, -10)
        segs += [StaticPose(_deg(roll, pitch, 0), sphere_samples) for roll in rolls]
    segs.append(StaticPose(LEVEL, hold_samples // 4))
    return Plan("paper", tuple(segs))


#: FC samples of the fast-hold plan's opening hold: 2 min at the 100 Hz IMU streams
STILL_HOLD_SAMPLES = 12000


#: FC samples per pose of the precise plan: 4 s, and 1 s at the turn ends, at the 100 Hz IMU streams
PRECISE_HOLD_SAMPLES = (400, 100)


def fast_plan(hold_samples: int = 100, still_hold_samples: int = 0, short_samples: int = 50, name: str = "") -> Plan:
    """Ours: 14 static poses (faces and corners of a cube, yaw spread), rotations about each body axis at three
    rates in both directions (a whole turn each way, then a half turn), each ending still. The compass is fitted
    on the still poses (26 over the sphere): a continuous sweep measured worse on the bench (its attitude is
    interpolated between servo polls) and cost 56 s of rig time. ``still_hold_samples`` > 0 opens the plan with a still
    hold at level that long, for the noise (Allan deviation) rather than the fit. ``short_samples`` is the hold
    at each turn's end (enough still samples left after trimming the servos' settling and the low-pass lag)."""
    corner = np.rad2deg(np.arctan(1 / np.sqrt(2)))  # pitch that puts gravity on a cube diagonal
    faces = [(0, 0), (180, 0), (90, 0), (-90, 0), (0, 80), (0, -80)]
    corners = [(r, s * corner) for r in (45, 135, -135, -45) for s in (1, -1)]
    yaws = (0, 90, 180, -90)
    segs: list[Segment] = [_approach(LEVEL)]
    segs += [StaticPose(LEVEL, still_hold_samples)] if still_hold_samples > 0 else []
    segs += [StaticPose(_deg(r, p, yaws[i % 4]), hold_samples) for i, (r, p) in enumerate(faces + corners)]
    # three turns per axis, each back against the last: whole turns both ways, then a half turn. A reversing
    # turn is short of its encoder count by the joint's gear play; with turns of one size that is exactly a
    # scale error (play / 360 deg), with two sizes the gyro's scale and the play part (rig_model.estimate_yaw_play)
    turns = ((90.0, 360.0), (180.0, -360.0), (120.0, 180.0))
    # body x: the roll joint; body z: the yaw joint when level; body y: the yaw joint with the plate on its side
    for start, axis in ((_deg(-180, 0, 0), "roll"), (_deg(0, 0, -180), "yaw"), (_deg(90, 0, -180), "yaw")):
        segs.append(StaticPose(start, short_samples))
        at = np.array(start)
        for rate, angle in turns:  # a still pose after each turn: single-joint motions integrate exactly
            at = at + np.deg2rad(angle) * (np.array(AXES) == axis)
            segs += [Rotation(axis, rate, angle), StaticPose(tuple(float(v) for v in at), short_samples)]
    segs.append(StaticPose(LEVEL, short_samples))
    return Plan(name or ("fast-hold" if still_hold_samples > 0 else "fast"), tuple(segs))


#: FC samples of the verify plan's holds at the 100 Hz IMU streams: each maneuver's (0.6 s, about 0.7 s of
#: still gyro with the servos' settle) and the opening's (2 s). PX4's EKF2 declares the vehicle at rest 1 s after
#: its gyro last read above 0.05 rad/s (EstimatorInterface::checkIfVehicleAtRest) and then fuses the gyro as its
#: own bias. With 1 s holds the flag came on just as the next move began; on PX4 SITL it stayed on 0.55 s into
#: the move in 3 of 335 such holds over 4 runs, the turn was taken as gyro bias, and the yaw-bias correlation put
#: 2-3 deg into the heading, which the compass took a minute to remove (stop 22's CI: 1.38 deg RMS on yaw -30 #2
#: after, a false "worse than before"). Holds clear of that onset measure the calibration, not that hazard.
VERIFY_HOLD_SAMPLES = (60, 200)


def verify_plan(hold_samples: int = VERIFY_HOLD_SAMPLES[0], opening_samples: int = VERIFY_HOLD_SAMPLES[1]) -> Plan:
    """Section IV: from level, roll 15, 30, -30 deg, then pitch, then yaw, each back to level; twice."""
    segs: list[Segment] = [_approach(LEVEL), StaticPose(LEVEL, opening_samples)]
    for _ in range(2):
        for i in range(3):
            for angle in (15.0, 30.0, -30.0):
                pose = [0.0, 0.0, 0.0]
                pose[i] = angle
                segs += [StaticPose(_deg(*pose), hold_samples), StaticPose(LEVEL, hold_samples)]
    return Plan("verify", tuple(segs))


NAMED_PLANS = {
    "paper": paper_plan,
    "fast": fast_plan,
    "fast-hold": lambda: fast_plan(still_hold_samples=STILL_HOLD_SAMPLES),
    "precise": lambda: fast_plan(PRECISE_HOLD_SAMPLES[0], short_samples=PRECISE_HOLD_SAMPLES[1], name="precise"),
    "verify": verify_plan,
}


def resolve(name_or_path: str) -> Plan:
    """A named plan, or a plan file."""
    if name_or_path in NAMED_PLANS:
        return NAMED_PLANS[name_or_path]()
    path = Path(name_or_path)
    if not path.exists():
        named = ", ".join(NAMED_PLANS)
        raise InputError(f"no plan named {brief(name_or_path)} (named plans: {named}) and no such file")
    return load(path)


# -- plan files -------------------------------------------------------------------------------------
def load(path: str | Path) -> Plan:
    return from_dict(tomlfile.load(path, "plan file"), source=f"plan file {path}")


def from_dict(data: dict, source: str = "plan") -> Plan:
    segments = data.get("segments")
    if not isinstance(segments, list) or not segments:
        raise InputError(f"{source}: needs at least one [[segments]] table")
    try:
        return Plan(str(data.get("name", "custom")), tuple(_segment(i, s, source) for i, s in enumerate(segments)))
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from exc


def _segment(i: int, t: dict, source: str) -> Segment:
    kinds = {
        "static": {"euler_deg", "samples"},
        "rotation": {"axis", "rate_dps", "angle_deg"},
        "sweep": {"poses_deg", "rate_dps"},
    }
    kind = t.get("type") if isinstance(t, dict) else None
    if not isinstance(kind, str) or kind not in kinds:
        raise InputError(f"plan segment {i}: type = {brief(kind)} must be one of {', '.join(kinds)}")
    keys = set(t) - {"type"}
    if keys != kinds[kind]:
        missing, extra = sorted(kinds[kind] - keys), sorted(keys - kinds[kind])
        raise InputError(
            f"plan segment {i} ({kind}): " + (f"missing {missing}" if missing else f"unknown keys {extra}")
        )
    try:
        if kind == "static":
            return StaticPose(_pose(t["euler_deg"]), t["samples"])
        if kind == "rotation":
            return Rotation(t["axis"], _number(t["rate_dps"]), _number(t["angle_deg"]))
        return Sweep(tuple(_pose(p) for p in t["poses_deg"]), _number(t["rate_dps"]))
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"plan segment {i} ({kind}): {exc}") from exc


def _number(x) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise TypeError(f"{brief(x)} is not a number")
    return float(x)


def _pose(p) -> tuple[float, float, float]:
    if not isinstance(p, list) or len(p) != 3:
        raise ValueError(f"{brief(p)} is not a [roll, pitch, yaw] triple in degrees")
    return _deg(*(_number(x) for x in p))


def to_dict(plan: Plan) -> dict:
    """The plan as the plan file's TOML tables (plain floats and ints, so JSON can take it too)."""

    def deg(pose) -> list[float]:
        return np.rad2deg(np.asarray(pose, dtype=float)).tolist()

    def seg(s: Segment) -> dict:
        if isinstance(s, StaticPose):
            return {"type": "static", "euler_deg": deg(s.euler), "samples": s.samples}
        if isinstance(s, Rotation):
            return {"type": "rotation", "axis": s.axis, "rate_dps": s.rate_dps, "angle_deg": s.angle_deg}
        return {"type": "sweep", "rate_dps": s.rate_dps, "poses_deg": [deg(p) for p in s.poses]}

    return {"name": plan.name, "segments": [seg(s) for s in plan.segments]}


def save(plan: Plan, path: str | Path) -> None:
    Path(path).write_text(tomli_w.dumps(to_dict(plan)))


def describe(seg: Segment) -> str:
    """One line per segment, for `mavcal plan show`."""
    if isinstance(seg, StaticPose):
        r, p, y = np.rad2deg(seg.euler)
        lock = "  (gimbal lock: roll and yaw turn about one axis)" if near_gimbal_lock(np.array(seg.euler)) else ""
        return f"static  roll {r:7.2f}  pitch {p:7.2f}  yaw {y:7.2f} deg  hold {seg.samples} samples{lock}"
    if isinstance(seg, Rotation):
        real = servo_velocity(seg.rate_dps)  # Profile Velocity comes in 1.374 deg/s steps
        return f"rotate  {seg.axis:5s} by {seg.angle_deg:+8.2f} deg at {seg.rate_dps:g} deg/s (servo runs {real:.2f})"
    return f"sweep   {len(seg.poses)} poses at {seg.rate_dps:g} deg/s"
