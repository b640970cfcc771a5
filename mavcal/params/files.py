"""Parameter files: Mission Planner .param, MAVProxy .parm, QGroundControl/PX4 .params and JSON.

Values are written so they read back to the same float32 (the shortest decimal that round-trips,
never ``%f``'s six decimals) and integers exactly. Reading is all or nothing: a malformed line
raises InputError with the file, the line number and the reason, before any value is returned.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavcal.errors import InputError, brief
from mavcal.params.values import INT_TYPES, REAL32, REAL64, Params, canonical

__all__ = ["FORMATS", "Change", "ParamFile", "canonical", "diff", "dumps", "format_value", "loads", "read", "write"]

FORMATS = ("mission_planner", "mavproxy", "qgc", "json")
SUFFIX = {".param": "mission_planner", ".parm": "mavproxy", ".params": "qgc", ".json": "json"}
FLOAT32_MAX = float(np.finfo(np.float32).max)  #: a MAVLink parameter value is a float32 on the wire
DIGITS = re.compile(r"[0-9]{1,9}")  #: ASCII digits only (str.isdigit takes '²')
NAME = re.compile(r"[A-Za-z0-9_]{1,16}")


@dataclass(frozen=True)
class ParamFile:
    values: dict[str, float]
    types: dict[str, int] = field(default_factory=dict)  #: MAV_PARAM_TYPE per name, where the format has it
    format: str = "json"


def format_value(value: float, ptype: int | None = None) -> str:
    """Integers exactly; anything else as the shortest decimal that reads back to the same float32."""
    v = canonical(value, ptype)
    if float(v).is_integer():
        return str(int(v))
    if ptype == REAL64:
        return repr(v)
    return np.format_float_positional(np.float32(v), unique=True, trim="-")


def format_of(path: Path, fmt: str | None = None) -> str:
    fmt = fmt or SUFFIX.get(path.suffix.lower())
    if fmt not in FORMATS:
        raise InputError(
            f"{path}: cannot tell the parameter file format (use {', '.join(SUFFIX)} or name one of {FORMATS})"
        )
    return fmt


def dumps(values: Params, fmt: str, types: dict[str, int] | None = None, sysid: int = 1, compid: int = 1) -> str:
    types = types or {}
    names = sorted(values)
    if fmt == "mission_planner":
        return "".join(f"{n},{format_value(values[n], types.get(n))}\n" for n in names)
    if fmt == "mavproxy":
        return "".join(f"{n:<16s} {format_value(values[n], types.get(n))}\n" for n in names)
    if fmt == "qgc":
        header = f"# Onboard parameters for Vehicle {sysid}\n#\n# Vehicle-Id Component-Id Name Value Type\n"
        rows = (
            f"{sysid}\t{compid}\t{n}\t{format_value(values[n], types.get(n))}\t{types.get(n, REAL32)}\n" for n in names
        )
        return header + "".join(rows)
    if fmt == "json":
        body = {n: json.loads(format_value(values[n], types.get(n))) for n in names}
        return json.dumps({"params": body, "types": {n: types[n] for n in names if n in types}}, indent=1) + "\n"
    raise InputError(f"unknown parameter file format {fmt!r} (one of {FORMATS})")


def write(
    path: str | Path, values: Params, fmt: str | None = None, types: dict[str, int] | None = None, **ids: int
) -> Path:
    path = Path(path)
    text = dumps(values, format_of(path, fmt), types, **ids)
    try:
        path.write_text(text)
    except OSError as exc:
        raise InputError(f"cannot write parameter file {path}: {exc.strerror}") from None
    return path


class _Lines:
    """Collects values line by line and refuses the first malformed one with its line number."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.values: dict[str, float] = {}
        self.types: dict[str, int] = {}

    def fail(self, lineno: int, reason: str) -> InputError:
        return InputError(f"{self.source}:{lineno}: {reason}")

    def add(self, lineno: int, name: str, text: str, ptype: int | None = None) -> None:
        if not NAME.fullmatch(name):
            raise self.fail(lineno, f"{brief(name)} is not a parameter name (A-Z, 0-9, _; at most 16 characters)")
        try:
            value = float(int(text, 16)) if text.lower().startswith(("0x", "-0x")) else float(text)
        except (ValueError, OverflowError):
            raise self.fail(lineno, f"value {brief(text)} of {name} is not a number") from None
        if not math.isfinite(value) or (ptype != REAL64 and abs(value) > FLOAT32_MAX):
            raise self.fail(lineno, f"value {brief(text)} of {name} is not finite (or beyond float32's range)")
        if ptype is not None:
            if ptype not in INT_TYPES and ptype not in (REAL32, REAL64):
                raise self.fail(lineno, f"type {ptype} of {name} is not a MAV_PARAM_TYPE")
            if ptype in INT_TYPES:
                lo, hi = INT_TYPES[ptype]
                if not value.is_integer() or not lo <= value <= hi:
                    shown = text if len(text) <= 60 else brief(text)
                    raise self.fail(lineno, f"value {shown} of {name} does not fit its integer type {ptype}")
            self.types[name] = ptype
        if name in self.values and self.values[name] != canonical(value, ptype):
            raise self.fail(lineno, f"{name} is given twice with different values")
        self.values[name] = canonical(value, ptype)


def _data_lines(text: str):
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if line and not line.startswith("#"):
            yield lineno, line


def loads(text: str, fmt: str, source: str = "<text>") -> ParamFile:
    lines = _Lines(source)
    if fmt in ("mission_planner", "mavproxy"):
        for lineno, line in _data_lines(text):
            tokens = re.split(r"[\s,]+", line)
            if len(tokens) != 2:
                sep = "," if fmt == "mission_planner" else " "
                raise lines.fail(lineno, f"expected NAME{sep}VALUE, got {brief(line)}")
            lines.add(lineno, *tokens)
    elif fmt == "qgc":
        for lineno, line in _data_lines(text):
            cells = line.split("\t")
            if len(cells) != 5:
                raise lines.fail(
                    lineno, f"expected 5 tab-separated fields (vehicle, component, name, value, type), got {len(cells)}"
                )
            if not all(DIGITS.fullmatch(cells[i]) for i in (0, 1, 4)):
                raise lines.fail(lineno, "vehicle id, component id and type must be integers")
            lines.add(lineno, cells[2], cells[3], int(cells[4]))
    elif fmt == "json":
        _load_json(text, lines)
    else:
        raise InputError(f"unknown parameter file format {fmt!r} (one of {FORMATS})")
    return ParamFile(lines.values, lines.types, fmt)


def _load_json(text: str, lines: _Lines) -> None:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise lines.fail(exc.lineno, f"not JSON: {exc.msg}") from None
    except (RecursionError, ValueError) as exc:  # nesting too deep, an integer of thousands of digits
        raise lines.fail(1, f"not JSON ({type(exc).__name__})") from None
    if isinstance(doc, dict) and "params" not in doc:
        doc = {"params": doc}  # a flat {NAME: value} object
    if not isinstance(doc, dict) or not isinstance(doc.get("params"), dict):
        raise lines.fail(1, 'expected an object {"params": {NAME: value}, "types": {NAME: type}}')
    types = doc.get("types", {})
    if not isinstance(types, dict):
        raise lines.fail(1, '"types" must be an object {NAME: MAV_PARAM_TYPE}')
    for name, value in doc["params"].items():
        lineno = next((n for n, line in enumerate(text.splitlines(), 1) if f'"{name}"' in line), 1)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise lines.fail(lineno, f"value of {name} is not a number")
        ptype = types.get(name)
        if ptype is not None and not isinstance(ptype, int):
            raise lines.fail(lineno, f"type of {name} is not an integer MAV_PARAM_TYPE")
        lines.add(lineno, name, repr(value), ptype)


def read(path: str | Path, fmt: str | None = None) -> ParamFile:
    path = Path(path)
    fmt = format_of(path, fmt)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read parameter file {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    return loads(text, fmt, str(path))


@dataclass(frozen=True)
class Change:
    name: str
    before: float | None  #: None: only in b
    after: float | None  #: None: only in a


def diff(a: Params, b: Params) -> list[Change]:
    """Parameters whose stored (float32) values differ between a and b, or that only one has."""
    changes = []
    for name in sorted(set(a) | set(b)):
        va, vb = a.get(name), b.get(name)
        if va is None or vb is None or canonical(va) != canonical(vb):
            changes.append(Change(name, va, vb))
    return changes
