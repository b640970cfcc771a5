"""Connection strings as pymavlink and MAVProxy users write them, checked before anything opens."""

from __future__ import annotations

import re
from dataclasses import dataclass

from mavcal.errors import InputError

_HOSTPORT = re.compile(r"^(?P<host>[A-Za-z0-9_.\-]+):(?P<port>\d+)$")
_SCHEMES = ("udp", "udpin", "udpout", "tcp", "tcpin")
_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000)


@dataclass(frozen=True)
class Endpoint:
    """A checked connection: ``device`` is what pymavlink's mavlink_connection takes."""

    text: str  #: what the user wrote
    device: str
    baud: int = 115200
    is_serial: bool = False


def parse_connection(text: str) -> Endpoint:
    """``udp:PORT`` (listen), ``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P``, ``tcpin:H:P``, ``DEVICE[,BAUD]``."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"empty connection string {text!r}; expected e.g. udp:14550 or /dev/ttyACM0,115200")
    text = text.strip()
    scheme, sep, rest = text.partition(":")
    if sep and scheme in _SCHEMES:
        if scheme == "udp" and rest.isdigit():
            rest = f"0.0.0.0:{rest}"
            scheme = "udpin"
        match = _HOSTPORT.match(rest)
        if not match:
            raise InputError(f"connection {text!r}: expected {scheme}:HOST:PORT (or udp:PORT to listen)")
        _check_port(text, int(match["port"]))
        if scheme == "udp":
            scheme = "udpin"  # pymavlink's legacy udp:H:P listens
        return Endpoint(text, f"{scheme}:{rest}")
    device, comma, baud_text = text.partition(",")
    if not (device.startswith("/") or re.match(r"^COM\d+$", device, re.IGNORECASE)):
        raise InputError(
            f"connection {text!r}: not understood; use udp:PORT, udpin:HOST:PORT, udpout:HOST:PORT, "
            "tcp:HOST:PORT, tcpin:HOST:PORT or a serial DEVICE,BAUD"
        )
    baud = 115200
    if comma:
        if not baud_text.isdigit() or int(baud_text) not in _BAUDS:
            raise InputError(f"connection {text!r}: bad baud rate {baud_text!r}; use one of {_BAUDS}")
        baud = int(baud_text)
    return Endpoint(text, device, baud, is_serial=True)


def _check_port(text: str, port: int) -> None:
    if not 1 <= port <= 65535:
        raise InputError(f"connection {text!r}: port {port} out of range 1..65535")
