"""The bench's one clock: plate, servos and autopilot all read simulated time from here.

Simulated time runs ``speedup`` times faster than the host's monotonic clock and starts at 0.
"""

from __future__ import annotations

import time


class SimClock:
    def __init__(self, speedup: float = 1.0) -> None:
        if speedup <= 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.speedup = float(speedup)
        self._t0 = time.monotonic()

    def now(self) -> float:
        """Simulated seconds since the bench started."""
        return (time.monotonic() - self._t0) * self.speedup

    def host_delay(self, sim_seconds: float) -> float:
        """Host seconds that correspond to a simulated duration (for the bench's own pacing only)."""
        return sim_seconds / self.speedup
