"""Compass samples as the firmware took them, out of IMU streams that repeat them.

ArduPilot reads its compass at 10 Hz (the driver averages what the chip sent since the last read) and
every 100 Hz RAW_IMU / SCALED_IMU / HIGHRES_IMU carries the latest reading: about nine messages in ten
repeat an old value, and a new one is up to a hold period old when it first appears. Used as fresh
samples at their message times, they lag the motion by tens of ms: degrees of heading at 90 deg/s.

:func:`fresh_compass` keeps one sample per firmware read and puts it at the time the field was
measured. Everything is estimated from the data:

* the hold (read period): from the times at which the value changes (a read that came back identical,
  e.g. a still plate without noise, sits a whole number of periods after the previous one);
* the read instants: a grid of that period whose phase is the lower envelope of the change times (a
  reading first appears in the first message after the read);
* the averaging latency (how long before its read the reading's field was, on average, measured) by
  the shift that best explains the change between consecutive readings by the gyro's rotation over
  that interval: d m / dt = -w x (m - b) with the hard iron b fitted by least squares (soft iron of a
  few percent barely bends it); the residual is smallest at the right shift. (The exact form
  -K [w]x K^-1 (m - b), linear in w_i m_j, has 48 unknowns and overfits a verify plan's few ramps: on
  the bench it put the shift 30 ms late where this one is within 5 ms.)
  Without motion it falls back to half a hold, the midpoint of a uniform average. The shift is measured
  against the gyro's own time base, which a firmware low-pass delays too (20 Hz: about 11 ms): that is
  the base the rig log is aligned to (service.phase.refine_by_rates) and the one an attitude filter
  fusing both needs.

Streams whose compass is read at least as often as they are sent (PX4, a bench) keep every sample.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from mavcal.samples import Series

#: a pair of readings counts as "in motion" for the latency fit above this mean rate, rad/s
MOTION_RATE = np.deg2rad(5.0)
#: the latencies searched reach at least this far (s), whatever the read period
LATENCY_SPAN_S = 0.05
#: at least this many moving pairs are needed to measure the latency
MIN_MOVING_PAIRS = 20
#: how far the compass may lead the gyro (s): only by the gyro's own low-pass delay (20 Hz: 11 ms)
MAX_LEAD_S = 0.02


@dataclass(frozen=True)
class CompassTiming:
    """How the firmware sampled one compass, as measured from a recording."""

    period_s: float  #: the hold: seconds between the firmware's compass reads (the stream period if none)
    read_delay_s: float  #: mean seconds from a read to the first message carrying it
    averaging_s: float  #: seconds from the field's mean measuring time to its read
    latency_measured: bool  #: averaging_s fitted on motion (else half a hold, assumed)
    kept: int  #: fresh samples
    total: int  #: messages with a compass reading (all-zero readings, a compass not yet read, excluded)

    def to_dict(self) -> dict:
        return asdict(self)


def fresh_compass(mag: Series, gyro: Series | None = None) -> tuple[Series, CompassTiming]:
    """``mag`` with only the fresh readings, each at the time the firmware measured it, and the timing.

    ``gyro`` (same IMU, same FC clock) lets the averaging latency be measured rather than assumed.
    """
    t_all = np.asarray(mag.t_fc, float)
    xyz_all = np.asarray(mag.xyz, float)
    valid = np.flatnonzero(np.any(xyz_all != 0, axis=1))
    t, xyz = t_all[valid], xyz_all[valid]
    if len(t) < 3:
        return _take(mag, valid, t), CompassTiming(0.0, 0.0, 0.0, False, len(t), len(t))
    stream_dt = float(np.median(np.diff(t)))
    changed = np.concatenate([[True], np.any(xyz[1:] != xyz[:-1], axis=1)])
    seen = np.flatnonzero(changed)[1:]  # observed changes (the first message is no sign of a read)
    period = _hold(t[seen], stream_dt)
    if period <= 1.5 * stream_dt:  # read at least as often as sent: every message is a sample
        keep = np.arange(len(t))
        read = t
    else:
        keep = _fresh_indices(t, changed, period, stream_dt)
        read = _read_times(t[keep], t[seen], period, stream_dt)
    averaging, measured = _averaging_latency(read, xyz[keep], gyro, period)
    timing = CompassTiming(
        period_s=period,
        read_delay_s=float(np.mean(t[keep] - read)),
        averaging_s=averaging,
        latency_measured=measured,
        kept=len(keep),
        total=len(t),
    )
    return _take(mag, valid[keep], read - averaging), timing


def _take(mag: Series, index: np.ndarray, t_fc: np.ndarray) -> Series:
    shift = t_fc - np.asarray(mag.t_fc, float)[index]
    return replace(
        mag, t_fc=t_fc, t_host=np.asarray(mag.t_host, float)[index] + shift, xyz=np.asarray(mag.xyz)[index]
    )


def _hold(t_changes: np.ndarray, stream_dt: float) -> float:
    """The read period: the shortest common spacing of the change times, averaged over the whole span."""
    gaps = np.diff(t_changes)
    if len(gaps) < 2:
        return stream_dt
    short = float(np.percentile(gaps, 10))
    first = gaps[gaps < 1.5 * short]
    guess = float(np.mean(first)) if first.size else short
    reads = np.maximum(np.round(gaps / guess), 1.0)
    return float(np.sum(gaps) / np.sum(reads))


def _fresh_indices(t: np.ndarray, changed: np.ndarray, period: float, stream_dt: float) -> np.ndarray:
    """Every change, and inside a stretch of equal values one message per hold (reads that came back equal)."""
    keep, last = [], -np.inf
    for i in range(len(t)):
        if changed[i] or t[i] >= last + period - stream_dt / 2:
            keep.append(i)
            last = t[i]
    return np.asarray(keep, int)


def _read_times(t_first: np.ndarray, t_changes: np.ndarray, period: float, stream_dt: float) -> np.ndarray:
    """Each reading's read instant: the grid point of period ``period`` at or before its first message.

    The phase is where the residues of the change times (mod period) begin: they lie within one stream
    period after the reads, so the largest empty arc of the circle ends at the read phase.
    """
    residue = np.sort(np.mod(t_changes - t_changes[0], period))
    arcs = np.diff(np.concatenate([residue, [residue[0] + period]]))
    k = int(np.argmax(arcs))
    phase = t_changes[0] + residue[(k + 1) % len(residue)]
    read = phase + np.floor((t_first - phase) / period + 1e-9) * period
    late = t_first - read > 2.0 * stream_dt  # the grid does not explain it (a slipped read): as sent
    return np.where(late, t_first, read)


def _averaging_latency(
    t_read: np.ndarray, xyz: np.ndarray, gyro: Series | None, period: float
) -> tuple[float, bool]:
    """The shift (s) that best explains consecutive readings' changes by the gyro's rotation between them."""
    fallback = period / 2 if period > 0 else 0.0
    if gyro is None or len(gyro) < 10 or len(t_read) < MIN_MOVING_PAIRS + 1:
        return fallback, False
    tg = np.asarray(gyro.t_fc, float)
    wg = np.asarray(gyro.xyz, float)
    cum = np.vstack([np.zeros(3), np.cumsum(0.5 * (wg[1:] + wg[:-1]) * np.diff(tg)[:, None], axis=0)])
    dm = np.diff(xyz, axis=0)
    mid = 0.5 * (xyz[1:] + xyz[:-1])
    dt = np.diff(t_read)

    def cost(shift: float) -> float | None:
        t0, t1 = t_read[:-1] - shift, t_read[1:] - shift
        inside = (t0 >= tg[0]) & (t1 <= tg[-1]) & (dt > 0)
        w = np.column_stack([np.interp(t1, tg, cum[:, a]) - np.interp(t0, tg, cum[:, a]) for a in range(3)])
        w = w / np.where(dt > 0, dt, 1.0)[:, None]
        moving = inside & (np.linalg.norm(w, axis=1) > MOTION_RATE)
        if moving.sum() < MIN_MOVING_PAIRS:
            return None
        m, wm = mid[moving], w[moving]
        lhs = (dm[moving] / dt[moving][:, None] + np.cross(wm, m)).ravel()  # = w x b
        regressors = np.stack([np.cross(wm, e) for e in np.eye(3)], axis=2).reshape(-1, 3)
        hard_iron, *_ = np.linalg.lstsq(regressors, lhs, rcond=None)
        return float(np.sum((lhs - regressors @ hard_iron) ** 2) / moving.sum())

    step = max(period / 40, 1e-3)
    # at least LATENCY_SPAN_S: PX4 SITL's SCALED_IMU mag lags its gyro by ~20 ms while read every 7 ms
    shifts = np.arange(-MAX_LEAD_S, max(1.5 * period, LATENCY_SPAN_S) + step / 2, step)
    costs = [cost(float(s)) for s in shifts]
    if any(c is None for c in costs):
        return fallback, False
    c = np.asarray(costs)
    k = int(np.argmin(c))
    if 0 < k < len(c) - 1:  # parabola through the minimum and its neighbours
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        if den > 0:
            return float(shifts[k] + 0.5 * step * (c[k - 1] - c[k + 1]) / den), True
    return float(shifts[k]), True
