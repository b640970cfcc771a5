"""pymavlink, imported once with MAVLink 2 forced (pymavlink defaults to MAVLink 1: deps.md §4)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # someone imported mavutil before us without MAVLINK20
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("ardupilotmega")


def mavlink():
    """The generated dialect module (re-read: set_dialect replaces it)."""
    return mavutil.mavlink


GCS_SYSID = 255  #: our own MAVLink identity, as ground stations use
GCS_COMPID = 190  #: MAV_COMP_ID_MISSIONPLANNER
