"""Autopilot parameters: the firmware's correction chains, neutralising and inverting them, projecting
a fit onto what ArduPilot/PX4 can hold, validating, parameter files, and the safe upload.

    from mavcal.params import project, upload
    projection = project("ardupilot", {("acc", 0): Affine3(K, b)}, vehicle.params.fetch_all())
    print(projection.summary())            # what the autopilot cannot hold, in degrees
    report = upload(vehicle, projection.values, session_dir)   # backup, set+verify, post-steps, reboot

Names load lazily (PEP 562) so that `mavcal --help`, which imports mavcal.params, stays quick.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "ardupilot": None,
    "files": None,
    "px4": None,
    "AUTOPILOTS": "autopilot",
    "Autopilot": "autopilot",
    "NeutralPlan": "neutral",
    "neutral_plan": "neutral",
    "raw_from_reported": "neutral",
    "stream_chain": "neutral",
    "Envelope": "projection",
    "Loss": "projection",
    "Projection": "projection",
    "project": "projection",
    "UploadReport": "upload",
    "neutralise": "upload",
    "restore": "upload",
    "upload": "upload",
    "write_backup": "upload",
    "validate": "validate",
}
__all__ = sorted(_WHERE)
#: The autopilots mavcal knows (autopilot.AUTOPILOTS), here without importing them, for `mavcal --help`.
AUTOPILOT_NAMES = ("ardupilot", "px4")


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'mavcal.params' has no attribute {name!r}")
    module = importlib.import_module(f"mavcal.params.{_WHERE[name] or name}")
    return module if _WHERE[name] is None else getattr(module, name)
