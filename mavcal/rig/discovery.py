"""Which rig to use when the user names none: the station's rig config, else the one port where the rig answers.

Order (one decision, used by `calibrate`, `rig check` and `rig setup`): ``--rig PORT`` / ``--rig-config
FILE``; the station's rig config, written by `mavcal rig setup`, at ``$MAVCAL_RIG_CONFIG`` or else
``$XDG_CONFIG_HOME/mavcal/rig.toml`` (``~/.config/mavcal/rig.toml``); else a scan.

What the scan opens: the USB serial adapters pyserial lists (/dev/ttyUSB*, /dev/ttyACM*; a ROBOTIS
U2D2 first, then other FTDI adapters, then the rest), and the paths that match the globs in
``$MAVCAL_RIG_PORTS`` (``:``-separated; for virtual ports: the bench's ``--serial-link``, a socat link).
It never opens /dev/pts/* or legacy UARTs (ttyS*) by itself (a terminal or a modem would get the pings),
nor a flight controller's own USB port (known autopilot USB ids, and the --fc device).
On each port it pings IDs 1-3 at the XL330 baud rates (factory 57600 first) with a short reply window
and stops at the first baud where anything answers, then looks once more at 57600 and 1M with a long
window (a loaded host may hold a reply back); a silent port costs about 1.5 s, ports are scanned side
by side. The rig is the one port where three XL330-M288-T answer as IDs 1, 2 and 3.
"""

from __future__ import annotations

import glob
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from mavcal.errors import InputError, MavcalError
from mavcal.rig import config as rig_config
from mavcal.rig.config import RigConfig

STATION_CONFIG_ENV = "MAVCAL_RIG_CONFIG"
PORTS_ENV = "MAVCAL_RIG_PORTS"
RIG_IDS = (1, 2, 3)
#: Reply window of the second, slow look (ms); the first pass waits 25 ms (BusProbe's default).
SLOW_REPLY_MS = 150.0
#: Scan order of the baud rates: the factory default first, then the fast rates people set.
SCAN_BAUDS = (57600, 1_000_000, 115200, 2_000_000, 3_000_000, 4_000_000, 9600)
#: USB ids of the Dynamixel adapters, most specific first: ROBOTIS U2D2 (FTDI FT232H), USB2Dynamixel (FT232R).
ADAPTERS = {(0x0403, 0x6014): "U2D2", (0x0403, 0x6001): "FTDI FT232R (USB2Dynamixel?)"}
FTDI_VID = 0x0403
#: Autopilots on USB are not pinged (a MAVLink link may be open on them): PX4/3DR, CubePilot, Holybro vendor
#: ids and ArduPilot's ChibiOS ids on pid.codes.
AUTOPILOT_VIDS = {0x26AC, 0x2DAE, 0x3162}
AUTOPILOT_IDS = {(0x1209, 0x5740), (0x1209, 0x5741)}
HOW_TO_CHOOSE = (
    "give --rig PORT or --rig-config FILE, run `mavcal rig setup`, or list virtual ports in "
    f"${PORTS_ENV} (e.g. /tmp/bench/rig*)"
)


class RigNotFound(InputError):
    """No rig, or more than one: a usage question (exit 2), answered by naming the rig."""


@dataclass(frozen=True)
class Candidate:
    path: str
    label: str  #: where it came from: "U2D2 0403:6014", "USB 1a86:7523", "$MAVCAL_RIG_PORTS"


@dataclass(frozen=True)
class PortScan:
    """What answered on one port: the baud at which anything did and the model number per ID there."""

    candidate: Candidate
    baud: int | None = None
    models: dict[int, int] = field(default_factory=dict)
    error: str | None = None

    @property
    def is_rig(self) -> bool:
        from mavcal.rig.driver import MODEL_XL330_M288

        return all(self.models.get(i) == MODEL_XL330_M288 for i in RIG_IDS)

    def __str__(self) -> str:
        where = f"{self.candidate.path} ({self.candidate.label})"
        if self.error:
            return f"{where}: {self.error}"
        if self.baud is None:
            return f"{where}: no servo answered IDs 1-3 at any baud"
        found = ", ".join(f"ID {i} model {m}" for i, m in sorted(self.models.items()))
        return f"{where}: {found} at {self.baud} baud"


@dataclass(frozen=True)
class RigChoice:
    """The rig config to use and where it came from, in words for the user."""

    config: RigConfig
    source: str


def station_config_path() -> Path:
    """The station's rig config: $MAVCAL_RIG_CONFIG, else $XDG_CONFIG_HOME/mavcal/rig.toml."""
    if os.environ.get(STATION_CONFIG_ENV):
        return Path(os.environ[STATION_CONFIG_ENV]).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base) / "mavcal" / "rig.toml"


def resolve(rig: str | None = None, config_file: str | Path | None = None, exclude: tuple[str, ...] = ()) -> RigChoice:
    """The rig to use: the options, the station's config, or the scan's single rig (RigNotFound otherwise).
    ``exclude``: serial devices not to scan (the FC's own port)."""
    if config_file is not None:
        cfg = rig_config.load(config_file)
        if rig:
            return RigChoice(cfg.with_port(rig), f"{rig} with the rig config {config_file}")
        return RigChoice(cfg, f"the rig config {config_file}")
    if rig:
        return RigChoice(RigConfig().with_port(rig), f"{rig} with the default rig config")
    station = station_config_path()
    if station.exists():
        cfg = rig_config.load(station)
        return RigChoice(cfg, f"the station's rig config {station} ({cfg.port} at {cfg.baud} baud)")
    cfg = pick(scan(exclude=exclude))
    return RigChoice(cfg, f"found on {cfg.port} at {cfg.baud} baud (three XL330, IDs 1-3)")


def pick(scans: list[PortScan]) -> RigConfig:
    """The default rig config on the one port where the rig answered; RigNotFound listing what was seen."""
    rigs = [s for s in scans if s.is_rig]
    if len(rigs) == 1:
        return RigConfig(port=rigs[0].candidate.path, baud=rigs[0].baud)
    seen = "; ".join(str(s) for s in scans) or "no USB serial adapter and nothing in $" + PORTS_ENV
    if not rigs:
        raise RigNotFound(f"no rig found (looked at: {seen}): {HOW_TO_CHOOSE}")
    names = " and ".join(f"{s.candidate.path} ({s.baud} baud)" for s in rigs)
    raise RigNotFound(f"{len(rigs)} rigs found: {names}; choose one with --rig PORT or --rig-config FILE")


def candidates(exclude: tuple[str, ...] = ()) -> list[Candidate]:
    """USB serial adapters (Dynamixel adapters first), then the $MAVCAL_RIG_PORTS matches; each device once."""
    from serial.tools import list_ports

    usb = [
        p
        for p in list_ports.comports()
        if p.vid is not None and p.vid not in AUTOPILOT_VIDS and (p.vid, p.pid) not in AUTOPILOT_IDS
    ]
    usb.sort(key=lambda p: (0 if (p.vid, p.pid) in ADAPTERS else 1 if p.vid == FTDI_VID else 2, p.device))
    found = [Candidate(p.device, f"{ADAPTERS.get((p.vid, p.pid), 'USB')} {p.vid:04x}:{p.pid:04x}") for p in usb]
    for pattern in filter(None, os.environ.get(PORTS_ENV, "").split(os.pathsep)):
        found += [Candidate(path, f"${PORTS_ENV}") for path in sorted(glob.glob(os.path.expanduser(pattern)))]
    skip = {os.path.realpath(p) for p in exclude}
    unique: dict[str, Candidate] = {}
    for c in found:
        real = os.path.realpath(c.path)
        if real not in skip and real not in unique:
            unique[real] = c
    return list(unique.values())


def scan(exclude: tuple[str, ...] = (), bauds: tuple[int, ...] = SCAN_BAUDS) -> list[PortScan]:
    """Every candidate port scanned, side by side."""
    ports = candidates(exclude)
    if not ports:
        return []
    with ThreadPoolExecutor(max_workers=min(8, len(ports))) as pool:
        return list(pool.map(lambda c: scan_port(c, bauds), ports))


def scan_port(candidate: Candidate, bauds: tuple[int, ...] = SCAN_BAUDS, ids: tuple[int, ...] = RIG_IDS) -> PortScan:
    """Ping ``ids`` at each baud until something answers; at that baud ask the silent IDs once more, slowly
    (a reply late on a loaded machine must not make a rig look incomplete, nor absent)."""
    from mavcal.rig.driver import BusProbe

    try:
        with BusProbe(candidate.path) as probe:
            # fast pass over every baud, then a slow one at the two usual rates (57600, 1M): a busy host
            # can hold a reply past the short window, and a rig must not look absent for that
            for baud, margin in [(b, None) for b in bauds] + [(b, SLOW_REPLY_MS) for b in bauds[:2]]:
                probe.set_baud(baud)
                models = {i: m for i in ids if (m := probe.ping(i, margin_ms=margin)) is not None}
                if models:
                    for i in set(ids) - set(models):
                        if (m := probe.ping(i, margin_ms=SLOW_REPLY_MS)) is not None:
                            models[i] = m
                    return PortScan(candidate, baud, models)
    except MavcalError as exc:
        return PortScan(candidate, error=str(exc))
    return PortScan(candidate)
