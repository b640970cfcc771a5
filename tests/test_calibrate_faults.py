"""`mavcal calibrate` when the FC stops answering in mid-plan: a clear link error (exit 3), the rig back at
zero with its torque off, and the vehicle's parameters exactly as they were."""

from __future__ import annotations

import json
import subprocess
import sys

import dynamixel_sdk as dxl
import pytest

from mavcal.mavlink_bridge import connect
from mavcal.params import files
from tests.simbench import default_truth, run_bench
from tests.vehicle_params import changed_parameters

#: simulated seconds: inside the calibration plan (the FC boots, settles 40 s and verifies for ~63 s: the plan's
#: streams start near 105 s; an outage at 110 s could fall before the first sample and fail the stream check)
OUTAGE = (135.0, 195.0)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_link_lost_in_mid_plan_stops_the_rig_and_leaves_the_vehicle_as_it_was(tmp_path, flavour):
    default = default_truth(3)
    assert "outage = []" in default
    truth = tmp_path / "truth.toml"
    truth.write_text(default.replace("outage = []", f"outage = [{OUTAGE[0]}, {OUTAGE[1]}]"))
    out = tmp_path / "session"
    with run_bench(truth=truth, speedup=5, flavour=flavour) as bench:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "mavcal",
                "calibrate",
                "--fc",
                bench.fc,
                "--rig",
                bench.serial,
                "--out",
                str(out),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert proc.returncode == 3, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr
        result = json.loads((out / "result.json").read_text())
        assert "stopped answering" in result["error"]

        port, packets = dxl.PortHandler(bench.serial), dxl.PacketHandler(2.0)
        assert port.openPort() and port.setBaudRate(57600)
        try:
            for dxl_id in (1, 2, 3):
                torque, comm, _ = packets.read1ByteTxRx(port, dxl_id, 64)
                position, comm2, _ = packets.read4ByteTxRx(port, dxl_id, 132)
                assert comm == comm2 == dxl.COMM_SUCCESS
                assert torque == 0, f"servo {dxl_id} left with torque on"
                assert abs(position - 2048) <= 3, f"servo {dxl_id} not back at zero: {position}"
        finally:
            port.closePort()

        backup = files.read(next((out / "params").glob("backup-*.params"))).values
        with connect(bench.fc, timeout=60) as vehicle:  # once the outage is over
            now = vehicle.params.get_many(sorted(backup))
        assert not changed_parameters(backup, now, flavour)
