"""When an attitude estimate has settled: an autopilot whose calibration changed without a reboot keeps its
estimator running, and it needs a while to move from the old sensor errors to the new ones (PX4 applies
CAL_* live; its estimator keeps the old heading and biases until the new data pull it over)."""

from __future__ import annotations

import numpy as np

#: the last WINDOW_S of FC time must stay within TOLERANCE_DEG on every axis
WINDOW_S = 3.0
TOLERANCE_DEG = 0.1


def settled(t_fc: np.ndarray, euler: np.ndarray, window_s: float = WINDOW_S, tol_deg: float = TOLERANCE_DEG) -> bool:
    """True when the estimate (times in FC s, (N, 3) roll, pitch, yaw in rad) has a full window at its end in
    which no angle spans more than ``tol_deg``."""
    t = np.asarray(t_fc, float)
    if len(t) < 2 or t[-1] - t[0] < window_s:
        return False
    last = np.unwrap(np.asarray(euler, float)[t >= t[-1] - window_s], axis=0)
    return bool(np.all(np.ptp(np.rad2deg(last), axis=0) <= tol_deg))
