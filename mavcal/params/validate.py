"""Refuse a parameter set before anything is sent: ranges, sanity limits and pre-arm traps.

Every violation names the parameter, the value and the limit (autopilot_facts.md §1.3-1.5, §2.1-2.3,
§4.2). The rules and pre-arm checks are each autopilot's (``Autopilot.rules``, ``prearm_problems``):
the firmware's documented ranges; where the firmware enforces nothing (ArduPilot uses INS_ACCSCAL as
stored) the documented range is the sanity limit.
"""

from __future__ import annotations

import math
import re

import numpy as np

from mavcal.errors import ParamError
from mavcal.params.autopilot import Autopilot, autopilot
from mavcal.params.values import Params

FLOAT32_MAX = float(np.finfo(np.float32).max)
def _range_violations(ap: Autopilot, values: Params) -> list[str]:
    found = []
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
            found.append(f"{name}={value!r} is not a number")
            continue
        if not math.isfinite(value) or abs(value) > FLOAT32_MAX:
            found.append(f"{name}={value} is not a finite float32")
            continue
        for pattern, accepts, limit in ap.rules:
            if re.fullmatch(pattern, name) and not accepts(value):
                found.append(f"{name}={value:.9g} is outside {limit}")
    return found


def validate(flavour: str, values: Params, current: Params | None = None, *, prearm: bool = True) -> None:
    """Raise ParamError listing every violation in ``values`` (checked against ``current`` if given).

    ``prearm=False`` skips the checks that only matter for flying (zero offsets, device-id slots),
    for neutral values that are meant to be temporary.
    """
    ap = autopilot(flavour)  # an unknown name is a usage error (exit 2), as everywhere
    found = []
    if current is not None:
        found += [f"{n} does not exist on this vehicle" for n in values if n not in current]
    found += _range_violations(ap, values)
    if prearm and not found:
        found += ap.prearm_problems({**(current or {}), **values}, values)
    if found:
        raise ParamError("refused before sending anything: " + "; ".join(found))
