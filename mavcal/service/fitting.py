"""A recorded phase as the calibration pipeline's Recording: the autopilot's correction chain undone.

The session and `mavcal fit` both build it from the same files (the .tlog replayed through the bridge's
decoding path and the saved rig log) and fit it with :func:`mavcal.calib.pipeline.fit_recording`, so a
refit reproduces the session's result.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mavcal.calib import segments
from mavcal.calib.pipeline import Recording
from mavcal.params.neutral import raw_from_reported
from mavcal.samples import Series
from mavcal.service.phase import Phase


def raw_recording(phase: Phase, flavour: str, params: dict[str, float]) -> Recording:
    """The phase's series as the neutral vehicle would have sent them, with the phase's rig log."""
    raw = {key: to_raw(s, flavour, params, phase.param_values) for key, s in phase.series.items()}
    return Recording(raw, phase.rig)


def to_raw(
    series: Series, flavour: str, params: dict[str, float], changes: list[tuple[float, str, float]] = ()
) -> Series:
    """The series as the neutral vehicle would have sent it: the int16 truncation undone first (it happens
    after the autopilot's chain), then the chain inverted exactly, with the parameters in force at each
    sample: ``params`` as the phase began, then each announced change (t_host, name, value) of one of them
    from the sample that arrived after it (PX4's gyro learner saves its offsets while the plate stands still).
    """
    reported = segments.truncation_corrected(series.xyz, series.quantum)
    raw = np.empty_like(reported)
    t_host = np.asarray(series.t_host, float)
    in_force, start = dict(params), 0
    for t_change, name, value in sorted((c for c in changes if c[1] in params), key=lambda c: c[0]):
        stop = int(np.searchsorted(t_host, t_change, side="right"))
        if stop > start:
            raw[start:stop] = _raw(series, flavour, in_force, reported[start:stop])
            start = stop
        in_force[name] = value
    raw[start:] = _raw(series, flavour, in_force, reported[start:])
    return replace(series, xyz=raw, quantum=0.0, resolution=series.quantum)


def _raw(series: Series, flavour: str, params: dict[str, float], reported: np.ndarray) -> np.ndarray:
    return raw_from_reported(flavour, params, series.sensor, series.instance, reported, source=series.source)
