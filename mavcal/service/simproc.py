"""Run the virtual bench (`mavcal sim`) as a separate process, on free ports.

The demo (`mavcal calibrate --sim`) and the tests use this. It knows the bench only by its command line
and the three lines it prints (``serial=PATH``, ``mavlink=ENDPOINT``, ``ready``): nothing of mavcal.sim is
imported, so the client sees exactly what it would see with hardware.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mavcal.errors import InputError, MavcalError


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Bench:
    serial: str  #: the rig's serial device path (a pty)
    mavlink: str  #: the endpoint the sim sends to, e.g. udpout:127.0.0.1:PORT
    port: int  #: the UDP port the client listens on
    process: subprocess.Popen
    workdir: Path

    @property
    def fc(self) -> str:
        """Connection string for the client side."""
        return f"udpin:127.0.0.1:{self.port}"


def _drain(stream, sink: list[str]) -> None:
    for line in stream:
        sink.append(line)
        del sink[:-50]


@contextlib.contextmanager
def run_bench(
    *,
    truth: str | Path | None = None,
    speedup: float = 1.0,
    flavour: str = "ardupilot",
    seed: int | None = None,
    workdir: Path | None = None,
    port: int | None = None,
    serial_link: str | Path | None = None,
    extra: list[str] | None = None,
    timeout: float = 30.0,
) -> Iterator[Bench]:
    """Run `mavcal sim` until the block ends; SIGINT stops it and it must exit cleanly."""
    port = port or free_udp_port()
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="mavcal-bench-")
        workdir = Path(tmp.name)
    cmd = [sys.executable, "-m", "mavcal", "sim", "--mavlink", f"udpout:127.0.0.1:{port}"]
    cmd += ["--flavour", flavour, "--speedup", str(speedup), "--state-dir", str(workdir)]
    cmd += ["--parent-pid", str(os.getpid())]  # the bench stops when this process dies, even by SIGKILL
    if truth is not None:
        cmd += ["--truth", str(truth)]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if serial_link is not None:
        cmd += ["--serial-link", str(serial_link)]
    cmd += extra or []
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    errors: list[str] = []
    threading.Thread(target=_drain, args=(proc.stderr, errors), daemon=True).start()
    info: dict[str, str] = {}
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                proc.wait(timeout=5)
                said = "".join(errors).strip().splitlines()
                reason = said[-1] if said else f"exit code {proc.returncode}"
                kind = InputError if proc.returncode == InputError.exit_code else MavcalError
                raise kind(f"the virtual bench exited early: {reason}")
            line = line.strip()
            if line == "ready":
                break
            if "=" in line:
                key, value = line.split("=", 1)
                info[key] = value
        else:
            raise MavcalError("the virtual bench did not get ready in time")
        threading.Thread(target=_drain, args=(proc.stdout, []), daemon=True).start()
        yield Bench(info["serial"], info["mavlink"], port, proc, workdir)
    finally:
        stop_process(proc)
        if tmp is not None:
            tmp.cleanup()


def stop_process(proc: subprocess.Popen) -> None:
    """SIGINT first (the bench exits cleanly on it), then kill if it does not."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
