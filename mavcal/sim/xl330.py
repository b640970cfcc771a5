"""One Dynamixel XL330-M288-T: its control table, its own motion profile, its encoder and its faults.

Control table, units and rules from the ROBOTIS e-manual (docs/en/dxl/x/xl330-m288.md):
EEPROM items (address < 64) refuse writes while Torque Enable(64) is 1 (Access Error); a write that
covers part of an item is a Data Length Error; a value outside an item's fixed range is a Data Range
Error and outside a limit set by another item (position, velocity, PWM, current limits) a Data Limit
Error. Hardware errors listed in Shutdown(63) switch the torque off until REBOOT.

Motion (position and extended position modes, velocity mode): the servo's own profile, a pure
function of simulated time from the moment the goal was written, so a sped-up clock stays exact.
Velocity-based profile (Drive Mode bit 2 = 0): top speed Profile Velocity(112) x 0.229 rpm, acceleration
Profile Acceleration(108) x 214.577 rev/min^2, so the acceleration time is t1 = 64 * PV / PA ms;
time-based profile (bit 2 = 1): PA is t1 and PV the whole move in ms. PV = 0 moves at the top speed
(a step) and PA = 0 is an infinite acceleration (rectangular). Speed is capped by Velocity Limit(44)
and the no-load speed of 103 rpm at 5 V. A new goal starts from the present position and velocity.
The controller is ideal: the encoder follows the profile; the encoder reading is quantised to the
nearest of 4096 steps per turn.

Physics behind the encoder (from the truth): the encoder reads ``e = s + A sin(2 pi s / 4096 + phase)``
of the shaft angle ``s`` (a once-per-turn nonlinearity), and the horn that carries the next ring
follows the shaft through a gear play of ``backlash`` steps (it stays put until the shaft has taken up
the play). :meth:`XL330.horn` gives that true horn angle and rate, in encoder steps.

Not emulated: Drive Mode bit 0 (reverse, refused as a range error), indirect addressing, PWM and
current control (the horn holds still), the reboot's boot time (it answers at once).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

from mavcal.sim.dxl_protocol import ErrorCode

MODEL_NUMBER = 1200
FIRMWARE_VERSION = 52
STEPS_PER_REV = 4096
RPM_UNIT = 0.229  #: rev/min per unit of velocity items
ACCEL_UNIT = 214.577  #: rev/min^2 per unit of Profile Acceleration (velocity-based profile)
NO_LOAD_RPM = 103.0  #: XL330-M288-T at 5.0 V
BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000}

OVERLOAD = 0x20  #: Hardware Error Status bit 5
PAST_MOTIONS = 256  #: replaced motions kept for late questions about the past (a plan's last minutes)

MODE_CURRENT, MODE_VELOCITY, MODE_POSITION, MODE_EXTENDED, MODE_CURRENT_POSITION, MODE_PWM = 0, 1, 3, 4, 5, 16
_POSITION_MODES = (MODE_POSITION, MODE_EXTENDED, MODE_CURRENT_POSITION)
_EXTENDED_RANGE = 1_048_575

# Moving Status(123) bits
IN_POSITION, PROFILE_ONGOING = 0x01, 0x02
PROFILE_TRAPEZOIDAL, PROFILE_TRIANGULAR, PROFILE_RECTANGULAR, PROFILE_STEP = 0x30, 0x20, 0x10, 0x00


@dataclass(frozen=True)
class Item:
    """One control-table item. ``lo``/``hi`` is the fixed range; read-only items have ``writable=False``."""

    name: str
    addr: int
    size: int
    default: int = 0
    writable: bool = True
    lo: int = 0
    hi: int = 0
    signed: bool = False

    @property
    def eeprom(self) -> bool:
        return self.addr < 64


def _ro(name: str, addr: int, size: int, default: int = 0, signed: bool = False) -> Item:
    return Item(name, addr, size, default, False, signed=signed)


CONTROL_TABLE = (
    _ro("model_number", 0, 2, MODEL_NUMBER),
    _ro("model_information", 2, 4),
    _ro("firmware_version", 6, 1, FIRMWARE_VERSION),
    Item("id", 7, 1, 1, lo=0, hi=252),
    Item("baud_rate", 8, 1, 1, lo=0, hi=6),
    Item("return_delay_time", 9, 1, 250, lo=0, hi=254),
    Item("drive_mode", 10, 1, 0, lo=0, hi=255),
    Item("operating_mode", 11, 1, MODE_POSITION, lo=0, hi=16),
    Item("secondary_id", 12, 1, 255, lo=0, hi=255),
    Item("protocol_type", 13, 1, 2, lo=2, hi=2),
    Item("homing_offset", 20, 4, 0, lo=-1_044_479, hi=1_044_479, signed=True),
    Item("moving_threshold", 24, 4, 10, lo=0, hi=1023),
    Item("temperature_limit", 31, 1, 70, lo=0, hi=100),
    Item("max_voltage_limit", 32, 2, 70, lo=31, hi=70),
    Item("min_voltage_limit", 34, 2, 35, lo=31, hi=70),
    Item("pwm_limit", 36, 2, 885, lo=0, hi=885),
    Item("current_limit", 38, 2, 1750, lo=0, hi=1750),
    Item("velocity_limit", 44, 4, 445, lo=0, hi=2047),
    Item("max_position_limit", 48, 4, 4095, lo=0, hi=4095),
    Item("min_position_limit", 52, 4, 0, lo=0, hi=4095),
    Item("startup_configuration", 60, 1, 0, lo=0, hi=3),
    Item("pwm_slope", 62, 1, 140, lo=1, hi=255),
    Item("shutdown", 63, 1, 0x35, lo=0, hi=255),
    Item("torque_enable", 64, 1, 0, lo=0, hi=1),
    Item("led", 65, 1, 0, lo=0, hi=1),
    Item("status_return_level", 68, 1, 2, lo=0, hi=2),
    _ro("registered_instruction", 69, 1),
    _ro("hardware_error_status", 70, 1),
    Item("velocity_i_gain", 76, 2, 1600, lo=0, hi=16383),
    Item("velocity_p_gain", 78, 2, 180, lo=0, hi=16383),
    Item("position_d_gain", 80, 2, 0, lo=0, hi=16383),
    Item("position_i_gain", 82, 2, 0, lo=0, hi=16383),
    Item("position_p_gain", 84, 2, 400, lo=0, hi=16383),
    Item("feedforward_2nd_gain", 88, 2, 0, lo=0, hi=16383),
    Item("feedforward_1st_gain", 90, 2, 0, lo=0, hi=16383),
    Item("bus_watchdog", 98, 1, 0, lo=0, hi=127, signed=True),
    Item("goal_pwm", 100, 2, 885, lo=-885, hi=885, signed=True),
    Item("goal_current", 102, 2, 1750, lo=-1750, hi=1750, signed=True),
    Item("goal_velocity", 104, 4, 0, lo=-2047, hi=2047, signed=True),
    Item("profile_acceleration", 108, 4, 0, lo=0, hi=32767),
    Item("profile_velocity", 112, 4, 0, lo=0, hi=32767),
    Item("goal_position", 116, 4, 0, lo=-_EXTENDED_RANGE, hi=_EXTENDED_RANGE, signed=True),
    _ro("realtime_tick", 120, 2),
    _ro("moving", 122, 1),
    _ro("moving_status", 123, 1),
    _ro("present_pwm", 124, 2, signed=True),
    _ro("present_current", 126, 2, signed=True),
    _ro("present_velocity", 128, 4, signed=True),
    _ro("present_position", 132, 4, signed=True),
    _ro("velocity_trajectory", 136, 4, signed=True),
    _ro("position_trajectory", 140, 4, signed=True),
    _ro("present_input_voltage", 144, 2, 50),
    _ro("present_temperature", 146, 1, 30),
    _ro("backup_ready", 147, 1),
)
ITEMS = {item.name: item for item in CONTROL_TABLE}
TABLE_SIZE = 148
_BY_ADDR = {item.addr: item for item in CONTROL_TABLE}
_DYNAMIC_START = ITEMS["realtime_tick"].addr
_MODE_RESETS = ("profile_acceleration", "profile_velocity", "velocity_i_gain", "velocity_p_gain") + tuple(
    n for n in ITEMS if n.startswith(("position_", "feedforward_")) and n.endswith("gain")
)


def rpm_to_steps(rpm: float) -> float:
    """rev/min -> encoder steps per second."""
    return rpm * STEPS_PER_REV / 60.0


# --------------------------------------------------------------------------- motion profile


@dataclass(frozen=True)
class Segment:
    """Constant acceleration from ``t0`` for ``dt`` seconds (``dt`` may be inf), in steps and seconds."""

    t0: float
    p0: float
    v0: float
    a: float
    dt: float

    def at(self, t: float) -> tuple[float, float]:
        tau = min(max(t - self.t0, 0.0), self.dt)
        if self.a == 0.0:
            return self.p0 + self.v0 * tau, self.v0
        return self.p0 + self.v0 * tau + 0.5 * self.a * tau * tau, self.v0 + self.a * tau

    @property
    def end(self) -> float:
        return self.t0 + self.dt


@dataclass(frozen=True)
class Motion:
    """A planned trajectory: monotonic segments, then (for position moves) a hold at ``target``."""

    segments: tuple[Segment, ...]
    target: float | None  #: the goal in steps (None in velocity mode)
    kind: int = PROFILE_STEP  #: Moving Status profile bits

    @classmethod
    def hold(cls, t: float, p: float) -> Motion:
        return cls((Segment(t, p, 0.0, 0.0, math.inf),), p)

    @property
    def start(self) -> float:
        return self.segments[0].t0

    @property
    def end(self) -> float:
        """When the profile is done: at rest on the target, or at the end of a velocity-mode ramp."""
        return self.segments[-1].t0

    def at(self, t: float) -> tuple[float, float]:
        """Encoder position (steps) and velocity (steps/s) at simulated time ``t``."""
        for seg in self.segments:
            if t < seg.end:
                return seg.at(t)
        return self.segments[-1].at(t)


def plan_move(t0: float, p0: float, v0: float, target: float, v_max: float, a_max: float) -> list[Segment]:
    """Trapezoidal move from (p0, v0) to rest at ``target``; ``a_max`` may be inf (rectangular).

    If the present velocity points away or cannot stop in time, it first brakes to rest, then moves.
    Every segment keeps one velocity sign, which the gear-play model relies on.
    """
    segs: list[Segment] = []
    t, p, v = t0, p0, v0
    d = target - p
    if v != 0.0 and (math.copysign(1.0, v) != math.copysign(1.0, d) or v * v / (2 * a_max) > abs(d)):
        t_stop = abs(v) / a_max
        seg = Segment(t, p, v, -math.copysign(a_max, v), t_stop)
        if t_stop > 0.0:
            segs.append(seg)
            t, p = seg.end, seg.at(seg.end)[0]
        v = 0.0
        d = target - p
    if d == 0.0:
        return segs + [Segment(t, target, 0.0, 0.0, math.inf)]
    s = math.copysign(1.0, d)
    dist, u0 = abs(d), abs(v)
    vp = v_max if u0 > v_max else min(v_max, math.sqrt(a_max * dist + u0 * u0 / 2))
    t1 = abs(vp - u0) / a_max
    d1 = abs(vp * vp - u0 * u0) / (2 * a_max)
    t3 = vp / a_max
    d3 = vp * vp / (2 * a_max)
    t2 = max(dist - d1 - d3, 0.0) / vp
    a1 = a_max if vp >= u0 else -a_max
    for speed, acc, dt in ((s * u0, s * a1, t1), (s * vp, 0.0, t2), (s * vp, -s * a_max, t3)):
        if dt > 0.0:
            seg = Segment(t, p, speed, acc, dt)
            segs.append(seg)
            t, p = seg.end, seg.at(seg.end)[0]
    return segs + [Segment(t, target, 0.0, 0.0, math.inf)]


def plan_velocity(t0: float, p0: float, v0: float, v_goal: float, a_max: float) -> list[Segment]:
    """Velocity mode: ramp from v0 to ``v_goal`` (through rest if the sign changes), then run on."""
    segs: list[Segment] = []
    t, p, v = t0, p0, v0
    if v != 0.0 and v_goal != 0.0 and math.copysign(1.0, v) != math.copysign(1.0, v_goal):
        legs = ((0.0, abs(v) / a_max), (v_goal, abs(v_goal) / a_max))
    else:
        legs = ((v_goal, abs(v_goal - v) / a_max),)
    for v_end, dt in legs:
        if dt > 0.0:
            seg = Segment(t, p, v, math.copysign(a_max, v_end - v), dt)
            segs.append(seg)
            t, p = seg.end, seg.at(seg.end)[0]
        v = v_end
    return segs + [Segment(t, p, v_goal, 0.0, math.inf)]


# --------------------------------------------------------------------------- the servo


@dataclass(frozen=True)
class ServoPhysics:
    """What lies behind the encoder of one servo (from the truth file), in encoder steps."""

    initial_steps: float = 2048.0  #: shaft angle at power-on
    nonlinearity_steps: float = 0.0  #: amplitude A of the once-per-turn encoder error
    nonlinearity_phase: float = 0.0  #: its phase (rad)
    backlash_steps: float = 0.0  #: total gear play between shaft and horn
    overload_at: float | None = None  #: simulated time of an overload hardware error


class XL330:
    """One servo. All methods take the simulated time ``t`` and are thread-safe."""

    def __init__(self, dxl_id: int, physics: ServoPhysics | None = None, t: float = 0.0) -> None:
        self.physics = physics or ServoPhysics()
        self._lock = threading.RLock()
        self._mem = bytearray(TABLE_SIZE)
        for item in CONTROL_TABLE:
            self._store(item, item.default)
        self._store(ITEMS["id"], dxl_id)
        self._overload_fired = False
        self._registered: tuple[int, bytes] | None = None
        self._boot = t
        encoder = self._encoder_of(self.physics.initial_steps)
        self._motion = Motion.hold(t, encoder)
        self._play = (t, self.physics.initial_steps)  # (time, horn angle) at the start of the motion
        #: the motions replaced since, with their plays, oldest first: see :meth:`horn`
        self._past: deque[tuple[tuple[float, float], Motion]] = deque(maxlen=PAST_MOTIONS)
        self._store(ITEMS["goal_position"], round(encoder))

    # -- registers
    def _store(self, item: Item, value: int) -> None:
        self._mem[item.addr : item.addr + item.size] = value.to_bytes(item.size, "little", signed=item.signed)

    def get(self, name: str) -> int:
        item = ITEMS[name]
        return int.from_bytes(self._mem[item.addr : item.addr + item.size], "little", signed=item.signed)

    @property
    def dxl_id(self) -> int:
        return self.get("id")

    @property
    def baud(self) -> int:
        return BAUD_RATES[self.get("baud_rate")]

    @property
    def status_return_level(self) -> int:
        return self.get("status_return_level")

    @property
    def return_delay_s(self) -> float:
        return self.get("return_delay_time") * 2e-6

    @property
    def alert(self) -> bool:
        return self.get("hardware_error_status") != 0

    # -- encoder and horn physics
    def _encoder_of(self, shaft: float) -> float:
        ph = self.physics
        return shaft + ph.nonlinearity_steps * math.sin(2 * math.pi * shaft / STEPS_PER_REV + ph.nonlinearity_phase)

    def _shaft_of(self, encoder: float) -> tuple[float, float]:
        """Shaft angle for an encoder reading (fixed point, A << 1 turn) and d(shaft)/d(encoder)."""
        ph = self.physics
        k = 2 * math.pi / STEPS_PER_REV
        shaft = encoder
        for _ in range(4):
            shaft = encoder - ph.nonlinearity_steps * math.sin(k * shaft + ph.nonlinearity_phase)
        gain = 1.0 / (1.0 + ph.nonlinearity_steps * k * math.cos(k * shaft + ph.nonlinearity_phase))
        return shaft, gain

    def _horn_at(self, t: float) -> tuple[float, float]:
        play, motion = self._in_force(t)
        enc, vel = motion.at(t)
        shaft, gain = self._shaft_of(enc)
        half = self.physics.backlash_steps / 2
        if half == 0.0:
            return shaft, vel * gain
        t_anchor, horn = play
        for seg in motion.segments:  # the shaft is monotonic within a segment: clamp at its ends
            if seg.end >= t:
                break
            if seg.end > t_anchor:
                end_shaft = self._shaft_of(seg.at(seg.end)[0])[0]
                horn = min(max(horn, end_shaft - half), end_shaft + half)
        horn = min(max(horn, shaft - half), shaft + half)
        pushing = (vel > 0 and horn <= shaft - half + 1e-9) or (vel < 0 and horn >= shaft + half - 1e-9)
        return horn, vel * gain if pushing else 0.0

    @property
    def motion(self) -> Motion:
        """The trajectory in force (immutable: a new goal replaces it rather than changing it)."""
        with self._lock:
            return self._motion

    def horn(self, t: float) -> tuple[float, float]:
        """True horn angle (steps, continuous) and rate (steps/s): what the next ring really does.

        ``t`` may lie before the latest goal: the FC's loop computes its samples in batches, and on a starved
        host a batch can cover a whole move whose return goal the bus has already taken (it saw the plate
        jump to the end pose, while the encoders reported the move)."""
        with self._lock:
            self._apply_faults(t)
            return self._horn_at(t)

    def _in_force(self, t: float) -> tuple[tuple[float, float], Motion]:
        """The play anchor and motion that drove the horn at ``t``."""
        if t >= self._play[0] or not self._past:
            return self._play, self._motion
        for play, motion in reversed(self._past):
            if t >= play[0]:
                return play, motion
        return self._past[0]

    def _replace_motion(self, t: float, motion: Motion) -> None:
        play = (t, self._horn_at(t)[0])
        while self._play[0] > t and self._past:  # an overload found late: the goals after it never happened
            self._play, self._motion = self._past.pop()
        self._past.append((self._play, self._motion))
        self._play, self._motion = play, motion

    def _hold_here(self, t: float) -> None:
        self._replace_motion(t, Motion.hold(t, self._motion.at(t)[0]))

    def _unwrap_to_single_turn(self, t: float) -> None:
        """Present Position back into one turn (mode change, torque on in position mode, reboot)."""
        enc = self._motion.at(t)[0]
        turns = math.floor(enc / STEPS_PER_REV)
        if turns:
            shift = turns * STEPS_PER_REV
            horn = self._horn_at(t)[0] - shift
            self._replace_motion(t, Motion.hold(t, enc - shift))
            self._play = (t, horn)

    def _apply_faults(self, t: float) -> None:
        at = self.physics.overload_at
        if at is None or self._overload_fired or t < at:
            return
        self._overload_fired = True
        if self.get("shutdown") & OVERLOAD:
            self._store(ITEMS["hardware_error_status"], self.get("hardware_error_status") | OVERLOAD)
            self._hold_here(at)
            self._store(ITEMS["torque_enable"], 0)

    # -- motion planning from the registers
    def _v_cap(self) -> float:
        return rpm_to_steps(min(NO_LOAD_RPM, self.get("velocity_limit") * RPM_UNIT))

    def _start_position_move(self, t: float) -> None:
        goal = self.get("goal_position") - self.get("homing_offset")
        p0, v0 = self._motion.at(t)
        pv, pa = self.get("profile_velocity"), self.get("profile_acceleration")
        cap = self._v_cap()
        if self.get("drive_mode") & 0x04:  # time-based: PA = acceleration time, PV = whole move, in ms
            t_total, t_acc = pv / 1000.0, min(pa, pv // 2) / 1000.0
            if pv == 0:
                v_max, a_max, kind = cap, math.inf, PROFILE_STEP
            else:
                v_max = min(abs(goal - p0) / (t_total - t_acc), cap) or cap
                a_max = v_max / t_acc if t_acc > 0 else math.inf
                kind = PROFILE_TRAPEZOIDAL if t_acc > 0 else PROFILE_RECTANGULAR
        else:
            v_max = min(rpm_to_steps(pv * RPM_UNIT), cap) if pv else cap
            a_max = rpm_to_steps(pa * ACCEL_UNIT) / 60.0 if pa else math.inf
            kind = PROFILE_STEP if pv == 0 else PROFILE_RECTANGULAR if pa == 0 else PROFILE_TRAPEZOIDAL
        segs = plan_move(t, p0, v0, float(goal), v_max, a_max)
        if kind == PROFILE_TRAPEZOIDAL and not any(s.a == 0.0 and s.dt < math.inf for s in segs):
            kind = PROFILE_TRIANGULAR
        self._replace_motion(t, Motion(tuple(segs), float(goal), kind))

    def _start_velocity(self, t: float) -> None:
        p0, v0 = self._motion.at(t)
        pa = self.get("profile_acceleration")
        a_max = rpm_to_steps(pa * ACCEL_UNIT) / 60.0 if pa else math.inf
        v_goal = rpm_to_steps(self.get("goal_velocity") * RPM_UNIT)
        kind = PROFILE_TRAPEZOIDAL if pa else PROFILE_STEP
        self._replace_motion(t, Motion(tuple(plan_velocity(t, p0, v0, v_goal, a_max)), None, kind))

    # -- instructions
    def ping(self, t: float) -> bytes:
        with self._lock:
            self._apply_faults(t)
            return MODEL_NUMBER.to_bytes(2, "little") + bytes([FIRMWARE_VERSION])

    def read(self, addr: int, length: int, t: float) -> tuple[ErrorCode, bytes]:
        with self._lock:
            self._apply_faults(t)
            if length == 0 or addr + length > TABLE_SIZE:
                return ErrorCode.ACCESS, b""
            if addr + length > _DYNAMIC_START:
                self._refresh_present(t)
            return ErrorCode.NONE, bytes(self._mem[addr : addr + length])

    def _refresh_present(self, t: float) -> None:
        enc, vel = self._motion.at(t)
        offset = self.get("homing_offset")
        motion = self._motion
        torque = self.get("torque_enable")
        ongoing = t < motion.end and torque == 1
        present = round(enc) + offset
        status = motion.kind
        if ongoing:
            status |= PROFILE_ONGOING
        if motion.target is not None and not ongoing and abs(motion.target + offset - present) <= 1:
            status |= IN_POSITION
        vel_units = int(vel * 60.0 / STEPS_PER_REV / RPM_UNIT)
        moving = ongoing or abs(vel_units) > self.get("moving_threshold")
        values = {
            "realtime_tick": int((t - self._boot) * 1000.0) % 32768,
            "moving": int(moving),
            "moving_status": status,
            "present_pwm": (40 if moving else 8) * torque,
            "present_current": (60 if moving else 15) * torque,
            "present_velocity": vel_units,
            "present_position": present,
            "velocity_trajectory": vel_units if ongoing else 0,
            "position_trajectory": present,
        }
        for name, value in values.items():
            self._store(ITEMS[name], value)

    def _check_write(self, addr: int, data: bytes) -> tuple[ErrorCode, list[tuple[Item, int]]]:
        end = addr + len(data)
        touched = [it for it in CONTROL_TABLE if it.addr < end and it.addr + it.size > addr]
        if not touched:
            return ErrorCode.ACCESS, []
        if any(it.addr < addr or it.addr + it.size > end for it in touched):
            return ErrorCode.DATA_LENGTH, []
        torque_on = self.get("torque_enable") == 1
        if any(not it.writable or (it.eeprom and torque_on) for it in touched):
            return ErrorCode.ACCESS, []
        values = []
        for it in touched:
            raw = data[it.addr - addr : it.addr - addr + it.size]
            value = int.from_bytes(raw, "little", signed=it.signed)
            if not it.lo <= value <= it.hi or (it.name == "drive_mode" and value & ~0x04):
                return ErrorCode.DATA_RANGE, []
            if it.name == "operating_mode" and value not in (0, 1, 3, 4, 5, 16):
                return ErrorCode.DATA_RANGE, []
            values.append((it, value))
        for it, value in values:
            if not self._within_limits(it.name, value, dict((i.name, v) for i, v in values)):
                return ErrorCode.DATA_LIMIT, []
        return ErrorCode.NONE, values

    def _within_limits(self, name: str, value: int, new: dict[str, int]) -> bool:
        def lim(key: str) -> int:
            return new.get(key, self.get(key))

        if name == "goal_position" and lim("operating_mode") == MODE_POSITION:
            return lim("min_position_limit") <= value <= lim("max_position_limit")
        limit_of = {"goal_velocity": "velocity_limit", "goal_pwm": "pwm_limit", "goal_current": "current_limit"}
        if name in limit_of:
            return abs(value) <= lim(limit_of[name])
        return True

    def write(self, addr: int, data: bytes, t: float) -> ErrorCode:
        with self._lock:
            self._apply_faults(t)
            error, values = self._check_write(addr, data)
            if error:
                return error
            for item, value in values:
                self._apply(item, value, t)
            return ErrorCode.NONE

    def _apply(self, item: Item, value: int, t: float) -> None:
        old = self.get(item.name)
        name = item.name
        if name == "torque_enable" and value == 1 and self.alert:
            return  # after a shutdown only REBOOT brings the torque back
        self._store(item, value)
        mode = self.get("operating_mode")
        if name == "operating_mode" and value != old:
            for reset in _MODE_RESETS:
                self._store(ITEMS[reset], ITEMS[reset].default)
            if value == MODE_POSITION:
                self._unwrap_to_single_turn(t)
        elif name == "torque_enable" and value != old:
            self._hold_here(t)
            if value == 1:
                if mode == MODE_POSITION:
                    self._unwrap_to_single_turn(t)
                enc = self._motion.at(t)[0]
                self._store(ITEMS["goal_position"], round(enc) + self.get("homing_offset"))
                if mode == MODE_VELOCITY:
                    self._start_velocity(t)
        elif self.get("torque_enable") == 1:
            if name == "goal_position" and mode in _POSITION_MODES:
                self._start_position_move(t)
            elif name == "goal_velocity" and mode == MODE_VELOCITY:
                self._start_velocity(t)

    def reg_write(self, addr: int, data: bytes, t: float) -> ErrorCode:
        with self._lock:
            self._apply_faults(t)
            error, _ = self._check_write(addr, data)
            if error:
                return error
            self._registered = (addr, bytes(data))
            self._store(ITEMS["registered_instruction"], 1)
            return ErrorCode.NONE

    def action(self, t: float) -> ErrorCode:
        with self._lock:
            if self._registered is None:
                return ErrorCode.INSTRUCTION
            addr, data = self._registered
            self._registered = None
            self._store(ITEMS["registered_instruction"], 0)
            return self.write(addr, data, t)

    def reboot(self, t: float) -> None:
        """Clear hardware errors and reset the RAM area; EEPROM items and the shaft stay where they are."""
        with self._lock:
            self._apply_faults(t)
            self._hold_here(t)
            for item in CONTROL_TABLE:
                if not item.eeprom and item.name not in ("present_input_voltage", "present_temperature"):
                    self._store(item, item.default)
            self._registered = None
            self._boot = t
            if self.get("operating_mode") == MODE_POSITION:
                self._unwrap_to_single_turn(t)
            self._store(ITEMS["goal_position"], round(self._motion.at(t)[0]) + self.get("homing_offset"))

    def factory_reset(self, option: int, t: float) -> ErrorCode:
        """0xFF resets everything, 0x01 all but the ID, 0x02 all but the ID and the baud rate."""
        with self._lock:
            if option not in (0x01, 0x02, 0xFF):
                return ErrorCode.DATA_RANGE
            keep = {0x01: ("id",), 0x02: ("id", "baud_rate"), 0xFF: ()}[option]
            kept = {name: self.get(name) for name in keep}
            for item in CONTROL_TABLE:
                if item.eeprom and item.writable:
                    self._store(item, kept.get(item.name, item.default))
            self.reboot(t)
            return ErrorCode.NONE

    def clear_multi_turn(self, t: float) -> ErrorCode:
        """CLEAR: back to one revolution; refused (Result Fail) while moving."""
        with self._lock:
            self._apply_faults(t)
            if self._motion.at(t)[1] != 0.0:
                return ErrorCode.RESULT_FAIL
            self._unwrap_to_single_turn(t)
            return ErrorCode.NONE
