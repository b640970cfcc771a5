"""One recorded phase of a session (verify_before, calibration, verify_after), read back from the bundle.

The FC data come from the phase's .tlog through the bridge's replay (the same decoding path as live),
the rig log from its .npz, both on the host's wall clock; so the session and `mavcal fit` see the same data.
Compass series keep only the readings the firmware actually took, at the time it took them
(mavcal.calib.compass_timing): the fit and every attitude check see the compass as it was sampled.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mavcal.calib.compass_timing import CompassTiming, fresh_compass
from mavcal.conventions.frames import body_rates
from mavcal.errors import InputError
from mavcal.samples import RigLog, Series
from mavcal.service.bundle import load_rig_log

SENSORS = ("acc", "gyro", "mag")


@dataclass
class Phase:
    name: str
    series: dict[tuple[str, int], Series]
    attitude: tuple[np.ndarray, np.ndarray, np.ndarray]  #: the autopilot's ATTITUDE: t_fc, t_host, euler
    fc_to_host: Callable[[np.ndarray], np.ndarray]
    rig: RigLog
    lost: dict[str, int]
    compass: dict[int, CompassTiming] = field(default_factory=dict)  #: how the firmware sampled each compass


def load_phase(bundle: Path, name: str) -> Phase:
    from mavcal.mavlink_bridge import replay

    tlog, rig_path = bundle / f"{name}.tlog", bundle / f"rig_{name}.npz"
    if not tlog.exists() or not rig_path.exists():
        raise InputError(f"{bundle}: the {name} phase is missing ({tlog.name} and {rig_path.name} are needed)")
    rep = replay(tlog)
    series = {}
    for sensor in SENSORS:
        for instance in range(3):
            if rep.count(sensor, instance) > 0:
                series[(sensor, instance)] = rep.series(sensor, instance)
    if ("acc", 0) not in series:
        raise InputError(f"{tlog}: no primary accelerometer data")
    compass = {}
    for (sensor, instance), s in list(series.items()):
        if sensor == "mag":
            gyro = series.get(("gyro", instance), series.get(("gyro", 0)))
            series[(sensor, instance)], compass[instance] = fresh_compass(s, gyro)
    rig = rig_on_fc_clock(load_rig_log(rig_path), series[("acc", 0)])
    if ("gyro", 0) in series:
        rig = refine_by_rates(rig, series[("gyro", 0)])
    t_fc, _, euler = rep.attitude()
    return Phase(name, series, (t_fc, t_fc, euler), _identity, rig, rep.lost(), compass)


def _identity(t: np.ndarray) -> np.ndarray:
    return np.asarray(t, float)


def rig_on_fc_clock(rig: RigLog, series: Series, bins: int = 24) -> RigLog:
    """The rig log with its times on the FC clock: ``t_host`` := t_fc of each servo sample.

    The servos' own clock (Realtime Tick) and the FC's run at the same rate up to a small drift, so
    t_fc = offset + (1 + drift) * t_servo. Every FC sample arrives at the host after it was taken, so
    t_fc - t_servo(at arrival) is at most the offset, and equals it for the promptest arrivals: the
    line under which all points lie (an upper envelope, robust to a link or a bench that lags) gives
    offset and drift. Host receive times alone cannot do this when the FC's stream arrives in bursts.
    """
    if rig.t_servo is None or len(rig) < 2:
        raise InputError("the rig log has no servo clock (recorded by an older mavcal?)")
    inside = (series.t_host >= rig.t_host[0]) & (series.t_host <= rig.t_host[-1])
    if inside.sum() < bins:
        raise InputError("the FC's samples do not overlap the rig log in time")
    t_servo = np.interp(series.t_host[inside], rig.t_host, rig.t_servo)
    gap = series.t_fc[inside] - t_servo
    edges = np.linspace(t_servo[0], t_servo[-1], bins + 1)
    which = np.clip(np.searchsorted(edges, t_servo, side="right") - 1, 0, bins - 1)
    tops = np.array(
        [
            (t_servo[which == k][np.argmax(gap[which == k])], gap[which == k].max())
            for k in range(bins)
            if np.any(which == k)
        ]
    )
    drift, offset = np.polyfit(tops[:, 0], tops[:, 1], 1)
    offset += np.max(tops[:, 1] - (offset + drift * tops[:, 0]))
    return replace(rig, t_host=offset + (1 + drift) * rig.t_servo, t_fc=offset + (1 + drift) * rig.t_servo)


def refine_by_rates(rig: RigLog, gyro: Series, search: float = 0.6, step: float = 0.005) -> RigLog:
    """Refine the rig's FC times by matching motion: the shift that best lines up the rig's rate (from
    the servos' present velocity) with the gyro's, searched within ±``search`` FC seconds.

    The arrival envelope of :func:`rig_on_fc_clock` carries the servo bus's own reply latency (tens of
    ms of wire time at 57600 baud, more on a sped-up bench); the motion itself does not.
    """
    rig_rate = np.linalg.norm(body_rates(rig.joints, rig.joint_rates), axis=1)
    still = rig_rate < np.deg2rad(0.5)
    t, w = np.asarray(gyro.t_fc, float), np.asarray(gyro.xyz, float)
    at_rig = np.column_stack([np.interp(rig.t_host[still], t, w[:, a]) for a in range(3)])
    if len(at_rig) < 3:
        return rig
    gyro_rate = np.linalg.norm(w - np.median(at_rig, axis=0), axis=1)
    inside = (t > rig.t_host[0] + search) & (t < rig.t_host[-1] - search)
    shifts = np.arange(-search, search + step / 2, step)
    cost = [np.mean((np.interp(t[inside], rig.t_host + d, rig_rate) - gyro_rate[inside]) ** 2) for d in shifts]
    d = float(shifts[int(np.argmin(cost))])
    return replace(rig, t_host=rig.t_host + d, t_fc=rig.t_host + d)
