"""`mavcal rig setup`: a new station's rig from the box to a rig config, guided step by step.

Servos leave the factory as ID 1 at 57600 baud, so three on one bus would answer together. The setup
therefore takes them one at a time: the user connects only the yaw servo, then only the pitch, then only
the roll servo; each one found alone (at any ID 1-3 and any baud) gets its ID (yaw 1, pitch 2, roll 3)
and the chosen baud. A bus where three XL330 already answer as IDs 1-3 skips that part. Then the user
connects the chain, sets the rig level by hand (torque off) and the present encoder readings become the
zero pose; the config goes to the station's rig config, where `calibrate` and `rig check` find it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from mavcal.errors import InputError, RigError
from mavcal.rig import config as rig_config
from mavcal.rig import discovery
from mavcal.rig.config import AXES, DEFAULT_IDS, RigConfig

#: Where each servo sits, for the prompts (yaw at the base, the plate on roll).
PLACES = {"yaw": "the base", "pitch": "the first ring", "roll": "the plate"}
SETUP_ORDER = ("yaw", "pitch", "roll")


def run_setup(
    port: str | None,
    baud: int,
    path: Path,
    ask: Callable[[str], str],
    say: Callable[[str], None],
) -> RigConfig:
    """Set the rig up and write its config to ``path``; ``ask`` shows a prompt and waits (the user's Enter)."""
    from mavcal.rig.driver import MODEL_XL330_M288

    if baud not in rig_config.BAUD_RATES:
        raise InputError(f"--baud {baud} is not an XL330 baud rate {rig_config.BAUD_RATES}")
    candidate = _choose_port(port)
    say(f"servo bus: {candidate.path} ({candidate.label})")
    found = discovery.scan_port(candidate)
    if found.error:
        raise RigError(found.error)
    if found.is_rig:
        say(f"three XL330 answer as IDs 1-3 at {found.baud} baud: their IDs are set already")
        if found.baud != baud:
            _rebaud(candidate.path, found.baud, baud, say)
    else:
        say(f"seen: {found}; setting the servos up one at a time")
        for axis in SETUP_ORDER:
            ask(f"Connect ONLY the {axis} servo (at {PLACES[axis]}) to the adapter, power it, then press Enter")
            _assign(candidate, axis, baud, say)
        ask("Now connect all three servos in their chain (adapter - yaw - pitch - roll), then press Enter")
    ids = {axis: DEFAULT_IDS[axis] for axis in AXES}
    final = discovery.scan_port(candidate, bauds=(baud,))
    if not final.is_rig:
        raise RigError(f"after the setup: {final}; expected three XL330 (model {MODEL_XL330_M288}) as IDs 1-3")
    ask("Torque is off: set the rig to its zero pose by hand (plate level, yaw at its mark), then press Enter")
    cfg = RigConfig(port=_stable_path(candidate.path), baud=baud)
    zeros = read_zero(replace(cfg, port=candidate.path), ids)
    cfg = replace(cfg, joints={a: replace(cfg.joints[a], zero=zeros[a]) for a in AXES})
    if path.exists():
        say(f"replacing the rig config {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    rig_config.save(cfg, path)
    say("zero pose: " + ", ".join(f"{a} {zeros[a]}" for a in AXES) + " steps")
    say(f"rig config written to {path}; `mavcal rig check` moves each joint a little to try it")
    return cfg


def read_zero(cfg: RigConfig, ids: dict[str, int]) -> dict[str, int]:
    """Present encoder steps per joint, torque off (the pose the user set by hand)."""
    from mavcal.rig.driver import ServoBus

    bus = ServoBus(cfg.port, cfg.baud, ids)
    bus.open()
    try:
        bus.check()
        bus.set_torque(False)
        steps = bus.read_status().position
    finally:
        bus.close()
    return {a: int(s) for a, s in zip(ids, steps, strict=True)}


def _choose_port(port: str | None) -> discovery.Candidate:
    """The given port; else the one candidate where anything answers, or the only candidate there is."""
    if port:
        return discovery.Candidate(port, "given")
    scans = discovery.scan()
    answering = [s for s in scans if s.baud is not None]
    if len(answering) == 1:
        return answering[0].candidate
    if not scans:
        raise discovery.RigNotFound(
            f"no serial adapter found: plug in the U2D2, or give --rig PORT (virtual ports: ${discovery.PORTS_ENV})"
        )
    if len(scans) == 1:
        return scans[0].candidate  # factory servos answering together can look like silence
    seen = "; ".join(str(s) for s in scans)
    raise discovery.RigNotFound(f"which port is the rig's? {seen}: give it with --rig PORT")


def _assign(candidate: discovery.Candidate, axis: str, baud: int, say: Callable[[str], None]) -> None:
    """The one servo on the bus becomes ``axis``'s ID at ``baud``."""
    from mavcal.rig.driver import MODEL_XL330_M288, BusProbe

    lone = discovery.scan_port(candidate, ids=(1, 2, 3))
    if lone.baud is None:
        raise RigError(
            f"no servo answered on {candidate.path} (IDs 1-3, any baud): is the {axis} servo connected, powered "
            "and alone on the bus (two servos with one ID garble each other's answers)?"
        )
    if len(lone.models) != 1:
        raise RigError(f"{lone}: connect only the {axis} servo")
    (old_id, model), new_id = next(iter(lone.models.items())), DEFAULT_IDS[axis]
    if model != MODEL_XL330_M288:
        raise RigError(f"the {axis} servo is model {model}, expected {MODEL_XL330_M288} (XL330-M288-T)")
    with BusProbe(candidate.path) as probe:
        probe.set_baud(lone.baud)
        probe.torque_off(old_id)  # EEPROM items (ID, baud) refuse writes while the torque is on
        if new_id != old_id:
            probe.write_id(old_id, new_id)
        if baud != lone.baud:
            probe.write_baud(new_id, baud)
            probe.set_baud(baud)
        if probe.ping(new_id, margin_ms=150.0) != MODEL_XL330_M288:
            raise RigError(f"the {axis} servo does not answer as ID {new_id} at {baud} baud after the change")
    say(f"{axis}: ID {old_id} at {lone.baud} baud -> ID {new_id} at {baud} baud")


def _rebaud(port: str, old: int, new: int, say: Callable[[str], None]) -> None:
    from mavcal.rig.driver import MODEL_XL330_M288, BusProbe

    with BusProbe(port) as probe:
        probe.set_baud(old)
        for dxl_id in discovery.RIG_IDS:
            probe.torque_off(dxl_id)
            probe.write_baud(dxl_id, new)
        probe.set_baud(new)
        silent = [i for i in discovery.RIG_IDS if probe.ping(i, margin_ms=150.0) != MODEL_XL330_M288]
    if silent:
        raise RigError(f"IDs {silent} do not answer at {new} baud after the change")
    say(f"baud rate {old} -> {new}")


def _stable_path(port: str) -> str:
    """/dev/serial/by-id/... for a USB adapter (ttyUSB numbers change between plug-ins), else the port."""
    by_id = Path("/dev/serial/by-id")
    if by_id.is_dir():
        for link in sorted(by_id.iterdir()):
            if link.resolve() == Path(port).resolve():
                return str(link)
    return port
