"""Everything `calibrate` is given, checked before a session folder, a progress line, the rig or the FC.

A usage error (a connection string that does not parse, an unknown plan, an output folder that cannot
be written, a local gravity or field intensity not found on Earth, a bad rig config, no rig or two) is
an InputError (exit 2) and leaves nothing behind. The rig comes last: finding it is the only check that
opens serial ports.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mavcal.errors import InputError
from mavcal.rig.discovery import RigChoice
from mavcal.rig.plans import Plan
from mavcal.service import options

#: Where sessions go when --out is not given (relative to the working directory).
SESSIONS_DIR = Path("mavcal-sessions")


@dataclass(frozen=True)
class Inputs:
    rig: RigChoice
    plan: Plan


def check_inputs(opts) -> Inputs:
    """``opts`` (CalibrateOptions) checked and resolved; InputError naming the first bad one."""
    from mavcal.mavlink_bridge.connection import parse_connection
    from mavcal.rig import discovery

    endpoint = parse_connection(opts.fc)
    plan = check_options(opts)
    exclude = (endpoint.device,) if endpoint.is_serial else ()
    rig = discovery.resolve(opts.rig, opts.rig_config, exclude)
    if rig.config.port.startswith("/") and not os.path.exists(rig.config.port):
        raise InputError(f"rig port {rig.config.port} does not exist (from {rig.source}); is the adapter plugged in?")
    return Inputs(rig, plan)


def check_options(opts) -> Plan:
    """The checks that need neither the FC nor the rig (the demo makes them before it starts the bench)."""
    from mavcal.rig import plans

    plan = plans.resolve(opts.plan)
    check_writable(opts.out if opts.out is not None else SESSIONS_DIR)
    options.check(opts)  # ranges, choices and Earth's gravity and field: the options' one definition
    options.signing_key(opts)  # a key file that cannot be read, or an empty key
    return plan


def check_writable(folder: Path) -> None:
    """``folder`` can be created (or is a folder) and written by this user."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"output folder {folder}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"output folder {folder}: {existing} is not writable")
