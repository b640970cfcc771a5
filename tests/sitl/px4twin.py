"""Real PX4 SITL behind the PX4 rig twin (../shared/px4/px4twin_ctl.py), started fresh in a tmp rundir (the
tarball is unpacked there: ../shared is read-only in CI) and always stopped, by the PIDs it recorded."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

#: PX4 sends from udp 18570 to 127.0.0.1:14550 (TWIN.md); one instance on the machine at a time
FC = "udpin:0.0.0.0:14550"
#: lockstep reaches 2-3x on a 2-core machine (TWIN.md); 2 keeps a run near 2.5 min
SPEEDUP = 2.0


@dataclass(frozen=True)
class Px4Twin:
    fc: str
    rig: str  #: the servo bus's pty (a symlink in the rundir)
    rundir: Path


def _ctl(folder: Path, *args: str) -> str:
    proc = subprocess.run(
        [sys.executable, str(folder / "px4twin_ctl.py"), *args], capture_output=True, text=True, timeout=120
    )
    if proc.returncode != 0:
        raise RuntimeError(f"px4twin_ctl {args[0]} failed: {proc.stdout}{proc.stderr}")
    return proc.stdout


@contextlib.contextmanager
def px4_twin(
    folder: Path, rundir: Path, truth: Path | None = None, rig_truth: Path | None = None, speedup: float = SPEEDUP
) -> Iterator[Px4Twin]:
    link = rundir / "rig.pty"
    args = ["start", "--rundir", str(rundir), "--wipe", "--serial-link", str(link), "--speedup", str(speedup)]
    if truth is not None:
        args += ["--truth", str(truth)]
    if rig_truth is not None:
        args += ["--rig-truth", str(rig_truth)]
    try:
        json.loads(_ctl(folder, *args).strip().splitlines()[-1])
        yield Px4Twin(FC, str(link), rundir)
    finally:
        _ctl(folder, "stop", "--rundir", str(rundir))


def calibrate(twin: Px4Twin, out: Path, *extra: str) -> subprocess.Popen:
    """The real console command, as a user runs it."""
    cmd = [sys.executable, "-m", "mavcal", "calibrate", "--fc", twin.fc, "--rig", twin.rig, "--out", str(out)]
    return subprocess.Popen([*cmd, "--quiet", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
