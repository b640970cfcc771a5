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
    verify_rms_deg = 2.0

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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavcal import tomlfile
from mavcal.errors import InputError, brief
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
    signing_key_file: Path | None = None
    sysid: int | None = None  #: the vehicle's MAVLink system id, when several autopilots share its link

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
        raise InputError(f"{self.path}: no rig named {brief(name)}")


def load_manifest(path: str | Path) -> Manifest:
    """Read and validate a manifest; any problem is an InputError naming the key (or the TOML line)."""
    path = Path(path)
    return parse_manifest(tomlfile.load(path, "manifest"), path)


def parse_manifest(data: dict[str, Any], path: Path) -> Manifest:
    top = tomlfile.Table(data, str(path))
    top.only("batch", "rigs", "vehicles")
    batch = _parse_batch(top.table("batch"), path)
    rigs = [_parse_rig(item, path.parent) for item in top.array("rigs")]
    vehicles = [_parse_vehicle(item, path.parent) for item in top.array("vehicles", required=False)]
    _unique([r.name for r in rigs], f"{path}: rigs")
    _unique([v.name for v in vehicles], f"{path}: vehicles")
    _unique([v.uid for v in vehicles if v.uid is not None], f"{path}: vehicles uid")
    names = {r.name for r in rigs}
    for i, vehicle in enumerate(vehicles):
        if vehicle.rig is not None and vehicle.rig not in names:
            raise InputError(f"{path}: vehicles[{i}].rig: no rig named {brief(vehicle.rig)}")
    return Manifest(path=path, batch=batch, rigs=rigs, vehicles=vehicles)


def resolve_store_url(url: str, base: Path) -> str:
    """Make a relative SQLite path relative to ``base`` (the manifest's folder), not to the cwd."""
    prefix = "sqlite:///"
    if url.startswith(prefix) and not url.startswith(prefix + "/") and url != prefix + ":memory:":
        return prefix + str((base / url[len(prefix) :]).resolve())
    return url


def _parse_batch(table: tomlfile.Table, path: Path) -> BatchOptions:
    table.only(*BATCH_OWN, *(options.manifest_key(f) for f in options.options("batch")))
    base = path.parent
    timeout = table.get("detect_timeout", float, 600.0)
    if timeout <= 0:
        raise table.fail(f"{table.name('detect_timeout')} = {timeout} must be positive")
    return BatchOptions(
        name=table.get("name", str, path.stem),
        store=resolve_store_url(table.get("store", str, "sqlite:///fleet.db"), base),
        out=base / table.get("out", str, "sessions"),
        mount=table.get("mount", str, "detect", choices=MOUNT_MODES),
        detect_timeout=timeout,
        **{f.name: value for f, value in _given(table, "batch", base).items()},
    )


def _parse_rig(table: tomlfile.Table, base: Path) -> RigSpec:
    table.only("name", "port", "config", "fc")
    port, config = table.get("port", str, None), table.get("config", str, None)
    if (port is None) == (config is None):
        raise table.fail(f"{table.path}: give exactly one of port or config")
    folder = None if config is None else base / config
    return RigSpec(name=table.get("name", str), fc=table.get("fc", str), port=port, config=folder)


def _parse_vehicle(table: tomlfile.Table, base: Path) -> VehicleSpec:
    table.only(*VEHICLE_OWN, *(options.manifest_key(f) for f in options.options("vehicle")))
    given = {options.manifest_key(f): v for f, v in _given(table, "vehicle", base).items()}
    return VehicleSpec(name=table.get("name", str), rig=table.get("rig", str, None), **given)


def _given(table: tomlfile.Table, surface: str, base: Path) -> dict[Any, Any]:
    """The session options of ``surface`` that ``table`` gives, typed and checked (mavcal.service.options);
    a file relative to ``base`` (the manifest's folder)."""
    found = {}
    for f in options.options(surface):
        key, kind = options.manifest_key(f), options.kind(f)
        if key not in table:
            continue
        value = base / table.get(key, str) if kind is Path else table.get(key, kind)
        if kind is dict:
            numbers = table.table(key)
            value = {name: numbers.get(name, float) for name in value}
        options.spec(f.name).check(table.name(key), value, table.source)
        found[f] = value
    return found


def _unique(values: list[Any], where: str) -> None:
    seen: set[Any] = set()
    for value in values:
        if value in seen:
            raise InputError(f"{where}: {brief(value)} appears twice")
        seen.add(value)
