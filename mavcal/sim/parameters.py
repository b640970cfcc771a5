"""The virtual FC's parameter table: real names, types and defaults, persisted across restarts.

Values are kept as Python numbers (int for integer types, float for REAL32). How they travel on the
wire (C-cast or bytewise) is the firmware flavour's business (mavcal.sim.firmware).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

INT8, INT16, INT32, REAL32 = 2, 4, 6, 9  #: MAV_PARAM_TYPE codes
_INT_RANGE = {INT8: (-(2**7), 2**7 - 1), INT16: (-(2**15), 2**15 - 1), INT32: (-(2**31), 2**31 - 1)}


@dataclass(frozen=True)
class ParamDef:
    name: str
    type: int
    default: float


def clamp_int(value: float, ptype: int) -> int:
    lo, hi = _INT_RANGE[ptype]
    return int(min(max(value, lo), hi))


class ParamStore:
    """Ordered parameters with their values; saved as JSON in the state dir after every change."""

    def __init__(self, defs: list[ParamDef], path: Path | None) -> None:
        self.defs = defs
        self.index = {d.name: i for i, d in enumerate(defs)}
        self.values: dict[str, float] = {d.name: self._typed(d, d.default) for d in defs}
        self.path = path
        if path is not None and path.exists():
            try:
                stored = json.loads(path.read_text())
            except (OSError, ValueError):
                stored = {}
            for name, value in stored.items():
                if name in self.index and isinstance(value, int | float) and math.isfinite(value):
                    self.values[name] = self._typed(self.defs[self.index[name]], value)

    @staticmethod
    def _typed(d: ParamDef, value: float) -> float:
        return float(value) if d.type == REAL32 else clamp_int(round(value), d.type)

    def __contains__(self, name: str) -> bool:
        return name in self.index

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def vec(self, prefix: str, suffix: str = "") -> list[float]:
        """A vector parameter, e.g. vec("INS_ACCOFFS_") -> [X, Y, Z]."""
        return [self.values[f"{prefix}{axis}{suffix}"] for axis in "XYZ"]

    def definition(self, name: str) -> ParamDef:
        return self.defs[self.index[name]]

    def set(self, name: str, value: float) -> None:
        """Store an already-decoded value (typed by the definition) and persist."""
        self.values[name] = self._typed(self.definition(name), value)
        self.save()

    def save(self) -> None:
        if self.path is None:
            return
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.values, indent=1, sort_keys=True))
        os.replace(tmp, self.path)
