"""The calibrate options, defined once: the session's CalibrateOptions, and from its fields the
`mavcal calibrate` flags, the HTTP API's JobRequest and the fleet manifest's keys.

Each field says what it means (``help``), what it accepts (``choices``, a range) and where it can be
set (``surfaces``): "cli", "api", "batch" (the manifest's [batch] table) or "vehicle" (a [[vehicles]]
table, under ``manifest_key`` where the manifest names it differently). In the API and the manifest an
option left out means the session's default.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavcal.conventions.constants import G0
from mavcal.errors import InputError, brief
from mavcal.params import AUTOPILOT_NAMES

SURFACES = ("cli", "api", "batch", "vehicle")


@dataclass(frozen=True)
class Spec:
    help: str
    surfaces: tuple[str, ...]
    choices: tuple[str, ...] | None = None
    gt: float | None = None  #: the value must be above this
    ge: float | None = None
    lt: float | None = None
    manifest_key: str | None = None
    exclusive: str | None = None  #: options sharing this name are given one at a time (the rig)
    #: (lo, hi, unit): what Earth's surface has; a value outside is a typo (another unit) and refused
    on_earth: tuple[float, float, str] | None = None
    keys: tuple[str, ...] | None = None  #: a NAME=NUMBER option: the names it knows (each number finite, > 0)

    def problem(self, label: str, value: Any) -> str | None:
        """What is wrong with ``value`` (outside the choices, the range, or Earth's values), ``label`` naming it."""
        if value is None:
            return None
        if self.keys is not None:
            return _named_numbers(label, value, self.keys)
        if self.choices is not None and value not in self.choices:
            return f"{label}: expected one of {', '.join(self.choices)}, got {brief(value)}"
        for bound, ok, words in ((self.gt, lambda b: value > b, "above"), (self.ge, lambda b: value >= b, "at least")):
            if bound is not None and not ok(bound):
                return f"{label}: must be {words} {bound:g}, got {value}"
        if self.lt is not None and not value < self.lt:
            return f"{label}: must be below {self.lt:g}, got {value}"
        if self.on_earth is not None and not self.on_earth[0] <= value <= self.on_earth[1]:
            lo, hi, unit = self.on_earth
            return f"{label} {value} {unit} is not one found on Earth's surface ({lo}..{hi} {unit})"
        return None

    def check(self, label: str, value: Any, where: str = "") -> None:
        """InputError (``where``: e.g. the file) when :meth:`problem` finds something."""
        problem = self.problem(label, value)
        if problem is not None:
            raise InputError(f"{where}: {problem}" if where else problem)


def _named_numbers(label: str, value: dict, keys: tuple[str, ...]) -> str | None:
    for name, number in value.items():
        if name not in keys:
            return f"{label}: unknown name {brief(name)} (known: {', '.join(keys)})"
        if isinstance(number, bool) or not isinstance(number, int | float) or not 0 < number < math.inf:
            return f"{label}: {name} = {brief(number)} must be a positive number"
    return None


#: acceptance thresholds (overridable): attitude error after calibration on the verify maneuvers, deg
DEFAULT_THRESHOLDS = {"verify_rms_deg": 1.0, "verify_max_deg": 3.0}


def _option(default: Any = None, *, factory: Any = None, **spec: Any) -> Any:
    """A CalibrateOptions field with its Spec (``default=dataclasses.MISSING``: required)."""
    meta = {"spec": Spec(**spec)}
    return field(default_factory=factory, metadata=meta) if factory else field(default=default, metadata=meta)


@dataclass
class CalibrateOptions:
    fc: str = _option(
        dataclasses.MISSING, help="FC connection: udp:14550, udpin:H:P, udpout:H:P, tcp:H:P, /dev/ttyACM0,115200",
        surfaces=("cli", "api", "vehicle"), manifest_key="connection",
    )  # fmt: skip
    rig: str | None = _option(
        help="rig serial port (e.g. /dev/ttyUSB0) with the default rig config", surfaces=("cli",), exclusive="rig"
    )
    rig_config: Path | None = _option(help="rig config TOML (see README)", surfaces=("cli",), exclusive="rig")
    plan: str = _option(
        "fast",
        help="fast (default), precise (fast with 4 s holds: for noisy boards), fast-hold (fast with a 2 min still hold "
        "for the noise), paper, or a plan file",
        surfaces=("cli", "api", "batch"),
    )
    autopilot: str = _option(
        "auto", help="the autopilot expected on the link", choices=("auto", *AUTOPILOT_NAMES),
        surfaces=("cli", "api", "vehicle"),
    )  # fmt: skip
    upload: bool = _option(True, help="upload the result (default; off: fit and verify, change nothing)",
                           surfaces=("cli", "api", "batch"))  # fmt: skip
    out: Path | None = _option(help="session folder (default: a new one under ./mavcal-sessions)", surfaces=("cli",))
    fc_sysid: int | None = _option(
        help="MAVLink system id of the vehicle when several answer", ge=1, lt=256, surfaces=("cli", "vehicle"),
        manifest_key="sysid",
    )  # fmt: skip
    signing_key: str | None = _option(
        help="MAVLink 2 signing: 64 hex digits or a passphrase (MAVProxy's); never written to the session",
        surfaces=("cli",), exclusive="signing",
    )  # fmt: skip
    signing_key_file: Path | None = _option(
        help="MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase)",
        surfaces=("cli", "vehicle"), exclusive="signing",
    )  # fmt: skip
    expected_uid: int | None = _option(
        help="refuse any FC but this one (AUTOPILOT_VERSION.uid)", ge=0, lt=2**64,
        surfaces=("cli", "api", "vehicle"), manifest_key="uid",
    )  # fmt: skip
    thresholds: dict[str, float] = _option(
        factory=dict, help="acceptance thresholds, e.g. verify_rms_deg=1.0 (default: the session's)",
        surfaces=("cli", "api", "batch"), keys=tuple(DEFAULT_THRESHOLDS),
    )  # fmt: skip
    # Earth's surface has 9.76-9.83 m/s² and 0.22-0.67 gauss: the margins catch cm/s², nT and microtesla
    gravity: float = _option(G0, help="local gravity magnitude, m/s² (default: standard, as the autopilots assume)",
                             gt=0, on_earth=(9.7, 9.9, "m/s²"), surfaces=("cli", "api", "batch"))  # fmt: skip
    field_intensity: float | None = _option(
        help="local magnetic field intensity, gauss (default: keep the compass's own scale)", gt=0,
        on_earth=(0.2, 0.7, "gauss"), surfaces=("cli", "api", "batch"),
    )  # fmt: skip
    envelope: str = _option(
        "flight", help="orientations the projection fits offsets and scales for: flight (level and within 45 deg, "
        "the level tilt zeroed by the level trim; default) or sphere (every orientation)",
        choices=("flight", "sphere"), surfaces=("cli", "api"),
    )  # fmt: skip


def check(opts: CalibrateOptions) -> None:
    """InputError naming the first option outside its choices, its range or what Earth's surface has."""
    for f in dataclasses.fields(opts):
        f.metadata["spec"].check(f.name.replace("_", " "), getattr(opts, f.name))


def signing_key(opts: CalibrateOptions) -> bytes | None:
    """The 32-byte key the link signs with: the key text, the key file, else $MAVCAL_SIGNING_KEY, else None."""
    from mavcal.mavlink_bridge.vehicle import key_from_text, load_signing_key

    return key_from_text(opts.signing_key) if opts.signing_key is not None else load_signing_key(opts.signing_key_file)


def spec(name: str) -> Spec:
    return _FIELDS[name].metadata["spec"]


def options(surface: str) -> list[dataclasses.Field]:
    """The options one surface can set, in their order of definition."""
    return [f for f in dataclasses.fields(CalibrateOptions) if surface in f.metadata["spec"].surfaces]


def manifest_key(f: dataclasses.Field) -> str:
    return f.metadata["spec"].manifest_key or f.name


def kind(f: dataclasses.Field) -> type:
    """The option's value type without its None: str, int, float, bool, Path or dict."""
    hint = _HINTS[f.name]
    if isinstance(hint, types.UnionType):
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    return typing.get_origin(hint) or hint


_FIELDS = {f.name: f for f in dataclasses.fields(CalibrateOptions)}
_HINTS = typing.get_type_hints(CalibrateOptions)
