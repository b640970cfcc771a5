"""calibration.json and result.json as typed records: written by the session, read by the report,
the store, the API, the fleet and `mavcal fit`, each through ``from_dict``/``to_dict`` rather than keys.

calibration.json carries ``format_version``. Version 1 is the file before it had one (same keys):
:meth:`CalibrationRecord.from_dict` reads it as it reads the current version; a file from a newer
mavcal is refused by name. Keys a record does not name are kept in ``extras`` and written back as
they were, so a reader never drops what a newer writer added.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError, brief
from mavcal.service.bundle import read_json

#: calibration.json's schema version (1: the unversioned file of mavcal <= 0.1).
FORMAT_VERSION = 2


def _check_version(data: dict, what: str) -> None:
    version = data.get("format_version", 1)
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise InputError(f"{what}: format_version {brief(version)} is not one this mavcal reads (1..{FORMAT_VERSION})")


def _split(data: dict, cls) -> tuple[dict, dict]:
    """(the keys ``cls`` names, the rest)."""
    names = {f.name for f in dataclasses.fields(cls)} - {"extras", "details"}
    rest = {k: v for k, v in data.items() if k not in names and k != "format_version"}
    return {k: v for k, v in data.items() if k in names}, rest


@dataclass
class SensorRecord:
    """One sensor's fit in SI: ``y_cal = K @ y_raw + b`` with 1-sigma, the stream it came from, and the
    fit's own figures (method, residuals, Cramér-Rao ratio, compass sampling...) in ``details``."""

    K: list[list[float]]
    b: list[float]
    sigma_K: list[list[float]] | None = None
    sigma_b: list[float] | None = None
    source: str | None = None
    details: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: dict, name: str = "sensor") -> SensorRecord:
        if not isinstance(data, dict) or "K" not in data or "b" not in data:
            raise InputError(f"calibration.json: sensor {name} has no K and b")
        known, rest = _split(jsonable(data), cls)
        return cls(**known, details=rest)

    def to_dict(self) -> dict[str, Any]:
        fields = {"K": self.K, "b": self.b, "sigma_K": self.sigma_K, "sigma_b": self.sigma_b, "source": self.source}
        return jsonable({**self.details, **fields})


@dataclass
class CalibrationRecord:
    """calibration.json: what was fitted (``sensors`` keyed "acc0", "gyro0", "mag0"...), projected and
    uploaded, the noise reports, the streams that fell short, and how the run ended (``outcome``)."""

    autopilot: str | None = None
    sensors: dict[str, SensorRecord] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    stream_shortfalls: dict[str, list[str]] = field(default_factory=dict)
    projection: dict[str, Any] | None = None  #: values, reboot, losses, notes; or error
    upload: dict[str, Any] | None = None  #: changed, rebooted, post_steps, notes
    noise: dict[str, Any] = field(default_factory=dict)
    rig: dict[str, Any] | None = None  #: the rig's own errors as it calibrated itself (mavcal.calib.rig_model)
    #: per phase, the values the firmware wrote itself (PX4's gyro learner), read before the phase began
    learned_by_firmware: dict[str, dict[str, float]] = field(default_factory=dict)
    outcome: dict[str, Any] | None = None  #: exit_code, error, phase
    extras: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: dict, what: str = "calibration.json") -> CalibrationRecord:
        if not isinstance(data, dict):
            raise InputError(f"{what}: expected a JSON object")
        _check_version(data, what)
        known, rest = _split(data, cls)
        sensors = known.pop("sensors", None)
        sensors = {} if sensors is None else sensors
        if not isinstance(sensors, dict):
            raise InputError(f"{what}: sensors must be an object keyed by sensor name")
        record = cls(**jsonable(known), extras=jsonable(rest))
        record.sensors = {str(n): SensorRecord.from_dict(s, n) for n, s in sensors.items()}
        return record

    def to_dict(self) -> dict[str, Any]:
        body = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("extras", "sensors")}
        return jsonable({"format_version": FORMAT_VERSION, **self.extras, **body, "sensors": self.sensors})

    @classmethod
    def read(cls, path: Path) -> CalibrationRecord:
        return cls.from_dict(read_json(path), str(path))


@dataclass
class SessionRecord:
    """One calibration's result (result.json, without ``backup``): what `mavcal calibrate --json`
    prints, what the store records and what the API's jobs report."""

    ok: bool = False
    exit_code: int = 1
    error: str | None = None
    bundle: Path | None = None
    identity: dict[str, Any] = field(default_factory=dict)
    calibration: CalibrationRecord = field(default_factory=CalibrationRecord)
    params: dict[str, float] = field(default_factory=dict)
    backup: dict[str, float] = field(default_factory=dict)
    verification: dict[str, Any] = field(default_factory=dict)
    restored: bool = False

    @classmethod
    def from_dict(cls, data: dict, what: str = "result.json") -> SessionRecord:
        if not isinstance(data, dict):
            raise InputError(f"{what}: expected a JSON object")
        known, _ = _split(data, cls)
        known = {k: v for k, v in known.items() if v is not None or k == "error"}
        calibration = CalibrationRecord.from_dict(known.pop("calibration", None) or {}, f"{what}: calibration")
        bundle = known.pop("bundle", None)
        return cls(**jsonable(known), bundle=None if bundle is None else Path(bundle), calibration=calibration)

    def to_dict(self) -> dict[str, Any]:
        return jsonable({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    def verdict(self) -> dict[str, Any]:
        """What --json prints and result.json holds: everything but the (large) parameter backup."""
        d = self.to_dict()
        d.pop("backup")
        return d

    @classmethod
    def read(cls, path: Path) -> SessionRecord:
        return cls.from_dict(read_json(path), str(path))
