"""Validation rules as data: each autopilot lists (name pattern, accepts value, the limit in words)."""

from __future__ import annotations

from collections.abc import Callable

Rule = tuple[str, Callable[[float], bool], str]


def between(lo: float, hi: float) -> Callable[[float], bool]:
    return lambda v: lo <= v <= hi


def one_of(*allowed: float) -> Callable[[float], bool]:
    return lambda v: v in allowed
