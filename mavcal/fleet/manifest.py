"""The fleet manifest: which vehicles to calibrate on which rigs, and how (a TOML file).

Schema (every key not marked optional is required; unknown keys are refused so typos surface)::

    [batch]                         # optional table
    name = "line-3"                 # optional, default: the manifest file's stem; resume key in the store
    plan = "fast"                   # optional, "fast" | "paper" | a plan file path (default "fast")
    upload = true                   # optional, upload the fitted parameters (default true)
    store = "sqlite:///fleet.db"    # optional, SQLAlchemy URL; default: fleet.db next to the manifest
                                    #   (postgresql+psycopg://user:pw@host/db when stations share one)
    out = "sessions"                # optional, folder for the session bundles (relative to the manifest)
    mount = "detect"                # optional, "detect": wait for a heartbeat with a new uid on the rig's
                                    #   link; "prompt": ask the operator to press Enter (default "detect")
    detect_timeout = 600.0          # optional, s to wait for the next FC's heartbeat
    gravity = 9.80665               # optional, local gravity at the station, m/s² (default: the session's)
    field_intensity = 0.4595        # optional, local magnetic field, gauss (default: keep the compass's scale)
    [batch.thresholds]              # optional, acceptance thresholds handed to the session (name = number)
    attitude_error_deg = 2.0

    [[rigs]]                        # one table per rig, at least one
    name = "rig-a"
    port = "/dev/ttyUSB0"           # the servo bus; or config = "rig-a.toml" (a rig config file); not both
    fc = "udpin:127.0.0.1:14550"    # the FC link of the board mounted on this rig

    [[vehicles]]                    # one table per vehicle (`fleet run` needs at least one)
    name = "quad-01"                # unique
    uid = 0x1234                    # optional, the FC's expected uid (AUTOPILOT_VERSION.uid)
    autopilot = "auto"              # optional, "auto" | "ardupilot" | "px4"
    rig = "rig-a"                   # optional, pin to a rig; unpinned vehicles go to whichever rig is free
    connection = "udpin:..."        # optional, overrides the rig's fc link for this vehicle

Relative paths are resolved against the manifest's folder. The session's options among these keys
(plan, upload, thresholds, gravity, field_intensity; a vehicle's uid, autopilot, connection) are defined
once in mavcal.service.options and checked by it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavcal.errors import InputError
from mavcal.service import options

MOUNT_MODES = ("detect", "prompt")
#: the keys of [batch] and [[vehicles]] that are not session options
BATCH_OWN = ("name", "store", "out", "mount", "detect_timeout")
VEHICLE_OWN = ("name", "rig")


@dataclass(frozen=True)
class RigSpec:
    name: str
    fc: str
    port: str | None = None
    config: Path | None = None


@dataclass(frozen=True)
class VehicleSpec:
    name: str
    uid: int | None = None
    autopilot: str = "auto"
    rig: str | None = None
    connection: str | None = None

    def session_options(self) -> dict[str, Any]:
        """This vehicle's session options by their names in mavcal.service.options (None: the default)."""
        return {f.name: getattr(self, options.manifest_key(f)) for f in options.options("vehicle")}


@dataclass(frozen=True)
class BatchOptions:
    name: str
    store: str
    out: Path
    plan: str = "fast"
    upload: bool = True
    mount: str = "detect"
    detect_timeout: float = 600.0
    thresholds: dict[str, float] = field(default_factory=dict)
    gravity: float | None = None
    field_intensity: float | None = None

    def session_options(self) -> dict[str, Any]:
        """The batch's session options by their names in mavcal.service.options (None: the default)."""
        return {f.name: getattr(self, f.name) for f in options.options("batch")}


@dataclass(frozen=True)
class Manifest:
    path: Path
    batch: BatchOptions
    rigs: list[RigSpec]
    vehicles: list[VehicleSpec]

    def rig(self, name: str) -> RigSpec:
        for rig in self.rigs:
            if rig.name == name:
                return rig
        raise InputError(f"{self.path}: no rig named {name!r}")


def load_manifest(path: str | Path) -> Manifest:
    """Read and validate a manifest; any problem is an InputError naming the key (or the TOML line)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read manifest {path}: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from exc
    return parse_manifest(data, path)


def parse_manifest(data: dict[str, Any], path: Path) -> Manifest:
    base = path.parent
    _only(data, {"batch", "rigs", "vehicles"}, f"{path}")
    batch = _parse_batch(_table(data, "batch", path), path)
    rigs = [_parse_rig(item, f"{path}: rigs[{i}]", base) for i, item in enumerate(_array(data, "rigs", path))]
    vehicles = [
        _parse_vehicle(item, f"{path}: vehicles[{i}]")
        for i, item in enumerate(_array(data, "vehicles", path, required=False))
    ]
    _unique([r.name for r in rigs], f"{path}: rigs")
    _unique([v.name for v in vehicles], f"{path}: vehicles")
    _unique([v.uid for v in vehicles if v.uid is not None], f"{path}: vehicles uid")
    names = {r.name for r in rigs}
    for i, vehicle in enumerate(vehicles):
        if vehicle.rig is not None and vehicle.rig not in names:
            raise InputError(f"{path}: vehicles[{i}].rig: no rig named {vehicle.rig!r}")
    return Manifest(path=path, batch=batch, rigs=rigs, vehicles=vehicles)


def resolve_store_url(url: str, base: Path) -> str:
    """Make a relative SQLite path relative to ``base`` (the manifest's folder), not to the cwd."""
    prefix = "sqlite:///"
    if url.startswith(prefix) and not url.startswith(prefix + "/") and url != prefix + ":memory:":
        return prefix + str((base / url[len(prefix) :]).resolve())
    return url


def _parse_batch(table: dict[str, Any], path: Path) -> BatchOptions:
    where = f"{path}: batch"
    _only(table, set(BATCH_OWN) | {options.manifest_key(f) for f in options.options("batch")}, where)
    base = path.parent
    mount = _get(table, "mount", str, where, "detect")
    if mount not in MOUNT_MODES:
        raise InputError(f"{where}.mount: expected one of {', '.join(MOUNT_MODES)}, got {mount!r}")
    timeout = float(_get(table, "detect_timeout", (int, float), where, 600.0))
    if timeout <= 0:
        raise InputError(f"{where}.detect_timeout: must be positive, got {timeout}")
    store = _get(table, "store", str, where, "sqlite:///fleet.db")
    return BatchOptions(
        name=_get(table, "name", str, where, path.stem),
        store=resolve_store_url(store, base),
        out=base / _get(table, "out", str, where, "sessions"),
        mount=mount,
        detect_timeout=timeout,
        **_session_options(table, "batch", where),
    )


def _parse_rig(item: Any, where: str, base: Path) -> RigSpec:
    if not isinstance(item, dict):
        raise InputError(f"{where}: expected a table, got {item!r}")
    _only(item, {"name", "port", "config", "fc"}, where)
    port = _get(item, "port", str, where, None)
    config = _get(item, "config", str, where, None)
    if (port is None) == (config is None):
        raise InputError(f"{where}: give exactly one of port or config")
    return RigSpec(
        name=_get(item, "name", str, where),
        fc=_get(item, "fc", str, where),
        port=port,
        config=None if config is None else base / config,
    )


def _parse_vehicle(item: Any, where: str) -> VehicleSpec:
    if not isinstance(item, dict):
        raise InputError(f"{where}: expected a table, got {item!r}")
    _only(item, set(VEHICLE_OWN) | {options.manifest_key(f) for f in options.options("vehicle")}, where)
    given = {options.manifest_key(f): v for f, v in _given(item, "vehicle", where).items()}
    return VehicleSpec(name=_get(item, "name", str, where), rig=_get(item, "rig", str, where, None), **given)


def _given(table: dict[str, Any], surface: str, where: str) -> dict[Any, Any]:
    """The session options of ``surface`` that ``table`` gives, typed and checked (mavcal.service.options)."""
    found = {}
    for f in options.options(surface):
        key, kind = options.manifest_key(f), options.kind(f)
        if key not in table:
            continue
        value = _get(table, key, (int, float) if kind is float else kind, where)
        if kind is dict:
            for name, number in value.items():
                if isinstance(number, bool) or not isinstance(number, int | float):
                    raise InputError(f"{where}.{key}.{name}: expected a number, got {number!r}")
            value = {name: float(number) for name, number in value.items()}
        elif kind in (int, float):
            options.spec(f.name).check(key, value, where)
            value = kind(value)
        else:
            options.spec(f.name).check(key, value, where)
        found[f] = value
    return found


def _session_options(table: dict[str, Any], surface: str, where: str) -> dict[str, Any]:
    return {f.name: value for f, value in _given(table, surface, where).items()}


_REQUIRED = object()


def _get(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str, default: Any = _REQUIRED):
    if key not in table:
        if default is _REQUIRED:
            raise InputError(f"{where}.{key}: missing")
        return default
    value = table[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise InputError(f"{where}.{key}: expected {names}, got {value!r}")
    if isinstance(value, str) and not value.strip():
        raise InputError(f"{where}.{key}: must not be empty")
    return value


def _table(data: dict[str, Any], key: str, path: Path) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise InputError(f"{path}: {key}: expected a table, got {value!r}")
    return value


def _array(data: dict[str, Any], key: str, path: Path, required: bool = True) -> list[Any]:
    value = data.get(key)
    if value is None and not required:
        return []
    if value is None:
        raise InputError(f"{path}: {key}: missing (add at least one [[{key}]] table)")
    if not isinstance(value, list) or not value:
        raise InputError(f"{path}: {key}: expected at least one [[{key}]] table")
    return value


def _only(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def _unique(values: list[Any], where: str) -> None:
    seen: set[Any] = set()
    for value in values:
        if value in seen:
            raise InputError(f"{where}: {value!r} appears twice")
        seen.add(value)
