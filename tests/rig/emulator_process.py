"""Run the bench's rig emulator alone in this process (until `mavcal sim` can stand in for it).

    python tests/rig/emulator_process.py SPEEDUP [TRUTH_TOML]

Prints ``serial=<pty>`` then ``ready``; stops on SIGINT/SIGTERM or when stdin closes.
"""

from __future__ import annotations

import signal
import sys
import threading
import tomllib

from mavcal.sim.clock import SimClock
from mavcal.sim.rig_emulator import RigEmulator
from mavcal.sim.rig_truth import RigTruth


def main() -> None:
    speedup = float(sys.argv[1])
    rig = {}
    if len(sys.argv) > 2:
        with open(sys.argv[2], "rb") as f:
            rig = tomllib.load(f).get("rig", {})
    emulator = RigEmulator(SimClock(speedup), RigTruth.from_dict(rig))
    emulator.start()
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print(f"serial={emulator.serial_path}", flush=True)
    print("ready", flush=True)
    done.wait()
    emulator.stop()


if __name__ == "__main__":
    main()
