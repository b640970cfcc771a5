"""The bench's one clock: plate, servos and autopilot all read simulated time from here.

Simulated time runs ``speedup`` times faster than the host's monotonic clock and starts at 0, but never more
than ``max_lead`` simulated seconds past the autopilot loop's last :meth:`SimClock.tick`: on a starved host the
bench slows down as a whole instead of letting the servos run seconds ahead of the firmware that should be
sampling them (a real FC is never seconds behind its own plate).
"""

from __future__ import annotations

import math
import threading
import time


class SimClock:
    def __init__(self, speedup: float = 1.0, max_lead: float = math.inf) -> None:
        if speedup <= 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.speedup = float(speedup)
        self.max_lead = max_lead
        self._t0 = time.monotonic()
        self._dropped = 0.0  #: simulated seconds that stood still while the loop was starved
        self._ticked = 0.0
        self._lock = threading.Lock()

    def _running(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup - self._dropped

    def now(self) -> float:
        """Simulated seconds since the bench started."""
        with self._lock:
            return min(self._running(), self._ticked + self.max_lead)

    def tick(self) -> float:
        """The autopilot loop's step: the time that stood still since the last one is dropped; returns now."""
        with self._lock:
            t = self._running()
            over = t - (self._ticked + self.max_lead)
            if over > 0:
                self._dropped += over
                t -= over
            self._ticked = t
            return t

    @property
    def dropped(self) -> float:
        """Simulated seconds the bench stood still so far (0 on a host that keeps up)."""
        with self._lock:
            return self._dropped

    def host_delay(self, sim_seconds: float) -> float:
        """Host seconds that correspond to a simulated duration (for the bench's own pacing only)."""
        return sim_seconds / self.speedup
