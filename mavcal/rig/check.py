"""`mavcal rig check`: the servos answer, where the joints are, and whether each one moves where it is told."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavcal.rig.config import AXES, RigConfig

#: Size of the test motion, deg per joint (towards the side its limits allow).
CHECK_MOTION_DEG = 5.0


@dataclass(frozen=True)
class JointMove:
    axis: str
    step_deg: float  #: the commanded move
    reached: np.ndarray  #: every joint's angle after it, rad (roll, pitch, yaw)
    error_deg: float  #: where the joint stopped minus where it was sent


@dataclass(frozen=True)
class RigCheck:
    start: np.ndarray  #: joint angles before any motion, rad
    moves: tuple[JointMove, ...]  #: empty without motion


def check_rig(cfg: RigConfig, *, motion: bool = True, step_deg: float = CHECK_MOTION_DEG) -> RigCheck:
    """Open the rig, read the joints and (``motion``) move each by ``step_deg`` and back; torque off after."""
    from mavcal.rig.runner import Rig

    rig = Rig(cfg)
    rig.open()
    try:
        start = rig.present()
        moves = []
        if motion:
            lo, hi = cfg.limits_rad()
            for k, axis in enumerate(AXES):
                step = np.deg2rad(step_deg) * (1 if start[k] + np.deg2rad(step_deg) <= hi[k] else -1)
                target = start.copy()
                target[k] = np.clip(start[k] + step, lo[k], hi[k])
                reached = rig.move_to(target)
                error = float(np.rad2deg(reached[k] - target[k]))
                moves.append(JointMove(axis, float(np.rad2deg(step)), reached, error))
                rig.move_to(start)
    finally:
        rig.close(park=False)
    return RigCheck(start, tuple(moves))
