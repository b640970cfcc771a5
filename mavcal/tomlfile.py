"""One reader for mavcal's TOML files (rig config, plan files, the fleet manifest): every InputError names
the file, the line of a syntax error, or the key path and the value that is wrong, in one wording.

    table = Table(load(path, "manifest"), str(path))
    batch = table.table("batch")
    batch.only("name", "plan")
    plan = batch.get("plan", str, "fast")
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from mavcal.errors import InputError, brief

REQUIRED: Any = object()


def load(path: str | Path, what: str) -> dict[str, Any]:
    """The parsed file; InputError "<what> <path>: cannot read (...)" or "...: not valid TOML: ... line N"."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot read ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path}: not a text file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{what} {path}: not valid TOML: {exc}") from exc
    except (RecursionError, ValueError) as exc:  # arrays nested too deep, an integer of thousands of digits
        raise InputError(f"{what} {path}: not valid TOML ({type(exc).__name__})") from exc


class Table:
    """One table of a TOML document, read key by key with types and ranges checked."""

    def __init__(self, data: Any, source: str, path: str = "") -> None:
        if not isinstance(data, dict):
            raise InputError(f"{source}: {path or 'the file'} must be a table, got {brief(data)}")
        self.data, self.source, self.path = data, source, path

    def name(self, key: str) -> str:
        """The key's dotted path, e.g. ``joints.roll.sign`` or ``vehicles[0].uid``."""
        return f"{self.path}.{key}" if self.path else key

    def fail(self, message: str) -> InputError:
        return InputError(f"{self.source}: {message}")

    def only(self, *known: str) -> None:
        unknown = sorted(set(self.data) - set(known))
        if unknown:
            raise self.fail(f"unknown key {self.name(unknown[0])} (allowed: {', '.join(sorted(known))})")

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def table(self, key: str) -> Table:
        """A sub-table (an empty one when absent)."""
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(f"[{self.name(key)}] must be a table, got {brief(value)}")
        return Table(value, self.source, self.name(key))

    def array(self, key: str, *, required: bool = True) -> list[Table]:
        """An array of tables ``[[key]]``; required: at least one."""
        value = self.data.get(key)
        if value is None and not required:
            return []
        if value is None:
            raise self.fail(f"{self.name(key)}: missing (add at least one [[{key}]] table)")
        if not isinstance(value, list) or not value:
            raise self.fail(f"{self.name(key)}: expected at least one [[{key}]] table")
        return [Table(item, self.source, f"{self.name(key)}[{i}]") for i, item in enumerate(value)]

    def get(
        self,
        key: str,
        kind: type,
        default: Any = REQUIRED,
        *,
        lo: float | None = None,
        hi: float | None = None,
        choices: tuple | None = None,
    ) -> Any:
        """The value as ``kind`` (an int is a float too, a bool is never a number, inf and nan are refused);
        ``default`` when absent."""
        if key not in self.data:
            if default is REQUIRED:
                raise self.fail(f"{self.name(key)}: missing")
            return default
        value = self.data[key]
        ok = isinstance(value, kind) and (kind is bool or not isinstance(value, bool))
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = (float(value), True) if abs(value) < 2**1000 else (math.inf, True)
        if not ok:
            raise self.fail(f"{self.name(key)} = {brief(value)} must be {kind.__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            raise self.fail(f"{self.name(key)} = {brief(value)} must be a finite number")
        if isinstance(value, str) and not value.strip():
            raise self.fail(f"{self.name(key)} must not be empty")
        if choices is not None and value not in choices:
            raise self.fail(f"{self.name(key)} = {brief(value)} must be one of {', '.join(map(str, choices))}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.fail(f"{self.name(key)} = {brief(value)} is outside [{lo}, {hi}]")
        return value
