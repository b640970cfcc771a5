"""Pick the parameter map of an autopilot by the name the bridge reports ("ardupilot" or "px4")."""

from __future__ import annotations

from types import ModuleType

from mavcal.errors import InputError
from mavcal.params import ardupilot, px4

FLAVOURS = {"ardupilot": ardupilot, "px4": px4}


def firmware(flavour: str) -> ModuleType:
    """The module with ``chain``, ``neutral``, ``instances``, ``needs_reboot`` and the names for a flavour."""
    try:
        return FLAVOURS[flavour]
    except KeyError:
        raise InputError(f"unknown autopilot {flavour!r} (expected one of {', '.join(FLAVOURS)})") from None
