"""How the tests compare a vehicle's parameters with what mavcal left on it (its backup, or the backup and an
upload): as the parameter files write them, without what the firmware writes by itself. That set is the product's
own (mavcal.params.upload.firmware_owned), so a test never keeps a second list of boot-time learners."""

from __future__ import annotations

from collections.abc import Mapping

from mavcal.params import files
from mavcal.params.upload import firmware_owned


def changed_parameters(
    expected: Mapping[str, float], now: Mapping[str, float], flavour: str = "ardupilot"
) -> dict[str, tuple[str, str]]:
    """The names of ``expected`` whose value on the vehicle (``now``) is another: {name: (expected, now)}, both as
    the parameter files write them. What the firmware owns is judged on ``expected`` (the values that should be in
    force); names missing from ``now`` are not compared (a plain fetch leaves out ArduPilot's unlisted CUST_ROTn_*)."""
    owned = firmware_owned(flavour, expected)
    pairs = {n: (files.format_value(v), files.format_value(now[n])) for n, v in expected.items() if n in now}
    return {n: pair for n, pair in pairs.items() if n not in owned and pair[0] != pair[1]}
