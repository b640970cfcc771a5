"""How much CPU the virtual bench needs, and whether it keeps up when sped up.

Starts `mavcal sim` for each speed-up, asks for RAW_IMU, SCALED_IMU2, HIGHRES_IMU and ATTITUDE at
200 Hz each, polls the three servos' present positions with a sync read at 100 Hz (host time) while
the roll servo swings (the bus at 1 Mbps), and reads the sim's CPU time from /proc/PID/stat. Prints, per speed-up: the
sim's share of one core, the RAW_IMU samples received and missing in FC time, and how far FC time
lagged the simulated clock, and the CPU it spent per simulated second (so what a free core would
need at that speed-up: on a loaded host the sim simply gets less than it needs). Run: python bench/sim_load.py [seconds]
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from simbench import run_bench  # noqa: E402

STREAMS = ("RAW_IMU", "SCALED_IMU2", "HIGHRES_IMU", "ATTITUDE")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


POLLER = """
import signal, sys, time
import dynamixel_sdk as dxl
port = dxl.PortHandler(sys.argv[1])
port.openPort()
port.setBaudRate(57600)
ph = dxl.PacketHandler(2.0)
ph.write1ByteTxOnly(port, 254, 8, 3)  # Baud Rate(8) = 1 Mbps on every servo: 57600 caps a sync read near 86 Hz
time.sleep(0.05)
port.setBaudRate(1000000)
ph.write1ByteTxRx(port, 3, 64, 1)
sync = dxl.GroupSyncRead(port, ph, 132, 4)
for i in (1, 2, 3):
    sync.addParam(i)
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
polls, ok, t0, swing = 0, 0, time.monotonic(), 0
while not stop:
    ok += sync.txRxPacket() == dxl.COMM_SUCCESS
    polls += 1
    if polls % 100 == 0:  # swing the roll servo +-30 deg about once a second
        swing = 1 - swing
        ph.write4ByteTxRx(port, 3, 116, 2048 + (341 if swing else -341))
    time.sleep(max(0.0, t0 + polls * 0.01 - time.monotonic()))
print(polls / (time.monotonic() - t0), ok / max(polls, 1), flush=True)
"""


def measure(speedup: float, seconds: float) -> dict:
    """One run; the MAVLink side is read with a bare socket so that the reader is not the bottleneck."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with run_bench(speedup=speedup) as bench:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        sock.bind(("127.0.0.1", bench.port))
        sock.settimeout(20)
        _, sim_addr = sock.recvfrom(65536)  # the first HEARTBEAT tells where the FC is
        for name in STREAMS:
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            cmd = mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 5000, 0, 0, 0, 0, 0
            )
            sock.sendto(cmd.pack(mav), sim_addr)
        poller = subprocess.Popen([sys.executable, "-c", POLLER, bench.serial], stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        sock.setblocking(False)
        try:
            while sock.recv(65536):  # what queued before the measurement starts
                pass
        except BlockingIOError:
            pass
        sock.settimeout(0.1)
        counts: dict[int, int] = {}
        raw: list[int] = []
        t0, cpu0, own0 = time.monotonic(), cpu_seconds(bench.process.pid), time.process_time()
        while time.monotonic() - t0 < seconds:
            try:
                packet = sock.recv(65536)
            except TimeoutError:
                continue
            if packet[0] != 0xFD:
                continue
            msg_id = int.from_bytes(packet[7:10], "little")
            counts[msg_id] = counts.get(msg_id, 0) + 1
            if msg_id == mavlink.MAVLINK_MSG_ID_RAW_IMU:
                raw.append(struct.unpack_from("<Q", packet, 10)[0])
        wall = time.monotonic() - t0
        cpu = cpu_seconds(bench.process.pid) - cpu0
        reader = (time.process_time() - own0) / wall
        poller.terminate()
        poll_rate, poll_ok = (float(v) for v in poller.communicate(timeout=10)[0].split())
        sock.close()
    t = np.unique(raw)
    return {
        "speedup": speedup,
        "cpu_share": cpu / wall,
        "msgs_per_s": {n: counts.get(getattr(mavlink, f"MAVLINK_MSG_ID_{n}"), 0) / wall for n in STREAMS},
        "raw_imu": len(t),
        "missing": int(np.sum(np.round(np.diff(t) / 5000.0) - 1)),
        "fc_rate": (t[-1] - t[0]) / 1e6 / (wall * speedup),
        "cpu_per_sim_s": cpu / ((t[-1] - t[0]) / 1e6),
        "reader_cpu": reader,
        "polls": poll_rate,
        "poll_ok": poll_ok,
    }


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {seconds:.0f} s per run")
    for speedup in (1.0, 10.0):
        r = measure(speedup, seconds)
        rates = ", ".join(f"{k} {v:.0f}/s" for k, v in r["msgs_per_s"].items())
        print(
            f"speedup {r['speedup']:>4.0f}: sim CPU {100 * r['cpu_share']:5.1f} % of a core; {rates}; "
            f"RAW_IMU {r['raw_imu']} samples, {r['missing']} missing in FC time; FC time received per "
            f"simulated second {r['fc_rate']:.3f}; CPU per simulated second {1000 * r['cpu_per_sim_s']:.0f} ms "
            f"(needs {100 * r['cpu_per_sim_s'] * r['speedup']:.0f} % of a core to keep up); "
            f"servo sync reads {r['polls']:.0f}/s ({100 * r['poll_ok']:.0f} % ok); "
            f"this reader used {100 * r['reader_cpu']:.0f} % of a core"
        )


if __name__ == "__main__":
    main()
