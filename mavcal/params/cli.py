"""Subcommands of this room; handlers import their heavy modules lazily so `mavcal --help` stays quick."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add this room's subcommands (each sets ``func(args) -> int``)."""
