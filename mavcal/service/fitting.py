"""A recorded phase as the calibration pipeline's Recording: the autopilot's correction chain undone.

The session and `mavcal fit` both build it from the same files (the .tlog replayed through the bridge's
decoding path and the saved rig log) and fit it with :func:`mavcal.calib.pipeline.fit_recording`, so a
refit reproduces the session's result.
"""

from __future__ import annotations

from dataclasses import replace

from mavcal.calib import segments
from mavcal.calib.pipeline import Recording
from mavcal.params.neutral import raw_from_reported
from mavcal.samples import Series
from mavcal.service.phase import Phase


def raw_recording(phase: Phase, flavour: str, params: dict[str, float]) -> Recording:
    """The phase's series as the neutral vehicle would have sent them, with the phase's rig log."""
    raw = {key: to_raw(s, flavour, params) for key, s in phase.series.items()}
    return Recording(raw, phase.rig)


def to_raw(series: Series, flavour: str, params: dict[str, float]) -> Series:
    """The series as the neutral vehicle would have sent it: the int16 truncation undone first (it happens
    after the autopilot's chain), then the chain inverted exactly."""
    reported = segments.truncation_corrected(series.xyz, series.quantum)
    raw = raw_from_reported(flavour, params, series.sensor, series.instance, reported, source=series.source)
    return replace(series, xyz=raw, quantum=0.0, resolution=series.quantum)
