"""The main program of `mavcal sim`: one process, one clock, one plate, two real interfaces.

The rig emulator (serial pty, its own thread) moves the plate; the virtual autopilot samples it on
the same simulated clock and talks MAVLink on UDP. The main thread paces the autopilot: each host
tick it runs the firmware up to the clock's now and sends everything due in one batch.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from mavcal.errors import InputError
from mavcal.sim.clock import SimClock
from mavcal.sim.truth import DEFAULT_SEED, Truth

#: host seconds between firmware batches (incoming MAVLink wakes it earlier): few wake-ups, since each
#: batch has a fixed cost; at speed-up 1 a batch is 10 ms of firmware time (4 samples at 400 Hz)
HOST_TICK = 0.01
#: simulated s the servos may run past the autopilot loop before the bench's time stands still (SimClock)
MAX_LEAD_S = 0.25


def load_truth(path: str | None, seed: int | None) -> Truth:
    """The truth file (or the drawn default), its [rig] table checked too: InputError naming the file."""
    from mavcal.sim.rig_truth import RigTruth

    truth = Truth.load(path) if path else Truth.default(seed)
    try:
        RigTruth.from_dict(truth.rig)
    except InputError as exc:
        raise InputError(f"{path}: {exc}" if path else str(exc)) from None
    return truth


class ParentWatch:
    """Tells when the process that started the bench is gone, however it died (SIGKILL included): the
    bench is then reparented, so ``os.getppid()`` no longer answers ``parent``."""

    def __init__(self, parent: int | None, every_s: float = 0.5) -> None:
        self.parent, self.every_s, self._next = parent, every_s, 0.0

    def gone(self) -> bool:
        if self.parent is None:
            return False
        now = time.monotonic()  # host time on purpose: this is about the host's processes, not the bench
        if now < self._next:
            return False
        self._next = now + self.every_s
        return os.getppid() != self.parent


def run(
    *,
    truth: Truth,
    speedup: float,
    mavlink: str,
    serial_link: str | None,
    flavour: str,
    seed: int | None,
    state_dir: str | None,
    parent_pid: int | None = None,
) -> int:
    from mavcal.sim.autopilot import Autopilot
    from mavcal.sim.firmware import FLAVOURS
    from mavcal.sim.link import UdpLink
    from mavcal.sim.rig_emulator import RigEmulator
    from mavcal.sim.rig_truth import RigTruth

    if not speedup > 0:
        raise InputError(f"--speedup must be positive, got {speedup}")
    state = None
    if state_dir is not None:
        state = Path(state_dir)
        try:
            state.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--state-dir {state_dir}: {exc.strerror}") from None
    noise_seed = seed if seed is not None else truth.seed if truth.seed is not None else DEFAULT_SEED
    rng = np.random.default_rng(noise_seed)  # noise and link faults are reproducible too
    rig_truth = RigTruth.from_dict(truth.rig)  # InputError naming the key
    clock = SimClock(speedup, max_lead=MAX_LEAD_S)
    link = UdpLink(mavlink, truth.link, rng)
    rig = RigEmulator(clock, rig_truth, serial_link)
    autopilot = Autopilot(truth, FLAVOURS[flavour](truth, state), rig, link, rng)

    stop, parent = threading.Event(), ParentWatch(parent_pid)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rig.start()
    try:
        print(f"serial={rig.serial_path}", flush=True)
        print(f"mavlink={mavlink}", flush=True)
        print("ready", flush=True)
        while not stop.is_set():
            if parent.gone():
                _say("mavcal sim: the process that started it is gone")
                break
            autopilot.step(clock.tick())
            link.wait(HOST_TICK)
    finally:
        rig.stop()
        link.close()
    starved = f" (the host was short of CPU: the bench stood still for {clock.dropped:.1f} s)" if clock.dropped else ""
    _say(f"mavcal sim: stopped{starved}")
    return 0


def _say(line: str) -> None:
    """A line on stderr, which is gone with a parent that died (SIGKILL): then there is no one to tell."""
    try:
        print(line, file=sys.stderr, flush=True)
    except (BrokenPipeError, OSError):
        pass
