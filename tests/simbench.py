"""Start the virtual bench (`mavcal sim`) as a separate process for a test, on free ports.

The bench prints ``serial=PATH``, ``mavlink=ENDPOINT`` and then ``ready`` on stdout, one per line.
Tests talk to it only through those ports, exactly as the client would with hardware.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Bench:
    serial: str  #: the rig's serial device path (a pty)
    mavlink: str  #: the endpoint the sim sends to, e.g. udpout:127.0.0.1:PORT
    port: int  #: the UDP port the client listens on (``udpin:127.0.0.1:PORT``)
    process: subprocess.Popen
    workdir: Path

    @property
    def fc(self) -> str:
        """Connection string for the client side."""
        return f"udpin:127.0.0.1:{self.port}"


@contextlib.contextmanager
def run_bench(
    *,
    truth: str | Path | None = None,
    speedup: float = 1.0,
    flavour: str = "ardupilot",
    seed: int | None = None,
    workdir: Path | None = None,
    extra: list[str] | None = None,
    timeout: float = 30.0,
) -> Iterator[Bench]:
    """Run `mavcal sim` until the block ends; SIGINT stops it and it must exit cleanly."""
    port = free_udp_port()
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="mavcal-bench-")
        workdir = Path(tmp.name)
    cmd = [
        sys.executable,
        "-m",
        "mavcal",
        "sim",
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--flavour",
        flavour,
        "--speedup",
        str(speedup),
        "--state-dir",
        str(workdir),
    ]
    if truth is not None:
        cmd += ["--truth", str(truth)]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    cmd += extra or []
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    info: dict[str, str] = {}
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"mavcal sim exited early: {proc.stderr.read()}")
            line = line.strip()
            if line == "ready":
                break
            if "=" in line:
                key, value = line.split("=", 1)
                info[key] = value
        else:
            raise RuntimeError("mavcal sim did not get ready in time")
        yield Bench(info["serial"], info["mavlink"], port, proc, workdir)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if tmp is not None:
            tmp.cleanup()
