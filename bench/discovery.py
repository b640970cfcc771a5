"""How long the rig scan takes: one silent pty, a rig (../shared/sitl/dxl_emu.py), and a rig among N
silent ptys scanned side by side. Prints wall-clock seconds (median of 5 runs each).

    PYTHONPATH=. python bench/discovery.py [N]
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mavcal.rig import discovery

DXL_EMU = Path(__file__).resolve().parents[1] / ".." / "shared" / "sitl" / "dxl_emu.py"


def timed(fn, runs: int = 5) -> float:
    times = []
    for _ in range(runs):
        t0 = time.monotonic()
        fn()
        times.append(time.monotonic() - t0)
    return statistics.median(times)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        ptys = [os.openpty() for _ in range(n)]
        for k, (_m, slave) in enumerate(ptys):
            (folder / f"silent-{k}").symlink_to(os.ttyname(slave))
        emu = subprocess.Popen(
            [sys.executable, str(DXL_EMU), "--pty", "--check-baud", "--link", str(folder / "rig")],
            stdout=subprocess.PIPE,
            text=True,
        )
        emu.stdout.readline()
        try:
            silent = discovery.Candidate(str(folder / "silent-0"), "silent")
            rig = discovery.Candidate(str(folder / "rig"), "rig")
            print(f"silent pty, 7 bauds x IDs 1-3: {timed(lambda: discovery.scan_port(silent)):.2f} s")
            print(f"rig at 57600 (the first baud tried): {timed(lambda: discovery.scan_port(rig)):.3f} s")
            os.environ[discovery.PORTS_ENV] = str(folder / "*")
            found = discovery.scan()
            assert sum(s.is_rig for s in found) == 1, found
            print(f"rig among {n} silent ptys, side by side: {timed(discovery.scan):.2f} s")
        finally:
            emu.kill()
            emu.wait()
            for fds in ptys:
                for fd in fds:
                    os.close(fd)


if __name__ == "__main__":
    main()
