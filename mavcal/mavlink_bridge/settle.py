"""Waiting for the autopilot, measured on the link: that it has finished starting, and that its estimator
has converged before its own attitude is judged.

Both were seen on ArduCopter SITL (shared/sitl/README.md): parameters read in the first second or two
after the first heartbeat are not final (INS_ACC_ID / INS_GYR_ID read 0 until the IMU registers), and
EKF3 takes tens of seconds to converge after a boot and after new calibration values. A steady attitude at
rest is not enough: a filter fresh from boot can stand still steadily and still err in motion (moved 3 s
after boot, EKF3 stayed 1 deg off for minutes; moved after 40 s it was within 0.03/0.06/0.5 deg), so the
wait can also ask for the FC to have been up a while. Time is the FC's own (ATTITUDE time_boot_ms): a
sped-up or loaded simulation waits the same FC seconds.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from mavcal.errors import LinkError
from mavcal.mavlink_bridge._mav import mavlink

MAV_CMD_SET_MESSAGE_INTERVAL = 511
EKF_ATTITUDE, EKF_UNINITIALIZED = 1, 1024
#: EKF_STATUS_REPORT's innovation test ratios above this count as not converged (ArduPilot's own EKF
#: failsafe, FS_EKF_THRESH, defaults to 0.8)
EKF_RATIO_LIMIT = 0.5
#: host seconds without an ATTITUDE after which the wait gives up as a link error
SILENT_S = 5.0


@dataclass(frozen=True)
class Convergence:
    """How the wait for a converged estimator went (the bundle keeps one per verify phase)."""

    converged: bool
    waited_s: float  #: FC seconds from the start of the wait to convergence (or to the limit)
    hold_s: float  #: the still window ATTITUDE had to stay steady over
    spans_deg: tuple[float, float, float]  #: roll, pitch, yaw range over the last window
    ekf_flags: int | None  #: the last EKF_STATUS_REPORT flags (None: the firmware sent none)
    ekf_ratios: tuple[float, ...] | None  #: its last velocity, position, height and compass test ratios
    limit_s: float
    boot_s: float = float("nan")  #: the FC's time since boot (ATTITUDE time_boot_ms) when the wait ended
    min_boot_s: float = 0.0  #: the time since boot it had to reach

    def to_dict(self) -> dict:
        return asdict(self)


def wait_started(
    params, names: tuple[str, ...], timeout: float = 60.0, poll: float = 0.5, hint: Callable[[], str] = str
) -> float:
    """Wait until every parameter in ``names`` (set by the firmware once its sensors registered) is non-zero.

    Returns the host seconds waited; LinkError naming what stayed 0 after ``timeout``, or, when none ever
    answered, saying so with ``hint()`` (why requests may go unanswered).
    """
    start = time.monotonic()
    if not names:
        return 0.0
    answered = False
    while True:
        values = params.get_many(list(names), missing_ok=True)
        answered = answered or bool(values)
        zero = [n for n in names if not values.get(n)]
        if not zero:
            return time.monotonic() - start
        if time.monotonic() - start > timeout and not answered:
            raise LinkError(f"the autopilot did not answer reading {', '.join(names)} for {timeout:g} s{hint()}")
        if time.monotonic() - start > timeout:
            raise LinkError(
                f"the autopilot has not finished starting after {timeout:g} s: {', '.join(zero)} still 0 "
                "(its sensors did not register)"
            )
        time.sleep(poll)


def wait_converged(
    vehicle,
    *,
    hold_s: float = 5.0,
    limit_s: float = 60.0,
    tolerance_deg: tuple[float, float, float] = (0.05, 0.05, 0.25),
    min_boot_s: float = 0.0,
    on_progress: Callable[[float, tuple[float, float, float]], None] | None = None,
) -> Convergence:
    """Wait, the plate still, until the estimator has converged: EKF_STATUS_REPORT (if the firmware sends
    it) says attitude is good and every test ratio is small, ATTITUDE has stayed within ``tolerance_deg``
    (roll, pitch, yaw) over the last ``hold_s`` FC seconds, and the FC has been up ``min_boot_s`` (the
    autopilot's ``estimator_boot_s``); at most ``limit_s`` from the start of the wait."""
    link, target = vehicle.link, vehicle.target
    for msg_id, hz in ((mavlink().MAVLINK_MSG_ID_ATTITUDE, 10), (mavlink().MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2)):
        interval = link.mav.command_long_encode(*target, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, *[0] * 5)
        link.send(interval)
    times: list[float] = []
    angles: list[tuple[float, float, float]] = []
    flags, ratios = None, None
    spans = (float("nan"),) * 3
    t_start = None
    last_host = time.monotonic()
    with link.subscribe("ATTITUDE", "EKF_STATUS_REPORT") as q:
        while True:
            try:
                msg, _ = q.get(timeout=0.2)
            except queue.Empty:
                msg = None
            if msg is None or (msg.get_srcSystem(), msg.get_srcComponent()) != target:
                if time.monotonic() - last_host > SILENT_S:
                    raise LinkError(
                        f"{link.endpoint.text}: no ATTITUDE for {SILENT_S:g} s while waiting for the estimator"
                    )
                continue
            if msg.get_type() == "EKF_STATUS_REPORT":
                flags = int(msg.flags)
                ratios = (
                    float(msg.velocity_variance),
                    float(msg.pos_horiz_variance),
                    float(msg.pos_vert_variance),
                    float(msg.compass_variance),
                )
                continue
            last_host = time.monotonic()
            t = msg.time_boot_ms * 1e-3
            if times and t < times[-1]:  # the FC rebooted meanwhile: start over
                times, angles, t_start = [], [], None
            t_start = t if t_start is None else t_start
            times.append(t)
            angles.append((msg.roll, msg.pitch, msg.yaw))
            while times and times[0] < t - hold_s:
                times.pop(0)
                angles.pop(0)
            a = np.rad2deg(np.unwrap(np.asarray(angles), axis=0))
            spans = tuple(float(v) for v in np.ptp(a, axis=0))
            waited = t - t_start
            if on_progress is not None:
                on_progress(waited, spans)
            full = waited >= hold_s
            steady = full and all(s <= tol for s, tol in zip(spans, tolerance_deg, strict=True))
            converged = steady and _ekf_ok(flags, ratios) and t >= min_boot_s
            if converged or waited >= limit_s:
                return Convergence(converged, waited, hold_s, spans, flags, ratios, limit_s, t, min_boot_s)


def _ekf_ok(flags: int | None, ratios: tuple[float, ...] | None) -> bool:
    if flags is None:  # no EKF_STATUS_REPORT: ATTITUDE's steadiness alone decides
        return True
    good = bool(flags & EKF_ATTITUDE) and not flags & EKF_UNINITIALIZED
    return good and (ratios is None or max(ratios) < EKF_RATIO_LIMIT)
