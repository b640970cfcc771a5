"""One recorded phase of a session (verify_before, calibration, verify_after), read back from the bundle.

The FC data come from the phase's .tlog through the bridge's replay (the same decoding path as live),
the rig log from its .npz, both stamped with the host's wall clock on arrival; the rig log's samples are
then put on the FC's clock (``RigLog.t_fc``) by mavcal.calib.timebase. Compass series keep only the readings
the firmware actually took, at the time it took them (mavcal.calib.compass_timing): the fit and every
attitude check see the compass as it was sampled. So the session and `mavcal fit` see the same data.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavcal.calib.compass_timing import CompassTiming, fresh_compass
from mavcal.calib.timebase import align_rig
from mavcal.errors import InputError
from mavcal.samples import RigLog, Series
from mavcal.service.bundle import load_rig_log

SENSORS = ("acc", "gyro", "mag")


@dataclass
class Phase:
    name: str
    series: dict[tuple[str, int], Series]
    attitude: tuple[np.ndarray, np.ndarray, np.ndarray]  #: the autopilot's ATTITUDE: t_fc, t_host, euler
    rig: RigLog  #: with t_fc set: its samples on the FC's clock
    lost: dict[str, int]
    compass: dict[int, CompassTiming] = field(default_factory=dict)  #: how the firmware sampled each compass
    #: (t_host, name, value) of the float parameters the vehicle announced during the phase (PX4's gyro learner)
    param_values: list[tuple[float, str, float]] = field(default_factory=list)


def load_phase(bundle: Path, name: str, sources: tuple[str, ...], sysid: int | None = None) -> Phase:
    """``sources``: the IMU messages the series may come from, most preferred first (the firmware's choice);
    ``sysid``: the vehicle's (other autopilots recorded on the same link are ignored)."""
    from mavcal.mavlink_bridge import replay

    tlog, rig_path = bundle / f"{name}.tlog", bundle / f"rig_{name}.npz"
    if not tlog.exists() or not rig_path.exists():
        raise InputError(f"{bundle}: the {name} phase is missing ({tlog.name} and {rig_path.name} are needed)")
    rep = replay(tlog, sources=sources, sysid=sysid)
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
    rig = align_rig(load_rig_log(rig_path), series[("acc", 0)], series.get(("gyro", 0)))
    return Phase(name, series, rep.attitude(), rig, rep.lost(), compass, rep.param_values())
