"""Rig tests talk to the bench's rig emulator through its pty (`mavcal sim`), as the driver talks to hardware."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from simbench import run_bench  # noqa: E402

SPEEDUP = 10.0


@contextlib.contextmanager
def rig_port(tmp_path: Path, rig_truth: dict | None = None, speedup: float = SPEEDUP) -> Iterator[str]:
    """The rig's serial port on a fresh bench whose truth file has ``rig_truth`` as its [rig] table
    (None: the bench's default truth, a plausible imperfect rig)."""
    truth = None
    if rig_truth is not None:
        truth = tmp_path / "truth.toml"
        truth.write_text(tomli_w.dumps({"rig": rig_truth}))
    with run_bench(truth=truth, speedup=speedup, workdir=tmp_path) as bench:
        yield bench.serial


@pytest.fixture(scope="module")
def ideal_rig(tmp_path_factory) -> Iterator[str]:
    """An ideal rig (no encoder or axis errors), sped up, shared by a module's tests (each opens its own Rig)."""
    with rig_port(tmp_path_factory.mktemp("bench"), {}) as port:
        yield port


@pytest.fixture
def own_rig(tmp_path) -> Iterator[str]:
    """An ideal rig of the test's own, for tests that leave the servos in an odd state."""
    with rig_port(tmp_path, {}) as port:
        yield port
