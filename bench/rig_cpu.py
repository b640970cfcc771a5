"""CPU share of the rig driver polling the servos at 50 Hz, against the bench's rig emulator.

Also: the verify plan's time on the servo clock against ``rig_time`` (at speed-up 10 each segment
costs about one poll period of simulated time more than the profiles need).

    python bench/rig_cpu.py [SECONDS]

Prints, for our blocking port and for the SDK's own non-blocking busy-wait, the achieved poll rate,
the mean sync-read time and the driver process's CPU share (user + system time / wall time);
then the same for a whole plan run through ``Rig.run``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "tests" / "rig")]

from conftest import rig_port  # noqa: E402

from mavcal.errors import RigError  # noqa: E402
from mavcal.rig import plans  # noqa: E402
from mavcal.rig.config import AXES, RigConfig  # noqa: E402
from mavcal.rig.driver import ServoBus  # noqa: E402
from mavcal.rig.runner import Rig  # noqa: E402


def cpu() -> float:
    return time.process_time()


def poll(port: str, seconds: float, read_block_s: float, rate_hz: float = 50.0, baud: int = 57600) -> str:
    cfg = RigConfig(port=port)
    bus = ServoBus(port, baud, {a: cfg.joints[a].id for a in AXES}, read_block_s=read_block_s)
    bus.open()
    bus.check()
    n, busy, t_next = 0, 0.0, time.monotonic()
    c0, w0 = cpu(), time.monotonic()
    while time.monotonic() - w0 < seconds:
        now = time.monotonic()
        if t_next > now:
            time.sleep(t_next - now)
        t_next = max(t_next, time.monotonic() - 1.0 / rate_hz) + 1.0 / rate_hz
        t = time.monotonic()
        bus.read_status()
        busy += time.monotonic() - t
        n += 1
    wall, used = time.monotonic() - w0, cpu() - c0
    bus.close()
    return f"{n / wall:5.1f} Hz, sync-read {busy / n * 1e3:5.1f} ms, CPU {used / wall * 100:5.1f} % of a core"


def set_servo_baud(port: str, baud_from: int, register_value: int) -> None:
    """Write every servo's Baud Rate(8) (EEPROM, torque off), as one would once with Dynamixel Wizard."""
    bus = ServoBus(port, baud_from, {a: RigConfig().joints[a].id for a in AXES})
    bus.open()
    for name, dxl_id in zip(bus.names, bus.ids, strict=True):
        bus._write(name, dxl_id, 64, 1, 0)
        bus._write(name, dxl_id, 8, 1, register_value)
    bus.close()


def plan_run(port: str) -> str:
    with Rig(RigConfig(port=port)) as rig:
        c0, w0 = cpu(), time.monotonic()
        log = rig.run(plans.verify_plan(20))
        wall, used = time.monotonic() - w0, cpu() - c0
    servo_s = log.t_servo[-1] - log.t_servo[0]
    planned = plans.rig_time(plans.verify_plan(20), RigConfig(), 100.0)
    return (
        f"{len(log)} samples in {wall:.1f} s = {len(log) / wall:.1f} Hz, CPU {used / wall * 100:.1f} % of a core; "
        f"{servo_s:.1f} s on the servo clock for a rig_time of {planned:.1f} s"
    )


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0
    with tempfile.TemporaryDirectory() as d, rig_port(Path(d), {}, speedup=10.0) as port:
        print(f"50 Hz polling, blocking port (ours):   {poll(port, seconds, read_block_s=0.005)}")
        try:
            busy = poll(port, seconds, read_block_s=0.0)
        except RigError as exc:  # spinning starves the emulator on a loaded machine
            busy = f"failed: {exc}"
        print(f"50 Hz polling, SDK busy-wait (timeout 0): {busy}")
        print(f"Rig.run(verify plan, speedup 10):      {plan_run(port)}")
        set_servo_baud(port, 57600, 3)
        print(f"100 Hz polling at 1 Mbps (ours):        {poll(port, seconds, 0.005, rate_hz=100.0, baud=1_000_000)}")
        set_servo_baud(port, 1_000_000, 1)


if __name__ == "__main__":
    main()
