"""Run motion plans on the rig, log every servo sample, and keep the rig safe whatever happens.

``Rig`` opens the bus, checks the three servos, configures them and switches the torque on; ``run``
executes a plan segment by segment. A segment starts only when the servos report standing still within
the settle tolerance; a static pose is held for a number of FC samples (``fc_samples()``), or, without an
FC, for the same span of the servos' own Realtime Tick at the nominal IMU rate. The host clock only paces
the polls and bounds a move that never ends; it never decides what was measured.

Safety: a plan outside the joint limits is refused before anything moves. On a servo hardware error,
a lost bus or Ctrl-C the motion is stopped, the plate returned to zero when that is safe (not after a
hardware error), the torque switched off and the failure re-raised as RigError / UserAbort.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable, Iterator

import numpy as np

from mavcal.errors import HardwareError, RigError, UserAbort, ctrl_c_held
from mavcal.rig import kinematics
from mavcal.rig.config import AXES, RigConfig
from mavcal.rig.driver import (
    DPS_PER_VELOCITY_UNIT,
    ServoBus,
    Status,
    acceleration_units,
    velocity_units,
)
from mavcal.rig.plans import Plan, Rotation, StaticPose, Sweep, joint_targets, trapezoid_time
from mavcal.samples import RigLog

#: FC samples per second assumed when no sample counter is given (dwell then runs on the servo clock).
NOMINAL_IMU_RATE_HZ = 100.0
TICK_WRAP_MS = 32768
#: Polls of look-ahead before a sweep leg ends at which the next leg is sent (keeps the motion continuous).
SWEEP_LOOKAHEAD_POLLS = 3.0
#: The span of polls over which the servo clock's pace against the host's is measured (its tick is in ms).
CLOCK_WINDOW_S = 0.5
#: The fastest servo clock (against the host's) the poll pacing follows: the tests run benches at up to 20.
MAX_CLOCK_RATIO = 20.0


class Rig:
    """The gimbal rig as a context manager: ``with Rig(config) as rig: log = rig.run(plan)``."""

    def __init__(self, config: RigConfig, imu_rate_hz: float = NOMINAL_IMU_RATE_HZ, retries: int = 5) -> None:
        self.config = config
        self.imu_rate_hz = imu_rate_hz
        self.bus = ServoBus(config.port, config.baud, {a: config.joints[a].id for a in AXES}, retries=retries)
        self._zero = config.zeros()
        self._sign = config.signs()
        self._lo, self._hi = config.limits_rad()
        self._v_units = velocity_units(config.profile_velocity_dps)
        self._a_units = acceleration_units(config.profile_acceleration_dps2)
        self._goal = np.zeros(3, dtype=np.int64)
        self._torque = False
        self._rows: list[tuple] | None = None
        self._segment = -1
        self._last_tick: int | None = None
        self._servo_ms = 0.0  #: servo clock, ms since open (unwrapped Realtime Tick)
        self._next_poll = 0.0  #: host time of the next paced poll
        self._clock: deque[tuple[float, float]] = deque()  #: (host s, servo ms) of the recent polls
        self._last_status: Status | None = None
        self._progress: Callable[[dict], None] | None = None
        self._plan_len = 0

    # -- life cycle -------------------------------------------------------------------------------
    def __enter__(self) -> Rig:
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(park=not isinstance(exc, HardwareError))

    def open(self) -> None:
        """Open the bus, check the servos, configure them with torque off, hold the present pose, torque on."""
        self.bus.open()
        try:
            self.bus.check()
        except BaseException:
            self.bus.close()
            raise
        try:
            with self._guarded():  # nothing to park yet: the torque goes on last
                self.bus.configure([self._v_units] * 3, [self._a_units] * 3)
                status = self._read()
                self._goal = status.position.astype(np.int64)
                self.bus.write_goals(list(self._goal))
                self.bus.set_torque(True)
                self._torque = True
        except BaseException:
            self.bus.close()
            raise

    def close(self, park: bool = True) -> None:
        """Return to zero (if ``park`` and the servos are healthy), switch the torque off, close the bus."""
        if self._torque:
            self._safe_stop(park=park)
        self.bus.close()

    # -- queries and simple moves -----------------------------------------------------------------
    def present(self) -> np.ndarray:
        """Present joint angles (roll, pitch, yaw) in rad."""
        return self._joints(self._read())

    def move_to(self, euler: np.ndarray) -> np.ndarray:
        """Move the plate to an attitude (roll, pitch, yaw rad) and wait until it stands still there."""
        target = kinematics.joints_from_euler(euler, lock_margin=0.0)
        self._check_limits(target, "move_to")
        with self._guarded():
            self._goto(target)
            return self._wait_still(self._move_seconds(target))

    # -- plans ------------------------------------------------------------------------------------
    def run(
        self,
        plan: Plan,
        fc_samples: Callable[[], int] | None = None,
        on_progress: Callable[[dict], None] | None = None,
        on_abort: Callable[[RigLog], None] | None = None,
    ) -> RigLog:
        """Run ``plan`` and return every servo sample taken meanwhile (see :class:`mavcal.samples.RigLog`).

        A plan cut short (Ctrl-C, a servo fault, the FC lost) hands what was logged until then to ``on_abort``
        before the error goes on: the recording of the phase stays whole, the FC's half and the rig's."""
        with self._guarded():
            start = self.present()
        for i, targets in enumerate(joint_targets(plan, start)):
            for t in targets:
                self._check_limits(t, f"plan {plan.name!r} segment {i} ({type(plan.segments[i]).__name__})")
        self._rows = []
        self._progress = on_progress
        self._plan_len = len(plan.segments)
        try:
            with self._guarded():
                self._segment = -1
                self._wait_still(5.0)
                for i, seg in enumerate(plan.segments):
                    self._run_segment(i, seg, fc_samples)
                self._segment = -1
            return self._riglog()
        except BaseException:
            if on_abort is not None and self._rows:
                on_abort(self._riglog())
            raise
        finally:
            self._rows = None
            self._progress = None

    def _run_segment(self, i: int, seg, fc_samples: Callable[[], int] | None) -> None:
        if isinstance(seg, StaticPose):
            target = np.array(seg.euler)
            self._segment = -1
            self._goto(target)
            self._wait_still(self._move_seconds(target))
            self._segment = i
            self._relabel_last(i)  # the sample that found the pose reached starts the hold
            self._hold(seg.samples, fc_samples)
        elif isinstance(seg, Rotation):
            j = AXES.index(seg.axis)
            target = self._goal_joints()
            target[j] += np.deg2rad(seg.angle_deg)
            velocity = [self._v_units] * 3
            velocity[j] = velocity_units(seg.rate_dps)
            self.bus.write_profiles(velocity, [self._a_units] * 3)
            self._segment = i
            self._goto(target)
            seconds = trapezoid_time(
                seg.angle_deg, velocity[j] * DPS_PER_VELOCITY_UNIT, self.config.profile_acceleration_dps2
            )
            self._wait_still(seconds)
            self.bus.write_profiles([self._v_units] * 3, [self._a_units] * 3)
        elif isinstance(seg, Sweep):
            first = np.array(seg.poses[0])
            self._segment = -1
            self._goto(first)
            self._wait_still(self._move_seconds(first))
            self._segment = i
            self._sweep(seg)
            self.bus.write_profiles([self._v_units] * 3, [self._a_units] * 3)

    def _sweep(self, seg: Sweep) -> None:
        """Send each leg before the previous one ends, each joint at the speed that makes them arrive together."""
        total = 0.0
        for pose in seg.poses[1:]:
            target = np.array(pose)
            delta = np.rad2deg(np.abs(target - self._goal_joints()))
            duration = max(float(delta.max()) / seg.rate_dps, 1e-3)
            lead = int(np.argmax(delta))
            velocity = [velocity_units(d / duration) if d > 0 else self._v_units for d in delta]
            self.bus.write_profiles(velocity, [self._a_units] * 3)
            self._goto(target)
            total += duration
            deadline = time.monotonic() + 3 * duration + 5.0
            while True:
                prev_ms = self._servo_ms
                status = self._poll()
                dt_s = max(self._servo_ms - prev_ms, 1.0) / 1000.0
                speed = abs(status.velocity[lead]) * DPS_PER_VELOCITY_UNIT
                remaining = abs(np.rad2deg(self._joints(status)[lead] - target[lead]))
                if remaining <= speed * dt_s * SWEEP_LOOKAHEAD_POLLS or self._still(status):
                    break
                self._check_deadline(deadline, "a sweep leg")
        self._wait_still(total)

    def _hold(self, samples: int, fc_samples: Callable[[], int] | None) -> None:
        """Stay at the pose until ``samples`` FC samples (or servo-clock equivalents) have been taken."""
        base = fc_samples() if fc_samples else self._servo_ms
        deadline = time.monotonic() + samples / self.imu_rate_hz * 3 + 10.0
        while True:
            if fc_samples:
                held = fc_samples() - base
            else:
                held = int((self._servo_ms - base) * self.imu_rate_hz / 1000.0)
            self._report({"phase": "hold", "held": held, "samples": samples})
            if held >= samples:
                return
            self._poll()
            self._check_deadline(deadline, f"holding for {samples} FC samples (is the FC streaming?)")

    # -- motion primitives ------------------------------------------------------------------------
    def _goto(self, joints: np.ndarray) -> None:
        self._goal = kinematics.steps_from_joints(joints, self._zero, self._sign)
        self.bus.write_goals(list(self._goal))

    def _goal_joints(self) -> np.ndarray:
        return kinematics.joints_from_steps(self._goal, self._zero, self._sign)

    def _move_seconds(self, target: np.ndarray) -> float:
        v = self._v_units * DPS_PER_VELOCITY_UNIT
        start = self._goal_joints() if self._last_status is None else self._joints(self._last_status)
        return max(trapezoid_time(d, v, self.config.profile_acceleration_dps2) for d in np.rad2deg(target - start))

    def _still(self, status: Status) -> bool:
        return bool(
            not status.moving.any()
            and np.all(np.abs(status.position - self._goal) <= self.config.settle_tolerance_steps)
        )

    def _wait_still(self, expected_s: float) -> np.ndarray:
        """Poll until every servo stands still within tolerance of its goal; bounded by a generous deadline."""
        deadline = time.monotonic() + 3 * expected_s + 5.0
        while True:
            status = self._poll()
            if self._still(status):
                return self._joints(status)
            self._check_deadline(deadline, "waiting for the servos to reach their goal")

    def _check_deadline(self, deadline: float, what: str) -> None:
        if time.monotonic() > deadline:
            status = self._last_status
            off = np.rad2deg(self._joints(status) - self._goal_joints())
            raise RigError(
                f"timed out {what}: joint errors (roll, pitch, yaw) {np.round(off, 2).tolist()} deg, "
                f"moving {status.moving.tolist()}: a blocked joint?"
            )

    # -- polling and logging ----------------------------------------------------------------------
    def _read(self, check_alert: bool = True) -> Status:
        status = self.bus.read_status(check_alert)
        tick = int(status.tick_ms[0])
        if self._last_tick is not None:
            self._servo_ms += (tick - self._last_tick) % TICK_WRAP_MS
        self._last_tick = tick
        self._last_status = status
        return status

    def _poll(self) -> Status:
        """One status read every 1/poll_rate_hz of the servos' own clock, logged when a plan runs.

        The polls are the encoder reference of every fit and attitude check, so their density is set in the
        time the servos measure: on hardware that is the host's, on a bench running ``k`` times faster than
        real time the host polls ``k`` times as often (at 50 Hz of host time a speed-up of 5 left 10 Hz of
        bench time, and the reference cut the corners of every move). The host clock only paces.
        """
        now = time.monotonic()
        if self._next_poll > now:
            time.sleep(self._next_poll - now)
        else:
            self._next_poll = now  # behind (a slow bus): no burst to catch up
        self._next_poll += 1.0 / (self.config.poll_rate_hz * self._clock_ratio())
        status = self._read()
        t_host = time.monotonic()
        self._clock.append((t_host, self._servo_ms))
        if self._rows is not None:
            rates = self._sign * status.velocity * np.deg2rad(DPS_PER_VELOCITY_UNIT)
            moving, joints = bool(status.moving.any()), self._joints(status)
            self._rows.append((t_host, joints, rates, moving, self._segment, self._servo_ms / 1000.0))
            self._report({"phase": "move" if moving else "settle", "joints": joints.tolist()})
        return status

    def _clock_ratio(self) -> float:
        """Servo seconds per host second over the last CLOCK_WINDOW_S of polls, never below 1 (a stalled
        bench slows nothing down further) nor above MAX_CLOCK_RATIO."""
        while len(self._clock) > 2 and self._clock[-1][0] - self._clock[1][0] >= CLOCK_WINDOW_S:
            self._clock.popleft()
        if len(self._clock) < 2 or self._clock[-1][0] - self._clock[0][0] < CLOCK_WINDOW_S:
            return 1.0
        (h0, s0), (h1, s1) = self._clock[0], self._clock[-1]
        return float(np.clip((s1 - s0) / 1000.0 / (h1 - h0), 1.0, MAX_CLOCK_RATIO))

    def _relabel_last(self, segment: int) -> None:
        if self._rows:
            self._rows[-1] = (*self._rows[-1][:4], segment, *self._rows[-1][5:])

    def _report(self, info: dict) -> None:
        if self._progress is not None:
            self._progress({"segment": self._segment, "segments": self._plan_len, **info})

    def _joints(self, status: Status) -> np.ndarray:
        return kinematics.joints_from_steps(status.position, self._zero, self._sign)

    def _riglog(self) -> RigLog:
        rows = self._rows or []
        n = len(rows)
        return RigLog(
            t_host=np.array([r[0] for r in rows], dtype=float),
            joints=np.array([r[1] for r in rows], dtype=float).reshape(n, 3),
            joint_rates=np.array([r[2] for r in rows], dtype=float).reshape(n, 3),
            moving=np.array([r[3] for r in rows], dtype=bool),
            segment=np.array([r[4] for r in rows], dtype=int),
            t_fc=np.full(n, np.nan),
            t_servo=np.array([r[5] for r in rows], dtype=float),
        )

    # -- safety -----------------------------------------------------------------------------------
    def _check_limits(self, joints: np.ndarray, where: str) -> None:
        eps = 1e-9
        for k, axis in enumerate(AXES):
            if not self._lo[k] - eps <= joints[k] <= self._hi[k] + eps:
                lim = self._lo[k] if joints[k] < self._lo[k] else self._hi[k]
                raise RigError(
                    f"{where}: joint {axis} would reach {np.rad2deg(joints[k]):.2f} deg, beyond its limit "
                    f"{np.rad2deg(lim):.2f} deg; nothing was moved"
                )

    @contextlib.contextmanager
    def _guarded(self) -> Iterator[None]:
        """On any failure stop, park if safe, torque off, and re-raise with what was done."""
        try:
            yield
        except HardwareError as exc:
            raise HardwareError(f"{exc}; {self._safe_stop(park=False)}") from exc
        except RigError as exc:
            raise RigError(f"{exc}; {self._safe_stop(park=True)}") from exc
        except KeyboardInterrupt as exc:
            raise UserAbort(f"interrupted; {self._safe_stop(park=True)}") from exc

    def _safe_stop(self, park: bool) -> str:
        """Halt where we are, go back to zero if ``park``, torque off. Never raises; says what it managed."""
        done = []
        self._segment = -1
        try:
            status = self._read(check_alert=False)
            self._goal = status.position.astype(np.int64)
            self.bus.write_goals(list(self._goal))
            done.append("the rig stopped")
            if park and self._torque:
                self.bus.write_profiles([self._v_units] * 3, [self._a_units] * 3)
                self._goto(np.zeros(3))
                self._wait_still(self._move_seconds(np.zeros(3)))
                done.append("returned to zero")
        except KeyboardInterrupt:
            done.append("return to zero skipped (interrupted again)")
        except Exception as exc:  # noqa: BLE001 - safety must go on to the torque-off whatever failed
            what = "could not return to zero" if done else "could not stop the motion"
            done.append(f"{what} ({exc})")
        with ctrl_c_held():
            try:
                self.bus.set_torque(False)
                self._torque = False
                done.append("torque is off")
            except Exception as exc:  # noqa: BLE001
                detail = "" if str(exc) in done[-1] else f" ({exc})"
                done.append(f"TORQUE MAY STILL BE ON: cut the servo power{detail}")
        return ", ".join(done)
