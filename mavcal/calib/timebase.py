"""The rig's samples on the FC's clock: both anchored on their own clocks, then lined up by motion.

The servos stamp every status with their own clock (Realtime Tick) and the FC every sample with its own;
the host only sees when each arrived. An arrival is never earlier than its stamp plus the promptest delivery,
so for each device the lower envelope of (host arrival - own stamp) against the stamp is a line (offset and
relative rate) that late arrivals, bursts and host stalls can only lie above: a stall of the host delays
arrivals, it never makes one early. The two lines give the servo clock on the FC clock up to the difference
of the two promptest deliveries, which matching the rig's rate (the servos' present velocity) with the gyro's
then finds, searched over +-``search`` s. When the rates do not line up (no motion, a gyro that does not see
the rig, a search too narrow) the alignment fails with a FitQualityError that says so, never a silent misfit.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.optimize import linprog

from mavcal.conventions.frames import body_rates
from mavcal.errors import FitQualityError, InputError
from mavcal.samples import RigLog, Series

#: A joint speed below this is still, rad/s (the gyro's bias is taken on the still samples).
STILL_RATE = np.deg2rad(0.5)
#: Least correlation of the rig's and the gyro's rates that counts as lined up (measured on the bench under
#: a loaded machine, the rig polled at 5 Hz of bench time: 0.81; unloaded 0.99; unrelated data 0.00)
MIN_MATCH = 0.7
#: The share of the rig's plan the FC's samples may miss at its ends (the last still pose's tail)
MAX_UNCOVERED = 0.05
#: +- s searched for the shift: a stream that backs up on a host short of CPU arrives seconds late
#: throughout (SITL over TCP beside three more: 2.15 s at its promptest, 4.6 s typical)
SEARCH_S = 5.0
#: The most two device clocks' rates (against the host's) may differ before the FC's envelope counts as tilted
#: by a backed-up stream (crystals: 1e-4; the bench's faulty-link tests: 2e-3; starved SITL over TCP: 2.2e-2)
MAX_RATE_GAP = 5e-3


@dataclass(frozen=True)
class Envelope:
    """host arrival >= offset + (1 + rate) * own stamp, tight for the promptest arrivals."""

    offset: float
    rate: float

    def host(self, stamp: np.ndarray) -> np.ndarray:
        return self.offset + (1 + self.rate) * np.asarray(stamp, float)

    def stamp(self, host: np.ndarray) -> np.ndarray:
        return (np.asarray(host, float) - self.offset) / (1 + self.rate)


@dataclass(frozen=True)
class ClockAlignment:
    """t_fc = fc.stamp(servo.host(t_servo)) + shift, and how well the motion agreed."""

    servo: Envelope
    fc: Envelope
    shift: float  #: s on the FC clock, from matching the rates
    match: float  #: correlation of the rig's rate with the gyro's at the shift (1: perfect)
    search: float  #: +- s searched
    drift: float = 0.0  #: s per s: the shift grows by this over the plan (matched on each half of it)
    t_ref: float = 0.0  #: FC s at which ``shift`` holds

    def fc_time(self, t_servo: np.ndarray) -> np.ndarray:
        base = self.fc.stamp(self.servo.host(t_servo))
        return base + self.shift + self.drift * (base - self.t_ref)


def lower_envelope(stamp: np.ndarray, host: np.ndarray, rate: float | None = None) -> Envelope:
    """The line under every (stamp, host - stamp) point that hugs them closest (a linear programme); with
    ``rate`` given, the line of that slope under every point (its offset only)."""
    x, y = np.asarray(stamp, float), np.asarray(host, float) - np.asarray(stamp, float)
    if len(x) < 2 or np.ptp(x) <= 0:
        raise InputError("clock alignment: fewer than two distinct time stamps")
    if rate is not None:
        return Envelope(offset=float(np.min(y - rate * x)), rate=rate)
    # both axes centred and scaled: host times are ~1.8e9 s of Unix time, on which HiGHS loses the optimum
    centre, scale, floor = x.mean(), np.ptp(x), y.min()
    u = (x - centre) / scale
    A = np.column_stack([np.ones_like(u), u])
    sol = linprog([-len(u), -u.sum()], A_ub=A, b_ub=y - floor, bounds=[(None, None)] * 2)
    if not sol.success:
        raise FitQualityError(f"clock alignment: no line under the {len(x)} arrival times ({sol.message})")
    a, b = sol.x
    rate = b / scale
    return Envelope(offset=floor + a - rate * centre, rate=rate)


def align_rig(
    rig: RigLog, acc: Series, gyro: Series | None, *, search: float = SEARCH_S, step: float = 0.002
) -> RigLog:
    """The rig log with ``t_fc`` set (its host times kept as they were), and the alignment in ``alignment``.

    Samples whose servo clock did not advance since the previous one are dropped: their time is unknown
    (the rig twin's Realtime Tick stands still while SITL sends no frames, and a loaded host polls on)."""
    if rig.t_servo is not None and len(rig) > 1:
        fresh = np.concatenate([[True], np.diff(np.asarray(rig.t_servo, float)) > 0])
        if not fresh.all():
            rig = RigLog(*(None if f is None else np.asarray(f)[fresh] for f in _fields_of(rig)))
    return rig_on_fc_clock(rig, alignment(rig, acc, gyro, search=search, step=step))


def _fields_of(rig: RigLog) -> tuple:
    """RigLog's fields in order, not copied (dataclasses.astuple would deep-copy the arrays)."""
    return tuple(getattr(rig, f.name) for f in fields(rig))


def rig_on_fc_clock(rig: RigLog, align: ClockAlignment) -> RigLog:
    return replace(rig, t_fc=align.fc_time(rig.t_servo))


def alignment(rig: RigLog, acc: Series, gyro: Series | None, *, search: float = SEARCH_S, step: float = 0.002):
    """The ClockAlignment of a rig log to the FC samples of one stream (and the gyro to line up the motion)."""
    if rig.t_servo is None or len(rig) < 2:
        raise InputError("the rig log has no servo clock (recorded by an older mavcal?)")
    if len(acc) < 2:
        raise InputError("clock alignment: fewer than 2 FC samples")
    servo = lower_envelope(rig.t_servo, rig.t_host)
    fc = lower_envelope(acc.t_fc, acc.t_host)
    if gyro is not None and abs(fc.rate - servo.rate) > MAX_RATE_GAP:
        # no two device clocks differ that much: the FC's stream backed up on a host short of CPU (TCP, no
        # kernel receive stamps) and its envelope tilted; the servos, polled one reply at a time, did not.
        # Their rate, and the drift the motion finds (_refined)
        fc = lower_envelope(acc.t_fc, acc.t_host, rate=servo.rate)
    coarse = ClockAlignment(servo, fc, 0.0, float("nan"), search)
    t_rig = coarse.fc_time(rig.t_servo)
    if t_rig[-1] < acc.t_fc[0] or t_rig[0] > acc.t_fc[-1]:
        raise FitQualityError("clock alignment: the FC's samples do not overlap the rig log in time")
    if gyro is not None:
        coarse = _refined(coarse, t_rig, rig, gyro, search, step)
        t_rig = coarse.fc_time(rig.t_servo)
    missing = max(0.0, acc.t_fc[0] - t_rig[0]) + max(0.0, t_rig[-1] - acc.t_fc[-1])
    if missing > MAX_UNCOVERED * (t_rig[-1] - t_rig[0]):
        raise FitQualityError(
            f"the FC's samples (FC {acc.t_fc[0]:.1f}-{acc.t_fc[-1]:.1f} s) miss {missing:.1f} s of the rig's plan "
            f"(FC {t_rig[0]:.1f}-{t_rig[-1]:.1f} s): the FC or its link fell behind; run the plan again"
        )
    return coarse


def _refined(coarse: ClockAlignment, t_rig: np.ndarray, rig: RigLog, gyro: Series, search: float, step: float):
    """The shift matched on each half of the plan, and the drift between them.

    The FC's envelope took the servos' rate; their clocks differ by a crystal's drift (or the bench's
    configured one). An FC stream over TCP to a host short of CPU (SITL beside its rig twin on a loaded
    2-core machine) arrives ever later as a backlog grows: its own envelope tilted (seen: the servo clock at
    1.735x host time, the FC's at 1.672x, both in fact SITL's). The motion does not tilt.
    """
    halves = [t_rig <= np.median(t_rig), t_rig > np.median(t_rig)]
    try:
        (s1, _), (s2, _) = (_match_rates(t_rig, rig, gyro, search, step, within=h) for h in halves)
    except FitQualityError:  # a half without motion: one shift for the whole plan
        shift, match = _match_rates(t_rig, rig, gyro, search, step)
        return replace(coarse, shift=shift, match=match)
    m1, m2 = (float(np.mean(t_rig[h])) for h in halves)
    drift = (s2 - s1) / (m2 - m1)
    tilted = replace(coarse, shift=s1, drift=drift, t_ref=m1)
    shift, match = _match_rates(tilted.fc_time(rig.t_servo), rig, gyro, search, step)
    return replace(tilted, shift=s1 + shift, match=match)


def _match_rates(
    t_rig: np.ndarray, rig: RigLog, gyro: Series, search: float, step: float, within: np.ndarray | None = None
) -> tuple[float, float]:
    """The shift of the rig's times that best lines its rate up with the gyro's, and their correlation there.

    The rates are compared at the rig's own samples (each an exact present-velocity reading), the dense gyro
    interpolated to them: a loaded host may poll the servos at a few Hz of bench time, far too sparse to
    interpolate the rig's rate between its samples."""
    rig_rate = np.linalg.norm(body_rates(rig.joints, rig.joint_rates), axis=1)
    if not np.any(rig_rate > 10 * STILL_RATE):
        raise FitQualityError("clock alignment: the rig did not move, there is no motion to line the clocks up by")
    t, w = np.asarray(gyro.t_fc, float), np.asarray(gyro.xyz, float)
    still = rig_rate < STILL_RATE
    bias = np.median(np.column_stack([np.interp(t_rig[still], t, w[:, a]) for a in range(3)]), axis=0)
    gyro_rate = np.linalg.norm(w - bias, axis=1)
    inside = (t_rig > t[0] + search) & (t_rig < t[-1] - search) & (True if within is None else within)
    if inside.sum() < 10:
        raise FitQualityError(f"clock alignment: the rig log is too short for a +-{search:g} s search")
    t_in, r_in = t_rig[inside], rig_rate[inside]

    def cost(d: float) -> float:
        return float(np.mean((np.interp(t_in + d, t, gyro_rate) - r_in) ** 2))

    coarse = np.arange(-search, search + step / 2, 5 * step)
    costs = np.array([cost(d) for d in coarse])
    best = float(coarse[int(np.argmin(costs))])
    fine = np.arange(best - 5 * step, best + 5.5 * step, step / 4)
    best = float(fine[int(np.argmin([cost(d) for d in fine]))])
    match = float(np.corrcoef(np.interp(t_in + best, t, gyro_rate), r_in)[0, 1])
    if abs(best) > search - 5 * step:
        raise FitQualityError(
            f"clock alignment: the rig's motion and the gyro's line up best at the edge of the +-{search:g} s "
            f"search ({best:+.3f} s); the FC's or the servos' time stamps are off by more than that"
        )
    if not match > MIN_MATCH:
        raise FitQualityError(
            f"clock alignment: the gyro does not follow the rig's motion at any shift within +-{search:g} s "
            f"(correlation {match:.2f} of their rates); is the FC on the rig, and its gyro streaming?"
        )
    return best, match
