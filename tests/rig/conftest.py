"""Rig tests talk to the bench's rig emulator through its pty, exactly as the driver talks to hardware."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from simbench import run_bench  # noqa: E402

SPEEDUP = 10.0


def _sim_available() -> bool:
    from mavcal.cli import build_parser

    return "sim" in build_parser()._subparsers._group_actions[0].choices


@contextlib.contextmanager
def _emulator_alone(truth: Path | None, speedup: float) -> Iterator[str]:
    cmd = [sys.executable, str(Path(__file__).with_name("emulator_process.py")), str(speedup)]
    if truth is not None:
        cmd.append(str(truth))
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        serial = None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            line = proc.stdout.readline().strip()
            if line.startswith("serial="):
                serial = line.split("=", 1)[1]
            if line == "ready" or not line:
                break
        assert serial, "rig emulator did not start"
        yield serial
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def rig_port(tmp_path: Path, rig_truth: dict | None = None, speedup: float = SPEEDUP) -> Iterator[str]:
    """The rig's serial port on a fresh bench whose truth file has ``rig_truth`` as its [rig] table."""
    truth = None
    if rig_truth is not None:
        truth = tmp_path / "truth.toml"
        truth.write_text(tomli_w.dumps({"rig": rig_truth}))
    if _sim_available():
        with run_bench(truth=truth, speedup=speedup, workdir=tmp_path) as bench:
            yield bench.serial
    else:
        with _emulator_alone(truth, speedup) as serial:
            yield serial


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
