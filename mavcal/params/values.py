"""Reading parameter dicts: a missing name is a clear InputError, and float32 is the stored truth.

Autopilots store calibration parameters as float32 (or int32); a value means what its float32
rounding means, so comparisons and files go through :func:`f32`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from mavcal.errors import InputError

Params = Mapping[str, float]

#: MAV_PARAM_TYPE codes.
INT_TYPES = {1: (0, 2**8 - 1), 2: (-(2**7), 2**7 - 1), 3: (0, 2**16 - 1), 4: (-(2**15), 2**15 - 1),
             5: (0, 2**32 - 1), 6: (-(2**31), 2**31 - 1), 7: (0, 2**64 - 1), 8: (-(2**63), 2**63 - 1)}  # fmt: skip
REAL32 = 9
REAL64 = 10


def need(params: Params, name: str) -> float:
    try:
        return float(params[name])
    except KeyError:
        raise InputError(f"parameter {name} is missing from the autopilot's parameter set") from None


def vector(params: Params, names: Sequence[str]) -> np.ndarray:
    return np.array([need(params, n) for n in names])


def f32(value: float) -> float:
    """The value as the autopilot stores it in a float32 parameter."""
    return float(np.float32(value))


def canonical(value: float, ptype: int | None = None) -> float:
    """The stored value: exact integers for integer types (and untyped int32-sized integers, which may
    be device ids), float32 rounding otherwise."""
    if ptype in INT_TYPES or (ptype is None and float(value).is_integer() and abs(value) < 2**31):
        return float(int(round(value)))
    if ptype == REAL64:
        return float(value)
    return f32(value)
