"""The FC clock against the host clock: ``t_fc = offset + rate * t_host`` (host = time.monotonic()).

At ``--speedup N`` the FC clock runs N times the host clock, so ``rate`` is N (times 1 + the FC
crystal's error); ``drift = rate - 1``. Two kinds of evidence:

* the sample stream: each sample is stamped by the FC and received some delay ``d >= 0`` later, so
  the points (t_fc, t_host) lie on or above the line of zero delay. The line under all points that is
  closest to them on average (the lower convex hull's edge at the mean t_fc, the classic envelope
  estimate for one-way delays) gives rate and the minimum-delay offset;
* TIMESYNC round trips: the FC's stamp belongs to the midpoint of a round trip, which fixes the offset
  without assuming a zero minimum delay; the shortest round trips are the least disturbed. They
  also check the stream's rate: the FC answers TIMESYNC with its clock *now*, while a sample's
  stamp may be older than its sending (a busy firmware or simulator sends late), so a growing send
  lag looks like clock drift to the stream. If the two rates disagree beyond the round trips'
  own uncertainty, the round trips decide the rate too.

``latency`` is the mean one-way delay of the samples after the mapping (with TIMESYNC), or their mean
delay above the envelope (without it, a lower bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavcal.errors import LinkError

RATE_AGREEMENT = 10e-6  #: relative rate difference always taken as agreement (beyond 3 standard errors)
MIN_SYNC_FOR_RATE = 8  #: TIMESYNC round trips (of the shorter half) needed to check the stream's rate


@dataclass(frozen=True)
class ClockMap:
    offset: float  #: FC time (s) at host monotonic time 0
    rate: float  #: FC seconds per host second
    latency: float  #: mean delay (host s) from the FC stamping a sample to the host receiving it
    source: str  #: "timesync" (rate and offset), "timesync+stream" (offset only) or "stream"
    samples: int  #: how many stream samples the fit used

    @property
    def drift(self) -> float:
        """Relative rate error of the FC clock against the host clock (speed-up included)."""
        return self.rate - 1.0

    def fc_to_host(self, t_fc: np.ndarray | float) -> np.ndarray:
        """The host time of an FC instant (the instant itself, not when its message arrived)."""
        return (np.asarray(t_fc, dtype=float) - self.offset) / self.rate

    def host_to_fc(self, t_host: np.ndarray | float) -> np.ndarray:
        return self.offset + self.rate * np.asarray(t_host, dtype=float)


def fit_clock(
    t_fc: np.ndarray,
    t_host: np.ndarray,
    sync_host_mid: np.ndarray | None = None,
    sync_fc: np.ndarray | None = None,
    sync_rtt: np.ndarray | None = None,
) -> ClockMap:
    """Fit a ClockMap to stream samples (FC stamp, host receive time) and optional TIMESYNC results."""
    t_fc = np.asarray(t_fc, dtype=float)
    t_host = np.asarray(t_host, dtype=float)
    if len(t_fc) < 2 or np.ptp(t_fc) <= 0:
        raise LinkError("clock mapping needs samples spanning some FC time; none were received yet")
    order = np.argsort(t_fc, kind="stable")
    x0, y0 = t_fc[order[0]], t_host[order[0]]
    x, y = t_fc[order] - x0, t_host[order] - y0
    slope, intercept = _envelope_line(x, y)  # t_host - y0 = intercept + slope * (t_fc - x0)
    rate = 1.0 / slope
    delay = y - (intercept + slope * x)
    source = "stream"
    if sync_fc is not None and len(sync_fc) >= 3:
        rtt = np.asarray(sync_rtt, dtype=float)
        best = rtt <= np.quantile(rtt, 0.5)
        host_at = np.asarray(sync_host_mid, dtype=float)[best] - y0
        fc_at = np.asarray(sync_fc, dtype=float)[best] - x0
        intercept, source = float(np.mean(host_at - slope * fc_at)), "timesync+stream"
        if len(fc_at) >= MIN_SYNC_FOR_RATE and np.ptp(fc_at) > 0:
            (sync_slope, sync_intercept), cov = np.polyfit(fc_at, host_at, 1, cov=True)
            tolerance = 3.0 * np.sqrt(cov[0, 0]) + RATE_AGREEMENT * slope
            if abs(sync_slope - slope) > tolerance:  # the stream's delay floor moved
                slope, intercept, source = float(sync_slope), float(sync_intercept), "timesync"
                rate = 1.0 / slope
        delay = y - (intercept + slope * x)
    offset = x0 - rate * (y0 + intercept)
    return ClockMap(
        offset=float(offset), rate=float(rate), latency=float(np.mean(delay)), source=source, samples=len(x)
    )


def _envelope_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The line under all (x, y), x sorted, minimising the summed vertical distance to the points."""
    x_hull, y_hull = _candidates(x, y)
    hull = _lower_hull(x_hull, y_hull)
    if len(hull) < 2:
        raise LinkError("clock mapping: all samples carry the same FC time")
    xs, ys = x_hull[hull], y_hull[hull]
    k = int(np.clip(np.searchsorted(xs, np.mean(x)), 1, len(xs) - 1))
    slope = (ys[k] - ys[k - 1]) / (xs[k] - xs[k - 1])
    if slope <= 0:
        raise LinkError("clock mapping: the FC clock does not advance with the host clock")
    return float(slope), float(ys[k - 1] - slope * xs[k - 1])


def _candidates(x: np.ndarray, y: np.ndarray, bins: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """The points that can be on the lower hull: the lowest per FC stamp, thinned to the lowest per bin."""
    starts = np.flatnonzero(np.r_[True, np.diff(x) > 0])
    x, y = x[starts], np.minimum.reduceat(y, starts)
    if len(x) <= bins:
        return x, y
    slope = np.polyfit(x, y, 1)[0]
    residual = y - slope * x
    edges = np.linspace(x[0], x[-1], bins + 1)
    group = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    keep = [g[np.argmin(residual[g])] for g in np.split(np.arange(len(x)), np.flatnonzero(np.diff(group)) + 1)]
    keep = sorted({0, len(x) - 1, *keep})
    return x[keep], y[keep]


def _lower_hull(x: np.ndarray, y: np.ndarray) -> list[int]:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain)."""
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return hull
